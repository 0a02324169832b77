"""Point cloud registration (the one module that imports small_gicp).

small_gicp prints to stderr and returns identity on bad input, so inputs are checked here first
and every result says whether to trust it. Measured on this project's simulated scans: GICP
needs a few thousand points; on a ~300-point object from a 32-beam lidar it fails even from a 1
degree start, where point-to-point ICP still converges. :func:`register` picks by size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

GICP_MIN_POINTS = 3000
"""Below this many points (after downsampling) point-to-point ICP is used instead of GICP."""


@dataclass(frozen=True)
class Registration:
    """T_target_source (4, 4) and whether to trust it."""

    T_target_source: FloatArray
    converged: bool
    inlier_fraction: float
    rmse_m: float
    method: str
    ok: bool
    """converged, enough inliers and a small residual: the only flag callers should need."""


def register(
    target: FloatArray,
    source: FloatArray,
    init_T_target_source: FloatArray | None = None,
    *,
    downsampling_m: float = 0.1,
    max_correspondence_m: float = 1.0,
    min_inlier_fraction: float = 0.5,
    max_rmse_m: float = 0.15,
    method: str | None = None,
) -> Registration:
    """Align ``source`` (N, 3) onto ``target`` (M, 3).

    Args:
        init_T_target_source: (4, 4) initial guess (identity when None).
        method: ``GICP`` or ``ICP``; chosen by point count when None.
    """
    import small_gicp

    T0 = np.eye(4) if init_T_target_source is None else np.asarray(init_T_target_source, float)
    tgt = np.ascontiguousarray(target, dtype=np.float64)
    src = np.ascontiguousarray(source, dtype=np.float64)
    bad = Registration(T0, False, 0.0, float("inf"), method or "none", False)
    if len(tgt) < 10 or len(src) < 10 or not (np.isfinite(tgt).all() and np.isfinite(src).all()):
        return bad
    # small_gicp warns on stderr (and gives nothing useful) when a downsampled cloud is tiny:
    # random bytes read as a scan fill a handful of metre voxels
    if not (_has_voxels(tgt, downsampling_m) and _has_voxels(src, downsampling_m)):
        return bad
    if method is None:
        method = "GICP" if min(len(tgt), len(src)) >= GICP_MIN_POINTS else "ICP"
    res = small_gicp.align(
        tgt,
        src,
        T0,
        registration_type=method,
        downsampling_resolution=downsampling_m,
        max_correspondence_distance=max_correspondence_m,
        max_iterations=50,
        num_threads=1,
    )
    T = np.asarray(res.T_target_source, dtype=float)
    moved = src @ T[:3, :3].T + T[:3, 3]
    from scipy.spatial import cKDTree

    d, _ = cKDTree(tgt).query(moved, distance_upper_bound=max_correspondence_m)
    inl = np.isfinite(d)
    frac = float(inl.mean())
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    ok = bool(res.converged) and frac >= min_inlier_fraction and rmse <= max_rmse_m
    return Registration(T, bool(res.converged), frac, rmse, method, ok)


MIN_VOXELS = 10
"""Fewest occupied voxels (of the downsampling size) each cloud needs to be registered."""


def _has_voxels(points: FloatArray, size_m: float, n_min: int = MIN_VOXELS) -> bool:
    """Whether ``points`` fill at least ``n_min`` voxels of ``size_m``. Counted first on an
    evenly strided subset of the points (its voxels are some of the cloud's, so enough there
    is enough), on every point only when the subset has too few: the same answer as
    :func:`_voxel_count`, without sorting a whole scan's voxels."""
    step = max(1, len(points) // SUBSET_POINTS)
    if step > 1 and _voxel_count(points[::step], size_m) >= n_min:
        return True
    return _voxel_count(points, size_m) >= n_min


SUBSET_POINTS = 2000
"""Points of the subset :func:`_has_voxels` counts first."""


def _voxel_count(points: FloatArray, size_m: float) -> int:
    """Occupied voxels of ``size_m`` (the cloud small_gicp would keep after downsampling)."""
    if size_m <= 0:
        return len(points)
    cells = np.floor(points / size_m)
    if not np.isfinite(cells).all() or np.abs(cells).max() > 2**40:
        return 0  # coordinates too large for a voxel grid: not a scan
    return len(np.unique(cells.astype(np.int64), axis=0))


def register_scans(
    target: FloatArray, source: FloatArray, init_T_target_source: FloatArray | None = None
) -> Registration:
    """Align two scans of the static scene taken up to a few metres apart (a driving car:
    KITTI raw's kept frames are 2.2 m apart), coarse to fine.

    From identity, a fine registration (0.2 m voxels, 1 m correspondences) of two KITTI scans
    2.2 m apart stops 1.8 m short (rmse 0.29 m, not ok); a coarse one (1 m voxels, 3 m
    correspondences) first, then the fine one (0.2 m, 0.5 m) from it, finds the 2.24 m that
    OXTS measured (rmse 0.10 m, ok) in about 0.4 s.

    Args:
        target, source: (N, 3), (M, 3) static points (ground and in-range filtered), metres.
        init_T_target_source: (4, 4) guess (identity when None), e.g. the previous motion.
    """
    coarse = register(
        target,
        source,
        init_T_target_source,
        downsampling_m=1.0,
        max_correspondence_m=3.0,
        max_rmse_m=1.0,
    )
    start = coarse.T_target_source if coarse.converged else init_T_target_source
    return register(target, source, start, downsampling_m=0.2, max_correspondence_m=0.5)
