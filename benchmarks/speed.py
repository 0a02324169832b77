"""How long a calibration takes, stage by stage, against a baseline measured in the same run.

The machine is shared (its load drifts by 2-3x within minutes), so absolute times mean little:
every number here comes with the same measurement of a baseline checkout run alternately in the
same run (``--baseline SRC``: the ``src`` folder of another checkout, e.g. one made with
``git worktree add --detach /tmp/speed-base <commit>``), and ratios are what to read.

Sections:

1. **Targets**: wall time in-process of ``icpnp.calibrate`` from raw scans, verdict and
   uncertainty included (the dataset is simulated once and handed to each run as a pickle;
   simulating is not timed): the paper scenario (2 frames), 8 frames at 2-6 m, and 8 KITTI-like
   scans (the ``car`` scenario: HDL-64E, ~115k points per scan). Per case: median wall over
   ``--repeats`` runs in a fresh process each, time per stage, the bootstrap's share, peak
   memory (the process's maximum resident set, and the peak of Python allocations by
   tracemalloc in one extra run) and the result's error against the truth.
2. **Iteration vs floor**: for about 200, 2,000 and 20,000 object points, the time of one
   solver iteration that takes its step (residuals, Jacobian, normal equations, step) of the
   fine stage's problem (and of the coarse stage's, with coverage) divided by the floor: one
   projection of the problem's residual points and one look-up of each in its mask's table
   (``MaskField.signed_distance``, one call per mask), best of repeated runs in one process.
3. **Scaling**: the solve (from the truth; covariance and bootstrap included) with 1x / 4x / 16x
   the frames (the 8-frame scene's observations repeated) and 1x / 4x / 16x the object points
   (a close car's points thinned 16x, 4x and not at all, every point carried).

The target cases have no camera images unless ``--images`` (then the scene stage runs, as
``icpnp calibrate`` runs it by default when there are images; its time is the ``scene`` stage).

Usage::

    python benchmarks/speed.py --baseline /tmp/speed-base/src [--repeats 3] [--skip-scaling]
    python benchmarks/speed.py --images --skip-iterations --skip-scaling
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

CASES: dict[str, tuple[str, dict[str, Any], float]] = {
    "paper scenario from raw scans": ("paper", {}, 0.3),
    "8 frames from raw scans": ("spread", {}, 1.0),
    "8 KITTI-like scans (120k points)": ("car", {"n_frames": 8}, 2.5),
}
"""Case: (scenario, overrides, target wall seconds)."""
SEED = 1


def _simulate(scenario: str, overrides: dict[str, Any], images: bool = False) -> Any:
    from icpnp.simulate import named_scenario, simulate

    return simulate(named_scenario(scenario, images=images, **overrides), seed=SEED)


# ---------------------------------------------------------------- 1. targets (child process)
def child_calibrate(path: Path, repeats: int) -> dict[str, Any]:
    """Run ``calibrate`` on a pickled (dataset, T_init, T_true) ``repeats`` times, then once more
    under tracemalloc; wall times, stages, memory and the error."""
    import logging

    from icpnp.calibrate import calibrate
    from icpnp.geometry import pose_error

    logging.basicConfig(level=logging.ERROR)
    dataset, T_init, T_true = pickle.loads(path.read_bytes())
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = calibrate(dataset, T_init)
        runs.append({"wall": time.perf_counter() - t0, **r.timings_s})
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracemalloc.start()
    calibrate(dataset, T_init)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    e = pose_error(r.T_cam_lidar, T_true)
    return {
        "runs": runs,
        "rss_mb": rss_mb,
        "python_peak_mb": peak / 2**20,
        "verdict": r.verdict,
        "error": [e.rotation_deg, 100 * e.translation_m],
        "observations": len(r.observations),
        "object_points": sum(o.n_points for o in r.observations),
    }


def _run_child(src: Path | None, args: list[str]) -> dict[str, Any]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    out = subprocess.run(
        [sys.executable, __file__, *args], env=env, capture_output=True, text=True, check=True
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def _median_stages(runs: list[dict[str, float]]) -> dict[str, float]:
    keys = dict.fromkeys(k for r in runs for k in r)
    return {k: statistics.median(r.get(k, 0.0) for r in runs) for k in keys}


def targets(
    baseline: Path | None, repeats: int, tmp: Path, images: bool = False
) -> list[dict[str, Any]]:
    rows = []
    for name, (scenario, kw, target) in CASES.items():
        s = _simulate(scenario, kw, images)
        path = tmp / f"{scenario}.pkl"
        path.write_bytes(pickle.dumps((s.dataset, s.T_cam_lidar_init, s.T_cam_lidar_true)))
        args = ["--child-calibrate", str(path), "--repeats", "1"]
        new: list[dict[str, Any]] = []
        old: list[dict[str, Any]] = []
        for _ in range(repeats):  # alternate, so that both see the same load
            new.append(_run_child(None, args))
            if baseline is not None:
                old.append(_run_child(baseline, args))
        rows.append({"case": name, "target": target, "new": new, "old": old})
    return rows


def _summary(results: list[dict[str, Any]]) -> dict[str, Any]:
    runs = [r for res in results for r in res["runs"]]
    st = _median_stages(runs)
    return {
        "wall": st["wall"],
        "stages": st,
        "rss_mb": max(r["rss_mb"] for r in results),
        "python_peak_mb": max(r["python_peak_mb"] for r in results),
        "verdict": results[-1]["verdict"],
        "error": results[-1]["error"],
        "points": results[-1]["object_points"],
        "observations": results[-1]["observations"],
    }


def print_targets(rows: list[dict[str, Any]]) -> None:
    print("## Targets (wall, in-process, median; verdict and uncertainty included)\n")
    print(
        "| case | obs / object points | baseline | now | ratio | target | met | bootstrap share "
        "| peak RSS / Python peak, MB (now; baseline) | error now (baseline) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        n = _summary(row["new"])
        o = _summary(row["old"]) if row["old"] else None
        boot = n["stages"].get("bootstrap", 0.0) / n["wall"]
        ratio = f"{o['wall'] / n['wall']:.1f}x" if o else "-"
        base = f"{o['wall']:.2f} s" if o else "-"
        mem = f"{n['rss_mb']:.0f} / {n['python_peak_mb']:.0f}"
        if o:
            mem += f"; {o['rss_mb']:.0f} / {o['python_peak_mb']:.0f}"
        err = f"{n['error'][0]:.2f} deg, {n['error'][1]:.1f} cm {n['verdict']}"
        if o:
            err += f" ({o['error'][0]:.2f} deg, {o['error'][1]:.1f} cm {o['verdict']})"
        met = "yes" if n["wall"] <= row["target"] else "no"
        print(
            f"| {row['case']} | {n['observations']} / {n['points']} | {base} | {n['wall']:.2f} s "
            f"| {ratio} | {row['target']} s | {met} | {100 * boot:.0f}% | {mem} | {err} |"
        )
    print("\nStages (median seconds; now / baseline):\n")
    order = ("extraction", "observations", "hypotheses", "solve", "quality", "refine", "bootstrap")
    if any("scene" in r for row in rows for res in row["new"] for r in res["runs"]):
        order = (*order, "scene")
    print("| case | " + " | ".join(order) + " |")
    print("|---|" + "---|" * len(order))
    for row in rows:
        n = _summary(row["new"])["stages"]
        o = _summary(row["old"])["stages"] if row["old"] else {}
        # the baseline counted the extraction inside "observations"
        if o and "extraction" not in o:
            o = {**o, "extraction": float("nan")}
        cells = [f"{n.get(k, 0.0):.3f} / {o.get(k, float('nan')):.3f}" for k in order]
        print(f"| {row['case']} | " + " | ".join(cells) + " |")


# ------------------------------------------------------------ 2. iteration vs the floor
def _residual_points(model: Any, coverage: bool) -> tuple[np.ndarray, np.ndarray]:
    """The points one evaluation of the model's problem projects, and their observations (read
    from the model's parts, which the baseline has too)."""
    parts = [
        (model.edges.points_lidar, model.edges.obs_index),
        model.misses,
        model.interior,
    ]
    if coverage:
        for i, o in enumerate(model.obs):
            p = np.concatenate([o.points_lidar, o.silhouette.points_lidar])
            parts.append((p, np.full(len(p), i)))
    return np.concatenate([p for p, _ in parts]), np.concatenate([i for _, i in parts])


