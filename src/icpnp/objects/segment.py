"""One scan at a time: the in-view cut, ground removal and clustering.

Clustering works on the lidar's range image (beam x column) when the scan's beams can be told
apart (a ring field, or scan lines recovered by :mod:`icpnp.rings`): neighbouring returns whose
ranges differ by little are connected, and connected components are objects. A few milliseconds
for a 32k-point scan. Scans without ring structure fall back to voxel connectivity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from icpnp.camera import Camera
from icpnp.config import ExtractionConfig
from icpnp.silhouette import ScanGeometry, object_beams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

RANSAC_PLANES = 150
"""Ground-plane hypotheses tried (all scored at once)."""
REGROW_RADIUS_M = 0.15
"""Near-ground points within this distance of an object's points are given back to it."""


def in_view(
    points: FloatArray,
    camera: Camera,
    guesses: list[FloatArray],
    cfg: ExtractionConfig,
) -> BoolArray:
    """Points that can be in the camera's view under any of the guessed T_cam_lidar.

    A point is kept when the angle between its direction from the lidar and the guessed optical
    axis is at most the camera's half field of view plus ``view_margin_deg``. Directions are taken
    from the lidar, not from the guessed camera centre: a guess 0.5 m off on each axis would turn
    the directions to an object 2 m away by 25 deg. An empty ``guesses`` list keeps every point
    in range.
    """
    r = np.linalg.norm(points, axis=1)
    keep = (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
    if not guesses:
        return keep
    limit = min(camera.max_view_angle_rad + np.radians(cfg.view_margin_deg), np.pi)
    cos_lim = np.cos(limit)
    seen = np.zeros(len(points), dtype=bool)
    for T in guesses:
        axis = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        cos = (points @ axis) / np.maximum(r, 1e-9)
        seen |= cos >= cos_lim
    return keep & seen


@dataclass
class Ground:
    """The ground of one scan: a mask, the fitted plane n.p = d (n up), heights above it."""

    mask: BoolArray
    normal: FloatArray
    offset: float
    height: FloatArray


def remove_ground(
    points: FloatArray,
    cfg: ExtractionConfig,
    rng: np.random.Generator,
    candidates: BoolArray | None = None,
) -> Ground:
    """RANSAC plane with a near-vertical normal, then per-cell height corrections for slopes."""
    n_pts = len(points)
    pool = np.nonzero(candidates if candidates is not None else np.ones(n_pts, bool))[0]
    if len(pool) < 3:
        return Ground(np.zeros(n_pts, bool), np.array([0.0, 0.0, 1.0]), 0.0, points[:, 2].copy())
    sub = points[rng.choice(pool, size=min(len(pool), 4000), replace=False)]
    low = sub[sub[:, 2] <= np.percentile(sub[:, 2], 60)]
    cos_tilt = np.cos(np.radians(cfg.ground_max_tilt_deg))
    best_n, best_d = np.array([0.0, 0.0, 1.0]), float(np.percentile(sub[:, 2], 5))
    # all hypotheses at once: planes through random triples of low points
    tri = low[rng.integers(0, len(low), size=(RANSAC_PLANES, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    n *= np.where(n[:, 2] < 0, -1.0, 1.0)[:, None]
    keep = n[:, 2] >= cos_tilt
    n, a0 = n[keep], tri[ok][keep, 0]
    if len(n):
        d = np.einsum("ij,ij->i", n, a0)
        counts = (np.abs(sub @ n.T - d) < cfg.ground_threshold_m).sum(axis=0)
        # the lowest of the planes with near-best support (a table top is not the ground)
        good = counts >= 0.95 * counts.max()
        k = np.nonzero(good)[0][np.argmin(d[good])]
        best_n, best_d = n[k], float(d[k])
    inl = sub[np.abs(sub @ best_n - best_d) < cfg.ground_threshold_m]
    if len(inl) >= 3:
        c = inl.mean(axis=0)
        _, _, Vt = np.linalg.svd(inl - c, full_matrices=False)
        n = Vt[2] * np.sign(Vt[2][2] if Vt[2][2] != 0 else 1.0)
        if n[2] >= cos_tilt:
            best_n, best_d = n, float(n @ c)
    h = points @ best_n - best_d
    h = h - _cell_offsets(points, h, cfg)
    return Ground(h < cfg.ground_threshold_m, best_n, best_d, h)


def _cell_offsets(points: FloatArray, h: FloatArray, cfg: ExtractionConfig) -> FloatArray:
    """Per-cell median height of near-ground points (0 where a cell has fewer than 10)."""
    cell = np.floor(points[:, :2] / cfg.ground_cell_m).astype(np.int64)
    key = cell[:, 0] * 1_000_003 + cell[:, 1]
    near = np.nonzero(np.abs(h) < 2.5 * cfg.ground_threshold_m)[0]
    out = np.zeros(len(points))
    if len(near) == 0:
        return out
    order = near[np.lexsort((h[near], key[near]))]  # by cell, then height
    k_sorted = key[order]
    starts = np.r_[0, np.nonzero(k_sorted[1:] != k_sorted[:-1])[0] + 1]
    counts = np.diff(np.r_[starts, len(order)])
    med = h[order[starts + (counts - 1) // 2]]
    med = np.where(counts >= 10, med, 0.0)
    uniq = k_sorted[starts]
    pos = np.clip(np.searchsorted(uniq, key), 0, len(uniq) - 1)
    return np.where(uniq[pos] == key, med[pos], 0.0)


def cluster(
    points: FloatArray,
    keep: BoolArray,
    geometry: ScanGeometry,
    ring: NDArray | None,
    cfg: ExtractionConfig,
) -> IntArray:
    """Cluster label per point (-1 where not kept), range-image connectivity or voxel fallback."""
    labels = np.full(len(points), -1, dtype=np.int64)
    idx = np.nonzero(keep)[0]
    if len(idx) == 0:
        return labels
    p = points[idx]
    if _has_rings(geometry):
        beam = object_beams(p, ring[idx] if ring is not None else None, geometry)
        lab = _range_image_components(p, beam, geometry, cfg)
    else:
        lab = _voxel_components(p, cfg)
    labels[idx] = lab
    return labels


def _has_rings(geometry: ScanGeometry) -> bool:
    """The scan's beams are known (a ring field, or lines recovered by :mod:`icpnp.rings`).

    The beams' firing phases need not be: KITTI's azimuths are not on a regular grid (phases
    unknown), and a column index of ``azimuth / step`` is still within a column of the true
    one, which the neighbourhood of :func:`_range_image_components` (one column either side
    across beams) tolerates."""
    return 4 <= len(geometry.elevations_rad) <= 512


def _range_image_components(
    p: FloatArray, beam: IntArray, geometry: ScanGeometry, cfg: ExtractionConfig
) -> IntArray:
    step = geometry.azimuth_step_rad
    n_col = max(round(2 * np.pi / step), 1)
    phase = np.nan_to_num(geometry.phase_rad, nan=0.0)
    az = np.arctan2(p[:, 1], p[:, 0])
    col = np.rint((az - phase[np.clip(beam, 0, len(phase) - 1)]) / step).astype(np.int64) % n_col
    r = np.linalg.norm(p, axis=1)
    n_beam = len(geometry.elevations_rad)
    cell = beam * n_col + col
    order = np.argsort(cell, kind="stable")
    cell_sorted = cell[order]
    rows, cols = [], []
    # returns that land in the same cell (rounding) are joined directly
    same = np.nonzero(cell_sorted[1:] == cell_sorted[:-1])[0]
    rows.append(order[same])
    cols.append(order[same + 1])
    first = np.r_[True, cell_sorted[1:] != cell_sorted[:-1]]
    rep_cell, rep = cell_sorted[first], order[first]
    for db, dc in ((0, 1), (0, 2), (1, -1), (1, 0), (1, 1), (2, 0)):
        nb_beam = beam[rep] + db
        ok = nb_beam < n_beam
        target = nb_beam * n_col + (col[rep] + dc) % n_col
        pos = np.searchsorted(rep_cell, target)
        pos = np.clip(pos, 0, len(rep_cell) - 1)
        hit = ok & (rep_cell[pos] == target)
        a, b = rep[hit], rep[pos[hit]]
        gap = cfg.cluster_gap_m + cfg.cluster_gap_per_m * np.minimum(r[a], r[b])
        close = np.abs(r[a] - r[b]) < gap
        rows.append(a[close])
        cols.append(b[close])
    return _components(len(p), np.concatenate(rows), np.concatenate(cols))


def _voxel_components(p: FloatArray, cfg: ExtractionConfig) -> IntArray:
    """Connectivity of occupied voxels (26-neighbourhood), for scans without ring structure."""
    size = cfg.cluster_gap_m * 1.5
    v = np.floor(p / size).astype(np.int64)
    v -= v.min(axis=0)
    dims = v.max(axis=0) + 3
    key = (v[:, 0] * dims[1] + v[:, 1]) * dims[2] + v[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    rows, cols = [], []
    for dx, dy, dz in np.ndindex(3, 3, 3):
        off = ((dx - 1) * dims[1] + (dy - 1)) * dims[2] + (dz - 1)
        if off <= 0:
            continue
        pos = np.clip(np.searchsorted(uniq, uniq + off), 0, len(uniq) - 1)
        hit = uniq[pos] == uniq + off
        rows.append(np.nonzero(hit)[0])
        cols.append(pos[hit])
    comp = _components(len(uniq), np.concatenate(rows), np.concatenate(cols))
    return comp[inv.reshape(-1)]


def _components(n: int, rows: IntArray, cols: IntArray) -> IntArray:
    g = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    return lab.astype(np.int64)


def merge_fragments(
    points: FloatArray, labels: IntArray, max_gap_m: float, max_ratio: float
) -> IntArray:
    """Join small clusters to a bigger one they nearly touch (a car roof seen at a grazing angle
    leaves its own ring-shaped cluster: far from the next ring in range, close in 3D)."""
    valid = np.flatnonzero(labels >= 0)
    if len(valid) == 0:
        return labels
    uniq, inverse, counts = np.unique(labels[valid], return_inverse=True, return_counts=True)
    order = np.argsort(-counts)
    # each cluster's points, grouped once (a cluster is joined only to one bigger than itself,
    # which is never joined in turn: its points when its turn comes are its own)
    grouped = valid[np.argsort(inverse, kind="stable")]
    starts = np.r_[0, np.cumsum(counts)]
    joined = uniq.copy()
    big_trees: list[tuple[int, int, cKDTree]] = []
    # each big cluster's box grown by the gap: a fragment outside it cannot be within the gap
    lo = np.empty((len(uniq), 3))
    hi = np.empty((len(uniq), 3))
    sizes = np.empty(len(uniq))
    for k in order:
        lab, n = int(uniq[k]), int(counts[k])
        pts = points[grouped[starts[k] : starts[k + 1]]]
        target = None
        m = len(big_trees)
        if m:
            p_lo, p_hi = pts.min(axis=0), pts.max(axis=0)
            near = (
                (n <= max_ratio * sizes[:m])
                & (lo[:m] <= p_hi).all(axis=1)
                & (hi[:m] >= p_lo).all(axis=1)
            )
            for b in np.flatnonzero(near):  # in the order the big clusters came
                big_lab, _, tree = big_trees[b]
                if np.isfinite(tree.query(pts, distance_upper_bound=max_gap_m)[0]).any():
                    target = big_lab
                    break
        if target is None:
            if n >= 30:
                lo[len(big_trees)] = pts.min(axis=0) - max_gap_m
                hi[len(big_trees)] = pts.max(axis=0) + max_gap_m
                sizes[len(big_trees)] = n
                big_trees.append((lab, n, cKDTree(pts)))
        else:
            joined[k] = target
    out = labels.copy()
    out[valid] = joined[inverse]
    return out


def regrow(
    points: FloatArray, labels: IntArray, ground: Ground, in_range: BoolArray, cfg: ExtractionConfig
) -> IntArray:
    """Give near-ground points that touch a cluster back to it (wheels, feet, bumpers)."""
    out = labels.copy()
    cand = np.nonzero(in_range & ground.mask & (ground.height >= cfg.regrow_height_m))[0]
    if len(cand) == 0:
        return out
    # only cluster points within the radius of some candidate can be one's nearest: the tree
    # is built on those (a KITTI scan: ~50k clustered points, a few thousand near the ground)
    clustered = np.nonzero(out >= 0)[0]
    d_cand, _ = cKDTree(points[cand]).query(points[clustered], distance_upper_bound=REGROW_RADIUS_M)
    near = np.zeros(len(points), dtype=bool)
    near[clustered[np.isfinite(d_cand)]] = True
    near[cand] = True  # a candidate given to a cluster reaches the next pass's candidates
    for _ in range(3):  # a few passes: from a cluster down to its wheels' lowest returns
        have = np.nonzero((out >= 0) & near)[0]
        if len(cand) == 0 or len(have) == 0:
            break
        dist, j = cKDTree(points[have]).query(points[cand], distance_upper_bound=REGROW_RADIUS_M)
        ok = np.isfinite(dist)
        if not ok.any():
            break
        out[cand[ok]] = out[have[j[ok]]]
        cand = cand[~ok]
    return out
