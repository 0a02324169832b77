"""The report's scene pictures: each scan's depth edges on its image's edges, at the objects'
result and at the scene stage's (:mod:`icpnp.scene`).

A depth edge is drawn green when an image edge of its orientation lies within the stage's
``match_px`` of it, red when none does; the image's own edges (the finest level's) are drawn
grey under them. At a good extrinsic most depth edges of poles, trunks, walls and parked cars
sit on a grey line; those of glass, dark paint or foliage may stay red.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.dataset.types import Dataset, Frame
from icpnp.report.overlay import _to_display, background, display_scale, draw_label, object_points
from icpnp.result import CalibrationResult

Image = NDArray[np.uint8]
MATCHED_BGR = (90, 230, 90)
UNMATCHED_BGR = (70, 70, 255)
IMAGE_EDGE_BGR = (170, 170, 170)


@dataclass
class ScenePictures:
    """One frame's scene pictures (BGR, display scale) and their figures.

    Attributes:
        before / after: the depth edges at the objects' result and at the final result.
        matched_before / matched_after: share of the depth edges on an image edge.
        n_edges: depth edges drawn.
    """

    stem: str
    before: Image
    after: Image
    matched_before: float
    matched_after: float
    n_edges: int


def scene_pictures(
    dataset: Dataset,
    frame: Frame,
    result: CalibrationResult,
    config: CalibrationConfig | None = None,
    max_width_px: int = 1280,
) -> ScenePictures | None:
    """The frame's scene pictures, or None when there is nothing to draw (no image, the scene
    stage did not run, or the scan has no depth edge in view)."""
    from icpnp.scene.image import image_edges, stack_frames
    from icpnp.scene.refine import frame_bins, frame_edges, image_circle, scene_terms

    scene = result.scene or {}
    if frame.image is None or "objects_only" not in scene:
        return None
    cfg = config or CalibrationConfig()
    cam = dataset.camera
    T_objects = np.asarray(scene["objects_only"]["T_cam_lidar"], float)
    own = list(object_points(frame, result).values())
    fe = frame_edges(frame, cam, T_objects, cfg, own)
    if fe is None or not len(fe.edges):
        return None
    valid = image_circle(cam)
    finest = image_edges(frame.image, min(cfg.scene.blur_px), valid=valid)
    bins = frame_bins(fe, cam, T_objects) | frame_bins(fe, cam, result.T_cam_lidar)
    packed = stack_frames([finest], [bins])
    scale = display_scale(cam, max_width_px)
    panels, shares = [], []
    for T, what in ((T_objects, "objects only"), (result.T_cam_lidar, "with the scene stage")):
        term = scene_terms([fe], packed, cam, T, cfg, 1, 3.0, packed_bins=[bins])[0]
        d, ok = term.distances(T)
        matched = ok & (d <= cfg.scene.match_px)
        share = float(matched.sum()) / max(len(d), 1)
        shares.append(share)
        img = _dimmed(frame, cam, scale, finest.edges)
        uv, _ = cam.project(fe.edges.points_lidar @ T[:3, :3].T + T[:3, 3])
        for hit in (False, True):  # matched ones on top
            sel = ok & (matched == hit)
            color = MATCHED_BGR if hit else UNMATCHED_BGR
            for u, v in _to_display(uv[sel], scale):
                cv2.circle(img, (int(u), int(v)), 2, color, -1, cv2.LINE_AA)
        draw_label(
            img,
            f"{frame.stem}  {what}  |  {100 * share:.0f}% of {len(d)} depth edges on an image edge",
        )
        panels.append(img)
    return ScenePictures(frame.stem, panels[0], panels[1], shares[0], shares[1], len(fe.edges))


def _dimmed(frame: Frame, camera: Camera, scale: float, edges: NDArray[np.bool_]) -> Image:
    img = background(frame, camera, scale)
    img = (img * 0.45).astype(np.uint8)
    e = edges.astype(np.uint8)
    if e.shape != img.shape[:2]:
        e = np.asarray(
            cv2.resize(e, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST), np.uint8
        )
    img[e.astype(bool)] = IMAGE_EDGE_BGR
    return img
