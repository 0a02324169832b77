"""Scan lines by clustering elevations, for clouds in any order (see :mod:`icpnp.rings`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpnp.rings.lines import (
    FIT_POINTS,
    MIN_LINE_FRACTION,
    MIN_LINE_SEPARATION_RAD,
    MIN_LINES,
    ScanLines,
    _drop_outliers,
    fit_lines,
    nearest_line,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

HISTOGRAM_BIN_RAD = float(np.radians(0.01))
"""Bin of the elevation histogram that clustering looks for lines in."""

HEIGHT_SEARCH_M = (-0.4, 0.4, 0.01)
"""Range and step of the laser origin heights tried when clustering (metres)."""

HEIGHT_BAND_RAD = float(np.radians(2.0))
"""Clustering estimates one origin height per band of this many degrees of elevation."""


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
