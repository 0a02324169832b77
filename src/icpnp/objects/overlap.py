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
from icpnp.geometry import finite_rows, transform_points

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


@dataclass(frozen=True)
class MaskTarget:
    """What :func:`overlap` needs of a mask, computed once (it does not depend on the
    extrinsic): its bounding box grown by the dot radius, the mask and its dilation there, and
    the image sides it touches (grown along them by the radius)."""

    box: tuple[int, int, int, int]
    roi: NDArray[np.bool_]
    near: NDArray[np.bool_]
    kernel: NDArray[np.uint8]
    radius_px: int
    shape: tuple[int, int]
    touched: tuple[NDArray[np.bool_] | None, ...]
    """Bottom, top, right, left border lines where the mask (grown by the radius) touches."""
    is_box: bool = False
    """The mask is a filled 2D box: coverage is then the IoU of the projection's bounding box
    with it (an object fills 50-90% of its box, so its pixel coverage says little)."""
    roi_count: int = 0
    """The mask's pixels (in ``roi``)."""

    @classmethod
    def of(cls, mask: NDArray[np.bool_], radius_px: int, is_box: bool = False) -> MaskTarget:
        h, w = mask.shape
        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            xs, ys = np.zeros(1, np.int64), np.zeros(1, np.int64)
        x0, x1 = max(int(xs.min()) - radius_px, 0), min(int(xs.max()) + radius_px, w - 1)
        y0, y1 = max(int(ys.min()) - radius_px, 0), min(int(ys.max()) + radius_px, h - 1)
        roi = mask[y0 : y1 + 1, x0 : x1 + 1]
        k = 2 * radius_px + 1
        kernel = np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)), np.uint8)
        near = cv2.dilate(roi.astype(np.uint8), kernel).astype(bool)
        box = np.ones(k)
        touched = tuple(
            (np.convolve(line.astype(float), box, mode="same") > 0) if line.any() else None
            for line in (mask[-1], mask[0], mask[:, -1], mask[:, 0])
        )
        return cls(
            (x0, y0, x1, y1), roi, near, kernel, radius_px, (h, w), touched, is_box,
            int(roi.sum()),
        )  # fmt: skip


def overlap(
    points_lidar: FloatArray,
    target: MaskTarget | NDArray[np.bool_],
    camera: Camera,
    T_cam_lidar: FloatArray,
    radius_px: int | None = None,
) -> Overlap:
    """The overlap of a cluster's points (N, 3; lidar frame, metres) with a mask under
    T_cam_lidar (4, 4), each projected point drawn as a disc of the target's radius.

    ``target`` is a :class:`MaskTarget` or an (H, W) bool mask (then ``radius_px`` is needed).
    Points beyond the image border count as inside when the mask touches that border (the
    object may continue out there: a lead car's bumper below the bottom edge).
    """
    if not isinstance(target, MaskTarget):
        target = MaskTarget.of(target, 3 if radius_px is None else radius_px)
    p = np.asarray(points_lidar, dtype=float)
    if len(p) > MAX_POINTS:
        p = p[:: int(np.ceil(len(p) / MAX_POINTS))]
    if not target.roi.any():
        return NO_OVERLAP
    pc = transform_points(T_cam_lidar, p)
    uv, ok = camera.project(pc)
    ok &= finite_rows(uv)
    if not ok.any():
        return NO_OVERLAP
    uv = np.where(ok[:, None], uv, -1e6)  # no pixel (behind the camera): far off the image
    u = np.rint(np.clip(uv[:, 0], -1e6, 1e6)).astype(np.int64)
    v = np.rint(np.clip(uv[:, 1], -1e6, 1e6)).astype(np.int64)
    x0, y0, x1, y1 = target.box
    in_roi = ok & (u >= x0) & (u <= x1) & (v >= y0) & (v <= y1)
    hit = np.zeros(len(p), bool)
    hit[in_roi] = target.near[v[in_roi] - y0, u[in_roi] - x0]
    if any(t is not None for t in target.touched):
        hit |= ok & _beyond_touched_border(u, v, target)
    if target.is_box:
        coverage = _box_iou(uv[ok], target)
    else:
        coverage = _coverage(v[in_roi] - y0, u[in_roi] - x0, target)
    n_hit = int(np.count_nonzero(hit))
    depth = _median(pc[hit, 2]) if n_hit else float("inf")
    return Overlap(n_hit / len(p), coverage, depth)


def _median(x: FloatArray) -> float:
    """np.median of a non-empty 1D array, without its generic overhead (the same number)."""
    n = len(x)
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float(np.mean(part[k - 1 : k + 1]))


BOX_QUANTILE = 0.01
"""The projection's bounding box for a box target spans these quantiles of its points (a
stray return does not stretch it)."""


def _box_iou(uv: FloatArray, target: MaskTarget) -> float:
    """IoU of the projected points' bounding box (within the image; grown by the dot radius)
    with the box the target's mask fills."""
    h, w = target.shape
    r = target.radius_px
    seen = uv[(uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)]
    if len(seen) == 0:
        return 0.0
    lo = np.quantile(seen, BOX_QUANTILE, axis=0) - (r - 0.5)
    hi = np.quantile(seen, 1 - BOX_QUANTILE, axis=0) + (r - 0.5)
    x0, y0, x1, y1 = target.box  # the mask's bounding pixels grown by the radius
    bx0, by0, bx1, by1 = x0 + r - 0.5, y0 + r - 0.5, x1 - r + 0.5, y1 - r + 0.5
    iw = max(0.0, min(hi[0], bx1) - max(lo[0], bx0))
    ih = max(0.0, min(hi[1], by1) - max(lo[1], by0))
    inter = iw * ih
    union = (hi[0] - lo[0]) * (hi[1] - lo[1]) + (bx1 - bx0) * (by1 - by0) - inter
    return float(inter / union) if union > 0 else 0.0


def _beyond_touched_border(
    u: NDArray[np.int64], v: NDArray[np.int64], target: MaskTarget
) -> NDArray[np.bool_]:
    """Pixels past an image side, within the radius along it of where the mask touches it."""
    h, w = target.shape
    out = np.zeros(len(u), bool)
    cols, rows = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    for beyond, touched, at in zip(
        (v >= h, v < 0, u >= w, u < 0), target.touched, (cols, cols, rows, rows), strict=True
    ):
        if touched is not None:
            out |= beyond & touched[at]
    return out


def _coverage(rows: NDArray[np.int64], cols: NDArray[np.int64], target: MaskTarget) -> float:
    """Share of the mask's pixels within the disc of a projected point (``rows``, ``cols``: the
    points inside the target's box, in its coordinates). Only the points' own box grown by the
    radius can be covered, so the dilation runs there: the same pixels as over the whole box."""
    if len(rows) == 0:
        return 0.0
    r = target.radius_px
    h, w = target.roi.shape
    a0, a1 = max(int(rows.min()) - r, 0), min(int(rows.max()) + r, h - 1)
    b0, b1 = max(int(cols.min()) - r, 0), min(int(cols.max()) + r, w - 1)
    dots = np.zeros((a1 - a0 + 1, b1 - b0 + 1), np.uint8)
    dots[rows - a0, cols - b0] = 1
    covered = cv2.dilate(dots, target.kernel).astype(bool) & target.roi[a0 : a1 + 1, b0 : b1 + 1]
    return float(covered.sum() / max(target.roi_count, 1))
