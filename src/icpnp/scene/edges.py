"""The depth edges of a whole scan: where the lidar steps from a near surface to a far one.

A spinning lidar samples the scene on a grid of beams and columns (:class:`ScanGeometry`). Between
two neighbouring cells of that grid (the next column on one beam, or the next beam up in one
column) a jump in range means an occluding outline passes between them. The outline belongs to
the near side (the far side's outline there is only the near object's shadow), and its unbiased
estimate is the ray half-way between the two cells, at the near side's range: the same
last-hit / first-miss rule as the objects' silhouettes (:mod:`icpnp.silhouette`), over the whole
scan. A cell with no return above it (sky) or beside it for several columns is a miss, and ends a
surface too.

Each edge keeps the direction it steps towards (``toward_lidar``, a unit ray at the far side), so
that its orientation in the image, at any T_cam_lidar, is known: an image edge must run along it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.silhouette import ScanGeometry, object_beams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

MISS_COLUMNS = 3
"""A surface ends sideways at a miss only when this many columns beside it have no return."""
MISS_BEAMS = 2
"""A surface ends upwards at a miss only when this many beams above it have no return."""


@dataclass(frozen=True)
class DepthEdges:
    """Depth-edge points of one scan.

    Attributes:
        points_lidar: (N, 3) the edge points: the ray half-way between the near cell and the far
            one (or the miss), at the near cell's range; lidar frame, metres.
        toward_lidar: (N, 3) a point at the same range along the far cell's ray: the edge's
            normal in the image runs from the edge point's projection towards this one's.
        range_m: (N,) the near side's range.
        vertical: (N,) the jump is between two beams of one column (a top or bottom edge;
            else between two columns of one beam: a left or right edge).
        miss: (N,) the far side is no return at all.
        gap_rad: (N,) the angle between the near and the far ray: the outline lies somewhere in
            it (the edge's sampling error is uniform over it).
        along_rad: (N,) the angle to the next sample of the same outline (the beam spacing for
            a left or right edge, the column spacing for a top or bottom one).
    """

    points_lidar: FloatArray
    toward_lidar: FloatArray
    range_m: FloatArray
    vertical: BoolArray
    miss: BoolArray
    gap_rad: FloatArray
    along_rad: FloatArray

    def __len__(self) -> int:
        return len(self.points_lidar)

    def subset(self, keep: NDArray[np.bool_] | NDArray[np.int64]) -> DepthEdges:
        return DepthEdges(
            self.points_lidar[keep],
            self.toward_lidar[keep],
            self.range_m[keep],
            self.vertical[keep],
            self.miss[keep],
            self.gap_rad[keep],
            self.along_rad[keep],
        )

    @classmethod
    def empty(cls) -> DepthEdges:
        z3, z = np.zeros((0, 3)), np.zeros(0)
        return cls(z3, z3.copy(), z, np.zeros(0, bool), np.zeros(0, bool), z.copy(), z.copy())

    def normals_uv(self, camera: Camera, T_cam_lidar: FloatArray) -> tuple[FloatArray, BoolArray]:
        """(N, 2) the unit normal of each edge in the image at T_cam_lidar (from the near side
        towards the far side) and whether both ends project."""
        R, t = T_cam_lidar[:3, :3], T_cam_lidar[:3, 3]
        a, ok_a = camera.project(self.points_lidar @ R.T + t)
        b, ok_b = camera.project(self.toward_lidar @ R.T + t)
        n = b - a
        norm = np.linalg.norm(n, axis=1)
        ok = ok_a & ok_b & np.isfinite(norm) & (norm > 1e-9)
        out = np.zeros_like(n)
        out[ok] = n[ok] / norm[ok, None]
        return out, ok


def _directions(az: FloatArray, el: FloatArray) -> FloatArray:
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def depth_edges(
    points: FloatArray,
    geometry: ScanGeometry,
    use: BoolArray,
    ring_field: NDArray | None = None,
    min_jump_m: float = 0.5,
    min_jump_ratio: float = 0.1,
    foreground: BoolArray | None = None,
) -> DepthEdges:
    """Depth edges of a scan (see the module docstring).

    Args:
        points: (N, 3) the whole scan, lidar frame.
        geometry: its beams and columns.
        use: (N,) the points that take part at all (in range; misses and far sides are looked
            for among these).
        ring_field: the scan's ring field, if any (beams then come from it).
        min_jump_m, min_jump_ratio: a step is an edge when the far side is at least this much
            (and this share of the near range) farther. Grazing surfaces (a wall seen along it,
            the ground) step less than that between neighbouring cells.
        foreground: (N,) the points that may be the near side of an edge (default ``use``):
            the ground and the objects already fitted are left out by the caller.
    """
    n_beam = len(geometry.elevations_rad)
    idx = np.nonzero(use)[0]
    if n_beam < 2 or len(idx) < 10:
        return DepthEdges.empty()
    p = points[idx]
    ring = ring_field[idx] if ring_field is not None else None
    beam = object_beams(p, ring, geometry)
    step = geometry.azimuth_step_rad
    n_col = max(round(2 * np.pi / step), 1)
    phase = np.nan_to_num(geometry.phase_rad, nan=0.0)
    az = np.arctan2(p[:, 1], p[:, 0])
    bphase = phase[np.clip(beam, 0, len(phase) - 1)]
    col = np.rint((az - bphase) / step).astype(np.int64) % n_col
    r = np.linalg.norm(p, axis=1)
    ok = (beam >= 0) & (beam < n_beam)
    # one return per cell: the nearest
    cell = np.where(ok, beam * n_col + col, -1)
    order = np.lexsort((r, cell))
    order = order[cell[order] >= 0]
    first = np.r_[True, cell[order][1:] != cell[order][:-1]]
    rep = order[first]
    grid = np.full(n_beam * n_col, -1, np.int64)
    grid[cell[rep]] = rep
    fg = np.ones(len(p), bool) if foreground is None else foreground[idx]
    el = geometry.elevations_rad
    hz = geometry.heights

    def at(b: NDArray[np.int64], c: NDArray[np.int64]) -> NDArray[np.int64]:
        inside = (b >= 0) & (b < n_beam)
        out = np.full(len(b), -1, np.int64)
        out[inside] = grid[b[inside] * n_col + c[inside] % n_col]
        return out

    rb, rc = beam[rep], col[rep]
    pts_out, tow_out, rng_out, vert_out, miss_out, gap_out, along_out = [], [], [], [], [], [], []
    spacing = np.diff(el)
    beam_gap = np.r_[spacing, spacing[-1:]] if len(spacing) else np.zeros(n_beam)

    def emit(near: NDArray[np.int64], far_dir: FloatArray, vertical: bool, miss: bool) -> None:
        if len(near) == 0:
            return
        d_near = p[near] / np.maximum(r[near], 1e-9)[:, None]
        cos = np.clip(np.einsum("ij,ij->i", d_near, far_dir), -1.0, 1.0)
        gap_out.append(np.arccos(cos))
        along_out.append(np.full(len(near), step) if vertical else beam_gap[beam[near]])
        mid = d_near + far_dir
        mid /= np.maximum(np.linalg.norm(mid, axis=1), 1e-12)[:, None]
        pts_out.append(mid * r[near, None])
        tow_out.append(far_dir * r[near, None])
        rng_out.append(r[near])
        vert_out.append(np.full(len(near), vertical))
        miss_out.append(np.full(len(near), miss))

    def jump(a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.bool_]:
        near = np.minimum(r[a], r[b])
        return np.abs(r[a] - r[b]) >= np.maximum(min_jump_m, min_jump_ratio * near)

    def steps(a: NDArray[np.int64], b: NDArray[np.int64], vertical: bool) -> None:
        """Emit the near side of each jump between neighbouring cells a and b."""
        j = jump(a, b)
        a, b = a[j], b[j]
        near = np.where(r[a] < r[b], a, b)
        far = np.where(r[a] < r[b], b, a)
        keep = fg[near]
        emit(near[keep], p[far[keep]] / r[far[keep], None], vertical, False)

    # sideways: the next column of the same beam
    nb = at(rb, rc + 1)
    has = nb >= 0
    steps(rep[has], nb[has], False)
    # sideways misses: MISS_COLUMNS empty columns beside a return
    for side in (1, -1):
        empty = np.ones(len(rep), bool)
        for k in range(1, MISS_COLUMNS + 1):
            empty &= at(rb, rc + side * k) < 0
        sel = rep[empty & fg[rep]]
        if len(sel):
            far_az = az[sel] + side * step
            far_el = np.arctan2(p[sel, 2], np.hypot(p[sel, 0], p[sel, 1]))
            emit(sel, _directions(far_az, far_el), False, True)
    # upwards: the next beam, same column (phases differ between beams: the column either
    # side when the same one is empty)
    up = at(rb + 1, rc)
    for dc in (1, -1):
        miss_here = up < 0
        up = np.where(miss_here, at(rb + 1, rc + dc), up)
    has = (up >= 0) & (rb + 1 < n_beam)
    steps(rep[has], up[has], True)
    # upwards misses (sky): MISS_BEAMS beams above without a return in the column or beside it
    top = (rb + MISS_BEAMS < n_beam) & fg[rep]
    for k in range(1, MISS_BEAMS + 1):
        for dc in (-1, 0, 1):
            top &= at(rb + k, rc + dc) < 0
    sel = rep[top]
    if len(sel):
        rho = np.hypot(p[sel, 0], p[sel, 1])
        b1 = beam[sel] + 1
        # the next beam's cone at the point's horizontal range, seen from the lidar origin
        far_el = np.arctan2(hz[b1] + rho * np.tan(el[b1]), rho)
        emit(sel, _directions(az[sel], far_el), True, True)
    if not pts_out:
        return DepthEdges.empty()
    return DepthEdges(
        np.concatenate(pts_out),
        np.concatenate(tow_out),
        np.concatenate(rng_out),
        np.concatenate(vert_out).astype(bool),
        np.concatenate(miss_out).astype(bool),
        np.concatenate(gap_out),
        np.concatenate(along_out),
    )
