"""Are the reported standard deviations honest? Errors over repeated simulated noise divided
by the sigmas each run reports.

For each scenario, many scenes (new noise, placement and mounting per seed) are calibrated from
the true extrinsic with the simulator's object points (so that only the estimator's noise is
measured). Each run's error, expressed in the axes of its covariance (rotation about the lidar
axes, translation in lidar axes), is divided by the reported sigma; the RMS of these ratios
should be 1. The reported sigmas include ``quality.covariance_inflation`` (1.5); ``--raw``
shows the ratios without it (what the inflation was chosen from).

Usage::

    python benchmarks/uncertainty.py --seeds 20 [--raw]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig, QualityConfig
from icpnp.geometry import invert_T
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import truth_observations

CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "paper (2 frames)": ("paper", {}),
    "8 frames, 2-6 m": ("spread", {}),
    "2 frames, 2-6 m": ("spread", {"n_frames": 2}),
    "3 frames, one depth": ("spread", {"n_frames": 3, "depth_range_m": (3.5, 3.5)}),
    "8 frames, 16 beams, distorted": ("spread-16-distorted", {}),
    "car, hdl-64": ("car", {}),
}


def trial(args: tuple[str, int, float]) -> tuple[str, list[float]]:
    case, seed, inflation = args
    scenario, kw = CASES[case]
    s = simulate(named_scenario(scenario, images=False, **kw), seed=seed)
    obs = truth_observations(s)
    cfg = CalibrationConfig(quality=QualityConfig(covariance_inflation=inflation))
    r = solve(obs, s.dataset.camera, s.T_cam_lidar_true, start="given", config=cfg)
    E = invert_T(s.T_cam_lidar_true) @ r.T_cam_lidar
    err = np.r_[Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]]
    sd = np.sqrt(np.diag(np.array(r.uncertainty.covariance)))
    return case, (err / sd).tolist()


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--raw", action="store_true", help="without the covariance inflation")
    ap.add_argument("--workers", type=int, default=max(mp.cpu_count(), 1))
    a = ap.parse_args()
    inflation = 1.0 if a.raw else QualityConfig().covariance_inflation
    jobs = [(c, 4000 + k, inflation) for c in CASES for k in range(a.seeds)]
    with mp.Pool(a.workers) as pool:
        rows = list(pool.imap_unordered(trial, jobs))
    print(f"RMS of error / reported sigma (1 = honest), inflation {inflation}, {a.seeds} seeds")
    print("| case | roll | pitch | yaw | x | y | z | all |")
    print("|---|---|---|---|---|---|---|---|")
    for c in CASES:
        Z = np.array([z for cc, z in rows if cc == c])
        per = np.sqrt((Z**2).mean(axis=0))
        print(
            f"| {c} | " + " | ".join(f"{v:.2f}" for v in per) + f" | {np.sqrt((Z**2).mean()):.2f} |"
        )


if __name__ == "__main__":
    main()
