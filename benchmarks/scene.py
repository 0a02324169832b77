"""The scene stage (issue #13) on the simulator: objects only against objects + scene, same trials.

Every trial simulates a scene (seed = trial number), solves the objects from the scenario's
initial guess on the simulator's true object points (Table 2's ``default``), then runs the scene
stage from that result as ``icpnp calibrate`` runs it (:func:`icpnp.calibrate.scene_stage`:
the joint solve, then the joint covariance and every check again). Both results come from the
same run, so "off" and "on" are the same trials by construction. Cases (``--cases``):

- ``street``: the paper's setup (a Jackal 3-4 m ahead in 2 frames, OS1-32, 640x480 camera, 45
  deg / 0.5 m initial error per axis) in a street: 8 trees, 6 poles, 4 buildings, 3 parked cars,
  lane markings and the sun's shadows (:data:`icpnp.simulate.SCENARIOS` 'street');
- ``spread8``: the same street, 8 frames at 2-6 m;
- ``car16``: a car 10-25 m ahead over 6 frames, seen by a 16-beam lidar (VLP-16) and a
  KITTI-sized camera, in the same street;
- ``bare``: the paper's setup with no structure at all (no trees, no person): the stage must
  change nothing (within 0.02 deg / 2 mm of the objects' result);
- ``texture``: the 'street' trials with every image replaced by diagonal stripes over the
  whole frame plus the targets' own pixels: image edges that are no depth edge; the stage
  must not move the result.

The images are rendered with each of the simulator's texture models (``--textures``: sines,
noise, flat); the stage was developed on 'noise', so 'sines' and 'flat' are renderers it was
not tuned on. "Converged" is within 5 deg and 0.25 m of the truth (Table 2's rule). Times: the
object solve (with its covariance and checks) and the scene stage (with its own) of each
trial, measured in the same process, one after the other (their ratio is what the issue
bounds: <= 50%). The stage is timed twice: as it runs after an extraction, which has found
each scan's geometry and ground already (the result reported), and as it runs when the object
points are given and it finds them itself. Timings want ``--jobs 1`` on a quiet machine (the
stage's per-frame work uses ``scene.threads``, all the CPUs by default).

Usage::

    python benchmarks/scene.py --cases street spread8 car16 --seeds 20 --jobs 2   # README
    python benchmarks/scene.py --cases bare texture --textures noise --seeds 20 --jobs 2 \
        --out bench_out/scene_guards.json                                       # README
    python benchmarks/scene.py --cases street --seeds 50 --textures noise
    python benchmarks/scene.py --picture docs/scene_edges.png                  # README
    PYTHONPATH=/tmp/base/src python benchmarks/scene.py ...   # the same on another checkout
    python benchmarks/scene.py --scene-alone --cases spread8 car16 --textures noise  # README
    python benchmarks/scene.py --cases spread8 car16 --textures noise --jobs 2 \
        --set scene.max_gap_px=100 --out bench_out/scene_allgaps.json            # ablation

Prints Markdown tables and writes every trial to JSON (bench_out/ is git-ignored).
"""

from __future__ import annotations

import argparse
import copy
import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from icpnp.calibrate import solve
from icpnp.cli._common import parse_sets
from icpnp.config import CalibrationConfig, override
from icpnp.dataset.types import Frame
from icpnp.errors import IcpnpError
from icpnp.geometry import pose_error
from icpnp.objects.segment import remove_ground
from icpnp.silhouette import ScanGeometry
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import texture_only, truth_observations

try:
    from icpnp.calibrate import scene_stage
except ImportError:  # a checkout from before it was public (PYTHONPATH=<old>/src: the baseline)
    from types import SimpleNamespace

    from icpnp.calibrate import _scene_stage  # type: ignore[attr-defined]

    def scene_stage(  # type: ignore[misc]
        dataset: Any,
        observations: Any,
        result: Any,
        method: str,
        cfg: Any,
        mounting: Any = None,
        geometries: Any = None,
    ) -> Any:
        seg = {
            k: SimpleNamespace(geometry=g, ground=SimpleNamespace(mask=m))
            for k, (g, m) in (geometries or {}).items()
        }
        extraction = SimpleNamespace(segmentation=seg) if geometries else None
        return _scene_stage(dataset, observations, extraction, result, method, cfg, mounting)


CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "street": ("street", {}),
    "spread8": ("street", {"n_frames": 8, "path": "spread", "depth_range_m": (2.0, 6.0)}),
    "car16": (
        "street",
        {
            "object": "car",
            "n_frames": 6,
            "path": "spread",
            "depth_range_m": (10.0, 25.0),
            "lidar": "vlp-16",
            "camera": "kitti",
            "lidar_height_m": 1.73,
            "camera_offset_m": (0.27, -0.06, -0.08),
            "camera_rpy_deg": (0.0, 0.5, 0.0),
            "person_behind": False,
        },
    ),
    "bare": ("paper", {"n_trees": 0, "person_behind": False}),
    "texture": ("street", {}),
}
TEXTURES = ("noise", "sines", "flat")
CONVERGED_DEG, CONVERGED_M = 5.0, 0.25
TARGETS = {
    "street": (0.5, 0.03),
    "spread8": (0.05, 0.005),
    "car16": (0.2, 0.02),
}
"""The issue's median targets (deg, m) of the scene result."""


def run_trial(args: tuple[str, str, int, dict[str, Any]]) -> dict[str, Any]:
    case, texture, seed, settings = args
    name, overrides = CASES[case]
    s = simulate(named_scenario(name, texture=texture, **overrides), seed=seed)
    ds = texture_only(s.dataset) if case == "texture" else s.dataset
    cfg = override(CalibrationConfig(), settings)
    row: dict[str, Any] = {"case": case, "texture": texture, "seed": seed}
    try:
        obs = truth_observations(s)
    except IcpnpError as exc:  # the scene hides a target in a frame: no trial
        return row | {"skipped": str(exc)}
    t0 = time.perf_counter()
    try:
        res = solve(obs, ds.camera, s.T_cam_lidar_init, config=cfg)
    except IcpnpError as exc:
        return row | {"error": str(exc)}
    T_off = res.T_cam_lidar.copy()
    t1 = time.perf_counter()
    # the stage as it runs after an extraction, which has found each scan's geometry and
    # ground already (not timed here: extraction's work) ...
    geometries = {f.stem: scan_geometry(f, cfg) for f in ds.frames}
    t2 = time.perf_counter()
    judged = scene_stage(ds, obs, copy.deepcopy(res), "default", cfg, None, geometries)
    t3 = time.perf_counter()
    # ... and with the object points given, when the stage finds them itself (timed only)
    scene_stage(ds, obs, res, "default", cfg, None, None)
    t4 = time.perf_counter()
    out = judged.scene or {}
    for key, T in (("off", T_off), ("on", judged.T_cam_lidar)):
        e = pose_error(T, s.T_cam_lidar_true)
        row[key] = {
            "rotation_deg": e.rotation_deg,
            "translation_m": e.translation_m,
            "rpy_deg": list(map(float, e.rpy_deg)),
        }
    moved = pose_error(judged.T_cam_lidar, T_off)
    row |= {
        "status": out.get("status"),
        "edges": out.get("edges"),
        "support_before": out.get("support_before"),
        "support_after": out.get("support_after"),
        "chance": out.get("chance"),
        "moved_deg": moved.rotation_deg,
        "moved_m": moved.translation_m,
        "objects_s": t1 - t0,
        "scene_s": t3 - t2,
        "scene_given_s": t4 - t3,
        "geometry_s": t2 - t1,
        "verdict_off": res.verdict,
    }
    return row


def scan_geometry(frame: Frame, cfg: CalibrationConfig) -> tuple[ScanGeometry, np.ndarray]:
    """A scan's geometry and ground mask as the extraction finds them
    (:func:`icpnp.objects.extract.segment_frame`)."""
    pts = frame.cloud.points
    r = np.linalg.norm(pts, axis=1)
    ex = cfg.extraction
    in_range = (r >= ex.min_range_m) & (r <= ex.max_range_m)
    ground = remove_ground(pts, ex, np.random.default_rng(0), candidates=in_range)
    return ScanGeometry.from_cloud(frame.cloud), ground.mask


