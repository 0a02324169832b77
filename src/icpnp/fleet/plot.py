"""Time-series panels as inline SVG (no plotting library, no script): values over time with
sigma bands, coloured points and vertical markers, for ``monitor.html`` and ``summary.html``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape

import numpy as np

VERDICT_COLORS = {"PASS": "#15803d", "WARN": "#d97706", "FAIL": "#b91c1c", "SKIPPED": "#9ca3af"}
"""Point colours by verdict (the monitor's windows that were not calibrated: SKIPPED)."""


def nice_ticks(lo: float, hi: float, max_ticks: int = 5, min_step: float = 0.0) -> list[float]:
    """Round-number ticks in [lo, hi] (steps 1, 2, 5 times a power of ten, at least
    ``min_step``)."""
    span = hi - lo if hi > lo else max(abs(lo), 1.0)
    raw = max(span / max_ticks, min_step, 1e-12)
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw * (1 - 1e-9))
    step = max(step, min_step)
    first = math.ceil(lo / step - 1e-9)
    return [k * step for k in range(first, math.floor(hi / step + 1e-9) + 1)]


def tick_text(value: float, ticks: Sequence[float]) -> str:
    """A tick's label with as many decimals as the ticks' step needs (no "-0.00")."""
    step = ticks[1] - ticks[0] if len(ticks) > 1 else abs(value) or 1.0
    digits = max(0, -math.floor(math.log10(step) + 1e-9))
    text = f"{value:.{digits}f}"
    return "0" if float(text) == 0 else text


@dataclass
class Marker:
    """A vertical line at ``x`` (a change's onset or alarm, a knock)."""

    x: float
    label: str
    color: str = "#7c3aed"
    dashed: bool = False


@dataclass
class Panel:
    """One axis of a series: ``y`` over ``x`` with ``band`` (half-width, same units) around it.

    ``colors``: one colour per point (by verdict); ``band``: None for no band; ``truth``: an
    optional reference line (x, y) drawn in grey (a simulation's true value); ``trusted``: per
    point, whether it sets the y range (None: all). An untrusted point (a FAIL result, which
    may be anywhere) is drawn hollow, held at the plot's edge when it lies beyond it, and is
    not joined by the line.
    """

    title: str
    unit: str
    x: Sequence[float]
    y: Sequence[float]
    band: Sequence[float] | None = None
    colors: Sequence[str] | None = None
    markers: list[Marker] = field(default_factory=list)
    truth: tuple[Sequence[float], Sequence[float]] | None = None
    x_label: str = "time, s"
    trusted: Sequence[bool] | None = None