def _floor_seconds(model: Any, camera: Any, T: np.ndarray, coverage: bool) -> float:
    """One projection of the problem's residual points and one look-up per mask."""
    from icpnp.geometry import transform_points

    P, index = _residual_points(model, coverage)
    order = np.argsort(index, kind="stable")
    P, index = P[order], index[order]
    bounds = np.searchsorted(index, np.arange(len(model.obs) + 1))

    def once() -> None:
        uv, _ = camera.project(transform_points(T, P))
        for i, o in enumerate(model.obs):
            a, b = bounds[i], bounds[i + 1]
            o.field.signed_distance(np.nan_to_num(uv[a:b]))

    return _best_time(once)


def _best_time(f: Any, budget_s: float = 0.5) -> float:
    """Smallest time of repeated calls (the least disturbed by the machine's other load)."""
    times = []
    t_end = time.perf_counter() + budget_s
    while len(times) < 5 or (time.perf_counter() < t_end and len(times) < 200):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def _iteration_seconds(problem: Any, T: np.ndarray, kernel: Any) -> float:
    """One solver iteration that takes its step: evaluate the residuals, their Jacobian, the
    normal equations, the damped step and the new estimate (what every LM iteration does at
    least once; a rejected trial step costs one more evaluation)."""
    from icpnp.geometry import left_perturb

    def once() -> None:
        lin = problem.linearize(T)
        w, _ = kernel.weights(lin.r)
        if hasattr(lin, "sparse_jacobian"):
            rows, J = lin.sparse_jacobian()
            w, r = w[rows], lin.r[rows]
        else:  # the baseline's dense Jacobian
            J, r = lin.J, lin.r
        H, g = J.T @ (w[:, None] * J), J.T @ (w * r)
        left_perturb(T, -np.linalg.solve(H + 1e-3 * np.diag(np.diag(H)), g))

    return _best_time(once)


