"""Drift monitoring on simulated drives (issue #16): is a knocked camera found, how soon, and
does a steady drive stay quiet?

For every seed, three drives of the same street (KITTI-like HDL-64 and camera, a frame every
``--period`` s (1 s: what the monitor reads of a 10 Hz drive with ``--stride 10``),
the ego vehicle at 8 m/s among parked and moving cars) differ only by the camera's knock at
``--knock-time`` s: none (steady), or each of ``--knocks`` degrees (1, 0.5, 0.3), about a
random axis of the seed. ``icpnp monitor``'s pipeline runs on each, started from the truth
perturbed by 2 deg / 5 cm (a previous calibration), and we count:

- detected: a change flagged after the knock (delay = flag time - knock time);
- false alarms: changes flagged before the knock, or on the steady drive;
- the size found vs the knock's (rotation on the covariance's axes);
- the monitor's speed against real time (recording time / wall time, in the same process).

    python benchmarks/monitor_knock.py --seeds 20 --jobs 2
    python benchmarks/monitor_knock.py --seeds 2 --first-seed 100      # a quick look

Drives are written once under ``--work`` (the knocked drives link the steady drive's frames
before the knock), and each run's row is appended to ``--work/results.jsonl``, so an
interrupted benchmark resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from icpnp.config import CalibrationConfig
from icpnp.fleet.monitor import monitor
from icpnp.geometry import perturb_T_cam_lidar
from icpnp.quality.covariance import error_lidar_axes
from icpnp.simulate.drive import drive_config, drive_truth, write_drive


def _knock_axis(seed: int) -> np.ndarray:
    v = np.random.default_rng([seed, 77]).normal(size=3)
    return v / np.linalg.norm(v)


def _drive(seed: int, knock_deg: float, args: argparse.Namespace) -> dict[str, object]:
    values: dict[str, object] = {
        "duration_s": args.duration,
        "frame_period_s": args.period,
        "images": False,
    }
    if knock_deg > 0:
        values |= {
            "knock_time_s": args.knock_time,
            "knock_rpy_deg": tuple(float(v) for v in knock_deg * _knock_axis(seed)),
        }
    return values


def _folder(work: Path, seed: int, knock_deg: float) -> Path:
    return work / f"seed{seed:03d}" / ("steady" if knock_deg == 0 else f"knock{knock_deg:g}")


def _prepare(seed: int, args: argparse.Namespace) -> None:
    """Write the seed's three drives (the knocked ones share the steady one's first frames)."""
    work = Path(args.work)
    steady = _folder(work, seed, 0.0)
    if not (steady / "times.txt").exists():
        write_drive(drive_config(_drive(seed, 0.0, args)), seed, steady)
    k_knock = round(args.knock_time / args.period)
    for knock in args.knocks:
        out = _folder(work, seed, knock)
        if not (out / "times.txt").exists():
            write_drive(drive_config(_drive(seed, knock, args)), seed, out, None, (steady, k_knock))


def _run_seed(job: tuple[int, list[float], argparse.Namespace]) -> list[dict[str, object]]:
    """The seed's drives written, then the monitor on each case still to run."""
    seed, knocks, args = job
    logging.disable(logging.WARNING)
    _prepare(seed, args)
    return [_run(seed, knock, args) for knock in knocks]


def _steady_rate(res, stamps: list[float]) -> float | None:
    """Recording seconds per wall second from the second window to the last (reading the
    frames included): what a long drive tends to, the first window being a whole calibration
    from the start (~5x a warm window). ``stamps``: the wall clock at each progress call,
    which comes once a warm window is done."""
    if len(res.windows) < 3 or len(stamps) != len(res.windows):
        return None
    span = res.windows[-1].time_s - res.windows[1].time_s
    return span / (stamps[-1] - stamps[1])


def _prepare_seed(job: tuple[int, argparse.Namespace]) -> int:
    _prepare(*job)
    return job[0]


