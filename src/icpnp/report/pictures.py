"""The pictures of a report: per frame before/after overlays and a whole-scan overlay."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.types import Dataset, Frame
from icpnp.errors import IcpnpError
from icpnp.matching import MaskField
from icpnp.report.overlay import (
    ProjectedFrame,
    depth_range,
    display_scale,
    inside_fraction,
    object_overlay,
    object_points,
    project_frame,
    scan_overlay,
)
from icpnp.result import CalibrationResult

Image = NDArray[np.uint8]


@dataclass
class FramePictures:
    """A frame's three pictures (BGR, display scale) and what they show.

    Attributes:
        stem: the frame.
        before: object overlay under the initial guess (``result.T_init``).
        after: object overlay under the estimate (``result.T_cam_lidar``).
        scan: every scan point in view under the estimate.
        inside_before / inside_after: object name -> fraction of its points inside its mask.
        n_points: object name -> number of object points.
        near_far_m: the depth range of the colormap, metres.
        has_image: drawn on the camera image (else on a dark canvas: masks-only data).
        n_scan / n_scan_visible: scan points, and those in view under the estimate.
    """

    stem: str
    before: Image
    after: Image
    scan: Image
    inside_before: dict[str, float] = field(default_factory=dict)
    inside_after: dict[str, float] = field(default_factory=dict)
    n_points: dict[str, int] = field(default_factory=dict)
    near_far_m: tuple[float, float] = (0.0, 1.0)
    has_image: bool = False
    n_scan: int = 0
    n_scan_visible: int = 0


def frame_pictures(
    dataset: Dataset, frame: Frame, result: CalibrationResult, max_width_px: int = 1280
) -> FramePictures:
    """Draw one frame's before, after and whole-scan pictures."""
    cam = dataset.camera
    objects = object_points(frame, result)
    before = project_frame(cam, frame, objects, result.T_init)
    after = project_frame(cam, frame, objects, result.T_cam_lidar)
    near_far = depth_range(after)
    scale = display_scale(cam, max_width_px)
    fields = {n: _mask_field(frame.masks[n]) for n in objects}
    return FramePictures(
        stem=frame.stem,
        before=object_overlay(frame, cam, before, near_far, scale, _title(frame, "before", before)),
        after=object_overlay(frame, cam, after, near_far, scale, _title(frame, "after", after)),
        scan=scan_overlay(frame, cam, after, near_far, scale, f"{frame.stem}  whole scan"),
        inside_before={n: inside_fraction(p, fields[n]) for n, p in before.objects.items()},
        inside_after={n: inside_fraction(p, fields[n]) for n, p in after.objects.items()},
        n_points={n: len(p) for n, p in objects.items()},
        near_far_m=near_far,
        has_image=frame.image is not None,
        n_scan=len(frame.cloud.points),
        n_scan_visible=after.scan.n_visible,
    )


def _mask_field(mask: NDArray[np.bool_]) -> MaskField | NDArray[np.bool_]:
    """The mask's distance tables (built once for before and after), or the mask itself when it
    has no outline (empty or full)."""
    m = np.asarray(mask, dtype=bool)
    return m if not m.any() or m.all() else MaskField.from_mask(m)


def _title(frame: Frame, kind: str, projected: ProjectedFrame) -> str:
    n = sum(len(p.valid) for p in projected.objects.values())
    seen = sum(p.n_visible for p in projected.objects.values())
    return f"{frame.stem}  {kind}  |  {seen} of {n} object points in view"


def encode(img: Image, ext: str = ".png", quality: int = 90) -> bytes:
    """Encode a BGR picture (``.png`` or ``.jpg``)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise IcpnpError(f"cannot encode a {ext} picture of shape {img.shape}")
    return bytes(buf.tobytes())
