"""A second opinion on the reported sigmas: resample the observations and solve again."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import ObjectiveConfig, SolverConfig
from icpnp.methods.lm import fine_kernel, levenberg_marquardt
from icpnp.observations import Observation
from icpnp.quality.covariance import Uncertainty, error_lidar_axes
from icpnp.residuals import SilhouetteModel

FloatArray = NDArray[np.float64]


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
) -> dict[str, Any]:
    """Check the reported sigmas: resample the observations (frames/objects) with replacement,
    re-solve the final problem from T on each resample (with the shared mask dilation the
    method estimated, ``mask_dilation_px``), and measure the spread of the results.

    Returns a dict: ``samples``, ``observations``, ``sigma_rpy_deg`` and ``sigma_xyz_m`` (the
    bootstrap standard deviations in the axes of :class:`Uncertainty`) and ``ratio`` (bootstrap
    sigma / reported sigma per axis, roll pitch yaw x y z).
    """
    rng = np.random.default_rng(seed)
    robust = fine_kernel(objective)
    n = len(observations)
    errors = []
    for _ in range(samples):
        idx = rng.integers(0, n, n)
        while n > 1 and len(set(idx.tolist())) < 2:
            idx = rng.integers(0, n, n)
        model = SilhouetteModel([observations[i] for i in idx], camera, objective)
        problem = model.problem(T, mask_dilation_px=mask_dilation_px)
        r = levenberg_marquardt(problem, T, robust, max_iterations, solver)
        errors.append(error_lidar_axes(r.T_cam_lidar, T))
    # half the central 68% range: the std of a normal, robust to the heavy tail of resamples
    # that happen to keep only a few distinct observations (measured: plain std overstates the
    # spread of repeated-noise errors 1.6-4.5x, this 0.9-1.7x; benchmarks/uncertainty.py)
    e = np.array(errors)
    sd = (np.percentile(e, 84, axis=0) - np.percentile(e, 16, axis=0)) / 2.0
    rep = np.r_[np.radians(reported.sigma_rpy_deg), reported.sigma_xyz_m]
    return {
        "samples": samples,
        "observations": n,
        "sigma_rpy_deg": [float(np.degrees(v)) for v in sd[:3]],
        "sigma_xyz_m": [float(v) for v in sd[3:]],
        "ratio": [float(b / max(r, 1e-15)) for b, r in zip(sd, rep, strict=True)],
    }
