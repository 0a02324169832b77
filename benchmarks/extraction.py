"""Object extraction from raw scans: precision and recall against the simulator's labels, and
time per stage, with the scaling to large scans.

Usage::

    python benchmarks/extraction.py --seeds 30            # precision / recall table
    python benchmarks/extraction.py --timing              # time per stage, 18k to 262k points
    python benchmarks/extraction.py --real-timing         # a real KITTI scan vs simulated HDL-64

Precision/recall are measured twice: on the extraction alone (association of clusters to masks,
from an initial guess 45 deg / 0.5 m off), and on the object points a full ``calibrate`` ends
with (extraction, calibration, then the mask-and-visibility refinement).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from typing import Any

import numpy as np

from icpnp.calibrate import calibrate
from icpnp.objects import extract_objects
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import mean_precision_recall, object_precision_recall

CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "paper (os1-32)": ("paper", {}),
    "paper, 16 beams": ("paper", {"lidar": "os1-16"}),
    "paper, 64 beams": ("paper", {"lidar": "os1-64"}),
    "paper, 128 beams": ("paper", {"lidar": "os1-128"}),
    "paper, vlp-32c (non-uniform)": ("paper", {"lidar": "vlp-32c"}),
    "8 frames, 2-6 m": ("spread", {}),
    "car among cars (hdl-64)": ("car", {}),
    "parked car, moving observer": ("car", {"observer_step_m": 1.0, "object_static": True}),
    "person": ("person", {}),
    "3 objects per frame": ("multi", {"n_objects": 3}),
}


def _pr(s: Any, indices: dict[tuple[str, str], np.ndarray]) -> tuple[float, float]:
    return mean_precision_recall(object_precision_recall(s, indices))


def trial(args: tuple[str, int]) -> tuple[str, float, float, float, float, float]:
    case, seed = args
    scenario, kw = CASES[case]
    s = simulate(named_scenario(scenario, images=False, **kw), seed=seed)
    t0 = time.perf_counter()
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    dt = time.perf_counter() - t0
    p0, r0 = _pr(s, ext.indices)
    res = calibrate(s.dataset, s.T_cam_lidar_init)
    p1, r1 = _pr(s, res.object_indices)
    return case, p0, r0, p1, r1, dt


def precision_recall(seeds: int, workers: int) -> None:
    jobs = [(c, 3000 + k) for c in CASES for k in range(seeds)]
    with mp.Pool(workers) as pool:
        rows = list(pool.imap_unordered(trial, jobs))
    print("| case | extraction precision / recall | after calibrate | worst trial (after) |")
    print("|---|---|---|---|")
    for c in CASES:
        R = np.array([r[1:5] for r in rows if r[0] == c])
        worst = R[np.argmin(R[:, 2] + R[:, 3])]
        print(
            f"| {c} | {100 * R[:, 0].mean():.1f}% / {100 * R[:, 1].mean():.1f}% | "
            f"{100 * R[:, 2].mean():.1f}% / {100 * R[:, 3].mean():.1f}% | "
            f"{100 * worst[2]:.0f}% / {100 * worst[3]:.0f}% |"
        )
    print(f"\n{seeds} seeds per case")


def timing(repeats: int) -> None:
    print("| lidar | points per scan | segment (both scans) | motion | associate | total |")
    print("|---|---|---|---|---|---|")
    for lidar, columns in [
        ("os1-32", 0),
        ("os1-64", 0),
        ("hdl-64", 0),
        ("os1-128", 0),
        ("os1-128", 2048),
    ]:
        s = simulate(
            named_scenario("paper", images=False, lidar=lidar, lidar_columns=columns, n_trees=12),
            seed=1,
        )
        n = int(np.mean([len(f.cloud) for f in s.dataset.frames]))
        times = []
        for _ in range(repeats):
            ext = extract_objects(s.dataset, s.T_cam_lidar_init)
            times.append(ext.timings_s)
        med = {k: 1e3 * float(np.median([t[k] for t in times])) for k in times[0]}
        label = f"{lidar} x {columns} columns" if columns else lidar
        print(
            f"| {label} | {n:,} | {med['segment']:.0f} ms | {med['motion']:.0f} ms | "
            f"{med['associate']:.0f} ms | {sum(med.values()):.0f} ms |"
        )


def real_timing(repeats: int) -> None:
    """One scan's extraction (segmentation: geometry, view cut, ground, clusters, candidates),
    a real KITTI raw scan without a ring field (its lines recovered from the point order, timed
    on its own) next to the simulated HDL-64 (ring field given), interleaved in one run."""
    from pathlib import Path

    from icpnp.config import ExtractionConfig
    from icpnp.dataset.clouds.pointcloud import read_point_cloud
    from icpnp.dataset.readers.scanlines import with_scan_lines
    from icpnp.dataset.types import Frame
    from icpnp.objects import segment_frame
    from icpnp.objects.extract import _guesses

    drive = Path(__file__).resolve().parents[2] / "shared/data/kitti-raw-0926-0009/2011_09_26"
    scans = sorted((drive / "2011_09_26_drive_0009_sync/velodyne_points/data").glob("*.bin"))
    if not scans:
        print("(../shared/data is not present: no real scan to time)")
        return
    s = simulate(named_scenario("car", images=False), seed=1)
    cam = s.dataset.camera
    cfg = ExtractionConfig()
    rng = np.random.default_rng(0)
    sim_frame = s.dataset.frames[0]
    rows: dict[str, list[float]] = {"rings": [], "kitti": [], "sim": []}
    n_real = 0
    for k in range(repeats):
        raw = read_point_cloud(scans[k % len(scans)])
        t0 = time.perf_counter()
        cloud = with_scan_lines(raw)
        rows["rings"].append(time.perf_counter() - t0)
        n_real = len(cloud)
        frame = Frame(scans[0].stem, cloud)
        t0 = time.perf_counter()
        segment_frame(frame, cam, _guesses(None, None), cfg, rng)
        rows["kitti"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        segment_frame(sim_frame, cam, [s.T_cam_lidar_init], cfg, rng)
        rows["sim"].append(time.perf_counter() - t0)
    print("| scan | points | ring field | extraction of one scan (median, min) |")
    print("|---|---|---|---|")
    med = {k: (1e3 * float(np.median(v)), 1e3 * float(np.min(v))) for k, v in rows.items()}
    print(
        f"| KITTI raw 0926-0009 | {n_real:,} | recovered ({med['rings'][0]:.0f} ms) "
        f"| {med['kitti'][0]:.0f} ms, {med['kitti'][1]:.0f} ms "
        f"(+ lines {med['rings'][0]:.0f} ms) |"
    )
    print(
        f"| simulated HDL-64 (car scene) | {len(sim_frame.cloud):,} | given "
        f"| {med['sim'][0]:.0f} ms, {med['sim'][1]:.0f} ms |"
    )
    print(f"\n{repeats} interleaved runs\n")
    stages = _stage_times(Frame(scans[0].stem, with_scan_lines(read_point_cloud(scans[0]))), cam)
    print("| stage of the KITTI scan (segment_frame's steps) | median |")
    print("|---|---|")
    for name, ms in stages.items():
        print(f"| {name} | {ms:.0f} ms |")


def _stage_times(frame: Any, cam: Any, repeats: int = 5) -> dict[str, float]:
    """Median time of each of ``segment_frame``'s steps on one scan, milliseconds."""
    from icpnp.config import ExtractionConfig
    from icpnp.objects.extract import _candidates, _guesses, in_view
    from icpnp.objects.segment import cluster, merge_fragments, regrow, remove_ground
    from icpnp.silhouette import ScanGeometry

    cfg, pts, ring = ExtractionConfig(), frame.cloud.points, frame.cloud.field("ring")
    times: dict[str, list[float]] = {}

    def timed(name: str, f: Any, *args: Any) -> Any:
        t0 = time.perf_counter()
        out = f(*args)
        times.setdefault(name, []).append(1e3 * (time.perf_counter() - t0))
        return out

    for _ in range(repeats):
        geometry = timed("scan geometry (beam table)", ScanGeometry.from_cloud, frame.cloud)
        view = timed("in-view cut", in_view, pts, cam, _guesses(None, None), cfg)
        r = np.linalg.norm(pts, axis=1)
        in_range = (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
        rng = np.random.default_rng(0)
        ground = timed("ground", remove_ground, pts, cfg, rng, in_range)
        labels = timed("clusters", cluster, pts, view & ~ground.mask, geometry, ring, cfg)
        labels = timed("merge fragments", merge_fragments, pts, labels, cfg.fragment_gap_m, 0.25)
        labels = timed("regrow", regrow, pts, labels, ground, view, cfg)
        timed("candidates", _candidates, frame.stem, pts, labels, geometry, ring, cfg)
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--real-timing", action="store_true", help="a real KITTI scan vs the simulator")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=max(mp.cpu_count(), 1))
    a = ap.parse_args()
    if a.real_timing:
        real_timing(a.repeats)
    elif a.timing:
        timing(a.repeats)
    else:
        precision_recall(a.seeds, a.workers)


if __name__ == "__main__":
    main()
