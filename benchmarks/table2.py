"""The paper's Table 2 on the simulator: Monte Carlo trials of each method.

For every trial a new random scene is simulated (seed = trial number): the true mounting is
jittered, the target's placement and heading change, lidar range noise and segmentation-like
mask noise are drawn, and the initial guess is 45 deg off in each of roll, pitch and yaw and
0.5 m off on each axis with random signs (the paper's setting). Each method then calibrates:

- ``default``: icpnp's method from the initial guess, on the simulator's true object points;
- ``default-raw``: the same from whole raw scans (icpnp's own object extraction);
- ``closest`` / ``closest-affine``: the paper's methods, started from the initial guess as in
  the paper, on the true object points;
- ``closest@auto`` / ``closest-affine@auto``: the paper's iterations started from icpnp's
  initial hypotheses instead (to separate their basin of convergence from their depth drift);
- ``keypoints``: the paper's keypoint method (Sec. 3.2, :mod:`icpnp.methods.keypoints`) from the
  initial guess, on the true object points; ``keypoints@auto`` from icpnp's initial hypotheses. A
  method that gives up (e.g. no keypoint matches) counts as not converged, with
  infinite errors, and its message is kept in the trial's ``error``.

"Converged" means the result is within 5 deg and 0.25 m of the truth. Rotation errors per Euler
axis are in the lidar frame (roll about x forward, pitch about y left, yaw about z up).

Usage::

    python benchmarks/table2.py --scenario paper --trials 50
    python benchmarks/table2.py --scenario spread --trials 50 --methods default default-raw
    python benchmarks/table2.py --all --trials 50 --out bench_out/table2.json   # the README's

Prints a Markdown table and writes every trial's numbers to JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from icpnp.calibrate import calibrate, solve
from icpnp.cli._common import parse_sets
from icpnp.config import CalibrationConfig, override
from icpnp.errors import CalibrationError
from icpnp.geometry import pose_error
from icpnp.metrics import mean_reprojection_error_px
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import mean_precision_recall, object_precision_recall, truth_observations

METHODS = (
    "default",
    "default-raw",
    "closest",
    "closest-affine",
    "closest@auto",
    "closest-affine@auto",
    "keypoints",
    "keypoints@auto",
)
SCENARIOS = ("paper", "spread", "spread-16-distorted")
CONVERGED_DEG, CONVERGED_M = 5.0, 0.25


def run_trial(
    args: tuple[str, int, list[str], dict[str, Any], dict[str, Any]],
) -> list[dict[str, Any]]:
    """All methods on one simulated scene."""
    scenario, seed, methods, overrides, settings = args
    cfg = override(CalibrationConfig(), settings)
    s = simulate(named_scenario(scenario, images=False, **overrides), seed=seed)
    obs = truth_observations(s)
    pts = np.concatenate([o.points_lidar for o in obs])
    rows = []
    for method in methods:
        t0 = time.perf_counter()
        try:
            if method == "default-raw":
                res = calibrate(s.dataset, s.T_cam_lidar_init, config=cfg)
            else:
                name, _, start = method.partition("@")
                res = solve(
                    obs, s.dataset.camera, s.T_cam_lidar_init, name, start=start or None, config=cfg
                )
        except CalibrationError as err:
            rows.append(_failed_row(scenario, seed, method, time.perf_counter() - t0, str(err)))
            continue
        dt = time.perf_counter() - t0
        why = next((c.message for c in res.checks if c.code == "not-converged"), "")
        if why and "no convergence in" not in why:  # the method gave up (no keypoint matches)
            rows.append(_failed_row(scenario, seed, method, dt, why))
            continue
        e = pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
        row = {
            "scenario": scenario,
            "seed": seed,
            "method": method,
            "seconds": dt,
            "translation_m": e.translation_m,
            "translation_xyz_m": list(e.translation_xyz_m),
            "depth_error_m": e.translation_cam_m[2],
            "rotation_deg": e.rotation_deg,
            "rpy_deg": list(e.rpy_deg),
            "pixel_error_px": mean_reprojection_error_px(
                s.dataset.camera, res.T_cam_lidar, s.T_cam_lidar_true, pts
            ),
            "converged": bool(e.rotation_deg < CONVERGED_DEG and e.translation_m < CONVERGED_M),
            "solver_converged": res.converged,
            "quality_ok": res.quality_ok,
            "sigma_rpy_deg": list(res.uncertainty.sigma_rpy_deg),
            "sigma_xyz_m": list(res.uncertainty.sigma_xyz_m),
        }
        if method == "default-raw":
            row["precision_recall"] = list(
                mean_precision_recall(object_precision_recall(s, res.object_indices))
            )
        rows.append(row)
    return rows


def _failed_row(
    scenario: str, seed: int, method: str, seconds: float, error: str
) -> dict[str, Any]:
    """A trial whose method gave up or raised CalibrationError: not converged, infinite errors."""
    inf = float("inf")
    return {
        "scenario": scenario,
        "seed": seed,
        "method": method,
        "seconds": seconds,
        "translation_m": inf,
        "translation_xyz_m": [inf] * 3,
        "depth_error_m": inf,
        "rotation_deg": inf,
        "rpy_deg": [inf] * 3,
        "pixel_error_px": inf,
        "converged": False,
        "solver_converged": False,
        "quality_ok": False,
        "sigma_rpy_deg": [float("nan")] * 3,
        "sigma_xyz_m": [float("nan")] * 3,
        "error": error,
    }


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for scenario, method in dict.fromkeys((r["scenario"], r["method"]) for r in rows):
        rs = [r for r in rows if r["scenario"] == scenario and r["method"] == method]
        t = np.array([r["translation_m"] for r in rs])
        rot = np.array([r["rotation_deg"] for r in rs])
        conv = [r for r in rs if r["converged"]] or rs  # mean / max over the converged trials
        tc = np.array([r["translation_m"] for r in conv])
        rpy = np.abs(np.array([r["rpy_deg"] for r in conv]))
        out.append(
            {
                "scenario": scenario,
                "method": method,
                "trials": len(rs),
                "converged": float(np.mean([r["converged"] for r in rs])),
                "median_rot_deg": float(np.median(rot)),
                "median_trans_m": float(np.median(t)),
                "mean_trans_m": float(tc.mean()),
                "max_trans_m": float(tc.max()),
                "mean_rpy_deg": rpy.mean(axis=0).tolist(),
                "max_rpy_deg": rpy.max(axis=0).tolist(),
                "median_abs_depth_m": float(np.median(np.abs([r["depth_error_m"] for r in rs]))),
                "mean_pixel_px": float(np.mean([r["pixel_error_px"] for r in conv])),
                "quality_pass": float(np.mean([r["quality_ok"] for r in rs])),
                "median_seconds": float(np.median([r["seconds"] for r in rs])),
                **(
                    {
                        "precision_recall": np.mean(
                            [r["precision_recall"] for r in rs], axis=0
                        ).tolist()
                    }
                    if "precision_recall" in rs[0]
                    else {}
                ),
            }
        )
    return out


def markdown(summary: list[dict[str, Any]]) -> str:
    head = (
        "| scenario | method | converged | median rot | median trans | mean / max trans* | "
        "mean roll/pitch/yaw* | max roll/pitch/yaw* | median depth err | mean px err* | s |"
    )
    lines = [head, "|" + "---|" * 11]
    for s in summary:
        mr, xr = s["mean_rpy_deg"], s["max_rpy_deg"]
        lines.append(
            f"| {s['scenario']} | {s['method']} | {100 * s['converged']:.0f}% | "
            f"{s['median_rot_deg']:.2f} deg | {100 * s['median_trans_m']:.1f} cm | "
            f"{100 * s['mean_trans_m']:.1f} / {100 * s['max_trans_m']:.1f} cm | "
            f"{mr[0]:.2f} / {mr[1]:.2f} / {mr[2]:.2f} | {xr[0]:.1f} / {xr[1]:.1f} / {xr[2]:.1f} | "
            f"{100 * s['median_abs_depth_m']:.1f} cm | {s['mean_pixel_px']:.1f} | "
            f"{s['median_seconds']:.2f} |"
        )
    lines.append("\n\\* over the converged trials (within 5 deg and 0.25 m); angles in deg.")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scenario", default="paper", choices=SCENARIOS)
    ap.add_argument("--all", action="store_true", help="every scenario (the README's table)")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--methods", nargs="+", default=None, choices=METHODS)
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        help="scenario option key=value (repeatable), e.g. --set n_frames=4",
    )
    ap.add_argument(
        "--config",
        dest="settings",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="a calibration setting, as icpnp calibrate's --set (repeatable), e.g. --config "
        "objective.estimate_mask_dilation=false",
    )
    ap.add_argument("--workers", type=int, default=max(mp.cpu_count(), 1))
    ap.add_argument("--out", type=Path, default=Path("bench_out/table2.json"))
    a = ap.parse_args()
    scenarios = SCENARIOS if a.all else (a.scenario,)
    overrides = {k: json.loads(v) for k, v in (o.split("=", 1) for o in a.overrides)}
    settings = parse_sets(a.settings)
    override(CalibrationConfig(), settings)  # a wrong setting fails here, not in every worker
    jobs = []
    for sc in scenarios:
        methods = a.methods or (
            list(METHODS)
            if sc == "paper"
            else ["default", "default-raw", "closest", "closest-affine", "keypoints"]
        )
        jobs += [(sc, a.first_seed + k, methods, overrides, settings) for k in range(a.trials)]
    t0 = time.perf_counter()
    with mp.Pool(a.workers) as pool:
        rows = [r for rs in pool.imap_unordered(run_trial, jobs) for r in rs]
    rows.sort(key=lambda r: (r["scenario"], r["method"], r["seed"]))
    if overrides or settings:
        for r in rows:
            r["scenario"] += " " + " ".join(
                f"{k}={v}" for k, v in {**overrides, **settings}.items()
            )
    summary = summarize(rows)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"summary": summary, "trials": rows}, indent=1))
    print(markdown(summary))
    print(f"\n{len(jobs)} scenes in {time.perf_counter() - t0:.0f} s; trials in {a.out}")


if __name__ == "__main__":
    main()
