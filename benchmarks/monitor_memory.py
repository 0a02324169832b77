"""Peak memory of ``icpnp monitor`` on a drive of 100 and of 1,000 frames (issue #16: reading is
a stream, so memory must not grow with the drive).

One simulated drive of ``--frames`` frames (an OS1-32-like lidar and a 640x480 camera, a frame
every second, the street of ``icpnp.simulate.drive``) is written once; a second folder links
its first 100 frames. ``icpnp monitor`` runs on each in its own process, and the peak resident
memory of that process (ru_maxrss) is reported with the run's wall time.

    python benchmarks/monitor_memory.py --frames 1000
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from icpnp.dataset.extrinsic import write_extrinsic
from icpnp.geometry import perturb_T_cam_lidar
from icpnp.simulate.drive import drive_config, drive_truth, write_drive

DRIVE = {
    "frame_period_s": 1.0,
    "lidar": "os1-32",
    "camera": "realsense",
    "lidar_height_m": 1.2,
    "images": False,
}


def _peak_rss_mb(cmd: list[str]) -> tuple[float, float, int]:
    """Run ``cmd`` in a child process; its peak RSS (MB), wall time (s) and exit code."""
    code = (
        "import resource, subprocess, sys, json;"
        "p = subprocess.run(sys.argv[1:]);"
        "print(json.dumps([resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, p.returncode]))"
    )
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code, *cmd], capture_output=True, text=True, check=False
    )
    wall = time.perf_counter() - t0
    lines = out.stdout.strip().splitlines()
    if not lines:
        sys.exit(f"the monitor did not run: {out.stderr.strip()[-500:]}")
    kb, rc = json.loads(lines[-1])
    return kb / 1024.0, wall, rc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--short", type=int, default=100)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--work", default="/tmp/icpnp-monitor-memory")
    args = ap.parse_args()
    work = Path(args.work)
    long_cfg = drive_config(DRIVE | {"duration_s": float(args.frames - 1)})
    long_root = work / f"drive{args.frames}"
    if not (long_root / "times.txt").exists():
        t0 = time.perf_counter()
        write_drive(long_cfg, args.seed, long_root)
        print(f"wrote {args.frames} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    short_cfg = drive_config(DRIVE | {"duration_s": float(args.short - 1)})
    short_root = work / f"drive{args.short}"
    if not (short_root / "times.txt").exists():
        write_drive(short_cfg, args.seed, short_root, None, (long_root, args.short))
    truth = drive_truth(long_cfg, args.seed)
    init = work / "init.yaml"
    write_extrinsic(init, perturb_T_cam_lidar(truth.T_cam_lidar_before, (1, -1, 1), (0.03,) * 3))
    rows = []
    for n, root in ((args.short, short_root), (args.frames, long_root)):
        out = work / f"out{n}"
        icpnp = [sys.executable, "-c", "from icpnp.cli import main; main()"]
        cmd = [*icpnp, "monitor", str(root), "--out", str(out), "--init", str(init), "--quiet"]
        mb, wall, rc = _peak_rss_mb(cmd)
        doc = json.loads((out / "monitor.json").read_text()) if rc == 0 else {}
        rows.append((n, mb, wall, rc, doc.get("windows"), doc.get("realtime_factor")))
        print(f"{n} frames: peak {mb:.0f} MB, {wall:.0f} s, exit {rc}", flush=True)
    print("\n| frames | windows | peak RSS, MB | wall, s | real-time factor |")
    print("|---|---|---|---|---|")
    for n, mb, wall, _rc, windows, rt in rows:
        rt_text = f"{rt:.2f}" if rt is not None else "-"
        print(f"| {n} | {windows} | {mb:.0f} | {wall:.0f} | {rt_text} |")
    ratio = rows[1][1] / rows[0][1]
    print(f"\npeak memory {args.frames} / {args.short} frames: {ratio:.2f}")


if __name__ == "__main__":
    main()
