"""Convergence basin of every method: success rate and errors against the initial error.

For each initial error level (degrees on each of roll, pitch and yaw with random signs, and
0.5 m x level / 45 on each axis, so that 45 deg is the paper's 45 deg / 0.5 m), the same random
scenes as ``benchmarks/table2.py`` (one per seed) are calibrated by every method from that guess.
"Converged" means within 5 deg and 0.25 m of the truth; "false conv." counts the trials whose
solver reported convergence without being within those bounds; "wrong, passed" the trials not
within them whose result still passed its quality check (``quality_ok``: a silent wrong
result); "gave up" counts methods that stopped before their iteration limit (e.g. the keypoint
method finding no matches). Medians are over all trials.

Usage::

    python benchmarks/basin.py                                   # spread, 20 trials, ~5 min
    python benchmarks/basin.py --scenario paper --levels 5 10 20 45 --trials 20
    python benchmarks/basin.py --methods keypoints --set n_frames=4
    python benchmarks/basin.py --keypoint-targets --levels 5 20 --trials 10

``--keypoint-targets`` compares what the keypoint method matches the footprint with: the mask
(``keypoints/mask``, the method's), the camera image inside the mask (``keypoints/image``) and
the image against a depth-shaded footprint (``keypoints/image+depth``); these rows come from
:func:`icpnp.methods.keypoints.solve_keypoints` alone (no quality check: "wrong, passed" stays 0).

Prints a Markdown table and writes every trial's numbers to JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from icpnp.config import KeypointConfig
from icpnp.geometry import pose_error
from icpnp.methods.keypoints import solve_keypoints
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import truth_observations

sys.path.insert(0, str(Path(__file__).resolve().parent))
from table2 import CONVERGED_DEG, CONVERGED_M, SCENARIOS, run_trial
from table2 import METHODS as TABLE2_METHODS

DEFAULT_METHODS = ("default", "closest", "closest-affine", "keypoints")
PAPER_DEG, PAPER_M = 45.0, 0.5


def jobs_for(
    scenario: str, levels: list[float], seeds: list[int], methods: list[str], base: dict[str, Any]
) -> list[tuple[str, int, list[str], dict[str, Any]]]:
    """One table2 trial per (level, seed), the level set through the scenario's initial error."""
    out = []
    for d in levels:
        init = {"init_rot_deg": d, "init_trans_m": PAPER_M * d / PAPER_DEG}
        out += [(scenario, seed, methods, base | init) for seed in seeds]
    return out


TARGETS = {
    "keypoints/mask": (False, KeypointConfig()),
    "keypoints/image": (True, KeypointConfig()),
    "keypoints/image+depth": (True, KeypointConfig(shading="depth")),
}


def target_trial(args: tuple[str, int, list[str], dict[str, Any]]) -> list[dict[str, Any]]:
    """The keypoint method on one scene, matching with the masks and with the images."""
    scenario, seed, _, overrides = args
    s = simulate(named_scenario(scenario, images=True, **overrides), seed=seed)
    obs = truth_observations(s)
    images = {f"{f.stem}/{name}": f.image for f in s.dataset.frames for name in f.masks}
    rows = []
    for method, (use_images, cfg) in TARGETS.items():
        t0 = time.perf_counter()
        row: dict[str, Any] = {"scenario": scenario, "seed": seed, "method": method}
        trace = solve_keypoints(
            obs, s.dataset.camera, s.T_cam_lidar_init, cfg, images if use_images else None
        )
        e = pose_error(trace.T_cam_lidar, s.T_cam_lidar_true)
        rot, trans, solver_ok = e.rotation_deg, e.translation_m, trace.converged
        if trace.gave_up:
            row["error"] = trace.message
        ok = rot < CONVERGED_DEG and trans < CONVERGED_M
        rows.append(
            row
            | {"rotation_deg": rot, "translation_m": trans, "converged": bool(ok)}
            | {"solver_converged": solver_ok, "quality_ok": False}
            | {"seconds": time.perf_counter() - t0}
        )
    return rows


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (level, method): success rate, false convergences, wrong results that passed the
    quality check, give-ups, median errors, time."""
    out = []
    for level, method in dict.fromkeys((r["level_deg"], r["method"]) for r in rows):
        rs = [r for r in rows if r["level_deg"] == level and r["method"] == method]
        out.append(
            {
                "level_deg": level,
                "method": method,
                "trials": len(rs),
                "converged": float(np.mean([r["converged"] for r in rs])),
                "false_converged": int(
                    sum(r["solver_converged"] and not r["converged"] for r in rs)
                ),
                "wrong_passed": int(sum(r["quality_ok"] and not r["converged"] for r in rs)),
                "gave_up": int(sum("error" in r for r in rs)),
                "median_rot_deg": float(np.median([r["rotation_deg"] for r in rs])),
                "median_trans_m": float(np.median([r["translation_m"] for r in rs])),
                "median_seconds": float(np.median([r["seconds"] for r in rs])),
            }
        )
    return out


def markdown(summary: list[dict[str, Any]], scenario: str) -> str:
    lines = [
        f"| {scenario}: initial error | method | converged | false conv. | wrong, passed | "
        "gave up | median rot | median trans | median s |",
        "|" + "---|" * 9,
    ]
    for s in summary:
        trans = 100 * s["median_trans_m"]
        lines.append(
            f"| {s['level_deg']:g} deg / {100 * PAPER_M * s['level_deg'] / PAPER_DEG:.0f} cm "
            f"| {s['method']} | {100 * s['converged']:.0f}% | {s['false_converged']} | "
            f"{s['wrong_passed']} | {s['gave_up']} | {s['median_rot_deg']:.2f} deg | "
            f"{trans:.1f} cm | {s['median_seconds']:.1f} |"
        )
    lines.append(
        "\nInitial error per axis (roll, pitch, yaw; x, y, z) with random signs; converged: "
        "within 5 deg and 25 cm."
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scenario", default="spread", choices=SCENARIOS)
    ap.add_argument("--levels", type=float, nargs="+", default=[5.0, 10.0, 20.0, 45.0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=TABLE2_METHODS)
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        help="scenario option key=value (repeatable), e.g. --set n_frames=4",
    )
    ap.add_argument(
        "--keypoint-targets",
        action="store_true",
        help="compare the keypoint method's matching with masks and with images",
    )
    ap.add_argument("--workers", type=int, default=max(mp.cpu_count(), 1))
    ap.add_argument("--out", type=Path, default=Path("bench_out/basin.json"))
    a = ap.parse_args()
    base = {k: json.loads(v) for k, v in (o.split("=", 1) for o in a.overrides)}
    seeds = [a.first_seed + k for k in range(a.trials)]
    jobs = jobs_for(a.scenario, a.levels, seeds, a.methods, base)
    t0 = time.perf_counter()
    methods = list(TARGETS) if a.keypoint_targets else a.methods
    with mp.Pool(a.workers) as pool:
        results = pool.map(target_trial if a.keypoint_targets else run_trial, jobs)
    rows = []
    for job, rs in zip(jobs, results, strict=True):
        for r in rs:
            rows.append(r | {"level_deg": job[3]["init_rot_deg"]})
    rows.sort(key=lambda r: (r["level_deg"], methods.index(r["method"]), r["seed"]))
    summary = summarize(rows)
    name = a.scenario + "".join(f" {k}={v}" for k, v in base.items())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"scenario": name, "summary": summary, "trials": rows}, indent=1))
    print(markdown(summary, name))
    print(f"\n{len(jobs)} scenes in {time.perf_counter() - t0:.0f} s; trials in {a.out}")


if __name__ == "__main__":
    main()
