"""The convergence curve: cost per iteration on a log axis, as a PNG (OpenCV) and as inline SVG.

No plotting library: one layout (ticks, polylines in pixel coordinates) feeds two small renderers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from html import escape

import cv2
import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]

STAGE_NAMES = {0: "coarse stage", 1: "fine stage"}
COLORS = ("#2563eb", "#ea580c", "#16a34a", "#9333ea")
METRICS = (
    ("cost", "objective cost", "robust cost of the solver's objective (lower is better)"),
    ("cost_px", "mean distance to mask, px", "mean distance of the projected points to the mask"),
)


@dataclass
class Series:
    """One line of a chart: x (iteration, all stages in order) and y (> 0) values."""

    label: str
    x: list[float]
    y: list[float]
    color: str


@dataclass
class Chart:
    """A log-y line chart."""

    title: str
    ylabel: str
    series: list[Series]
    xlabel: str = "iteration (stages in order)"
    separators: list[float] = field(default_factory=list)


def convergence_charts(history: list[dict[str, float]]) -> list[Chart]:
    """One chart per recorded metric (``cost``, ``cost_px``), a line per solver stage.

    Records are numbered in the order the solver made them (the fine stage follows the coarse
    one); non-finite or non-positive values are left out of the log axis.
    """
    charts = []
    for key, ylabel, title in METRICS:
        by_stage: dict[int, Series] = {}
        separators: list[float] = []
        for k, rec in enumerate(history):
            v = rec.get(key)
            if v is None or not math.isfinite(v) or v <= 0:
                continue
            stage = int(rec.get("stage", 0))
            if stage not in by_stage:
                name = STAGE_NAMES.get(stage, f"stage {stage}") if "stage" in rec else "solve"
                color = COLORS[len(by_stage) % len(COLORS)]
                by_stage[stage] = Series(name, [], [], color)
                if len(by_stage) > 1:
                    separators.append(k - 0.5)
            by_stage[stage].x.append(float(k))
            by_stage[stage].y.append(float(v))
        if by_stage:
            xlabel = "iteration (stages in order)" if len(by_stage) > 1 else "iteration"
            charts.append(Chart(title, ylabel, list(by_stage.values()), xlabel, separators))
    return charts


def _fmt(v: float) -> str:
    if v == 0 or 1e-3 <= abs(v) < 1e5:
        return f"{v:g}"
    mant, exp = f"{v:.0e}".split("e")
    return f"{mant}e{int(exp)}"


def log_ticks(lo: float, hi: float) -> list[float]:
    """Tick values of a log axis spanning [lo, hi]: decades, plus 2 and 5 on short ranges."""
    k0, k1 = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    decades = k1 - k0
    mult = (1.0, 2.0, 5.0) if decades <= 3 else (1.0,)
    ticks = [m * 10.0**k for k in range(k0, k1 + 1) for m in mult]
    ticks = [t for t in ticks if lo <= t <= hi]
    if len(ticks) < 2:
        ticks = [m * 10.0**k for k in range(k0, k1 + 1) for m in range(1, 10)]
        ticks = [t for t in ticks if lo <= t <= hi] or [lo, hi]
    step = max(1, math.ceil(len(ticks) / 8))
    return ticks[::step]


def linear_ticks(lo: float, hi: float, max_ticks: int = 8) -> list[float]:
    """Round-number ticks in [lo, hi]."""
    span = max(hi - lo, 1.0)
    step = next(
        s * 10**e for e in range(0, 8) for s in (1, 2, 5) if span / (s * 10**e) <= max_ticks
    )
    start = math.ceil(lo / step) * step
    return [float(t) for t in np.arange(start, hi + 1e-9, step)]


@dataclass
class Layout:
    """A chart in pixel coordinates (origin top left)."""

    width: int
    height: int
    plot: tuple[float, float, float, float]
    xticks: list[tuple[float, str]]
    yticks: list[tuple[float, str]]
    lines: list[tuple[str, list[tuple[float, float]], str]]
    separators: list[float]


def layout(chart: Chart, width: int, height: int) -> Layout:
    """Place the axes, ticks and lines of ``chart`` in a ``width`` x ``height`` picture."""
    xs = [x for s in chart.series for x in s.x]
    ys = [y for s in chart.series for y in s.y]
    x_lo, x_hi = min(xs), max(max(xs), min(xs) + 1.0)
    pad = 0.06 * max(math.log10(max(ys)) - math.log10(min(ys)), 0.3)
    ly_lo, ly_hi = math.log10(min(ys)) - pad, math.log10(max(ys)) + pad
    x0, y0, x1, y1 = 78.0, 40.0, width - 24.0, height - 52.0

    def px(x: float) -> float:
        return x0 + (x - x_lo) / (x_hi - x_lo) * (x1 - x0)

    def py(y: float) -> float:
        return y1 - (math.log10(y) - ly_lo) / (ly_hi - ly_lo) * (y1 - y0)

    return Layout(
        width,
        height,
        (x0, y0, x1, y1),
        [(px(t), _fmt(t)) for t in linear_ticks(x_lo, x_hi)],
        [(py(t), _fmt(t)) for t in log_ticks(10**ly_lo, 10**ly_hi)],
        [
            (s.color, [(px(x), py(y)) for x, y in zip(s.x, s.y, strict=True)], s.label)
            for s in chart.series
        ],
        [px(x) for x in chart.separators],
    )


def _bgr(color: str) -> tuple[int, int, int]:
    r, g, b = (int(color[i : i + 2], 16) for i in (1, 3, 5))
    return (b, g, r)


def chart_png(chart: Chart, width: int = 760, height: int = 300) -> Image:
    """The chart drawn with OpenCV (2x supersampled), BGR."""
    ss = 2
    lay = layout(chart, width, height)
    img = np.full((height * ss, width * ss, 3), 255, np.uint8)
    font, grey, ink = cv2.FONT_HERSHEY_SIMPLEX, (200, 200, 200), (60, 60, 60)
    x0, y0, x1, y1 = (round(v * ss) for v in lay.plot)

    def text(s: str, x: float, y: float, scale: float = 0.42, align: str = "l") -> None:
        (tw, th), _ = cv2.getTextSize(s, font, scale * ss, ss)
        dx = {"l": 0, "c": tw / 2, "r": tw}[align]
        org = (round(x * ss - dx), round(y * ss + th / 2))
        cv2.putText(img, s, org, font, scale * ss, ink, ss, cv2.LINE_AA)

    for y, label in lay.yticks:
        cv2.line(img, (x0, round(y * ss)), (x1, round(y * ss)), (235, 235, 235), ss)
        text(label, lay.plot[0] - 8, y, align="r")
    for x, label in lay.xticks:
        cv2.line(img, (round(x * ss), y1), (round(x * ss), y1 + 5 * ss), ink, ss)
        text(label, x, lay.plot[3] + 16, align="c")
    for x in lay.separators:
        for yy in range(y0, y1, 12 * ss):
            cv2.line(img, (round(x * ss), yy), (round(x * ss), yy + 6 * ss), grey, ss)
    cv2.rectangle(img, (x0, y0), (x1, y1), ink, ss)
    for color, pts, _ in lay.lines:
        poly = np.array([[round(u * ss), round(v * ss)] for u, v in pts], np.int32)
        cv2.polylines(img, [poly.reshape(-1, 1, 2)], False, _bgr(color), 2 * ss, cv2.LINE_AA)
        for p in poly:
            cv2.circle(img, (int(p[0]), int(p[1])), 3 * ss, _bgr(color), -1, cv2.LINE_AA)
    text(chart.title, lay.plot[0], 18, scale=0.5)
    text(chart.xlabel, (lay.plot[0] + lay.plot[2]) / 2, height - 14, align="c")
    lx = lay.plot[2] - 10
    for color, _, label in reversed(lay.lines):
        (tw, _), _ = cv2.getTextSize(label, font, 0.42 * ss, ss)
        lx -= tw / ss + 30
        cy = round(18 * ss)
        cv2.line(img, (round(lx * ss), cy), (round((lx + 18) * ss), cy), _bgr(color), 3 * ss)
        text(label, lx + 22, 18)
    small = np.asarray(cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA), np.uint8)
    return _with_ylabel(small, chart.ylabel)


def _with_ylabel(img: Image, label: str) -> Image:
    """Write ``label`` rotated 90 degrees along the left edge."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(label, font, 0.42, 1)
    strip = np.full((th + base + 6, img.shape[0], 3), 255, np.uint8)
    x = max((img.shape[0] - tw) // 2, 0)
    cv2.putText(strip, label, (x, th + 2), font, 0.42, (60, 60, 60), 1, cv2.LINE_AA)
    rot = cv2.rotate(strip, cv2.ROTATE_90_COUNTERCLOCKWISE)
    w = min(rot.shape[1], 22)
    img[:, 2 : 2 + w] = np.minimum(img[:, 2 : 2 + w], rot[:, :w])
    return img


def stack(images: list[Image]) -> Image:
    """Pictures of the same width one above the other."""
    return np.vstack(images) if images else np.full((1, 1, 3), 255, np.uint8)


def chart_svg(chart: Chart, width: int = 760, height: int = 300) -> str:
    """The chart as an inline ``<svg>`` element (text escaped, no external resources)."""
    lay = layout(chart, width, height)
    x0, y0, x1, y1 = lay.plot
    out = [
        f'<svg class="chart" viewBox="0 0 {width} {height}" width="100%" role="img" '
        f'aria-label="{escape(chart.title)}">',
        f'<text x="{x0:.1f}" y="20" class="ct">{escape(chart.title)}</text>',
    ]
    for y, label in lay.yticks:
        out.append(f'<line x1="{x0:.1f}" y1="{y:.1f}" x2="{x1:.1f}" y2="{y:.1f}" class="grid"/>')
        out.append(
            f'<text x="{x0 - 8:.1f}" y="{y + 4:.1f}" text-anchor="end">{escape(label)}</text>'
        )
    for x, label in lay.xticks:
        out.append(f'<line x1="{x:.1f}" y1="{y1:.1f}" x2="{x:.1f}" y2="{y1 + 5:.1f}" class="ax"/>')
        out.append(
            f'<text x="{x:.1f}" y="{y1 + 20:.1f}" text-anchor="middle">{escape(label)}</text>'
        )
    for x in lay.separators:
        out.append(f'<line x1="{x:.1f}" y1="{y0:.1f}" x2="{x:.1f}" y2="{y1:.1f}" class="sep"/>')
    out.append(
        f'<rect x="{x0:.1f}" y="{y0:.1f}" width="{x1 - x0:.1f}" height="{y1 - y0:.1f}" '
        'class="frame"/>'
    )
    for color, pts, _ in lay.lines:
        path = " ".join(f"{u:.1f},{v:.1f}" for u, v in pts)
        out.append(f'<polyline points="{path}" stroke="{color}" class="line"/>')
        out += [f'<circle cx="{u:.1f}" cy="{v:.1f}" r="2.5" fill="{color}"/>' for u, v in pts]
    lx = x1
    for color, _, label in reversed(lay.lines):
        lx -= 7.2 * len(label) + 34
        out.append(
            f'<line x1="{lx:.1f}" y1="16" x2="{lx + 18:.1f}" y2="16" stroke="{color}" '
            'stroke-width="3"/>'
        )
        out.append(f'<text x="{lx + 23:.1f}" y="20">{escape(label)}</text>')
    cx, cy = (x0 + x1) / 2, height - 12
    out.append(
        f'<text x="{cx:.1f}" y="{cy:.1f}" text-anchor="middle">{escape(chart.xlabel)}</text>'
    )
    my = (y0 + y1) / 2
    out.append(
        f'<text x="14" y="{my:.1f}" text-anchor="middle" '
        f'transform="rotate(-90 14 {my:.1f})">{escape(chart.ylabel)}</text>'
    )
    out.append("</svg>")
    return "\n".join(out)
