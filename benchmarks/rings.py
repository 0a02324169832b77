"""Scan lines recovered without a ring field: lines found, their consistency, time per scan, next
to the fixed-gap elevation split they replace and the simulated HDL-64 in the same run.

Usage::

    python benchmarks/rings.py            # needs ../shared/data for the real scans

Per set: lines per scan, per-line elevation spread (1.48 MAD) over the gap to the nearest line
(worst and median line), share of points on a line, the method used (order / elevation), and
milliseconds per scan (best of 3) for :func:`icpnp.rings.recover_scan_lines`, for the old
``cluster_rings`` split (and the number of "rings" it found), and for the segmentation of one
scan (:func:`icpnp.objects.extract.segment_frame`: geometry, view cut, ground, clusters) on a
KITTI raw scan read with its recovered ring field, and on the simulator's HDL-64 scan.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from icpnp.rings import gaps_to_neighbours, line_spread, recover_scan_lines
from icpnp.silhouette import cluster_rings

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SETS = {
    "kitti-raw-0926-0009": DATA / "kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync"
    "/velodyne_points/data",
    "kitti360-seq3000": DATA / "kitti360-seq3000/data_3d_raw/2013_05_28_drive_0000_sync"
    "/velodyne_points/data",
    "kitti-object": DATA / "kitti-object/training/velodyne",
    "kitti-odometry-04 (compensated)": DATA / "kitti-odometry-04/sequences/04/velodyne",
    "mmdet3d kitti 000008 (cropped)": DATA / "mmdet3d-demo/kitti",
}


def best_ms(f: Callable[[], object], repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def load(path: Path) -> np.ndarray:
    return np.fromfile(path, "<f4").reshape(-1, 4)[:, :3].astype(float)


def row(name: str, scans: list[np.ndarray]) -> str:
    n_lines, worst, median, assigned, methods, t_new, t_old, old_rings = (
        [],
        [],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    for p in scans:
        lines = recover_scan_lines(p)
        assert lines is not None
        gaps = gaps_to_neighbours(lines.elevation_rad)
        ratio = line_spread(p, lines.ring, lines.elevation_rad, lines.height_m) / gaps
        n_lines.append(lines.n_lines)
        worst.append(float(np.max(ratio)))
        median.append(float(np.median(ratio)))
        assigned.append(lines.assigned_fraction())
        methods.append(lines.method)
        t_new.append(best_ms(lambda p=p: recover_scan_lines(p)))
        el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        t_old.append(best_ms(lambda el=el: cluster_rings(el)))
        old_rings.append(len(np.unique(cluster_rings(el))))
    size = np.mean([len(p) for p in scans]) / 1000
    return (
        f"| {name} | {len(scans)} | {size:.0f}k | {min(n_lines)}-{max(n_lines)} | "
        f"{max(worst):.3f} / {np.median(median):.3f} | {100 * min(assigned):.2f}% | "
        f"{'/'.join(sorted(set(methods)))} | {np.median(t_new):.0f} | {np.median(t_old):.0f} "
        f"({min(old_rings)}-{max(old_rings)} rings) |"
    )


def segmentation_ms() -> str:
    from icpnp.camera import Camera
    from icpnp.config import CalibrationConfig
    from icpnp.dataset import ReadOptions, load_dataset
    from icpnp.objects.extract import _guesses, segment_frame
    from icpnp.simulate import named_scenario, simulate

    cfg = CalibrationConfig().extraction
    out = []
    raw = DATA / "kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync"
    cases: list[tuple[str, object, Camera]] = []
    if raw.is_dir():
        t0 = time.perf_counter()
        ds = load_dataset(raw, options=ReadOptions(max_frames=2))
        read_ms = 1e3 * (time.perf_counter() - t0) / 2
        cases.append((f"KITTI raw frame ({len(ds.frames[0].cloud)} pts)", ds.frames[0], ds.camera))
        out.append(f"KITTI raw: reading one scan + image with ring recovery {read_ms:.0f} ms")
    sim = simulate(named_scenario("car", images=False), seed=0)
    f = sim.dataset.frames[0]
    cases.append((f"simulated HDL-64 ({len(f.cloud)} pts)", f, sim.dataset.camera))
    guesses = _guesses(None, None)
    for name, frame, camera in cases:

        def run(frame: object = frame, camera: Camera = camera) -> object:
            return segment_frame(frame, camera, guesses, cfg, np.random.default_rng(0))  # type: ignore[arg-type]

        ms = best_ms(run)
        seg = segment_frame(frame, camera, guesses, cfg, np.random.default_rng(0))  # type: ignore[arg-type]
        out.append(
            f"{name}: segment_frame {ms:.0f} ms, {len(seg.geometry.elevations_rad)} beams, "
            f"{len(seg.candidates)} candidates"
        )
    return "\n".join(out)


def main() -> None:
    print("| set | scans | points | lines | spread/gap worst / median | assigned | method | "
          "ms/scan | old split ms |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for name, folder in SETS.items():
        if folder.is_dir():
            print(row(name, [load(p) for p in sorted(folder.glob("*.bin"))]))
    rng = np.random.default_rng(0)
    for name, folder in list(SETS.items())[:3]:
        if folder.is_dir():
            p = load(sorted(folder.glob("*.bin"))[0])
            print(row(f"{name}, shuffled (unorganised)", [p[rng.permutation(len(p))]]))
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from hdl64e import hdl64e_scan, street

    for order in ("kitti", "shuffled"):
        r = np.random.default_rng(11)
        p, _ = hdl64e_scan(street(r), r, order)
        print(row(f"simulated HDL-64E ({order})", [p]))
    print()
    print(segmentation_ms())


if __name__ == "__main__":
    main()
