"""A second opinion on the reported sigmas: resample the observations and solve again.

Three ways (``method``; ``quality.bootstrap_method`` chooses between the first two):

- ``warm`` (the default): one problem of all observations at the estimate, each resample a
  weighting of its observations (no problem rebuilt), started from the resample's one-step
  Gauss-Newton estimate and refined by ``warm_iterations`` LM steps;
- ``resolve``: the final problem rebuilt for every resample and re-solved from the estimate
  (``max_iterations`` LM steps each: as costly as the solve);
- ``linear``: that one Gauss-Newton step alone, from each observation's own normal equations
  at the estimate, H_i = J_i'W_i J_i and g_i = J_i'W_i r_i, summed with the resample's counts.
  Nearly free, but it reaches only 0.4-0.7 of the re-solved spread: the hinges and the
  redescending loss flatten away from the estimate, so the Gauss-Newton curvature there
  overstates the curvature along the way (``benchmarks/uncertainty.py`` compares the three).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import ObjectiveConfig, SolverConfig
from icpnp.geometry import left_perturb
from icpnp.methods.lm import RobustKernel, fine_kernel, levenberg_marquardt
from icpnp.observations import Observation
from icpnp.quality.covariance import Uncertainty, error_lidar_axes
from icpnp.residuals import Problem, SilhouetteModel

FloatArray = NDArray[np.float64]

BOOTSTRAP_METHODS = ("warm", "resolve", "linear")


def bootstrap_spread(
    observations: list[Observation],
    camera: Camera,
    T: FloatArray,
    objective: ObjectiveConfig,
    solver: SolverConfig,
    reported: Uncertainty,
    samples: int,
    seed: int = 0,
    max_iterations: int = 8,
    mask_dilation_px: float = 0.0,
    method: str = "warm",
    warm_iterations: int = 3,
) -> dict[str, Any]:
    """Check the reported sigmas: resample the observations (frames/objects) with replacement,
    re-solve the final problem from T on each resample (with the shared mask dilation the
    method estimated, ``mask_dilation_px``), and measure the spread of the results.

    ``method``: ``warm``, ``resolve`` or ``linear`` (see the module docstring).

    Returns a dict: ``method``, ``samples``, ``observations``, ``sigma_rpy_deg`` and
    ``sigma_xyz_m`` (the bootstrap standard deviations in the axes of :class:`Uncertainty`) and
    ``ratio`` (bootstrap sigma / reported sigma per axis, roll pitch yaw x y z).
    """
    if method not in BOOTSTRAP_METHODS:
        raise ValueError(f"unknown bootstrap method {method!r}")
    robust = fine_kernel(objective)
    n = len(observations)
    errors = []
    problem = SilhouetteModel(observations, camera, objective).problem(
        T, mask_dilation_px=mask_dilation_px
    )
    H, g = _per_observation_normal_equations(problem, T, robust, n)
    for idx in _resamples(n, samples, seed):
        c = np.bincount(idx, minlength=n).astype(float)
        if method == "resolve":
            model = SilhouetteModel([observations[i] for i in idx], camera, objective)
            resampled = model.problem(T, mask_dilation_px=mask_dilation_px)
            T_b = levenberg_marquardt(resampled, T, robust, max_iterations, solver).T_cam_lidar
        else:
            try:
                T_b = left_perturb(T, -np.linalg.solve(np.tensordot(c, H, axes=1), c @ g))
            except np.linalg.LinAlgError:
                T_b = T  # a resample that leaves a direction free: no step
            if method == "warm":
                run = levenberg_marquardt(problem, T_b, robust, warm_iterations, solver, c)
                T_b = run.T_cam_lidar
        errors.append(error_lidar_axes(T_b, T))
    # half the central 68% range: the std of a normal, robust to the heavy tail of resamples
    # that happen to keep only a few distinct observations (measured: plain std overstates the
    # spread of repeated-noise errors 1.6-4.5x, this 0.9-1.7x; benchmarks/uncertainty.py)
    e = np.array(errors) if errors else np.full((1, 6), np.nan)
    sd = (np.percentile(e, 84, axis=0) - np.percentile(e, 16, axis=0)) / 2.0
    rep = np.r_[np.radians(reported.sigma_rpy_deg), reported.sigma_xyz_m]
    return {
        "method": method,
        "samples": samples,
        "observations": n,
        "sigma_rpy_deg": [float(np.degrees(v)) for v in sd[:3]],
        "sigma_xyz_m": [float(v) for v in sd[3:]],
        "ratio": [float(b / max(r, 1e-15)) for b, r in zip(sd, rep, strict=True)],
    }


def _resamples(n: int, samples: int, seed: int) -> list[NDArray[np.int64]]:
    """``samples`` draws of n observation indices with replacement, each with at least two
    distinct observations (when n > 1)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(samples):
        idx = rng.integers(0, n, n)
        while n > 1 and len(set(idx.tolist())) < 2:
            idx = rng.integers(0, n, n)
        out.append(idx)
    return out


def _per_observation_normal_equations(
    problem: Problem, T: FloatArray, robust: RobustKernel, n: int
) -> tuple[FloatArray, FloatArray]:
    """H (n, 6, 6) and g (n, 6): each observation's J'WJ and J'Wr of ``problem`` at T, with
    the robust weights there (every row belongs to one observation: edges whiten only within
    their observation)."""
    lin = problem.linearize(T)
    w, _ = robust.weights(lin.r)
    rows, Ja = lin.sparse_jacobian()
    obs, wa = lin.obs_index[rows], w[rows]
    wr = wa * lin.r[rows]
    # per-observation sums by bincount: linear in rows, whatever the number of observations
    H = np.empty((n, 6, 6))
    for a in range(6):
        for b in range(a, 6):
            H[:, a, b] = H[:, b, a] = np.bincount(obs, wa * Ja[:, a] * Ja[:, b], minlength=n)
    g = np.stack([np.bincount(obs, wr * Ja[:, a], minlength=n) for a in range(6)], axis=1)
    return H, g.astype(float)
