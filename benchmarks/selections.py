"""Which points the extraction selects, run by run: the check that a speedup of the extraction
changes no choice (issue #17: speed must not cost accuracy).

Runs ``extract_objects`` on the simulated extraction cases (``benchmarks/extraction.py``'s, from
their 45 deg / 0.5 m initial guess, seeds 3000...) and on the real sets of ``real_sets.py``
(from the nominal axes, and from the reference perturbed by 20 deg / 0.3 m with the random
signs of seeds 0-2, as ``real_calibrate.py`` does), and writes, per run, a hash of each
observation's selected point indices, the cue that decided and the association's time. With
``--compare OLD.json`` it lists every run whose selections differ from OLD's and the total
association time of both. Run it on another checkout with ``PYTHONPATH=<checkout>/src``::

    git worktree add --detach /tmp/speed-base <commit>
    PYTHONPATH=/tmp/speed-base/src python benchmarks/selections.py --out /tmp/sel_old.json
    python benchmarks/selections.py --out /tmp/sel_new.json --compare /tmp/sel_old.json

The two runs are not interleaved: their times are only a rough guide (the machine is shared).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

import extraction
import real_sets

MOUNTING = {"sustech-3cam-front": "-y-z"}


def _hash(idx: Any) -> str:
    return hashlib.sha1(np.sort(np.asarray(idx, np.int64)).tobytes()).hexdigest()[:12]


def _run(ext: Any, case: str, seed: str, seconds: float) -> dict[str, Any]:
    return {
        "case": case,
        "seed": seed,
        "seconds": seconds,
        "associate_s": ext.timings_s.get("associate", float("nan")),
        "hypothesis": ext.hypothesis,
        "selected": {f"{a}/{b}": _hash(v) for (a, b), v in sorted(ext.indices.items())},
    }


def simulated(job: tuple[str, int]) -> dict[str, Any]:
    from icpnp.objects import extract_objects
    from icpnp.simulate import named_scenario, simulate

    case, seed = job
    scenario, kw = extraction.CASES[case]
    s = simulate(named_scenario(scenario, images=False, **kw), seed=seed)
    t0 = time.perf_counter()
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    return _run(ext, case, str(seed), time.perf_counter() - t0)


def real(job: tuple[str, str]) -> dict[str, Any]:
    from icpnp.geometry import perturb_T_cam_lidar
    from icpnp.objects import extract_objects

    logging.basicConfig(level=logging.ERROR)
    name, start = job
    ds = real_sets.load(name)[0]
    T_ref = ds.T_cam_lidar_reference
    if start == "nominal":
        T0, mounting = None, MOUNTING.get(name, "+x-z")
    else:
        signs = np.random.default_rng(int(start)).choice([-1.0, 1.0], size=6)
        T0, mounting = perturb_T_cam_lidar(T_ref, 20 * signs[:3], 0.3 * signs[3:]), None
    t0 = time.perf_counter()
    ext = extract_objects(ds, T0, mounting)
    return _run(ext, name, start, time.perf_counter() - t0)


def compare(new: list[dict[str, Any]], old: list[dict[str, Any]]) -> None:
    before = {(r["case"], r["seed"]): r for r in old}
    differ = 0
    for r in new:
        o = before.get((r["case"], r["seed"]))
        if o is None:
            print(f"- {r['case']} {r['seed']}: not in the old run")
            continue
        if r["selected"] != o["selected"] or r["hypothesis"] != o["hypothesis"]:
            differ += 1
            keys = set(r["selected"]) | set(o["selected"])
            n = sum(r["selected"].get(k) != o["selected"].get(k) for k in keys)
            print(
                f"- {r['case']} {r['seed']}: {n} of {len(keys)} observations differ "
                f"(cue {o['hypothesis']} -> {r['hypothesis']})"
            )
    t_new = sum(r["associate_s"] for r in new)
    ran = {(r["case"], r["seed"]) for r in new}
    t_old = sum(o["associate_s"] for k, o in before.items() if k in ran)
    print(
        f"\n{differ} of {len(new)} runs select other points; association {t_old:.1f} s before, "
        f"{t_new:.1f} s now (not interleaved)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, default=8, help="simulated seeds per extraction case")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("bench_out/selections.json"))
    ap.add_argument("--compare", type=Path, default=None)
    a = ap.parse_args()
    sim_jobs = [(c, 3000 + k) for c in extraction.CASES for k in range(a.seeds)]
    real_jobs = (
        [(n, s) for n in real_sets.SETS for s in ("nominal", "0", "1", "2")]
        if real_sets.DATA.exists()
        else []
    )
    with mp.Pool(a.workers) as pool:
        rows = list(pool.imap(simulated, sim_jobs)) + list(pool.imap(real, real_jobs))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(rows, indent=1))
    print(f"{len(rows)} runs ({len(real_jobs)} on real sets) in {a.out}")
    if a.compare is not None:
        compare(rows, json.loads(a.compare.read_text()))


if __name__ == "__main__":
    main()
