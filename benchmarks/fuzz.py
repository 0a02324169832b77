"""The long fuzz run of hostile inputs: cases per second and findings (issue #15).

Usage::

    python benchmarks/fuzz.py [--cases 5000] [--workers 2] [--seed 0] [--out bench_out/fuzz]
    python benchmarks/fuzz.py --only 112,3336          # re-run saved findings

Each case is one structured mutation of one file of a small valid dataset of some input kind
(tests/hostile.py: PCD ascii/binary/binary_compressed, PLY, KITTI .bin, .npy, camera.yaml,
masks, images, init.yaml, mmdetection3d pkl, ROS1 and ROS2 sqlite3/mcap bags, KITTI raw and
object folders, --out paths), run through ``icpnp calibrate`` in a forked child under limits and
checked against the bad-input contract (:func:`hostile.violations`). Case k is drawn from
``random.Random(f"{seed}:{k}")``, so a run is reproducible whatever the number of workers.

A finding is a case that broke the contract (traceback, hang, peak RSS over 1 GB, exit 2
without exactly one line naming the file, a changed input or a replaced good result); each is
saved under ``--out`` (the mutated file and a JSON description) to reproduce. Exits 1 when there
is a finding.
"""

from __future__ import annotations

import argparse
import collections
import json
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import hostile


def _worker(
    k_next: collections.deque[int],
    seeds: dict[str, hostile.Seed],
    scratch: Path,
    seed: int,
    results: list[dict[str, object]],
    lock: threading.Lock,
) -> None:
    with hostile.CliServer(scratch / "server") as server:
        while True:
            with lock:
                if not k_next:
                    return
                k = k_next.popleft()
            case = hostile.draw_case(
                seeds, hostile.Picker.from_random(random.Random(f"{seed}:{k}"))
            )
            r = hostile.run_case(server, case, scratch / "case")
            row = {
                "k": k,
                "seed": case.seed.name,
                "target": case.label,
                "code": r.outcome.code,
                "rss_mb": r.outcome.rss_mb,
                "wall_s": r.outcome.wall_s,
                "input_mb": r.input_bytes / 2**20,
                "problems": r.problems,
                "stderr": r.outcome.stderr[-2000:],
                "content": case.content if r.problems else None,  # kept to reproduce
                "path": case.target,
            }
            with lock:
                results.append(row)
                done = len(results)
            if done % 250 == 0:
                print(f"  {done} cases", flush=True)


def _save(findings: list[dict[str, object]], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for row in findings:
        content = row.pop("content")
        if isinstance(content, bytes):
            (out / f"case{row['k']}.bin").write_bytes(content)
        (out / f"case{row['k']}.json").write_text(json.dumps(row, indent=2) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--cases", type=int, default=5000)
    ap.add_argument("--workers", type=int, default=2, help="parallel fork servers")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("bench_out/fuzz"), help="findings folder")
    ap.add_argument("--only", type=str, default="", help="re-run these case numbers: 112,3336")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="icpnp-fuzz-") as tmp:
        scratch = Path(tmp)
        t0 = time.perf_counter()
        seeds = hostile.make_seeds(scratch / "seeds")
        print(f"seeds: {', '.join(seeds)} ({time.perf_counter() - t0:.1f} s)", flush=True)
        only = [int(k) for k in args.only.split(",") if k.strip()]
        queue = collections.deque(only or range(args.cases))
        results: list[dict[str, object]] = []
        lock = threading.Lock()
        t0 = time.perf_counter()
        threads = [
            threading.Thread(
                target=_worker, args=(queue, seeds, scratch / f"w{i}", args.seed, results, lock)
            )
            for i in range(args.workers)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        elapsed = time.perf_counter() - t0
    findings = [r for r in results if r["problems"]]
    _report(results, findings, elapsed, args)
    if findings:
        _save(findings, args.out)
        print(f"findings saved in {args.out}")
    return 1 if findings else 0


def _report(results: list[dict], findings: list[dict], elapsed: float, args: object) -> None:
    codes = collections.Counter(r["code"] for r in results)
    kinds = collections.Counter(r["seed"] for r in results)
    problems = [p for r in findings for p in r["problems"]]
    tracebacks = sum(p.startswith("traceback") for p in problems)
    hangs = sum(p.startswith("hang") for p in problems)
    print(f"\n{len(results)} cases in {elapsed:.0f} s: {len(results) / elapsed:.2f} cases/s")
    print("by input kind: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
    print("exit codes: " + ", ".join(f"{c}: {n}" for c, n in sorted(codes.items())))
    print(f"findings: {len(findings)} (tracebacks {tracebacks}, hangs {hangs})")
    print(f"max peak RSS: {max(r['rss_mb'] for r in results):.0f} MB")
    print(f"max wall time of a case: {max(r['wall_s'] for r in results):.1f} s")
    print(f"largest input: {max(r['input_mb'] for r in results):.1f} MB")
    for r in findings[:20]:
        print(f"  case {r['k']} {r['seed']}/{r['target']}: {r['problems']}")


if __name__ == "__main__":
    sys.exit(main())