def panel_svg(p: Panel, width: int = 460, height: int = 200) -> str:
    """The panel as an ``<svg>`` element (empty axes when it has no finite value)."""
    x = np.asarray(p.x, float)
    y = np.asarray(p.y, float)
    band = np.asarray(p.band, float) if p.band is not None else np.zeros_like(y)
    finite = np.isfinite(x) & np.isfinite(y)
    trusted = np.asarray(p.trusted, bool) if p.trusted is not None else np.ones(len(x), bool)
    ok = finite & trusted
    if not ok.any():
        ok = finite
    loose = finite & ~ok
    left, right, top, bottom = 62, 12, 22, 34
    pw, ph = width - left - right, height - top - bottom
    xs = list(x[finite]) + [m.x for m in p.markers]
    if p.truth is not None:
        xs += list(p.truth[0])
    lo_y = y[ok] - np.where(np.isfinite(band[ok]), band[ok], 0.0)
    hi_y = y[ok] + np.where(np.isfinite(band[ok]), band[ok], 0.0)
    ys = list(lo_y) + list(hi_y) + (list(p.truth[1]) if p.truth is not None else [])
    x0, x1 = (min(xs), max(xs)) if xs else (0.0, 1.0)
    y0, y1 = (min(ys), max(ys)) if ys else (-1.0, 1.0)
    if x1 - x0 < 1e-12:
        x0, x1 = x0 - 0.5, x1 + 0.5
    pad = max(y1 - y0, 1e-9) * 0.08
    y0, y1 = y0 - pad, y1 + pad

    def sx(v: float) -> float:
        return left + (v - x0) / (x1 - x0) * pw

    def sy(v: float) -> float:
        return top + (y1 - v) / (y1 - y0) * ph

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" role="img" aria-label="{escape(p.title)}">',
        f'<text x="{left}" y="14" font-size="13" font-weight="600">{escape(p.title)}'
        f' <tspan font-weight="400" fill="#555">({escape(p.unit)})</tspan></text>',
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#ccc"/>',
    ]
    yticks = nice_ticks(y0, y1, 5)
    for t in yticks:
        yy = sy(t)
        out.append(
            f'<line x1="{left}" x2="{left + pw}" y1="{yy:.1f}" y2="{yy:.1f}" stroke="#eee"/>'
            f'<text x="{left - 4}" y="{yy + 4:.1f}" font-size="10" text-anchor="end">'
            f"{tick_text(t, yticks)}</text>"
        )
    xticks = nice_ticks(x0, x1, 6)
    for t in xticks:
        xx = sx(t)
        out.append(
            f'<text x="{xx:.1f}" y="{top + ph + 14}" font-size="10" text-anchor="middle">'
            f"{tick_text(t, xticks)}</text>"
        )
    out.append(
        f'<text x="{left + pw / 2}" y="{height - 4}" font-size="10" text-anchor="middle" '
        f'fill="#555">{escape(p.x_label)}</text>'
    )
    idx = np.nonzero(ok)[0]
    if p.band is not None and len(idx) >= 2:
        upper = [f"{sx(x[i]):.1f},{sy(y[i] + band[i]):.1f}" for i in idx if np.isfinite(band[i])]
        lower = [f"{sx(x[i]):.1f},{sy(y[i] - band[i]):.1f}" for i in idx if np.isfinite(band[i])]
        if upper:
            pts = " ".join(upper + lower[::-1])
            out.append(f'<polygon points="{pts}" fill="#93c5fd" fill-opacity="0.45"/>')
    if p.truth is not None and len(p.truth[0]) >= 2:
        pts = " ".join(f"{sx(a):.1f},{sy(b):.1f}" for a, b in zip(*p.truth, strict=True))
        out.append(
            f'<polyline points="{pts}" fill="none" stroke="#6b7280" stroke-dasharray="4 3"/>'
        )
    if len(idx) >= 2:
        pts = " ".join(f"{sx(x[i]):.1f},{sy(y[i]):.1f}" for i in idx)
        out.append(f'<polyline points="{pts}" fill="none" stroke="#2563eb" stroke-width="1"/>')
    for i in idx:
        c = p.colors[int(i)] if p.colors is not None else "#2563eb"
        out.append(f'<circle cx="{sx(x[i]):.1f}" cy="{sy(y[i]):.1f}" r="2.6" fill="{c}"/>')
    for i in np.nonzero(loose)[0]:
        c = p.colors[int(i)] if p.colors is not None else "#2563eb"
        yy = sy(float(np.clip(y[i], y0, y1)))
        out.append(
            f'<circle cx="{sx(x[i]):.1f}" cy="{yy:.1f}" r="2.8" fill="none" stroke="{c}">'
            f"<title>{y[i]:.4g}</title></circle>"
        )
    for m in p.markers:
        xx = sx(m.x)
        dash = ' stroke-dasharray="5 3"' if m.dashed else ""
        out.append(
            f'<line x1="{xx:.1f}" x2="{xx:.1f}" y1="{top}" y2="{top + ph}" stroke="{m.color}"'
            f'{dash} stroke-width="1.5"><title>{escape(m.label)}</title></line>'
        )
    out.append("</svg>")
    return "".join(out)


__all__ = ["VERDICT_COLORS", "Marker", "Panel", "nice_ticks", "panel_svg", "tick_text"]
