"""Are the reported standard deviations honest? Errors over repeated simulated noise divided
by the sigmas each run reports.

For each scenario, many scenes (new noise, placement and mounting per seed) are calibrated from
the true extrinsic with the simulator's object points (so that only the estimator's noise is
measured). Each run's error, expressed in the axes of its covariance (rotation about the lidar
axes, translation in lidar axes), is divided by the reported sigma; the RMS of these ratios
should be 1. The reported sigmas include ``quality.covariance_inflation`` (1.5); ``--raw``
shows the ratios without it (what the inflation was chosen from).

The second table checks the bootstrap over observations (``quality.bootstrap_spread``, what
``icpnp calibrate`` runs with 3 or more observations): the RMS of error / bootstrap sigma, and the
median and largest bootstrap / reported sigma ratio (what its disagreement warning looks at).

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
from icpnp.quality import bootstrap_spread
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


BOOTSTRAP_METHODS = ("resolve", "warm", "linear")


def trial(
    args: tuple[str, int, float],
) -> tuple[str, list[float], dict[str, list[float]] | None]:
    case, seed, inflation = args
    scenario, kw = CASES[case]
    s = simulate(named_scenario(scenario, images=False, **kw), seed=seed)
    obs = truth_observations(s)
    cfg = CalibrationConfig(quality=QualityConfig(covariance_inflation=inflation))
    r = solve(obs, s.dataset.camera, s.T_cam_lidar_true, start="given", config=cfg)
    E = invert_T(s.T_cam_lidar_true) @ r.T_cam_lidar
    err = np.r_[Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]]
    sd = np.sqrt(np.diag(np.array(r.uncertainty.covariance)))
    boot: dict[str, list[float]] = {}
    if len(obs) >= cfg.quality.bootstrap_min_observations:
        for method in BOOTSTRAP_METHODS:
            b = bootstrap_spread(
                obs,
                s.dataset.camera,
                r.T_cam_lidar,
                cfg.objective,
                cfg.solver,
                r.uncertainty,
                20,
                seed=seed,
                mask_dilation_px=r.mask_dilation_px or 0.0,
                method=method,
            )
            sd_b = np.r_[np.radians(b["sigma_rpy_deg"]), b["sigma_xyz_m"]]
            boot[method] = (err / np.maximum(sd_b, 1e-12)).tolist() + list(b["ratio"])
    return case, (err / sd).tolist(), boot or None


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
        Z = np.array([z for cc, z, _ in rows if cc == c])
        per = np.sqrt((Z**2).mean(axis=0))
        print(
            f"| {c} | " + " | ".join(f"{v:.2f}" for v in per) + f" | {np.sqrt((Z**2).mean()):.2f} |"
        )
    print()
    print("bootstrap over observations (20 resamples) by each method (resolve / warm / linear):")
    print("RMS of error / bootstrap sigma, bootstrap sigma / reported sigma (median, max over axes")
    print("and seeds), and each method's bootstrap sigma / the re-solved one (median, 10-90%)")
    print(
        "| case | error / bootstrap sigma RMS | ratio median | ratio max "
        "| warm / resolve | linear / resolve |"
    )
    print("|---|---|---|---|---|---|")
    for c in CASES:
        found = [b for cc, _, b in rows if cc == c and b is not None]
        if not found:
            print(f"| {c} | (fewer than 3 observations: not run) | | | | |")
            continue
        B = {m: np.array([b[m] for b in found]) for m in BOOTSTRAP_METHODS}
        z = " / ".join(f"{np.sqrt((B[m][:, :6] ** 2).mean()):.2f}" for m in BOOTSTRAP_METHODS)
        med = " / ".join(f"{np.median(B[m][:, 6:]):.2f}" for m in BOOTSTRAP_METHODS)
        top = " / ".join(f"{B[m][:, 6:].max():.2f}" for m in BOOTSTRAP_METHODS)
        agree = []
        for m in ("warm", "linear"):
            a = (B[m][:, 6:] / np.maximum(B["resolve"][:, 6:], 1e-12)).ravel()
            agree.append(
                f"{np.median(a):.2f} ({np.percentile(a, 10):.2f}-{np.percentile(a, 90):.2f})"
            )
        print(f"| {c} | {z} | {med} | {top} | {agree[0]} | {agree[1]} |")


if __name__ == "__main__":
    main()
