"""Scan lines as cones from each laser's origin height: the line model, its fit, and the
assignment of points to lines (see :mod:`icpnp.rings`)."""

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

MAX_HEIGHT_DEVIATION_M = 0.15
"""A line's fitted origin height further than this from the median line's is not believed (a
line mostly on flat ground fits ``h`` = the ground's height, ``e`` = 0 when its ranges vary, as
after motion compensation): it takes its neighbours' height (the HDL-64E's differ by <= 0.1 m)."""

MIN_LINE_SEPARATION_RAD = float(np.radians(0.12))
"""Two lines are never closer than this in elevation (the HDL-64E's are >= 0.25 degrees apart)."""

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

FIT_POINTS = 20_000
"""Lines are fitted on a regular subsample of at most this many points."""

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
    sigma of their line's elevation (sigma from the mean absolute residual). The height is
    observable only from a line's points at different ranges (through 1/rho): a line whose points
    all lie at about one range (a ring on the ground) takes the height of its neighbours in
    elevation whose is observable (or ``prior_height_m``), and only its elevation is fitted.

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
