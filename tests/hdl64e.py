"""A simulated Velodyne HDL-64E street scan with known laser ids, stored as KITTI stores its scans.

What makes the real sensor hard for ring recovery, reproduced here: non-uniform beam spacing
(0.25-0.65 degrees), two laser blocks whose lasers fire from different heights above the origin
the points are given in (~0.12 m and ~0.20 m: the elevation seen from the origin then changes with
range by several line spacings), per-laser azimuth offsets, jittered firing azimuths, missing
returns (sky). The beam table is the one measured on KITTI-360's scans (same sensor as KITTI's).

Orders: ``"kitti"`` (laser by laser, top laser first, each from azimuth 0 increasing: measured on
KITTI raw, odometry, object and KITTI-360), ``"columns"`` (column by column, as a driver emits
firings) and ``"shuffled"`` (an unorganised cloud).
"""

from __future__ import annotations

import numpy as np

from icpnp.simulate.raycast import Box, Cylinder, Plane, Scene

ELEVATIONS_DEG = np.array(
    [
        -25.00, -24.51, -23.97, -23.32, -22.86, -22.44, -21.94, -21.32, -20.79, -20.22,
        -19.74, -19.32, -18.80, -18.32, -17.73, -17.19, -16.55, -16.18, -15.66, -15.19,
        -14.60, -14.05, -13.48, -13.04, -12.56, -12.12, -11.60, -10.96, -10.47, -10.06,
        -9.57, -9.03, -8.71, -8.31, -8.06, -7.68, -7.29, -7.00, -6.68, -6.33,
        -5.96, -5.61, -5.25, -4.91, -4.59, -4.22, -3.94, -3.54, -3.24, -2.87,
        -2.55, -2.21, -1.83, -1.49, -1.20, -0.80, -0.45, -0.09, 0.18, 0.58,
        0.87, 1.30, 1.57, 1.94,
    ]
)  # fmt: skip
"""Beam elevations, ascending (line 0 = lowest), degrees."""
HEIGHTS_M = np.r_[np.linspace(0.116, 0.126, 32), np.linspace(0.198, 0.209, 32)]
"""Each laser's origin height above the lidar origin: the lower block, then the upper."""
COLUMNS = 2000
LIDAR_HEIGHT_M = 1.73


def street(rng: np.random.Generator) -> Scene:
    """A street in the lidar frame (lidar at the origin, 1.73 m above the road): road, two
    house fronts, a row of parked cars on each side (a car every ~6 m, some gaps), poles."""
    scene = Scene()
    scene.add(Plane((0.0, 0.0, 1.0), -LIDAR_HEIGHT_M), 0)
    scene.add(Plane((0.0, -1.0, 0.0), -9.0), 1)  # the house fronts at y = +9 and y = -11
    scene.add(Plane((0.0, 1.0, 0.0), -11.0), 2)
    k = 0
    for side in (1.0, -1.0):
        for x in np.arange(-30.0, 40.0, 6.0):
            if rng.random() < 0.25:
                continue  # a gap in the row
            yaw = rng.uniform(-0.1, 0.1)
            c, s = np.cos(yaw), np.sin(yaw)
            R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            y = side * rng.uniform(3.2, 4.5)
            centre = np.array([x + rng.uniform(-1.0, 1.0), y, -LIDAR_HEIGHT_M + 0.75])
            scene.add(Box(centre, R, np.array([2.2, 0.9, 0.75])), 10 + k)
            k += 1
    for j in range(6):
        base = np.array([rng.uniform(-20.0, 30.0), rng.choice([-7.5, 7.0]), -LIDAR_HEIGHT_M])
        scene.add(Cylinder(base, np.array([0.0, 0.0, 1.0]), 5.0, 0.12), 100 + j)
    return scene


def hdl64e_scan(
    scene: Scene, rng: np.random.Generator, order: str = "kitti"
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the lidar frame and each point's true line (N,), 0 = lowest beam."""
    el = np.radians(ELEVATIONS_DEG)
    step = 2 * np.pi / COLUMNS
    offsets = rng.uniform(-3.0, 3.0, 64) * step  # each laser's azimuth offset
    pts, beam, col = [], [], []
    for b in range(64):
        az = np.arange(COLUMNS) * step + offsets[b] + rng.normal(0.0, 0.03 * step, COLUMNS)
        d = np.stack(
            [
                np.cos(el[b]) * np.cos(az),
                np.cos(el[b]) * np.sin(az),
                np.full(COLUMNS, np.sin(el[b])),
            ],
            axis=1,
        )
        origin = np.array([0.0, 0.0, HEIGHTS_M[b]])
        hits = scene.cast(origin, d)
        ok = np.isfinite(hits.t) & (hits.t > 0.9) & (hits.t < 80.0)
        r = hits.t[ok] + rng.normal(0.0, 0.015, ok.sum())
        pts.append(origin + d[ok] * r[:, None])
        beam.append(np.full(ok.sum(), b))
        col.append(np.nonzero(ok)[0])
    p, line, column = np.concatenate(pts), np.concatenate(beam), np.concatenate(col)
    az = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
    if order == "kitti":
        idx = np.lexsort((az, -line))  # top laser first, each from azimuth 0 increasing
    elif order == "columns":
        idx = np.lexsort((line, column))
    elif order == "shuffled":
        idx = rng.permutation(len(p))
    else:
        raise ValueError(order)
    return p[idx], line[idx]