ITERATION_CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "~200 points": ("paper", {"n_frames": 1}),
    "~2,000 points": ("car", {"n_frames": 1, "depth_range_m": (10.0, 10.0)}),
    "~20,000 points": ("car", {"n_frames": 8}),
}


def child_iterations(path: Path) -> dict[str, Any]:
    """Iteration vs floor of each pickled (observations, camera, T_true, T_start)."""
    from icpnp.config import CalibrationConfig
    from icpnp.methods.lm import coarse_kernel, fine_kernel
    from icpnp.residuals import SilhouetteModel

    cases = pickle.loads(path.read_bytes())
    cfg = CalibrationConfig()
    out = {}
    for name, (obs, camera, T_true, T_start) in cases.items():
        model = SilhouetteModel(obs, camera, cfg.objective)
        fine = model.problem(T_true)
        coarse = model.problem(T_start, coverage=True)
        floor_f = _floor_seconds(model, camera, T_true, False)
        floor_c = _floor_seconds(model, camera, T_start, True)
        it_f = _iteration_seconds(fine, T_true, fine_kernel(cfg.objective))
        it_c = _iteration_seconds(coarse, T_start, coarse_kernel(cfg.objective))
        out[name] = {
            "object_points": sum(len(o.points_lidar) for o in obs),
            "fine_points": len(_residual_points(model, False)[0]),
            "coarse_points": len(_residual_points(model, True)[0]),
            "floor_fine": floor_f,
            "floor_coarse": floor_c,
            "iteration_fine": it_f,
            "iteration_coarse": it_c,
        }
    return out


def iterations(baseline: Path | None, tmp: Path) -> tuple[dict[str, Any], dict[str, Any] | None]:
    from icpnp.geometry import perturb_T_cam_lidar
    from icpnp.simulate.truth import truth_observations

    cases = {}
    for name, (scenario, kw) in ITERATION_CASES.items():
        s = _simulate(scenario, kw)
        T = s.T_cam_lidar_true
        start = perturb_T_cam_lidar(T, [2.0, -2.0, 2.0], [0.05, -0.05, 0.05])
        cases[name] = (truth_observations(s), s.dataset.camera, T, start)
    path = tmp / "iterations.pkl"
    path.write_bytes(pickle.dumps(cases))
    new = _run_child(None, ["--child-iterations", str(path)])
    old = _run_child(baseline, ["--child-iterations", str(path)]) if baseline else None
    return new, old


