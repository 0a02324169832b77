"""Scan lines of a spinning lidar recovered from a cloud that has no ring field.

A spinning lidar's points lie on scan lines, one per laser: the silhouette's "last hit / first
miss along a scan line" (:mod:`icpnp.silhouette`) needs to know which line each point is on.
KITTI's and KITTI-360's ``.bin`` scans, unorganised PCDs and cropped clouds do not say. Two cues
recover it, in this order:

1. **The point order.** KITTI's HDL-64E scans are stored laser by laser (measured on the raw,
   odometry, object and KITTI-360 samples): each laser's points run once around in azimuth, all
   lasers starting at the same azimuth (the *seam*, straight ahead for KITTI), then the next
   laser follows. A new line starts wherever the azimuth, moving on, passes the seam. Cropped
   clouds (mmdetection3d's camera-view crop) keep that order. This gives the laser identity
   exactly, also where elevations are blurred (KITTI odometry's scans were motion compensated,
   which moves near points by up to one line spacing in elevation).
2. **Clustering of elevation angles**, for clouds in any other order. The HDL-64E's lasers do not
   sit at the lidar origin: each fires from ~0.15-0.25 m above it, so the elevation seen from the
   origin of one laser's points changes with range (by 2.6 degrees between 5 m and infinity, five
   line spacings). A line is therefore modelled as a cone from its own origin height ``h``:
   ``z = h + rho tan(e)`` (rho = horizontal range), its elevation ``e`` is fixed. Heights are
   estimated per band of elevation (the HDL-64E's two laser blocks differ), then the elevation
   histogram's peaks are the lines (spacing need not be uniform) and each point goes to the line
   whose cone passes closest.

Either way each line gets its ``(e, h)`` from a least-squares fit of its points, and a point whose
elevation is far from its line's cone is left unassigned (-1). Everything is vectorised numpy.
Readers of such scans add the result as a ``ring`` field
(:func:`icpnp.dataset.readers.scanlines.with_scan_lines`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

TWO_PI = 2.0 * np.pi

MIN_LINES = 4
"""Fewer recovered lines than this is no multi-beam lidar scan (nothing is returned)."""
MAX_LINES = 512
"""More lines than this is no spinning lidar either."""
MIN_POINTS = 200
"""Clouds with fewer points are not analysed."""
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
MAX_HEIGHT_DEVIATION_M = 0.15
"""A line's fitted origin height further than this from the median line's is not believed (a
line mostly on flat ground fits ``h`` = the ground's height, ``e`` = 0 when its ranges vary, as
after motion compensation): it takes its neighbours' height (the HDL-64E's differ by <= 0.1 m)."""
HISTOGRAM_BIN_RAD = float(np.radians(0.01))
"""Bin of the elevation histogram that clustering looks for lines in."""
MIN_LINE_SEPARATION_RAD = float(np.radians(0.12))
"""Two lines are never closer than this in elevation (the HDL-64E's are >= 0.25 degrees apart)."""
HEIGHT_SEARCH_M = (-0.4, 0.4, 0.01)
"""Range and step of the laser origin heights tried when clustering (metres)."""
HEIGHT_BAND_RAD = float(np.radians(2.0))
"""Clustering estimates one origin height per band of this many degrees of elevation."""
MIN_INVERSE_RANGE_SPREAD = 0.01
"""A line's origin height is fitted from its own points when their inverse ranges spread by at
least this (1/m, standard deviation) and it has :data:`MIN_HEIGHT_POINTS` points: then a height
error of 5 cm changes their elevations by ~0.03 degrees against each other. Otherwise it is taken
from the neighbouring lines. (Barely observable heights are fitted as the points say: a 350-point
line of mmdetection3d's cropped KITTI cloud, 4.9-6.9 m away, fits a height 4.5 cm and an elevation
0.24 degrees from the same laser's in whole scans; the cones agree within 2 cm where the points
are.)"""
MIN_HEIGHT_POINTS = 50
"""See :data:`MIN_INVERSE_RANGE_SPREAD`."""
MAX_RESIDUAL_GAP = 0.5
"""A point further from its line's cone than this fraction of the gap to the next line is left
unassigned (-1)."""
MAX_SPREAD_GAP = 0.25
"""Rows of the point order that are not stored by elevation are lines when the median line's
elevation spread (1.48 MAD) is below this fraction of the median gap between lines."""
FIT_POINTS = 20_000
"""Lines are fitted on a regular subsample of at most this many points."""
ORDER_MONOTONE_FRACTION = 0.75
"""Rows of the point order whose fitted elevations fall (or rise) from one row to the next for at
least this share of the rows are stored in order of elevation: that order is kept."""
MIN_LINE_FRACTION = 0.1
"""A line from the point order with fewer points than this fraction of the median line is a
fragment: its points are given to the nearest full line by elevation."""


@dataclass(frozen=True)
class ScanLines:
    """The scan lines of one scan.

    Attributes:
        ring: (N,) line index of each point, 0 = the lowest line; -1 = not assigned.
        elevation_rad: (B,) each line's elevation, ascending, as seen from its own origin.
        height_m: (B,) each line's origin height above the lidar origin, metres (the laser's
            vertical offset; 0 for an ideal single-origin lidar).
        method: ``"order"`` (from the point order) or ``"elevation"`` (clustering).
        seam_rad: azimuth where each line starts (``"order"`` only; None otherwise).
    """

    ring: IntArray
    elevation_rad: FloatArray
    height_m: FloatArray
    method: str
    seam_rad: float | None = None

    @property
    def n_lines(self) -> int:
        """Number of lines B."""
        return len(self.elevation_rad)

    def assigned_fraction(self) -> float:
        """Share of the points that sit on a line."""
        return float((self.ring >= 0).mean()) if len(self.ring) else 0.0


def recover_scan_lines(points: FloatArray) -> ScanLines | None:
    """Scan line of every point of a whole or cropped scan (see the module docstring).

    Args:
        points: (N, 3) the scan in the lidar frame (metres), in the order it was stored.
    Returns:
        The lines, or None when the cloud shows no scan-line structure (too few points, fewer
        than :data:`MIN_LINES` lines).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    rho = np.hypot(p[:, 0], p[:, 1])
    ok = rho > 1e-6
    if ok.sum() < MIN_POINTS:
        return None
    found = _lines_from_order(p, rho, ok)
    if found is None:
        found = _lines_from_elevation(p, rho, ok)
    if found is None or not (MIN_LINES <= found.n_lines <= MAX_LINES):
        return None
    return found


def line_elevation(points: FloatArray, height_m: FloatArray | float) -> FloatArray:
    """Elevation of each point (N,) seen from a line origin ``height_m`` above the lidar, rad."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return np.arctan2(p[:, 2] - height_m, np.hypot(p[:, 0], p[:, 1]))


def nearest_line(points: FloatArray, elevation_rad: FloatArray, height_m: FloatArray) -> IntArray:
    """Index of the line (into ``elevation_rad``, ascending) whose cone passes closest to each
    point (N,); lines are cones ``z = h + rho tan(e)`` (see the module docstring)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    e = np.asarray(elevation_rad, dtype=float)
    h = np.asarray(height_m, dtype=float)
    if len(e) == 0:
        return np.zeros(len(p), dtype=np.int64)
    rho = np.maximum(np.hypot(p[:, 0], p[:, 1]), 1e-6)
    # first guess with the median height, then the best of the lines around it
    guess = np.searchsorted(np.tan(e), (p[:, 2] - np.median(h)) / rho)
    best = np.zeros(len(p), dtype=np.int64)
    best_res = np.full(len(p), np.inf)
    tan_e, cos2 = np.tan(e), np.cos(e) ** 2
    for off in range(-4, 4):
        k = np.clip(guess + off, 0, len(e) - 1)
        res = np.abs(((p[:, 2] - h[k]) / rho - tan_e[k]) * cos2[k])
        better = res < best_res
        best[better], best_res[better] = k[better], res[better]
    return best


def fit_lines(
    points: FloatArray, labels: IntArray, n_lines: int, prior_height_m: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Elevation and origin height of each line from its points.

    Least squares of ``z = h + rho tan(e)`` per line, refitted once without the points beyond 3
    sigma of their line's elevation (sigma from the mean absolute residual). The height is observable only from a line's points at
    different ranges (through 1/rho): a line whose points all lie at about one range (a ring on
    the ground) takes the height of its neighbours in elevation whose is observable (or
    ``prior_height_m``), and only its elevation is fitted.

    Args:
        points: (N, 3) lidar frame, metres. labels: (N,) line 0..n_lines-1, or -1 (ignored).
        n_lines: B. prior_height_m: (B,) the height of lines whose own is not observable, or
            None (then from the neighbours).
    Returns:
        elevation_rad (B,) and height_m (B,); NaN elevation for a line without points.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    labels = np.asarray(labels, dtype=np.int64)
    if len(p) > FIT_POINTS:  # lines hold thousands of points: a regular subsample fits as well
        stride = len(p) // FIT_POINTS + 1
        p, labels = p[::stride], labels[::stride]
    rho = np.hypot(p[:, 0], p[:, 1])
    use = (labels >= 0) & (rho > 1e-6)
    e = np.full(n_lines, np.nan)
    h = np.zeros(n_lines)
    for it in range(2):
        lab, r, z = labels[use], rho[use], p[use, 2]
        s_rr, s_r, s_1 = (_line_sum(lab, w, n_lines) for w in (r * r, r, np.ones_like(r)))
        s_rz, s_z = _line_sum(lab, r * z, n_lines), _line_sum(lab, z, n_lines)
        inv = 1.0 / r
        n = np.maximum(s_1, 1.0)
        m1 = _line_sum(lab, inv, n_lines) / n
        m2 = _line_sum(lab, inv * inv, n_lines) / n
        spread = np.sqrt(np.maximum(m2 - m1 * m1, 0.0))
        t_free, h_free = _solve_lines(s_rr, s_r, s_1, s_rz, s_z)
        e_free = np.arctan(t_free)
        observable = (
            (spread >= MIN_INVERSE_RANGE_SPREAD) & (s_1 >= MIN_HEIGHT_POINTS) & np.isfinite(h_free)
        )
        if observable.any():  # a height far from the others' is a fit to flat ground, not a cone
            typical = float(np.median(h_free[observable]))
            observable &= np.abs(h_free - typical) <= MAX_HEIGHT_DEVIATION_M
        if prior_height_m is not None:
            h0 = np.asarray(prior_height_m, dtype=float)
        else:
            h0 = _neighbour_heights(e_free, h_free, observable)
        h = np.where(observable, h_free, h0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(observable, t_free, (s_rz - h * s_r) / s_rr)
        e = np.where(s_1 > 0, np.arctan(t), np.nan)
        if it == 1:
            break
        k = np.maximum(labels, 0)
        res = np.abs(_residual(p, e[k], h[k]))
        # robust enough and vectorised: 1.25 x the mean absolute residual is sigma for a normal
        scale = 1.25 * _line_sum(lab, res[use], n_lines) / np.maximum(s_1, 1.0)
        use = (labels >= 0) & (rho > 1e-6) & (res <= 3.0 * scale[k] + 1e-5)
    return e, h


def _line_sum(labels: IntArray, weights: FloatArray, n_lines: int) -> FloatArray:
    """Sum of ``weights`` per line (B,)."""
    return np.bincount(labels, weights, minlength=n_lines).astype(np.float64)


def _neighbour_heights(e: FloatArray, h: FloatArray, observable: NDArray[np.bool_]) -> FloatArray:
    """Height of each line interpolated (in elevation) between the nearest lines whose own height
    is observable; the nearest one's beyond them; 0 when no line's height is observable."""
    good = np.nonzero(observable & np.isfinite(e))[0]
    if len(good) == 0:
        return np.zeros(len(e))
    order = good[np.argsort(e[good])]
    e_g, h_g = e[order], h[order]
    fill = np.where(np.isfinite(e), e, e_g[0])
    return np.asarray(np.interp(fill, e_g, h_g), dtype=np.float64)


def _solve_lines(
    s_rr: FloatArray, s_r: FloatArray, s_1: FloatArray, s_rz: FloatArray, s_z: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per-line 2x2 normal equations of ``z = t rho + h``: (t, h), NaN where singular."""
    det = s_rr * s_1 - s_r * s_r
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (s_1 * s_rz - s_r * s_z) / det
        h = (s_rr * s_z - s_r * s_rz) / det
    bad = ~np.isfinite(t) | (np.abs(det) < 1e-9)
    return np.where(bad, np.nan, t), np.where(bad, np.nan, h)


def _per_line_mad(values: FloatArray, labels: IntArray, n_lines: int) -> FloatArray:
    """Median absolute value of ``values`` per line (inf for a line without values)."""
    out = np.full(n_lines, np.inf)
    if len(values) == 0:
        return out
    order = np.argsort(labels, kind="stable")
    lab = labels[order]
    v = np.abs(values)[order]
    starts = np.r_[0, np.nonzero(lab[1:] != lab[:-1])[0] + 1]
    ends = np.r_[starts[1:], len(lab)]
    for s0, s1 in zip(starts, ends, strict=True):
        out[lab[s0]] = np.median(v[s0:s1])
    return out


def line_spread(
    points: FloatArray, ring: IntArray, elevation_rad: FloatArray, height_m: FloatArray
) -> FloatArray:
    """Robust spread (1.4826 MAD) of each line's points about its cone, radians (B,); inf for a
    line without points."""
    use = np.nonzero(ring >= 0)[0]
    k = ring[use]
    res = _residual(np.asarray(points, dtype=float)[use], elevation_rad[k], height_m[k])
    return 1.4826 * _per_line_mad(res, k, len(elevation_rad))


def gaps_to_neighbours(elevation_rad: FloatArray) -> FloatArray:
    """Elevation gap of each line (ascending) to its nearest neighbour, radians (B,)."""
    e = np.asarray(elevation_rad, dtype=float)
    if len(e) < 2:
        return np.full(len(e), np.inf)
    d = np.diff(e)
    return np.minimum(np.r_[np.inf, d], np.r_[d, np.inf])


# --- from the point order ------------------------------------------------------------------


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


def _drop_outliers(p: FloatArray, lines: ScanLines) -> ScanLines:
    """Points further from their line's cone than :data:`MAX_RESIDUAL_GAP` of the gap: -1."""
    ring = lines.ring.copy()
    use = np.nonzero(ring >= 0)[0]
    k = ring[use]
    res = _residual(p[use], lines.elevation_rad[k], lines.height_m[k])
    gap = gaps_to_neighbours(lines.elevation_rad)
    finite = np.isfinite(gap)
    gap = np.where(finite, gap, np.median(gap[finite]) if finite.any() else np.inf)
    ring[use[np.abs(res) > MAX_RESIDUAL_GAP * gap[k]]] = -1
    return ScanLines(ring, lines.elevation_rad, lines.height_m, lines.method, lines.seam_rad)


def _residual(points: FloatArray, elevation_rad: FloatArray, height_m: FloatArray) -> FloatArray:
    """Elevation of each point seen from its line's origin minus the line's, radians (N,):
    ``((z - h) / rho - tan e) cos^2 e``, exact to first order (no arctan: this runs on whole
    scans)."""
    rho = np.maximum(np.hypot(points[:, 0], points[:, 1]), 1e-6)
    c = np.cos(elevation_rad)
    return ((points[:, 2] - height_m) / rho - np.tan(elevation_rad)) * c * c


# --- from elevations -----------------------------------------------------------------------


def _lines_from_elevation(
    p: FloatArray, rho: FloatArray, ok: NDArray[np.bool_]
) -> ScanLines | None:
    idx = np.nonzero(ok)[0]
    sub = idx[:: len(idx) // FIT_POINTS + 1] if len(idx) > FIT_POINTS else idx
    q, r = p[sub], rho[sub]
    # pass 1: heights per band of elevation; pass 2: heights of the lines pass 1 found (a laser
    # block's height ends at its last line, not half-way through a band)
    height = _band_heights(q, r)
    e, h = np.zeros(0), np.zeros(0)
    for it in range(2):
        el = np.arctan2(q[:, 2], r)
        for _ in range(2):  # the line a point is on decides its height: a fixed point, twice
            el = np.arctan2(q[:, 2] - height(el), r)
        peaks = _histogram_peaks(el)
        if len(peaks) < MIN_LINES:
            return None
        lab = np.searchsorted((peaks[1:] + peaks[:-1]) / 2, el).astype(np.int64)
        e, h = fit_lines(q, lab, len(peaks), prior_height_m=height(peaks))
        e, h = _merge_close(e, h, np.bincount(lab, minlength=len(e)))
        if len(e) < MIN_LINES:
            return None
        lab = nearest_line(q, e, h)
        e, h = fit_lines(q, lab, len(e), prior_height_m=h)
        e, h = _merge_close(e, h, np.bincount(lab, minlength=len(e)))
        if len(e) < MIN_LINES:
            return None
        if it == 0:  # each line's height from its own neighbourhood (lines k-1..k+1)
            h = _line_heights(q, r, nearest_line(q, e, h), len(e))
        height = _Heights(e, h)
    lab = nearest_line(p[idx], e, h)
    e2, h2 = fit_lines(p[idx], lab, len(e), prior_height_m=h)  # on the final lines
    if np.all(np.isfinite(e2)) and np.all(np.diff(e2) > 0):
        e, h = e2, h2
    ring = np.full(len(p), -1, dtype=np.int64)
    ring[idx] = lab
    return _drop_outliers(p, ScanLines(ring, e, h, "elevation"))


def _merge_close(e: FloatArray, h: FloatArray, counts: IntArray) -> tuple[FloatArray, FloatArray]:
    """Lines sorted by elevation, without empty or nearly empty ones (fewer than
    :data:`MIN_LINE_FRACTION` of the median line's points), and lines that converged onto one
    another (closer than :data:`MIN_LINE_SEPARATION_RAD`) kept once."""
    good = np.isfinite(e) & (counts >= MIN_LINE_FRACTION * np.median(counts[counts > 0]))
    e, h = e[good], h[good]
    order = np.argsort(e)
    e, h = e[order], h[order]
    if len(e) < 2:
        return e, h
    keep = np.r_[True, np.diff(e) >= MIN_LINE_SEPARATION_RAD]
    return e[keep], h[keep]


def _band_heights(q: FloatArray, rho: FloatArray) -> _Heights:
    """Origin height per band of elevation that makes the elevation histogram sharpest
    (searched coarse, then fine, over :data:`HEIGHT_SEARCH_M`)."""
    lo, hi, step = HEIGHT_SEARCH_M
    el0 = np.arctan2(q[:, 2], rho)
    sub = np.nonzero(rho > 1.0)[0]
    band_lo = float(el0[sub].min()) if len(sub) else 0.0
    band = np.floor((el0[sub] - band_lo) / HEIGHT_BAND_RAD).astype(np.int64)
    n_band = int(band.max()) + 1 if len(sub) else 1
    best = np.full(n_band, np.nan)
    for b in range(n_band):
        s = sub[band == b]
        if len(s) < 50:
            continue
        s = s[:: len(s) // 5000 + 1]
        coarse = np.arange(lo, hi + step / 2, 4 * step)
        h_c = coarse[int(np.argmax([_sharpness(q[s, 2], rho[s], hc) for hc in coarse]))]
        fine = np.arange(h_c - 4 * step, h_c + 4.5 * step, step)
        best[b] = fine[int(np.argmax([_sharpness(q[s, 2], rho[s], hc) for hc in fine]))]
    fill = float(np.nanmedian(best)) if np.isfinite(best).any() else 0.0
    best = np.where(np.isfinite(best), best, fill)
    centres = band_lo + (np.arange(n_band) + 0.5) * HEIGHT_BAND_RAD
    return _Heights(np.asarray(centres, dtype=np.float64), best)


def _line_heights(q: FloatArray, rho: FloatArray, lab: IntArray, n_lines: int) -> FloatArray:
    """Origin height of each line: the one that makes the elevation histogram of the points of
    lines k-1..k+1 sharpest (coarse, then fine, over :data:`HEIGHT_SEARCH_M`)."""
    lo, hi, step = HEIGHT_SEARCH_M
    coarse = np.arange(lo, hi + step / 2, 4 * step)
    order = np.argsort(lab, kind="stable")
    starts = np.searchsorted(lab[order], np.arange(n_lines + 1))
    out = np.zeros(n_lines)
    for k in range(n_lines):
        s = order[starts[max(k - 1, 0)] : starts[min(k + 2, n_lines)]]
        s = s[:: len(s) // 3000 + 1]
        if len(s) < 20:
            out[k] = np.nan
            continue
        z, r = q[s, 2], rho[s]
        h_c = coarse[int(np.argmax([_sharpness(z, r, hc) for hc in coarse]))]
        fine = np.arange(h_c - 4 * step, h_c + 4.5 * step, step)
        out[k] = fine[int(np.argmax([_sharpness(z, r, hc) for hc in fine]))]
    fill = float(np.nanmedian(out)) if np.isfinite(out).any() else 0.0
    return np.where(np.isfinite(out), out, fill)


def _sharpness(z: FloatArray, rho: FloatArray, height_m: float) -> float:
    """How peaked the elevation histogram seen from ``height_m`` is (sum of squared counts)."""
    e = np.arctan2(z - height_m, rho)
    c = np.bincount(np.floor((e - e.min()) / HISTOGRAM_BIN_RAD).astype(np.int64))
    return float((c.astype(float) ** 2).sum())


@dataclass(frozen=True)
class _Heights:
    """Origin height as a function of elevation (piecewise linear between band centres)."""

    centres_rad: FloatArray
    heights_m: FloatArray

    def __call__(self, elevation_rad: FloatArray) -> FloatArray:
        return np.interp(elevation_rad, self.centres_rad, self.heights_m)


def _histogram_peaks(el: FloatArray) -> FloatArray:
    """Elevations (ascending) of the lines: peaks of the elevation histogram at least
    :data:`MIN_LINE_SEPARATION_RAD` apart, each holding a fair share of the points."""
    pad = 20  # empty bins either side: the top and bottom lines peak inside the histogram
    lo = float(el.min()) - pad * HISTOGRAM_BIN_RAD
    bins = np.floor((el - lo) / HISTOGRAM_BIN_RAD).astype(np.int64)
    c = np.bincount(bins, minlength=int(bins.max()) + pad + 1).astype(float)
    kernel = np.exp(-0.5 * (np.arange(-6, 7) / 2.0) ** 2)
    smooth = np.convolve(c, kernel / kernel.sum(), mode="same")
    is_peak = np.r_[False, (smooth[1:-1] > smooth[:-2]) & (smooth[1:-1] >= smooth[2:]), False]
    cand = np.nonzero(is_peak)[0]
    if len(cand) == 0:
        return np.zeros(0)
    sep = max(round(MIN_LINE_SEPARATION_RAD / HISTOGRAM_BIN_RAD), 1)
    # strongest first, suppressing weaker peaks within the separation
    chosen: list[int] = []
    taken = np.zeros(len(smooth), dtype=bool)
    for k in cand[np.argsort(-smooth[cand])]:
        if taken[k]:
            continue
        chosen.append(int(k))
        taken[max(k - sep, 0) : k + sep + 1] = True
    chosen_arr = np.sort(np.asarray(chosen))
    heights = smooth[chosen_arr]
    # a line holds a fair share of the points: drop peaks far below the typical one
    strong = heights >= 0.1 * np.median(heights)
    chosen_arr = chosen_arr[strong]
    return lo + (chosen_arr + 0.5) * HISTOGRAM_BIN_RAD
