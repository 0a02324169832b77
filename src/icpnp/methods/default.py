"""icpnp's default method: the two-sided silhouette alignment, from far away.

1. A coarse robust solve (Huber, with the coverage term so that a far start cannot collapse the
   object's image into a corner of the mask) from every start hypothesis
   (:mod:`icpnp.methods.initialization`).
2. The best few distinct results (``default.refine_top_k``) each get a fine solve: Huber, then
   the configured final loss (Cauchy), with the edge sampling errors re-evaluated at each stage's
   start.
3. The result that scores best on the coarse objective (which includes coverage, so it penalises
   a fit that leaves part of a mask uncovered) is the estimate.
4. With ``objective.estimate_mask_dilation``, one outline offset shared by every mask (a
   segmenter that draws outlines too wide or narrow) is estimated with the extrinsic: a
   Gauss-Newton step on it with the pose marginalised out and its prior
   (``objective.mask_dilation_prior_px``), then the fine solve again, twice. Frames at several
   distances separate it from the depth; where they do not, the prior keeps it near zero.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.geometry import rotation_angle_deg
from icpnp.methods.lm import (
    LMResult,
    RobustKernel,
    coarse_kernel,
    fine_kernel,
    levenberg_marquardt,
)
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
    picked = _distinct_best(runs, cfg.default.refine_top_k)
    for r in picked:
        T1 = r.T_cam_lidar
        f1 = levenberg_marquardt(
            model.problem(T1), T1, coarse, cfg.solver.max_iterations, cfg.solver
        )
        T2 = f1.T_cam_lidar
        f2 = levenberg_marquardt(model.problem(T2), T2, fine, cfg.solver.max_iterations, cfg.solver)
        T3 = f2.T_cam_lidar
        if len(picked) == 1:  # nothing to compare it with: no need to score it
            best = (0.0, r, f2)
            break
        score = levenberg_marquardt(model.problem(T3, coverage=True), T3, coarse, 0, cfg.solver)
        if best is None or score.cost < best[0]:
            best = (score.cost, r, f2)
    assert best is not None
    _, r_coarse, r_fine = best
    dilation = None
    if cfg.objective.estimate_mask_dilation:
        r_fine, dilation = _with_mask_dilation(model, r_fine, cfg)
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
        dilation,
    )


DILATION_ROUNDS = 2
"""Dilation steps, each followed by a fine solve (the coupling with the pose is mild)."""


def _with_mask_dilation(
    model: SilhouetteModel, fine_run: LMResult, cfg: CalibrationConfig
) -> tuple[LMResult, float]:
    """Estimate the shared mask dilation with the extrinsic (step 4 of the module docstring)."""
    robust = fine_kernel(cfg.objective)
    T, e, run = fine_run.T_cam_lidar, 0.0, fine_run
    for _ in range(DILATION_ROUNDS):
        e = e + _dilation_step(model, T, e, robust, cfg)
        problem = model.problem(T, mask_dilation_px=e)
        run = levenberg_marquardt(problem, T, robust, cfg.solver.max_iterations, cfg.solver)
        T = run.T_cam_lidar
    return run, float(e)


def _dilation_step(
    model: SilhouetteModel, T: FloatArray, e: float, robust: RobustKernel, cfg: CalibrationConfig
) -> float:
    """Gauss-Newton step on the shared dilation e with the pose marginalised:
    (a'Wa - a'WJ H^-1 J'Wa + n/s^2) de = -(a'Wr - a'WJ H^-1 J'Wr) - n e/s^2, where a = dr/de,
    n the noise scale of the residuals and s the prior sigma."""
    problem = model.problem(T, mask_dilation_px=e)
    lin = problem.linearize(T)
    rows = lin.in_covariance
    J, r = lin.J[rows], lin.r[rows]
    w = robust.weights(lin.r)[0][rows]
    a = -problem.nuisances(T)[:, 2]  # the nuisance is the data's error; e corrects it
    active = np.abs(J).sum(axis=1) > 0
    scale2 = float((w * r**2)[active].sum() / max(int(active.sum()) - 6, 1))
    noise = max(scale2, 1.0) * cfg.quality.covariance_inflation**2
    H = J.T @ (w[:, None] * J)
    try:
        Hi_b = np.linalg.solve(H, J.T @ (w * a))
        Hi_g = np.linalg.solve(H, J.T @ (w * r))
    except np.linalg.LinAlgError:
        return 0.0
    s2 = cfg.objective.mask_dilation_prior_px**2
    lhs = (a @ (w * a) - (J.T @ (w * a)) @ Hi_b) / noise + 1.0 / s2
    rhs = -(a @ (w * r) - (J.T @ (w * a)) @ Hi_g) / noise - e / s2
    return float(rhs / lhs) if lhs > 0 else 0.0