def print_iterations(new: dict[str, Any], old: dict[str, Any] | None) -> None:
    print("\n## One LM iteration against the floor (best of repeated runs, same process)\n")
    print(
        "| object points | residual points fine / coarse | floor fine | iteration fine | "
        "x floor (baseline) | floor coarse | iteration coarse | x floor (baseline) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, n in new.items():
        o = old[name] if old else None
        xf = n["iteration_fine"] / n["floor_fine"]
        xc = n["iteration_coarse"] / n["floor_coarse"]
        bf = f" ({o['iteration_fine'] / o['floor_fine']:.1f}x)" if o else ""
        bc = f" ({o['iteration_coarse'] / o['floor_coarse']:.1f}x)" if o else ""
        print(
            f"| {n['object_points']} | {n['fine_points']} / {n['coarse_points']} "
            f"| {1e3 * n['floor_fine']:.2f} ms | {1e3 * n['iteration_fine']:.2f} ms "
            f"| {xf:.1f}x{bf} | {1e3 * n['floor_coarse']:.2f} ms "
            f"| {1e3 * n['iteration_coarse']:.2f} ms | {xc:.1f}x{bc} |"
        )


# ------------------------------------------------------------------------ 3. scaling
def _timed_solve(obs: list[Any], camera: Any, T: np.ndarray, cfg: Any) -> float:
    from icpnp.calibrate import solve
    from icpnp.quality import bootstrap_spread

    t0 = time.perf_counter()
    r = solve(obs, camera, T, start="given", config=cfg)
    bootstrap_spread(
        obs,
        camera,
        r.T_cam_lidar,
        cfg.objective,
        cfg.solver,
        r.uncertainty,
        cfg.quality.bootstrap_samples,
        mask_dilation_px=r.mask_dilation_px or 0.0,
    )
    return time.perf_counter() - t0


def scaling() -> list[tuple[str, list[tuple[int, int, float]]]]:
    from icpnp.config import CalibrationConfig, override
    from icpnp.observations import make_observation
    from icpnp.silhouette import ScanGeometry
    from icpnp.simulate.truth import truth_observations

    cfg = CalibrationConfig()
    s = _simulate("spread", {})
    obs = truth_observations(s)
    frames = []
    for k in (1, 4, 16):
        copies = [replace(o, frame=f"{o.frame}-{j}") for j in range(k) for o in obs]
        t = min(_timed_solve(copies, s.dataset.camera, s.T_cam_lidar_true, cfg) for _ in range(2))
        frames.append((len(copies), sum(len(o.points_lidar) for o in copies), t))
    # a car at 4-6 m (~9k points per frame), thinned; every point carried by the hinge
    car = _simulate("car", {"n_frames": 4, "depth_range_m": (4.0, 6.0)})
    big = override(cfg, {"objective.max_interior_points": 10**6})
    points = []
    for step in (16, 4, 1):
        thin = []
        for f in car.dataset.frames:
            geometry = ScanGeometry.from_cloud(f.cloud)
            for name, mask in f.masks.items():
                idx = np.flatnonzero(car.labels[f.stem] == car.object_ids[name])[::step]
                c = f.cloud.select(idx)
                thin.append(
                    make_observation(
                        f.stem, name, c.points, mask, car.dataset.camera, geometry, c.field("ring")
                    )
                )
        t = min(_timed_solve(thin, car.dataset.camera, car.T_cam_lidar_true, big) for _ in range(2))
        points.append((len(thin), sum(len(o.points_lidar) for o in thin), t))
    return [("frames", frames), ("points", points)]


def print_scaling(rows: list[tuple[str, list[tuple[int, int, float]]]]) -> None:
    print("\n## Scaling: solve from the truth + covariance + bootstrap (best of 2)\n")
    print("| grows | 1x | 4x | 16x | time 4x / 1x | time 16x / 1x |")
    print("|---|---|---|---|---|---|")
    for name, r in rows:
        cells = [f"{n} obs, {p} points: {t:.2f} s" for n, p, t in r]
        print(
            f"| {name} | " + " | ".join(cells) + f" | {r[1][2] / r[0][2]:.1f}x "
            f"| {r[2][2] / r[0][2]:.1f}x |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--baseline", type=Path, default=None, help="src folder of a baseline")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--images",
        action="store_true",
        help="the target cases with camera images (the scene stage then runs, as by default)",
    )
    ap.add_argument("--skip-targets", action="store_true")
    ap.add_argument("--skip-iterations", action="store_true")
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--child-calibrate", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--child-iterations", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child_calibrate:
        print(json.dumps(child_calibrate(a.child_calibrate, a.repeats)))
        return
    if a.child_iterations:
        print(json.dumps(child_iterations(a.child_iterations)))
        return
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if not a.skip_targets:
            print_targets(targets(a.baseline, a.repeats, tmp, a.images))
        if not a.skip_iterations:
            print_iterations(*iterations(a.baseline, tmp))
    if not a.skip_scaling:
        print_scaling(scaling())


if __name__ == "__main__":
    main()
