"""Closest-mask-pixel look-up: a distance-transform index table built once per mask versus a
KD-tree query per iteration (the paper's Closest() operator), timed side by side in one run.

Usage::

    python benchmarks/closest_lookup.py [--points 300] [--iterations 20] [--repeats 5]

Each "iteration" looks up the closest mask pixel of every projected object point, as one ICPnP
iteration does. The table is exact (scipy's Euclidean distance transform with indices); the
script checks that both give the same distances.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from scipy.spatial import cKDTree

from icpnp.matching import MaskField


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--points", type=int, default=300, help="object points per observation")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    mask = np.zeros((480, 640), np.uint8)
    cv2.ellipse(mask, (320, 260), (60, 35), 0, 0, 360, 1, -1)
    cv2.rectangle(mask, (300, 180), (320, 260), 1, -1)
    m = mask.astype(bool)
    queries = [rng.normal([320, 250], [80, 50], size=(a.points, 2)) for _ in range(a.iterations)]
    t_table, t_tree, t_build = [], [], []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        field = MaskField.from_mask(m)
        t_build.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        got = [field.closest_pixel(q) for q in queries]
        t_table.append(time.perf_counter() - t0)
        v, u = np.nonzero(m)
        pix = np.stack([u, v], 1).astype(float)
        t0 = time.perf_counter()
        ref = []
        for q in queries:  # the search structure is rebuilt every iteration
            tree = cKDTree(pix)
            ref.append(pix[tree.query(np.clip(np.rint(q), [0, 0], [639, 479]))[1]])
        t_tree.append(time.perf_counter() - t0)
    for g, r, q in zip(got, ref, queries, strict=True):
        qc = np.clip(np.rint(q), [0, 0], [639, 479])
        assert np.allclose(np.linalg.norm(g - qc, axis=1), np.linalg.norm(r - qc, axis=1))
    table, tree = np.median(t_table) / a.iterations, np.median(t_tree) / a.iterations
    print(f"{a.points} points, {a.iterations} iterations, median of {a.repeats} runs")
    build_ms = 1e3 * np.median(t_build)
    print(f"index table: {1e6 * table:8.1f} us per iteration (built once in {build_ms:.1f} ms)")
    print(f"KD-tree    : {1e6 * tree:8.1f} us per iteration (built every iteration)")
    print(f"speed-up   : {tree / table:8.0f}x per iteration; same distances: yes")


if __name__ == "__main__":
    main()
