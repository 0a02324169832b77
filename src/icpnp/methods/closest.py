"""The paper's two methods, as published (Sec. 3.3 and 3.5, Algorithm 1).

``closest``: project the object points of every observation with the current T_cam_lidar, pair
each with its closest mask pixel (``Closest()``), solve PnP on all pairs of all observations,
repeat until the estimate stops moving.

``closest-affine``: before the closest look-up, map the projected pixel set onto the mask pixel
set with the centroid / dominant-axis / two-scale / rotation transform of eq. (5), then take the
closest mask pixel of each mapped point (eq. 6).

Known flaw (the reason icpnp's default method differs): with a filled mask, points already inside
it are paired with themselves and cost nothing, so nothing stops the estimate from moving the
object away from the camera until its whole projection fits inside the mask: the depth drifts.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import ClosestConfig, SolverConfig
from icpnp.geometry import invert_T, transform_points
from icpnp.matching import affine_premap
from icpnp.methods.pnp import solve_pnp
from icpnp.methods.trace import MethodTrace
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]


def closest_pairs(
    observations: list[Observation], camera: Camera, T_cam_lidar: FloatArray, affine: bool
) -> tuple[FloatArray, FloatArray, float]:
    """2D-3D pairs of the current estimate: object points (N, 3), matched mask pixels (N, 2),
    and the paper's cost: mean distance of the projected points to the mask (0 inside)."""
    P, M, dist = [], [], []
    for o in observations:
        uv, valid = camera.project(transform_points(T_cam_lidar, o.points_lidar))
        if valid.sum() < 3:
            continue
        u = uv[valid]
        target = affine_premap(u, o.field.pixels_uv) if affine else u
        m = o.field.closest_pixel(target)
        P.append(o.points_lidar[valid])
        M.append(m)
        dist.append(np.maximum(o.field.signed_distance(u)[0], 0.0))
    if not P:
        return np.zeros((0, 3)), np.zeros((0, 2)), float("inf")
    return np.concatenate(P), np.concatenate(M), float(np.concatenate(dist).mean())


def closest_cost(observations: list[Observation], camera: Camera, T: FloatArray) -> float:
    """The paper's alignment cost of an estimate (mean pixel distance of points to the mask),
    counting points that do not project (behind the camera) as the image diagonal, so that a
    start which loses the object does not look good."""
    diag = float(np.hypot(camera.width, camera.height))
    total, n = 0.0, 0
    for o in observations:
        uv, valid = camera.project(transform_points(T, o.points_lidar))
        d = np.full(len(uv), diag)
        if valid.any():
            d[valid] = np.minimum(np.maximum(o.field.signed_distance(uv[valid])[0], 0.0), diag)
        total += float(d.sum())
        n += len(d)
    return total / max(n, 1)


def solve_closest(
    observations: list[Observation],
    camera: Camera,
    T0: FloatArray,
    solver: SolverConfig,
    cfg: ClosestConfig,
    affine: bool = False,
) -> MethodTrace:
    """Algorithm 1 with the Closest (or Closest-affine) operator, from T0."""
    T = np.asarray(T0, dtype=float).copy()
    trace = MethodTrace(T)
    tol_rot = np.radians(solver.tol_rotation_deg)
    P = np.zeros((0, 3))
    for it in range(1, solver.max_iterations + 1):
        P, M, cost = closest_pairs(observations, camera, T, affine)
        if len(P) < 6:
            trace.message = "fewer than 6 object points project into the camera"
            break
        res = solve_pnp(P, M, camera, T, cfg.pnp, cfg.ransac_reprojection_px)
        trace.history.append({"iteration": it, "cost_px": cost, "pairs": float(len(P))})
        trace.iterations = it
        if not res.ok:
            trace.message = "PnP failed"
            break
        step = res.T_cam_lidar @ invert_T(T)
        angle = np.arccos(np.clip((np.trace(step[:3, :3]) - 1) / 2, -1, 1))
        T = res.T_cam_lidar
        if angle < tol_rot and np.linalg.norm(step[:3, 3]) < solver.tol_translation_m:
            trace.converged = True
            break
    else:
        trace.message = f"no convergence in {solver.max_iterations} iterations"
    if trace.converged:
        trace.history.append(
            {
                "iteration": trace.iterations + 1,
                "cost_px": closest_cost(observations, camera, T),
                "pairs": float(len(P)),
            }
        )
    trace.T_cam_lidar = T
    return trace
