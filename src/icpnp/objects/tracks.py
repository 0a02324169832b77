"""Consistency across consecutive frames: one object follows one motion.

Once consecutive scans are aligned on the static scene (their poses ``T_ref_lidar`` in the
first scan's frame, :mod:`icpnp.registration`), the clusters chosen for one object name must lie
on one track in that frame: at one place for a parked car (the ego vehicle drives past it), or
along a straight line at a constant speed for a moving one (0.1-0.2 s apart; KITTI's oncoming
sedan closes at 28 m/s, 2.9 m a frame). A cluster that leaves the track is another object's.

The centroid of what the lidar sees of a car moves over its body as the viewpoint changes
(rear, then side: about a metre for a 4.5 m car), so the tolerance is metres, not centimetres:
the track catches the car in the next lane (2.5-3.5 m over) and the van behind (5+ m), not a
shift of the visible part.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TrackPoint:
    """One observation of an object: which one, when, where.

    Attributes:
        key: the caller's index of the observation.
        time_s: acquisition time, seconds (any origin shared by the track).
        position_ref: (3,) the chosen cluster's centroid in the reference scan's lidar frame, m.
    """

    key: int
    time_s: float
    position_ref: FloatArray


def fit_track(points: list[TrackPoint], static: bool) -> tuple[FloatArray, FloatArray]:
    """Position at t=0 and velocity (m/s) of a least-squares track (velocity 0 when static)."""
    t = np.array([p.time_s for p in points])
    x = np.array([p.position_ref for p in points])
    if static or len(points) < 2 or np.ptp(t) < 1e-6:
        return x.mean(axis=0), np.zeros(3)
    A = np.stack([np.ones_like(t), t], 1)
    sol, *_ = np.linalg.lstsq(A, x, rcond=None)
    return sol[0], sol[1]


def residuals_m(points: list[TrackPoint], p0: FloatArray, v: FloatArray) -> FloatArray:
    """Distance of each observation from the track at its time, metres."""
    t = np.array([p.time_s for p in points])
    x = np.array([p.position_ref for p in points])
    return np.asarray(np.linalg.norm(x - (p0 + t[:, None] * v), axis=1), dtype=float)


def off_track(
    points: list[TrackPoint], static: bool, tolerance_m: float
) -> tuple[dict[int, float], bool]:
    """The observations that leave the object's track, with their distance from it.

    The track is the one that most observations agree with within ``tolerance_m`` (every pair
    proposes one, or the mean position when ``static``); ties go to the smaller total residual.
    A moving object needs 4 observations to single one out (any 3 positions fit a line through
    2 of them); with 3 or fewer (2 for a static object) a disagreement cannot be blamed on one
    of them and is reported as such.

    Returns:
        key -> metres off the track for the observations to drop, and whether the track itself
        is in doubt (too few observations agree: then every key of ``points`` is returned).
    """
    if len(points) < 2:
        return {}, False
    need = 2 if static else 3
    best: tuple[int, float, FloatArray, FloatArray] | None = None
    proposals = (
        [[p] for p in points] if static else [list(q) for q in itertools.combinations(points, 2)]
    )
    for seed in proposals:
        p0, v = fit_track(seed, static)
        r = residuals_m(points, p0, v)
        inl = r <= tolerance_m
        if inl.sum() >= 2:
            p0, v = fit_track([p for p, ok in zip(points, inl, strict=True) if ok], static)
            r = residuals_m(points, p0, v)
            inl = r <= tolerance_m
        cand = (int(inl.sum()), -float(np.minimum(r, tolerance_m).sum()), p0, v)
        if best is None or cand[:2] > best[:2]:
            best = cand
    assert best is not None
    r = residuals_m(points, best[2], best[3])
    bad = {p.key: float(d) for p, d in zip(points, r, strict=True) if d > tolerance_m}
    if not bad:
        return {}, False
    if len(points) - len(bad) < max(need, len(points) // 2 + 1):
        return {p.key: float(d) for p, d in zip(points, r, strict=True)}, True
    return bad, False