def _stats(rows: list[dict[str, Any]], key: str) -> dict[str, float]:
    r = np.array([x[key]["rotation_deg"] for x in rows])
    t = np.array([x[key]["translation_m"] for x in rows])
    conv = (r <= CONVERGED_DEG) & (t <= CONVERGED_M)
    return {
        "converged": float(conv.mean()),
        "median_deg": float(np.median(r)),
        "median_cm": float(100 * np.median(t)),
        "mean_deg": float(r[conv].mean()) if conv.any() else float("inf"),
        "mean_cm": float(100 * t[conv].mean()) if conv.any() else float("inf"),
        "max_deg": float(r.max()),
        "max_cm": float(100 * t.max()),
        "within_1deg_5cm": float(((r <= 1.0) & (t <= 0.05)).mean()),
    }


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    keys = sorted(
        {(r["case"], r["texture"]) for r in rows}, key=lambda k: (list(CASES).index(k[0]), k[1])
    )
    for key in keys:
        case, texture = key
        rs = [r for r in rows if r["case"] == case and r["texture"] == texture and "off" in r]
        if not rs:
            continue
        statuses = {s: sum(r["status"] == s for r in rs) for s in sorted({r["status"] for r in rs})}
        ratio = np.array([r["scene_s"] / r["objects_s"] for r in rs])
        ratio_given = np.array([r["scene_given_s"] / r["objects_s"] for r in rs])
        out.append(
            {
                "case": case,
                "texture": texture,
                "trials": len(rs),
                "failed": sum("error" in r for r in rows if (r["case"], r["texture"]) == key),
                "skipped": sum("skipped" in r for r in rows if (r["case"], r["texture"]) == key),
                "off": _stats(rs, "off"),
                "on": _stats(rs, "on"),
                "status": statuses,
                "max_moved_deg": float(max(r["moved_deg"] for r in rs)),
                "max_moved_mm": float(1000 * max(r["moved_m"] for r in rs)),
                "objects_s_median": float(np.median([r["objects_s"] for r in rs])),
                "scene_s_median": float(np.median([r["scene_s"] for r in rs])),
                "scene_over_objects_median": float(np.median(ratio)),
                "scene_given_s_median": float(np.median([r["scene_given_s"] for r in rs])),
                "scene_given_over_objects_median": float(np.median(ratio_given)),
            }
        )
    return out


def markdown(summary: list[dict[str, Any]]) -> str:
    lines = [
        "| case | texture | trials | scene | converged | median | mean (converged) | max "
        "| within 1° / 5 cm | scene stage did | moved at most |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        did = ", ".join(f"{k} {v}" for k, v in s["status"].items())
        for key in ("off", "on"):
            st = s[key]
            lines.append(
                f"| {s['case']} | {s['texture']} | {s['trials']}"
                + (f" ({s['skipped']} skipped)" if s["skipped"] else "")
                + (f" ({s['failed']} failed)" if s["failed"] else "")
                + f" | {key} | "
                f"{100 * st['converged']:.0f}% "
                f"| {st['median_deg']:.2f}° / {st['median_cm']:.2f} cm "
                f"| {st['mean_deg']:.2f}° / {st['mean_cm']:.2f} cm "
                f"| {st['max_deg']:.2f}° / {st['max_cm']:.1f} cm "
                f"| {100 * st['within_1deg_5cm']:.0f}% | "
                + (f"{did} |" if key == "on" else " |")
                + (
                    f" {s['max_moved_deg']:.3f}° / {s['max_moved_mm']:.1f} mm |"
                    if key == "on"
                    else " |"
                )
            )
    lines += [
        "",
        "| case | texture | object solve (median) | scene stage after an extraction "
        "| stage / solve | scene stage, object points given | stage / solve |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['case']} | {s['texture']} | {s['objects_s_median']:.3f} s "
            f"| {s['scene_s_median']:.3f} s | {100 * s['scene_over_objects_median']:.0f}% "
            f"| {s['scene_given_s_median']:.3f} s "
            f"| {100 * s['scene_given_over_objects_median']:.0f}% |"
        )
    return "\n".join(lines)


def picture(out: Path, seed: int = 3) -> None:
    """The README's picture: ``icpnp calibrate`` on the 'street' scenario (noise texture), the
    report's scene pictures of its first frame, objects only above, with the scene below."""
    import cv2

    from icpnp.calibrate import calibrate
    from icpnp.report.scene import scene_pictures

    s = simulate(named_scenario("street", texture="noise"), seed=seed)
    res = calibrate(s.dataset, s.T_cam_lidar_init)
    sp = scene_pictures(s.dataset, s.dataset.frames[0], res)
    if sp is None:
        raise SystemExit(f"the scene stage did not run ({res.scene.get('status')})")
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.vstack([sp.before, sp.after]))
    e0 = pose_error(np.asarray(res.scene["objects_only"]["T_cam_lidar"]), s.T_cam_lidar_true)
    e1 = pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
    print(
        f"{out}: objects only {e0.rotation_deg:.2f} deg / {100 * e0.translation_m:.1f} cm, "
        f"with the scene {e1.rotation_deg:.2f} deg / {100 * e1.translation_m:.1f} cm "
        f"({res.verdict})"
    )


