"""Throughput of ``icpnp batch``: recordings per minute on 1 and 2 local workers, side by side.

The machine is shared and its load drifts, so the configurations run alternately in the same
run (1, 2, 2t, 2t, 2, 1 workers; 2t: the threaded variant below) on the same manifest of
``--recordings`` simulated recordings (the ``demo`` scenario, masks only: about 1.5 s a
calibration on one core), each into a fresh results folder. The third configuration gives each
of the 2 workers as many BLAS/OpenMP threads as there are cores instead of one
(:data:`icpnp.fleet.batch.WORKER_ENV`), to measure whether ``WORKER_ENV`` helps.

Per configuration, the median over its runs of:

- **end to end**: recordings / wall time of ``run_batch`` (cluster start and stop, worker
  imports, the tables and summary included): what a user waits for;
- **in the cluster**: recordings / (last task end - first task start), from the recordings'
  ``batch.attempts`` and ``batch.json``: the steady throughput a long batch tends to;
- the mean wall and CPU time of one task (``total_s``, ``cpu_s``), the spread of the end-to-end
  figure over the runs, and how many cores other processes of the machine kept busy meanwhile
  (``/proc/stat`` less this process tree): on a shared machine, read the throughput against it.

Usage::

    python benchmarks/batch_throughput.py [--recordings 8] [--repeats 2] [--report]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from icpnp.fleet.batch import RECORDINGS, ROW_FILE, WORKER_ENV, read_attempts, run_batch
from icpnp.fleet.manifest import read_manifest
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.writer import write_simulation

CORES = os.cpu_count() or 1
THREADED_ENV = {name: str(CORES) for name in WORKER_ENV}
CONFIGS: dict[str, tuple[int, dict[str, str]]] = {
    "1 worker": (1, WORKER_ENV),
    "2 workers": (2, WORKER_ENV),
    f"2 workers, {CORES} BLAS threads each": (2, THREADED_ENV),
}
"""Name: (workers, worker environment)."""


def write_manifest(root: Path, n: int) -> Path:
    """``n`` demo recordings (seeds 0..n-1) and a manifest listing them."""
    rows = []
    for seed in range(n):
        config = named_scenario("demo", images=False)
        data = write_simulation(simulate(config, seed=seed), root / f"rec{seed}")
        rows.append({"id": f"rec{seed}", "path": str(data), "time": float(seed)})
    path = root / "manifest.yaml"
    path.write_text(yaml.safe_dump({"recordings": rows}))
    return path


def busy_cpu_s() -> float:
    """CPU seconds the whole machine has spent busy (all processes: /proc/stat), or NaN."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return math.nan
    ticks = [int(v) for v in fields]
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)  # idle, iowait
    return (sum(ticks[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def own_cpu_s() -> float:
    """CPU seconds of this process and its reaped children (the local cluster's workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _utc_s(text: str) -> float:
    return datetime.fromisoformat(text).timestamp()


def measure(manifest: Path, out: Path, workers: int, env: dict[str, str], report: bool) -> dict:
    """One batch into a fresh ``out``: wall seconds, in-cluster seconds, mean task seconds and
    CPU seconds, and the cores other processes of the machine kept busy meanwhile."""
    recordings = read_manifest(manifest)
    t0, busy0, own0 = time.perf_counter(), busy_cpu_s(), own_cpu_s()
    outcome = run_batch(recordings, out, workers=workers, worker_env=env, report=report)
    wall_s = time.perf_counter() - t0
    others_cores = (busy_cpu_s() - busy0 - (own_cpu_s() - own0)) / wall_s
    bad = [r["id"] for r in outcome.rows if r["status"] != "done"]
    if bad:
        raise SystemExit(f"recordings did not calibrate: {bad}")
    starts, ends, tasks, cpus = [], [], [], []
    for rec in recordings.recordings:
        folder = out / RECORDINGS / rec.id
        starts += [_utc_s(a["started_utc"]) for a in read_attempts(folder)]
        row: dict[str, Any] = json.loads((folder / ROW_FILE).read_text())
        ends.append(_utc_s(row["finished_utc"]))
        tasks.append(float(row["total_s"]))
        cpus.append(float(row["cpu_s"]))
    return {
        "wall_s": wall_s,
        "cluster_s": max(ends) - min(starts),
        "task_s": statistics.mean(tasks),
        "cpu_s": statistics.mean(cpus),
        "n": len(recordings.recordings),
        "others_cores": max(others_cores, 0.0),
    }


def _order(repeats: int) -> list[str]:
    """1, 2, 2t, 2t, 2, 1 workers, ``repeats`` times: each configuration sees early and late
    load alike."""
    one, two, threaded = CONFIGS
    block = [one, two, threaded, threaded, two, one]
    return block * repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recordings", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=1, help="times the block of 6 runs runs")
    parser.add_argument("--report", action="store_true", help="also draw each report.html")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="icpnp-batch-bench-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        manifest = write_manifest(root, args.recordings)
        print(f"simulated {args.recordings} recordings in {time.perf_counter() - t0:.1f} s")
        results: dict[str, list[dict]] = {name: [] for name in CONFIGS}
        for k, name in enumerate(_order(args.repeats)):
            workers, env = CONFIGS[name]
            m = measure(manifest, root / f"out{k}", workers, env, args.report)
            results[name].append(m)
            print(
                f"  run {k + 1}: {name}: {m['wall_s']:.1f} s wall, {m['cluster_s']:.1f} s in "
                f"the cluster, other processes busy {m['others_cores']:.2f} cores"
            )
    drawn = "on" if args.report else "off"
    print(f"\n{args.recordings} demo recordings, {CORES} cores, report {drawn}")
    header = (
        f"{'configuration':<32} {'runs':>4} {'end to end':>15} {'in cluster':>11} "
        f"{'task s':>7} {'CPU s':>6} {'others':>7}"
    )
    print(header + "\n" + "-" * len(header))
    for name, runs in results.items():
        per_min = [60 * r["n"] / r["wall_s"] for r in runs]
        cluster = statistics.median(60 * r["n"] / r["cluster_s"] for r in runs)
        spread = f"±{(max(per_min) - min(per_min)) / 2:.1f}" if len(runs) > 1 else ""
        print(
            f"{name:<32} {len(runs):>4} {statistics.median(per_min):>6.1f}/min{spread:>5} "
            f"{cluster:>7.1f}/min {statistics.median(r['task_s'] for r in runs):>7.2f} "
            f"{statistics.median(r['cpu_s'] for r in runs):>6.2f} "
            f"{statistics.median(r['others_cores'] for r in runs):>7.2f}"
        )
    print("task s / CPU s: wall and CPU seconds of one recording's task; others: cores kept busy")
    print("by other processes meanwhile (a shared machine: read the columns against it)")


if __name__ == "__main__":
    main()
