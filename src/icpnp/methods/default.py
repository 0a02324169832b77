"""icpnp's default method: the two-sided silhouette alignment, from far away.

1. A coarse robust solve (Huber, with the coverage term so that a far start cannot collapse the
   object's image into a corner of the mask) from every start hypothesis
   (:mod:`icpnp.methods.initialization`).
2. The best few distinct results (``default.refine_top_k``) each get a fine solve: Huber, then
   the configured final loss (Cauchy), with the edge sampling errors re-evaluated at each stage's
   start.
3. The result that scores best on the coarse objective (which includes coverage, so it penalises
   a fit that leaves part of a mask uncovered) is the estimate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.geometry import rotation_angle_deg
from icpnp.methods.lm import LMResult, coarse_kernel, fine_kernel, levenberg_marquardt
from icpnp.methods.trace import MethodTrace
from icpnp.observations import Observation
from icpnp.residuals import SilhouetteModel

FloatArray = NDArray[np.float64]

DISTINCT_ROTATION_DEG = 1.0
DISTINCT_TRANSLATION_M = 0.05
"""Coarse results closer than both of these to an already picked one are the same start."""


def _distinct_best(runs: list[LMResult], k: int) -> list[LMResult]:
    """The k lowest-cost runs that differ from each other (rotation or translation)."""
    picked: list[LMResult] = []
    for r in sorted(runs, key=lambda r: r.cost):
        if all(
            rotation_angle_deg(r.T_cam_lidar[:3, :3], p.T_cam_lidar[:3, :3]) > DISTINCT_ROTATION_DEG
            or np.linalg.norm(r.T_cam_lidar[:3, 3] - p.T_cam_lidar[:3, 3]) > DISTINCT_TRANSLATION_M
            for p in picked
        ):
            picked.append(r)
        if len(picked) >= k:
            break
    return picked


def solve_default(
    observations: list[Observation],
    camera: Camera,
    hypotheses: list[FloatArray],
    cfg: CalibrationConfig,
) -> MethodTrace:
    """The default method from start hypotheses (see the module docstring)."""
    model = SilhouetteModel(observations, camera, cfg.objective)
    coarse, fine = coarse_kernel(cfg.objective), fine_kernel(cfg.objective)
    iters = cfg.default.coarse_iterations
    runs = [
        levenberg_marquardt(model.problem(T, coverage=True), T, coarse, iters, cfg.solver)
        for T in hypotheses
    ]
    best: tuple[float, LMResult, LMResult] | None = None
    for r in _distinct_best(runs, cfg.default.refine_top_k):
        T1 = r.T_cam_lidar
        f1 = levenberg_marquardt(
            model.problem(T1), T1, coarse, cfg.solver.max_iterations, cfg.solver
        )
        T2 = f1.T_cam_lidar
        f2 = levenberg_marquardt(model.problem(T2), T2, fine, cfg.solver.max_iterations, cfg.solver)
        T3 = f2.T_cam_lidar
        score = levenberg_marquardt(model.problem(T3, coverage=True), T3, coarse, 0, cfg.solver)
        if best is None or score.cost < best[0]:
            best = (score.cost, r, f2)
    assert best is not None
    _, r_coarse, r_fine = best
    history = [
        {"stage": 0.0, "iteration": float(k), "cost": c} for k, c in enumerate(r_coarse.history)
    ]
    history += [
        {"stage": 1.0, "iteration": float(k), "cost": c} for k, c in enumerate(r_fine.history)
    ]
    return MethodTrace(
        r_fine.T_cam_lidar,
        r_fine.converged,
        r_coarse.iterations + r_fine.iterations,
        history,
        "" if r_fine.converged else "no convergence in the fine stage",
    )
