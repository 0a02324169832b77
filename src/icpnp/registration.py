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
