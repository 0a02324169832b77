"""How well a cluster's projection under a hypothesised extrinsic covers a mask.

The bearing cues of :mod:`icpnp.objects.associate` survive any initial error, but in traffic
(10-30 clusters in view: parked cars side by side, a van behind, hedges) several clusters lie
within a few degrees of a mask's bearing. Once an extrinsic is known to a few degrees (the
initial guess when it is close, or the rotation the bearings fixed), the projection tells them
apart: the right cluster's points fall inside the mask *and* cover it; a car in the next lane
covers part of the mask at best, and a wall behind spills far beyond it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.geometry import transform_points

FloatArray = NDArray[np.float64]

MAX_POINTS = 20000
"""A cluster's points are subsampled evenly to this many for the overlap (a near car has
3-4k; subsampling a dense cluster would open gaps in its coverage)."""


@dataclass(frozen=True)
class Overlap:
    """One cluster's projection against one mask.

    Attributes:
        inside: share of the cluster's points that project into the (dilated) mask.
        coverage: share of the mask's pixels within ``radius_px`` of a projected point.
        depth_m: median depth of the points that project into the mask (inf: none).
    """

    inside: float
    coverage: float
    depth_m: float

    @property
    def score(self) -> float:
        """inside x coverage: 1 for a cluster that is exactly the mask's object, small for one
        that only grazes it or spills far beyond it."""
        return self.inside * self.coverage


NO_OVERLAP = Overlap(0.0, 0.0, float("inf"))


def dot_radius_px(camera: Camera, spacing_rad: float) -> int:
    """Radius (pixels) of the disc each projected return stands for: a bit over half the
    lidar's sample spacing (so a fully sampled object covers its mask), 2-15 px."""
    f = 0.5 * (camera.fx + camera.fy)
    return int(np.clip(np.ceil(0.6 * f * spacing_rad), 2, 15))


def overlap(
    points_lidar: FloatArray,
    mask: NDArray[np.bool_],
    camera: Camera,
    T_cam_lidar: FloatArray,
    radius_px: int,
) -> Overlap:
    """The overlap of a cluster's points (N, 3; lidar frame, metres) with a mask (H, W) under
    T_cam_lidar (4, 4), each projected point drawn as a disc of ``radius_px``.

    Points beyond the image border count as inside when the mask touches that border (the
    object may continue out there: a lead car's bumper below the bottom edge).
    """
    p = np.asarray(points_lidar, dtype=float)
    if len(p) > MAX_POINTS:
        p = p[:: int(np.ceil(len(p) / MAX_POINTS))]
    pc = transform_points(T_cam_lidar, p)
    uv, ok = camera.project(pc)
    if not ok.any():
        return NO_OVERLAP
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return NO_OVERLAP
    x0, x1 = max(xs.min() - radius_px, 0), min(xs.max() + radius_px, w - 1)
    y0, y1 = max(ys.min() - radius_px, 0), min(ys.max() + radius_px, h - 1)
    roi = mask[y0 : y1 + 1, x0 : x1 + 1].astype(np.uint8)
    k = 2 * radius_px + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    near_mask = cv2.dilate(roi, kernel).astype(bool)
    ok &= np.isfinite(uv).all(axis=1)
    uv = np.where(ok[:, None], uv, -1e6)  # no pixel (behind the camera): far off the image
    u = np.rint(uv[:, 0]).astype(np.int64)
    v = np.rint(uv[:, 1]).astype(np.int64)
    in_roi = ok & (u >= x0) & (u <= x1) & (v >= y0) & (v <= y1)
    hit = np.zeros(len(p), bool)
    hit[in_roi] = near_mask[v[in_roi] - y0, u[in_roi] - x0]
    hit |= ok & _beyond_touched_border(u, v, mask, radius_px)
    inside = float(hit.mean())
    dots = np.zeros_like(roi)
    dots[v[in_roi] - y0, u[in_roi] - x0] = 1
    covered = cv2.dilate(dots, kernel).astype(bool) & roi.astype(bool)
    coverage = float(covered.sum() / max(int(roi.sum()), 1))
    depth = float(np.median(pc[hit, 2])) if hit.any() else float("inf")
    return Overlap(inside, coverage, depth)


def _beyond_touched_border(
    u: NDArray[np.int64], v: NDArray[np.int64], mask: NDArray[np.bool_], radius_px: int
) -> NDArray[np.bool_]:
    """Pixels past an image side, within ``radius_px`` along it of where the mask touches it."""
    h, w = mask.shape
    box = np.ones(2 * radius_px + 1)
    out = np.zeros(len(u), bool)
    cols, rows = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    for beyond, line, at in (
        (v >= h, mask[-1], cols),
        (v < 0, mask[0], cols),
        (u >= w, mask[:, -1], rows),
        (u < 0, mask[:, 0], rows),
    ):
        if line.any():
            touched = np.convolve(line.astype(float), box, mode="same") > 0
            out |= beyond & touched[at]
    return out
