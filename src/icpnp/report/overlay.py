"""Lidar points drawn over the camera image: mask outlines, object points, the whole scan.

Every picture is drawn at display scale (at most ``max_width_px`` wide) so that point sizes and
outlines stay legible; the projection itself is done at full resolution with the distortion-aware
:meth:`icpnp.camera.Camera.project` and then scaled.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.types import Frame
from icpnp.geometry import transform_points
from icpnp.matching import MaskField
from icpnp.result import CalibrationResult

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Image = NDArray[np.uint8]

BACKGROUND_BGR = (36, 32, 30)
"""Neutral dark background of frames without a camera image (masks-only datasets)."""

OBJECT_COLORS_BGR = (
    (255, 64, 255),  # magenta
    (255, 255, 64),  # cyan
    (64, 255, 255),  # yellow
    (255, 255, 255),  # white
    (64, 160, 255),  # orange
    (160, 255, 64),  # spring green
)
"""Mask outline colour of the k-th object of a frame (cycled); chosen to stand apart from the
depth colormap of the points."""


TURBO_NEAR, TURBO_FAR = 235, 25
"""Colormap indices of the nearest and farthest depth (turbo's darkest ends left out)."""


@dataclass
class ProjectedPoints:
    """Lidar points projected into the camera.

    Attributes:
        uv_px: (N, 2) pixel coordinates at full resolution (NaN where ``valid`` is False).
        depth_m: (N,) depth along the optical axis, metres.
        valid: (N,) in front of the camera, in the distortion model's valid range and in the image.
    """

    uv_px: FloatArray
    depth_m: FloatArray
    valid: BoolArray

    @property
    def n_visible(self) -> int:
        return int(self.valid.sum())


@dataclass
class ProjectedFrame:
    """One frame's scan and object points under one extrinsic."""

    stem: str
    scan: ProjectedPoints
    objects: dict[str, ProjectedPoints]


def object_points(frame: Frame, result: CalibrationResult) -> dict[str, FloatArray]:
    """Object name -> (N, 3) lidar points of the object in this frame.

    The user's ``frame.object_clouds`` when given, else the extraction's indices into the scan
    (``result.object_indices``); objects with neither (dropped by the extraction) are left out.
    """
    out: dict[str, FloatArray] = {}
    for name in frame.masks:
        if name in frame.object_clouds:
            out[name] = frame.object_clouds[name].points
        elif (frame.stem, name) in result.object_indices:
            idx = np.asarray(result.object_indices[(frame.stem, name)], dtype=np.int64)
            out[name] = frame.cloud.points[idx]
    return out


def project(camera: Camera, T_cam_lidar: FloatArray, points_lidar: FloatArray) -> ProjectedPoints:
    """Project (N, 3) lidar points with T_cam_lidar; ``valid`` includes the image bounds."""
    p_cam = transform_points(T_cam_lidar, np.asarray(points_lidar, dtype=float).reshape(-1, 3))
    uv, valid = camera.project(p_cam)
    valid = valid & camera.in_image(uv)
    return ProjectedPoints(uv, p_cam[:, 2].copy(), valid)


def project_frame(
    camera: Camera, frame: Frame, objects: dict[str, FloatArray], T_cam_lidar: FloatArray
) -> ProjectedFrame:
    """The frame's whole scan and its object points under T_cam_lidar."""
    return ProjectedFrame(
        frame.stem,
        project(camera, T_cam_lidar, frame.cloud.points),
        {name: project(camera, T_cam_lidar, pts) for name, pts in objects.items()},
    )


def inside_fraction(projected: ProjectedPoints, mask: BoolArray | MaskField) -> float:
    """Fraction of all the points (visible or not) that project inside ``mask``.

    Inside means a signed distance to the mask outline <= 0 (bilinear in
    :class:`~icpnp.matching.MaskField`'s table), the test of the per-observation table's
    ``inside_fraction`` (:func:`icpnp.quality.observation_report`), so that the captions and
    the table give the same number for the same points and extrinsic.
    """
    n = len(projected.valid)
    if n == 0:
        return 0.0
    uv = projected.uv_px[np.isfinite(projected.uv_px).all(axis=1)]  # projected, in view or not
    if isinstance(mask, MaskField):
        field = mask
    else:
        m = np.asarray(mask, dtype=bool)
        if not m.any() or m.all():  # no outline: MaskField refuses these masks
            return float(len(uv) / n) if m.all() else 0.0
        field = MaskField.from_mask(m)
    if len(uv) == 0:
        return 0.0
    return float((field.signed_distance(uv)[0] <= 0).sum() / n)


def display_scale(camera: Camera, max_width_px: int) -> float:
    """Scale from camera pixels to picture pixels (<= 1)."""
    return min(1.0, max_width_px / camera.width)


def depth_range(projected: ProjectedFrame) -> tuple[float, float]:
    """Depth interval (metres) of the colormap: 2nd-98th percentile of the visible scan."""
    d = projected.scan.depth_m[projected.scan.valid]
    for p in projected.objects.values():
        d = np.concatenate([d, p.depth_m[p.valid]])
    if len(d) == 0:
        return 0.5, 20.0
    lo, hi = np.percentile(d, [2.0, 98.0])
    return float(lo), float(max(hi, lo + 0.5))


def depth_colors(depth_m: FloatArray, near_far_m: tuple[float, float]) -> Image:
    """(N, 3) BGR colours of depths: red near, blue far (turbo colormap, log depth, so that the
    near metres where the objects are get most of the colours)."""
    lo, hi = max(near_far_m[0], 0.1), max(near_far_m[1], near_far_m[0] + 0.1)
    d = np.clip(np.asarray(depth_m, dtype=float), lo, hi)
    t = np.log(d / lo) / np.log(hi / lo)
    idx = np.rint(TURBO_NEAR - (TURBO_NEAR - TURBO_FAR) * t).astype(np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(idx, cv2.COLORMAP_TURBO).reshape(-1, 3)


def background(frame: Frame, camera: Camera, scale: float) -> Image:
    """The camera image (or a neutral dark canvas of the camera size) at display scale."""
    size = (round(camera.width * scale), round(camera.height * scale))
    if frame.image is None:
        img = np.empty((size[1], size[0], 3), np.uint8)
        img[:] = BACKGROUND_BGR
        return img
    img = frame.image
    if img.ndim == 2:
        img = np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    if (img.shape[1], img.shape[0]) != size:
        img = np.asarray(cv2.resize(img, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
    return np.array(img, dtype=np.uint8, copy=True)  # drawn on: never the dataset's own image


def _to_display(uv_px: FloatArray, scale: float) -> NDArray[np.int64]:
    return np.rint((uv_px + 0.5) * scale - 0.5).astype(np.int64)


def draw_masks(img: Image, frame: Frame, scale: float, tint: float) -> None:
    """Tint each object's mask and outline it in its colour (in place)."""
    for k, (_, mask) in enumerate(sorted(frame.masks.items())):
        color = OBJECT_COLORS_BGR[k % len(OBJECT_COLORS_BGR)]
        m = mask.astype(np.uint8)
        if scale != 1.0:
            m = np.asarray(
                cv2.resize(m, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST),
                dtype=np.uint8,
            )
        on = m.astype(bool)
        if tint > 0:
            img[on] = (img[on] * (1.0 - tint) + np.array(color) * tint).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, color, 2, cv2.LINE_AA)


def draw_scan(
    img: Image,
    scan: ProjectedPoints,
    near_far_m: tuple[float, float],
    scale: float,
    size: int,
    alpha: float,
) -> None:
    """Scan points as ``size``-pixel squares, blended with ``alpha``, nearest drawn last."""
    order = np.argsort(-scan.depth_m[scan.valid])
    uv = _to_display(scan.uv_px[scan.valid][order], scale)
    col = depth_colors(scan.depth_m[scan.valid][order], near_far_m).astype(np.float64)
    h, w = img.shape[:2]
    for dv in range(size):
        for du in range(size):
            u, v = uv[:, 0] + du, uv[:, 1] + dv
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            cur = img[v[ok], u[ok]].astype(np.float64)
            img[v[ok], u[ok]] = np.rint(cur * (1.0 - alpha) + col[ok] * alpha).astype(np.uint8)


def draw_objects(
    img: Image,
    objects: dict[str, ProjectedPoints],
    near_far_m: tuple[float, float],
    scale: float,
    radius: int,
) -> None:
    """Object points as filled discs coloured by depth with a dark rim (in place)."""
    for pts in objects.values():
        order = np.argsort(-pts.depth_m[pts.valid])
        uv = _to_display(pts.uv_px[pts.valid][order], scale)
        cols = depth_colors(pts.depth_m[pts.valid][order], near_far_m)
        for (u, v), c in zip(uv, cols, strict=True):
            cv2.circle(img, (int(u), int(v)), radius + 1, (20, 20, 20), -1, cv2.LINE_AA)
            cv2.circle(img, (int(u), int(v)), radius, tuple(int(x) for x in c), -1, cv2.LINE_AA)


def draw_label(img: Image, text: str) -> None:
    """A caption in a dark box at the top left (in place)."""
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1
    (tw, tht), base = cv2.getTextSize(text, font, fs, th)
    overlay = img.copy()
    cv2.rectangle(overlay, (0, 0), (tw + 16, tht + base + 12), (0, 0, 0), -1)
    cv2.addWeighted(overlay, 0.6, img, 0.4, 0, dst=img)
    cv2.putText(img, text, (8, tht + 6), font, fs, (255, 255, 255), th, cv2.LINE_AA)


def draw_depth_legend(img: Image, near_far_m: tuple[float, float]) -> None:
    """A depth colour bar with its range in metres at the bottom right (in place)."""
    h, w = img.shape[:2]
    bw, bh, pad = min(150, w // 3), 8, 10
    x0, y0 = w - bw - pad - 6, h - bh - pad - 30
    if x0 < 0 or y0 < 0:
        return
    overlay = img.copy()
    cv2.rectangle(overlay, (x0 - 8, y0 - 22), (w - pad, h - pad), (0, 0, 0), -1)
    cv2.addWeighted(overlay, 0.6, img, 0.4, 0, dst=img)
    lo, hi = near_far_m
    bar = depth_colors(np.geomspace(max(lo, 0.1), max(hi, lo + 0.1), bw), near_far_m)
    img[y0 : y0 + bh, x0 : x0 + bw] = np.repeat(bar.reshape(1, bw, 3), bh, axis=0)
    font, white = cv2.FONT_HERSHEY_SIMPLEX, (235, 235, 235)
    cv2.putText(img, "depth (log)", (x0, y0 - 7), font, 0.4, white, 1, cv2.LINE_AA)
    cv2.putText(img, f"{lo:.1f} m", (x0, y0 + bh + 16), font, 0.4, white, 1, cv2.LINE_AA)
    label = f"{hi:.0f} m"
    (tw, _), _ = cv2.getTextSize(label, font, 0.4, 1)
    cv2.putText(img, label, (x0 + bw - tw, y0 + bh + 16), font, 0.4, white, 1, cv2.LINE_AA)


def object_overlay(
    frame: Frame,
    camera: Camera,
    projected: ProjectedFrame,
    near_far_m: tuple[float, float],
    scale: float,
    title: str,
) -> Image:
    """Masks outlined, the scan small and faint, the object points large, coloured by depth."""
    img = background(frame, camera, scale)
    if frame.image is not None:
        img = (img * 0.8).astype(np.uint8)
    draw_masks(img, frame, scale, tint=0.15 if frame.image is not None else 0.3)
    draw_scan(img, projected.scan, near_far_m, scale, size=1, alpha=0.6)
    radius = max(2, round(3 * max(scale, 0.6)))
    draw_objects(img, projected.objects, near_far_m, scale, radius)
    draw_label(img, title)
    draw_depth_legend(img, near_far_m)
    return img


def scan_overlay(
    frame: Frame,
    camera: Camera,
    projected: ProjectedFrame,
    near_far_m: tuple[float, float],
    scale: float,
    title: str,
) -> Image:
    """Every scan point in view, coloured by depth, over the image and the mask outlines."""
    img = background(frame, camera, scale)
    draw_scan(img, projected.scan, near_far_m, scale, size=2, alpha=0.9)
    draw_masks(img, frame, scale, tint=0.0)
    draw_label(img, title)
    draw_depth_legend(img, near_far_m)
    return img