def scene_alone_trial(args: tuple[str, str, int, dict[str, Any]]) -> dict[str, Any]:
    """Where the scene rows' own minimum lies: the scene rows alone (no object rows, no gate),
    solved from the true extrinsic (:func:`icpnp.scene.refine.scene_alone`)."""
    from icpnp.scene.refine import scene_alone

    case, texture, seed, settings = args
    name, overrides = CASES[case]
    s = simulate(named_scenario(name, texture=texture, **overrides), seed=seed)
    cfg = override(CalibrationConfig(), settings)
    row: dict[str, Any] = {"case": case, "texture": texture, "seed": seed}
    try:
        obs = truth_observations(s)
    except IcpnpError as exc:
        return row | {"skipped": str(exc)}
    T = scene_alone(s.dataset, obs, s.T_cam_lidar_true, cfg)
    e = pose_error(T, s.T_cam_lidar_true)
    return row | {
        "rotation_deg": e.rotation_deg,
        "translation_m": e.translation_m,
        "rpy_deg": list(map(float, e.rpy_deg)),
        "xyz_m": list(map(float, e.translation_xyz_m)),
    }


def print_scene_alone(rows: list[dict[str, Any]]) -> None:
    print(
        "| case | texture | trials | scene rows alone, from the truth: median | "
        "median abs roll / pitch / yaw | median abs x / y / z (lidar axes) |"
    )
    print("|---|---|---|---|---|---|")
    keys = dict.fromkeys((r["case"], r["texture"]) for r in rows)
    for case, texture in keys:
        rs = [r for r in rows if (r["case"], r["texture"]) == (case, texture) and "rpy_deg" in r]
        if not rs:
            continue
        rpy = np.median(np.abs([r["rpy_deg"] for r in rs]), axis=0)
        xyz = 100 * np.median(np.abs([r["xyz_m"] for r in rs]), axis=0)
        print(
            f"| {case} | {texture} | {len(rs)} "
            f"| {np.median([r['rotation_deg'] for r in rs]):.3f}° / "
            f"{100 * np.median([r['translation_m'] for r in rs]):.2f} cm "
            f"| {rpy[0]:.3f}° / {rpy[1]:.3f}° / {rpy[2]:.3f}° "
            f"| {xyz[0]:.2f} / {xyz[1]:.2f} / {xyz[2]:.2f} cm |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--textures", nargs="*", default=list(TEXTURES), choices=list(TEXTURES))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=1, help="processes (timings want 1)")
    ap.add_argument("--out", type=Path, default=Path("bench_out/scene.json"))
    ap.add_argument("--picture", type=Path, help="only write the README's picture here")
    ap.add_argument(
        "--scene-alone",
        action="store_true",
        help="only solve the scene rows alone from the truth (where their own minimum lies)",
    )
    ap.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a configuration value for every trial, e.g. scene.max_gap_px=100 (ablations)",
    )
    args = ap.parse_args()
    if args.picture:
        picture(args.picture)
        return
    t0 = time.perf_counter()
    settings = parse_sets(args.sets)
    jobs = [
        (c, t, s, settings) for c in args.cases for t in args.textures for s in range(args.seeds)
    ]
    trial = scene_alone_trial if args.scene_alone else run_trial
    if args.jobs > 1:
        with mp.Pool(args.jobs) as pool:
            rows = pool.map(trial, jobs)
    else:
        rows = [trial(j) for j in jobs]
    if args.scene_alone:
        print_scene_alone(rows)
        return
    summary = summarize(rows)
    print(markdown(summary))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"summary": summary, "trials": rows}, indent=1))
    print(f"\n{time.perf_counter() - t0:.0f} s; trials in {args.out}")


if __name__ == "__main__":
    main()
