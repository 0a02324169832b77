"""Scan lines from the point order of clouds stored laser by laser (see :mod:`icpnp.rings`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.rings.lines import (
    MAX_LINES,
    MIN_LINE_FRACTION,
    MIN_LINE_SEPARATION_RAD,
    MIN_LINES,
    TWO_PI,
    ScanLines,
    fit_lines,
    gaps_to_neighbours,
    line_spread,
    nearest_line,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ORDERED_STEP_RAD = float(np.radians(2.0))
"""Consecutive points closer than this in azimuth continue a scan line."""

ORDERED_SLOPE_STEP = float(np.tan(np.radians(0.1)))
"""... and differ by less than this in z / rho (about 0.1 degrees of elevation)."""

ORDERED_FRACTION = 0.8
"""A cloud is stored laser by laser when at least this share of consecutive points continue a
line in azimuth (a column-major or shuffled cloud has far fewer)."""

BACKWARD_JITTER_RAD = float(np.radians(15.0))
"""A step back in azimuth up to this is jitter within a line, not a new revolution: motion
compensation (KITTI odometry) moves points near the lidar back by up to ~13 degrees."""

SEAM_JITTER_RAD = float(np.radians(2.0))
"""A step back over the seam up to this undoes the line change of the step before."""

SEAM_LANDING_RAD = float(np.radians(45.0))
"""A long step back that lands within this past the seam starts the next line (a cropped
cloud's line that ends on the near side of the view)."""

SEAM_STEP_RAD = float(np.radians(1.0))
"""Steps shorter than this in azimuth are looked at to find the seam."""

SEAM_JUMP_RAD = float(np.radians(0.12))
"""An elevation change beyond this between azimuth neighbours marks a change of laser."""

SEAM_RESOLUTION_RAD = float(np.radians(0.01))
"""Resolution of the seam search."""

MAX_SPREAD_GAP = 0.25
"""Rows of the point order that are not stored by elevation are lines when the median line's
elevation spread (1.48 MAD) is below this fraction of the median gap between lines."""

ORDER_MONOTONE_FRACTION = 0.75
"""Rows of the point order whose fitted elevations fall (or rise) from one row to the next for at
least this share of the rows are stored in order of elevation: that order is kept."""


def _lines_from_order(p: FloatArray, rho: FloatArray, ok: NDArray[np.bool_]) -> ScanLines | None:
    every = bool(ok.all())
    idx = np.arange(len(p)) if every else np.nonzero(ok)[0]
    q = p if every else p[idx]
    az = np.arctan2(q[:, 1], q[:, 0])
    d = np.mod(np.diff(az) + np.pi, TWO_PI) - np.pi  # wrapped to [-pi, pi)
    slope = q[:, 2] / (rho if every else rho[idx])
    # a step continues a line: a short move in azimuth at about the same elevation (a column-
    # major cloud moves by one beam in elevation at the same azimuth)
    small = (np.abs(d) < ORDERED_STEP_RAD) & (np.abs(np.diff(slope)) < ORDERED_SLOPE_STEP)
    if small.mean() < ORDERED_FRACTION:
        return None  # not stored laser by laser
    sign = 1.0 if np.median(d[small]) >= 0 else -1.0
    az, d = sign * az, sign * d
    seam = _seam(az, np.where(d >= 0, d, np.inf), slope)
    row = np.concatenate([[0], np.cumsum(_row_steps(az, d, seam))])
    row -= row.min()
    n_rows = int(row.max()) + 1
    if not (MIN_LINES <= n_rows <= MAX_LINES):
        return None
    lines = _rows_to_lines(q, row, n_rows)
    if lines is None:
        return None
    ring = np.full(len(p), -1, dtype=np.int64)
    ring[idx] = lines[0]
    return ScanLines(ring, lines[1], lines[2], "order", float(sign * seam))


def _row_steps(az: FloatArray, d: FloatArray, seam: float) -> IntArray:
    """+1 where a step starts the next line, -1 where it undoes that, else 0 (N-1,).

    Azimuth moves on within a line and passes the seam once, where the next line starts. Steps
    back are jitter when short (motion compensation moves near points back by up to ~13
    degrees); only a short step back over the seam undoes a new line. A long step back is a
    cropped cloud's jump from one edge of the view to the other within a line (no new line),
    or, when it lands just past the seam, the start of the next line.
    """
    start = np.mod(az[:-1] - seam, TWO_PI)  # where each step starts and lands, past the seam
    land = np.mod(az[1:] - seam, TWO_PI)
    forward = d >= 0
    over = forward & (start + d >= TWO_PI)
    back = ~forward
    back_over = back & (start < -d)
    step = over.astype(np.int64)
    step -= (back_over & (-d <= SEAM_JITTER_RAD)).astype(np.int64)
    step += (back & ~back_over & (-d > BACKWARD_JITTER_RAD) & (land < SEAM_LANDING_RAD)).astype(
        np.int64
    )
    return step


def _seam(az: FloatArray, travel: FloatArray, slope: FloatArray) -> float:
    """Azimuth where every line starts (in the order's sense of rotation), radians.

    It lies between the last point's azimuth and the first's (the stored sweep starts and ends
    there). Of the candidate angles on that arc, the seam is where the steps crossing it change
    laser (a jump in elevation; ``slope`` is z / rho) most often: steps inside a line do not.
    """
    a_last, a_first = az[-1], az[0]
    arc = float(np.mod(a_first - a_last, TWO_PI))
    if arc < SEAM_RESOLUTION_RAD:
        return float(a_first) - 1e-9
    n_grid = int(np.ceil(arc / SEAM_RESOLUTION_RAD)) + 1
    start = np.mod(az[:-1] - a_last, TWO_PI)
    use = np.nonzero((travel >= 0) & (travel < SEAM_STEP_RAD) & (start <= arc))[0]
    s, e = start[use], start[use] + travel[use]
    jump = np.abs(np.arctan(slope[use + 1]) - np.arctan(slope[use])) > SEAM_JUMP_RAD
    i0 = np.clip(np.ceil(s / SEAM_RESOLUTION_RAD).astype(np.int64), 0, n_grid)
    i1 = np.clip(np.floor(e / SEAM_RESOLUTION_RAD).astype(np.int64) + 1, 0, n_grid)
    span = i1 > i0
    # each step covers the grid angles [i0, i1): difference arrays, then a cumulative sum
    n_all = np.cumsum(
        np.bincount(i0[span], minlength=n_grid + 1) - np.bincount(i1[span], minlength=n_grid + 1)
    )[:n_grid]
    jj = span & jump
    n_jump = np.cumsum(
        np.bincount(i0[jj], minlength=n_grid + 1) - np.bincount(i1[jj], minlength=n_grid + 1)
    )[:n_grid]
    if n_jump.max(initial=0) < 3:
        return float(a_first) - 1e-9
    score = np.where(n_all >= 3, n_jump / np.maximum(n_all, 1), 0.0) + 1e-6 * n_jump
    best = np.nonzero(score >= score.max() - 1e-9)[0]  # the middle of the best plateau
    return float(a_last + best[len(best) // 2] * SEAM_RESOLUTION_RAD)


def _rows_to_lines(
    q: FloatArray, row: IntArray, n_rows: int
) -> tuple[IntArray, FloatArray, FloatArray] | None:
    """Line of each point and the lines' (e, h), ascending, from the rows of the point order.

    Rows stored in order of elevation (KITTI stores its lasers top first) keep that order even
    where their fitted elevations are blurred (motion-compensated scans); otherwise rows are
    ranked by their fitted elevation, and must then be tight (median spread below
    :data:`MAX_SPREAD_GAP` of the median gap). None when the rows are not lines.
    """
    counts = np.bincount(row, minlength=n_rows)
    full = counts >= MIN_LINE_FRACTION * np.median(counts[counts > 0])
    e, h = fit_lines(q, np.where(full[row], row, -1), n_rows)
    keep = np.nonzero(full & np.isfinite(e))[0]
    if len(keep) < MIN_LINES:
        return None
    steps = np.diff(e[keep])
    falling = float((steps < 0).mean())
    if max(falling, 1.0 - falling) >= ORDER_MONOTONE_FRACTION:
        order = keep[::-1] if falling >= 0.5 else keep
        e_s, h_s = _ascending(e[order]), h[order]
        trusted = True
    else:
        order = keep[np.argsort(e[keep])]
        e_s, h_s = e[order], h[order]
        trusted = False
    rank = np.full(n_rows, -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    ring = rank[row]
    frag = ring < 0
    if frag.any():  # fragments: to the nearest line by elevation
        ring[frag] = nearest_line(q[frag], e_s, h_s)
    if not trusted:
        spread = line_spread(q, ring, e_s, h_s)
        if not np.median(spread) < MAX_SPREAD_GAP * np.median(gaps_to_neighbours(e_s)):
            return None
    return ring, e_s, h_s


def _ascending(values: FloatArray) -> FloatArray:
    """The closest increasing sequence: least squares non-decreasing (pool adjacent violators),
    then each pooled run spread evenly between its neighbours (lines never share an elevation).
    """
    blocks: list[list[float]] = []  # [mean, count]
    for v in values:
        blocks.append([float(v), 1.0])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            m2, n2 = blocks.pop()
            m1, n1 = blocks.pop()
            blocks.append([(m1 * n1 + m2 * n2) / (n1 + n2), n1 + n2])
    means = np.array([m for m, _ in blocks])
    out = np.concatenate([np.full(int(n), m) for m, n in blocks])
    start = 0
    for j, (m, n) in enumerate(blocks):
        k = int(n)
        if k > 1:  # k tied lines: evenly between the neighbouring blocks' elevations
            half = k * MIN_LINE_SEPARATION_RAD / 2
            lo = means[j - 1] if j > 0 else m - half
            hi = means[j + 1] if j + 1 < len(blocks) else m + half
            out[start : start + k] = np.linspace(lo, hi, k + 2)[1:-1]
        start += k
    return out
