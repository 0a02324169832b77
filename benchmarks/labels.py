"""The paper's Figure 4 on the simulator: how calibration error mislabels 3D object points.

For every seed a scene is simulated (the 'paper' scenario by default: a Jackal-sized robot
3-4 m ahead in two frames, an OS1-32-like lidar, a 640x480 camera, segmentation-like mask noise).
Its lidar points are labelled from the masks through several extrinsics:

- ``init``: the scenario's initial guess (paper: 45 deg off in roll, pitch and yaw, 0.5 m on
  each axis, random signs), i.e. the uncalibrated rig;
- each method of :data:`icpnp.calibrate.METHODS`, calibrated from the raw scans (icpnp's own
  object extraction) starting at ``init``;
- ``truth off 1 deg / 2 cm`` and ``3 deg / 5 cm``: the truth perturbed by that much per axis
  (random signs), a calibrated rig that was bumped;
- ``truth``: the exact extrinsic;

with LDLS label diffusion (:func:`icpnp.label.diffuse_labels`) and with the plain lookup of the
pixel under each point (:func:`icpnp.label.lookup_labels`).

Scored against the simulator's per-point instance labels, per scene (all frames and objects
pooled), with O the true object points of the scan (every point the lidar returned from the
target) and L the points labelled as that object:

- ``missed`` = |O - L| / |O|: object points labelled as anything else (background, unlabelled,
  another object);
- ``false``  = |L - O| / |O|: non-object points labelled as the object, per object point;
- ``mislabelled`` = missed + false (the paper: "about 50% of the object points are mislabeled"
  uncalibrated, "labeled correctly" after calibration).

A timing section labels one full 64-beam scan (the 'car' scenario: HDL-64-like lidar, ~115k
points, a KITTI-sized camera) with both labellers in the same run.

Usage::

    python benchmarks/labels.py                      # paper scenario, 10 seeds, + timing
    python benchmarks/labels.py --seeds 20 --scenario multi --out bench_out/labels_multi.json
    python benchmarks/labels.py --scenario street --scene --methods default --no-timing

Prints Markdown tables and writes every scene's numbers to JSON (bench_out/ is git-ignored).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from icpnp.calibrate import METHODS, calibrate
from icpnp.dataset.types import Dataset
from icpnp.errors import IcpnpError
from icpnp.geometry import perturb_T_cam_lidar, pose_error
from icpnp.label import Labelling, diffuse_labels, lookup_labels
from icpnp.simulate import Simulation, named_scenario, simulate

LABELLERS = {"ldls": diffuse_labels, "lookup": lookup_labels}
BUMPS = ((1.0, 0.02), (3.0, 0.05))
"""Small extrinsic errors (deg per axis, m per axis) labelled too: how sensitive labelling is."""


def score(sim: Simulation, stem: str, labelling: Labelling) -> tuple[int, int, int]:
    """(object points, missed, false) of one frame, summed over its objects."""
    truth_ids = sim.labels[stem]
    n_obj = n_missed = n_false = 0
    for k, name in enumerate(labelling.names, start=1):
        truth = truth_ids == sim.object_ids[name]
        got = labelling.labels == k
        n_obj += int(truth.sum())
        n_missed += int((truth & ~got).sum())
        n_false += int((got & ~truth).sum())
    return n_obj, n_missed, n_false


def extrinsics(
    sim: Simulation, calib: Dataset, methods: list[str], scene: bool = False
) -> dict[str, tuple[np.ndarray | None, float]]:
    """Extrinsic (None when the method failed) and seconds, by name: init, methods, truth.
    ``scene``: the scene images are there, and each method also gives ``<method> + scene``
    (the scene stage's result; the method's own row is then the objects' result it started
    from, in the same run)."""
    out: dict[str, tuple[np.ndarray | None, float]] = {"init": (sim.T_cam_lidar_init, 0.0)}
    for method in methods:
        t0 = time.perf_counter()
        try:
            res = calibrate(calib, sim.T_cam_lidar_init, method)
            T = res.T_cam_lidar
        except IcpnpError:  # the method gave no result: counted as failed
            res, T = None, None
        seconds = time.perf_counter() - t0
        if scene:
            before = (res.scene or {}).get("objects_only") if res is not None else None
            objects_T = np.asarray(before["T_cam_lidar"]) if before else T
            out[method] = (objects_T, seconds - (res.timings_s.get("scene", 0.0) if res else 0))
            out[f"{method} + scene"] = (T, seconds)
        else:
            out[method] = (T, seconds)
    # a rig that was calibrated once and then bumped: the truth off by a little, random signs
    rng = np.random.default_rng(sim.seed)
    for deg, m in BUMPS:
        signs = rng.choice([-1.0, 1.0], size=6)
        T = perturb_T_cam_lidar(sim.T_cam_lidar_true, deg * signs[:3], m * signs[3:])
        out[f"truth off {deg:g} deg / {100 * m:g} cm"] = (T, 0.0)
    out["truth"] = (sim.T_cam_lidar_true, 0.0)
    return out


def split_frames(n_calib: int, n_holdout: int) -> tuple[list[int], list[int]]:
    """Calibration frames spread over the path (first and last included), the rest held out."""
    n = n_calib + n_holdout
    calib = sorted({int(v) for v in np.rint(np.linspace(0, n - 1, n_calib))})
    return calib, [k for k in range(n) if k not in calib]


def run_scene(args: tuple[str, int, list[str], int, bool]) -> list[dict[str, Any]]:
    """Every extrinsic x labeller on one simulated scene."""
    scenario, seed, methods, n_holdout, scene = args
    n_calib = named_scenario(scenario).n_frames
    sim = simulate(named_scenario(scenario, images=scene, n_frames=n_calib + n_holdout), seed=seed)
    calib_idx, held_idx = split_frames(n_calib, n_holdout)
    frames = sim.dataset.frames
    calib = dataclasses.replace(sim.dataset, frames=[frames[k] for k in calib_idx])
    parts = {"calib": [frames[k] for k in calib_idx], "held": [frames[k] for k in held_idx]}
    rows = []
    for name, (T, seconds) in extrinsics(sim, calib, methods, scene).items():
        row: dict[str, Any] = {"scenario": scenario, "seed": seed, "extrinsic": name}
        row["calibration_seconds"] = seconds
        if T is None:
            rows.append(row | {"failed": True})
            continue
        e = pose_error(T, sim.T_cam_lidar_true)
        row |= {"failed": False, "rotation_deg": e.rotation_deg, "translation_m": e.translation_m}
        for part, part_frames in parts.items():
            for lname, labeller in LABELLERS.items():
                n = np.zeros(3, int)
                for f in part_frames:
                    lab = labeller(f.cloud.points, sim.dataset.camera, T, f.masks)
                    n += score(sim, f.stem, lab)
                row[f"{part}/{lname}"] = {
                    "object_points": int(n[0]),
                    "missed": n[1] / max(n[0], 1),
                    "false": n[2] / max(n[0], 1),
                }
        rows.append(row)
    return rows


def summarize(rows: list[dict[str, Any]], part: str) -> list[dict[str, Any]]:
    """Per extrinsic: mean fractions over the scenes' calibration (``calib``) or held-out
    (``held``) frames."""
    out = []
    for name in dict.fromkeys(r["extrinsic"] for r in rows):
        rs = [r for r in rows if r["extrinsic"] == name]
        ok = [r for r in rs if not r["failed"]]
        s: dict[str, Any] = {"extrinsic": name, "scenes": len(rs), "failed": len(rs) - len(ok)}
        if ok:
            s["median_rotation_deg"] = float(np.median([r["rotation_deg"] for r in ok]))
            s["median_translation_m"] = float(np.median([r["translation_m"] for r in ok]))
            for lname in LABELLERS:
                missed = np.array([r[f"{part}/{lname}"]["missed"] for r in ok])
                false = np.array([r[f"{part}/{lname}"]["false"] for r in ok])
                s[lname] = {
                    "missed": float(missed.mean()),
                    "false": float(false.mean()),
                    "mislabelled": float((missed + false).mean()),
                    "max_mislabelled": float((missed + false).max()),
                }
        out.append(s)
    return out


def markdown(summary: list[dict[str, Any]]) -> str:
    head = (
        "| extrinsic | median rot / trans err | LDLS missed | LDLS false | LDLS mislabelled | "
        "lookup missed | lookup false | lookup mislabelled |"
    )
    lines = [head, "|" + "---|" * 8]
    for s in summary:
        if "ldls" not in s:
            lines.append(f"| {s['extrinsic']} | failed in all {s['scenes']} scenes |" + " |" * 6)
            continue
        err = f"{s['median_rotation_deg']:.2f} deg / {100 * s['median_translation_m']:.1f} cm"
        if s["failed"]:
            err += f" ({s['failed']} failed)"
        cells = [
            f"{100 * s[lab][key]:.1f}%"
            for lab in LABELLERS
            for key in ("missed", "false", "mislabelled")
        ]
        lines.append(f"| {s['extrinsic']} | {err} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def timing(repeats: int = 5) -> dict[str, Any]:
    """Both labellers on one full 64-beam scan: median wall and CPU seconds, LDLS stages."""
    sim = simulate(named_scenario("car", images=False), seed=0)
    f = sim.dataset.frames[0]
    out: dict[str, Any] = {"points": len(f.cloud), "camera": repr(sim.dataset.camera)}
    for lname, labeller in LABELLERS.items():
        wall, cpu, stages = [], [], []
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            lab = labeller(f.cloud.points, sim.dataset.camera, sim.T_cam_lidar_true, f.masks)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
            stages.append(lab.timings_s)
        out[lname] = {
            "in_view": int(lab.in_view.sum()),
            "iterations": lab.iterations,
            "wall_s": float(np.median(wall)),
            "cpu_s": float(np.median(cpu)),
            "stages_s": {k: float(np.median([s[k] for s in stages])) for k in stages[0]},
        }
    return out


def timing_markdown(t: dict[str, Any]) -> str:
    lines = [
        f"one scan of {t['points']:,} points ({t['ldls']['in_view']:,} in the camera's view)",
        "",
        "| labeller | wall (median) | CPU (median) | stages (wall) |",
        "|---|---|---|---|",
    ]
    for lname in LABELLERS:
        r = t[lname]
        stages = ", ".join(f"{k} {1000 * v:.0f}" for k, v in r["stages_s"].items() if k != "total")
        extra = f" ({r['iterations']} products)" if lname == "ldls" else ""
        lines.append(
            f"| {lname}{extra} | {1000 * r['wall_s']:.0f} ms | {1000 * r['cpu_s']:.0f} ms | "
            f"{stages or '-'} ms |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--methods", nargs="*", default=list(METHODS))
    ap.add_argument("--holdout", type=int, default=2, help="extra frames not calibrated on")
    ap.add_argument(
        "--scene",
        action="store_true",
        help="render the images and add each method's scene-stage result (<method> + scene)",
    )
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("bench_out/labels.json"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    jobs = [
        (args.scenario, seed, args.methods, args.holdout, args.scene) for seed in range(args.seeds)
    ]
    if args.jobs > 1:
        with mp.Pool(args.jobs) as pool:
            rows = [r for rs in pool.map(run_scene, jobs) for r in rs]
    else:
        rows = [r for job in jobs for r in run_scene(job)]
    summary = {part: summarize(rows, part) for part in ("calib", "held")}
    print(f"scenario {args.scenario}, {args.seeds} scenes\n")
    print("frames the calibration used:\n")
    print(markdown(summary["calib"]))
    if args.holdout:
        print(f"\n{args.holdout} held-out frames per scene (same rig, other target positions):\n")
        print(markdown(summary["held"]))
    doc: dict[str, Any] = {"scenario": args.scenario, "summary": summary, "scenes": rows}
    if not args.no_timing:
        doc["timing"] = timing()
        print("\n" + timing_markdown(doc["timing"]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"\n{time.perf_counter() - t0:.0f} s; scenes in {args.out}")


if __name__ == "__main__":
    main()
