"""Honest sigmas on data with model errors the simulator's noise does not have.

Each case is a base scene with one model error added in the simulator: masks dilated or eroded
everywhere or in one frame, one frame's mask shifted, a lidar range offset, a lidar-camera time
offset while the object moves. Every scene (new noise, placement and mounting per seed) is
calibrated from the true extrinsic with the simulator's object points, and its error (in the
covariance's axes) is divided by the sigma it reports: the RMS of these ratios should be about 1
(the target is <= 1.3). The same scenes solved without the model errors (no shared mask dilation
estimated, noise-only sigmas) are the baseline, in the same table. The last columns count how often
each model-error check fired (``mask-bias``, ``mask-offset``, ``range-bias``) and the verdicts.

Usage::

    python benchmarks/model_errors.py --seeds 12 [--bases paper car16] [--errors none dilated+2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
from collections import Counter
from typing import Any

import numpy as np

from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig, override
from icpnp.quality import error_lidar_axes
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import truth_observations

BASES: dict[str, tuple[str, dict[str, Any]]] = {
    "paper": ("paper", {}),
    "8 frames": ("spread", {}),
    "car16": (
        "car",
        {"lidar": "vlp-16", "n_frames": 6, "depth_range_m": (10.0, 25.0), "n_other_cars": 0},
    ),
    "person64": ("person", {"lidar": "os1-64", "n_frames": 10, "depth_range_m": (3.0, 7.0)}),
}
"""Base scenes: the paper's, 8 frames of the robot at 2-6 m, a car seen by a 16-beam lidar at
10-25 m (2-4 rings on it), a person seen by a 64-beam lidar in 10 frames."""

ERRORS: dict[str, dict[str, Any]] = {
    "none": {},
    "dilated+1": {"mask_bias_px": 1.0},
    "dilated+2": {"mask_bias_px": 2.0},
    "eroded-1": {"mask_bias_px": -1.0},
    "eroded-2": {"mask_bias_px": -2.0},
    "one dilated+2": {"frame_mask_bias_px": 2.0},
    "one eroded-2": {"frame_mask_bias_px": -2.0},
    "one shifted 2px": {"frame_mask_shift_px": (2.0, 0.0)},
    "range+2cm": {"range_bias_m": 0.02},
    "10ms at 1m/s": {"time_offset_s": 0.010, "object_speed_mps": 1.0},
}
"""Model errors (ScenarioConfig overrides); one-frame errors hit frame ``seed % n_frames``."""

NO_MODEL_ERRORS = {"quality.model_errors": False, "objective.estimate_mask_dilation": False}
"""The baseline: noise-only sigmas, no shared mask dilation estimated (icpnp before)."""
CHECKS = ("mask-bias", "mask-offset", "range-bias")


def trial(args: tuple[str, str, int, dict[str, Any]]) -> dict[str, Any]:
    base, error, seed, changes = args
    scenario, kw = BASES[base]
    cfg0 = named_scenario(scenario, **kw)
    overrides = dict(ERRORS[error])
    if any(k.startswith("frame_") for k in overrides):
        overrides["perturbed_frame"] = seed % cfg0.n_frames
    s = simulate(cfg0.replace(images=False, **overrides), seed=seed)
    obs = truth_observations(s)
    out: dict[str, Any] = {"base": base, "error": error, "seed": seed}
    for name, cfg in (
        ("model", override(CalibrationConfig(), changes)),
        ("noise only", override(CalibrationConfig(), NO_MODEL_ERRORS)),
    ):
        r = solve(obs, s.dataset.camera, s.T_cam_lidar_true, start="given", config=cfg)
        e = error_lidar_axes(r.T_cam_lidar, s.T_cam_lidar_true)
        sd = np.sqrt(np.diag(np.array(r.uncertainty.covariance)))
        out[name] = (e / sd).tolist()
        if name == "model":
            out["checks"] = [c.code for c in r.checks if c.code in CHECKS]
            out["verdict"] = r.verdict
            out["error_deg_cm"] = (
                float(np.degrees(np.linalg.norm(e[:3]))),
                100 * float(np.linalg.norm(e[3:])),
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--bases", nargs="*", default=list(BASES), choices=list(BASES))
    ap.add_argument("--errors", nargs="*", default=list(ERRORS), choices=list(ERRORS))
    ap.add_argument("--workers", type=int, default=max(mp.cpu_count(), 1))
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="config changes, e.g. quality.covariance_inflation=1.2 (the model-error runs only)",
    )
    a = ap.parse_args()
    changes = {k: float(v) for k, v in (item.split("=", 1) for item in a.set)}
    jobs = [(b, e, 7000 + k, changes) for b in a.bases for e in a.errors for k in range(a.seeds)]
    with mp.Pool(a.workers) as pool:
        rows = list(pool.imap_unordered(trial, jobs))
    print(f"RMS of error / reported sigma (1 = honest; target <= 1.3), {a.seeds} seeds per case")
    if changes:
        print(f"config changes: {changes}")
    print(
        "| base | model error | with model errors | noise only | worst axis | median error | "
        + " | ".join(CHECKS)
        + " | verdicts |"
    )
    print("|---|---|---|---|---|---|" + "---|" * len(CHECKS) + "---|")
    everything = []
    for b in a.bases:
        for e in a.errors:
            rs = [r for r in rows if r["base"] == b and r["error"] == e]
            Z, Z0 = np.array([r["model"] for r in rs]), np.array([r["noise only"] for r in rs])
            everything.append(Z)
            per = np.sqrt((Z**2).mean(axis=0))
            worst = ("roll", "pitch", "yaw", "x", "y", "z")[int(np.argmax(per))]
            med = np.median([r["error_deg_cm"] for r in rs], axis=0)
            fired = Counter(c for r in rs for c in set(r["checks"]))
            verdicts = Counter(r["verdict"] for r in rs)
            print(
                f"| {b} | {e} | {np.sqrt((Z**2).mean()):.2f} | {np.sqrt((Z0**2).mean()):.2f} | "
                f"{worst} {per.max():.2f} | {med[0]:.2f} deg / {med[1]:.1f} cm | "
                + " | ".join(f"{fired[c]}/{len(rs)}" for c in CHECKS)
                + " | "
                + " ".join(f"{k} {v}" for k, v in sorted(verdicts.items()))
                + " |"
            )
    allz = np.concatenate(everything)
    print(f"\nall cases: RMS {np.sqrt((allz**2).mean()):.2f} over {len(allz)} runs")


if __name__ == "__main__":
    main()