def _run(seed: int, knock: float, args: argparse.Namespace) -> dict[str, object]:
    cfg = drive_config(_drive(seed, knock, args))
    truth = drive_truth(cfg, seed)
    rng = np.random.default_rng([seed, 99])
    T_init = perturb_T_cam_lidar(
        truth.T_cam_lidar_before,
        rng.choice([-1.0, 1.0], 3) * 2.0,
        rng.choice([-1.0, 1.0], 3) * 0.05,
    )
    t0 = time.perf_counter()
    stamps: list[float] = []
    res = monitor(
        _folder(Path(args.work), seed, knock),
        T_init=T_init,
        config=CalibrationConfig(),
        progress=lambda text: stamps.append(time.perf_counter()),
    )
    wall = time.perf_counter() - t0
    e = error_lidar_axes(truth.T_cam_lidar_after, truth.T_cam_lidar_before)
    true_change = np.r_[np.degrees(e[:3]), e[3:]]
    before = [c for c in res.detection.changes if knock == 0 or c.alarm_time_s < args.knock_time]
    after = [c for c in res.detection.changes if knock > 0 and c.alarm_time_s >= args.knock_time]
    first = after[0] if after else None
    return {
        "seed": seed,
        "knock_deg": knock,
        "windows": len(res.windows),
        "verdicts": [w.verdict for w in res.windows],
        "false_alarms": len(before),
        "detected": first is not None,
        "delay_s": first.alarm_time_s - args.knock_time if first else None,
        "axis_found": first.axis if first else None,
        "axis_true": ("roll", "pitch", "yaw")[int(np.argmax(np.abs(true_change[:3])))],
        "size_found_deg": list(first.sizes[:3]) if first else None,
        "size_true_deg": list(true_change[:3]),
        "size_error_deg": float(np.linalg.norm(np.asarray(first.sizes[:3]) - true_change[:3]))
        if first
        else None,
        "sigma_rot_deg_median": float(np.nanmedian(res.sigmas[:, :3])),
        "sigma_rot_deg_floored": float(
            np.nanmedian(np.hypot(res.sigmas[:, :3], CalibrationConfig().monitor.sigma_floor_deg))
        ),
        "realtime_factor": res.duration_s / wall,
        "steady_realtime_factor": _steady_rate(res, stamps),
        "wall_s": wall,
        "changes": [c.describe() for c in res.detection.changes],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--knock-time", type=float, default=30.0)
    ap.add_argument("--knocks", type=float, nargs="+", default=[1.0, 0.5, 0.3])
    ap.add_argument(
        "--period",
        type=float,
        default=1.0,
        help="seconds between frames (1.0: a 10 Hz drive read with --stride 10)",
    )
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--prepare-only", action="store_true", help="write the drives, run no monitor")
    ap.add_argument("--summary-only", action="store_true", help="the table of the runs made")
    ap.add_argument("--work", default="/tmp/icpnp-monitor-bench")
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    results = work / "results.jsonl"
    done = set()
    if results.exists():
        for line in results.read_text().splitlines():
            r = json.loads(line)
            done.add((r["seed"], r["knock_deg"]))
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    cases = (0.0, *args.knocks)
    if args.prepare_only:
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for seed in pool.imap_unordered(_prepare_seed, [(s, args) for s in seeds]):
                print(f"seed {seed}: drives written", flush=True)
        return
    jobs = [(s, [k for k in cases if (s, k) not in done], args) for s in seeds]
    jobs = [j for j in jobs if j[1] and not args.summary_only]
    if jobs:
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for rows in pool.imap_unordered(_run_seed, jobs):
                for row in rows:
                    with results.open("a") as f:
                        f.write(json.dumps(row) + "\n")
                    print(
                        f"seed {row['seed']} knock {row['knock_deg']}: detected "
                        f"{row['detected']} delay {row['delay_s']} false {row['false_alarms']} "
                        f"rt {row['realtime_factor']:.2f} {row['changes']}",
                        flush=True,
                    )
    rows = [json.loads(line) for line in results.read_text().splitlines()]
    rows = [r for r in rows if r["seed"] in seeds]
    print(
        f"\n{len({r['seed'] for r in rows})} seeds, {args.duration:g} s drives, knock at "
        f"{args.knock_time:g} s\n"
    )
    print(
        "| case | detected | delay median (max), s | false alarms | size error median, deg "
        "| axis right | real-time factor median (min) |"
    )
    print("|---|---|---|---|---|---|---|")
    for knock in (0.0, *args.knocks):
        rs = [r for r in rows if r["knock_deg"] == knock]
        if not rs:
            continue
        rt = [r["realtime_factor"] for r in rs]
        st = [r["steady_realtime_factor"] for r in rs if r.get("steady_realtime_factor")]
        rt_text = f"{np.median(rt):.2f} ({min(rt):.2f})"
        if st:
            rt_text += f"; {np.median(st):.2f} ({min(st):.2f}) after the first window"
        false = sum(r["false_alarms"] for r in rs)
        if knock == 0:
            print(f"| steady | - | - | {false} in {len(rs)} drives | - | - | {rt_text} |")
            continue
        det = [r for r in rs if r["detected"]]
        delays = [r["delay_s"] for r in det]
        err = [r["size_error_deg"] for r in det]
        axis = sum(r["axis_found"] == r["axis_true"] for r in det)
        dl = f"{np.median(delays):.1f} ({max(delays):.1f})" if delays else "-"
        er = f"{np.median(err):.3f}" if err else "-"
        print(
            f"| {knock:g} deg knock | {len(det)}/{len(rs)} | {dl} | {false} | {er} | "
            f"{axis}/{len(det)} | {rt_text} |"
        )


if __name__ == "__main__":
    main()
