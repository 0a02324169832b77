"""A batch's tables (``results.parquet``, ``results.csv``) and its page (``summary.html``).

Both tables have the columns of :data:`COLUMNS`, one row per recording of the manifest; the page
plots each rig's camera pose over time (roll, pitch, yaw in degrees; x, y, z in metres; each with
its ±1σ bar), points coloured by verdict, and lists every recording with a link to its
report. The page is self-contained: inline SVG and CSS, no script, nothing fetched.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from html import escape
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from icpnp import __version__
from icpnp.dataset.files import atomic_write_bytes, atomic_write_text
from icpnp.fleet import tables
from icpnp.fleet.manifest import Manifest, TimeKind
from icpnp.fleet.plot import VERDICT_COLORS, nice_ticks, tick_text

_XYZ, _RPY = ("x", "y", "z"), ("roll", "pitch", "yaw")
COLUMNS: tuple[tuple[str, str], ...] = (
    ("id", "str"),
    ("rig", "str"),
    ("time", "str"),
    ("time_s", "float"),
    ("path", "str"),
    ("status", "str"),
    ("verdict", "str"),
    ("reasons", "str"),
    ("error", "str"),
    ("method", "str"),
    *((f"translation_{a}_m", "float") for a in _XYZ),
    *((f"quat_xyzw_{a}", "float") for a in ("x", "y", "z", "w")),
    *((f"camera_{a}_m", "float") for a in _XYZ),
    *((f"camera_{a}_deg", "float") for a in _RPY),
    *((f"sigma_camera_{a}_m", "float") for a in _XYZ),
    *((f"sigma_camera_{a}_deg", "float") for a in _RPY),
    *((f"sigma_{a}_deg", "float") for a in _RPY),
    *((f"sigma_{a}_m", "float") for a in _XYZ),
    ("mean_iou", "float"),
    ("mean_edge_rms_px", "float"),
    ("n_observations", "int"),
    ("converged", "bool"),
    ("read_s", "float"),
    ("extraction_s", "float"),
    ("solve_s", "float"),
    ("total_s", "float"),
    ("cpu_s", "float"),
    ("worker", "str"),
    ("attempts", "int"),
    ("finished_utc", "str"),
    ("icpnp_version", "str"),
    ("results_folder", "str"),
)
"""The tables' columns and their kinds. ``time``: as the manifest gives it, ``time_s``: in
seconds (POSIX seconds for a datetime). ``status``: done, bad-input, error, worker-died
(:mod:`icpnp.fleet.batch`); ``verdict`` (PASS, WARN, FAIL) and ``reasons`` (the verdict's, joined
by ``; ``) for a done row, ``error`` for the others. ``translation_*_m``, ``quat_xyzw_*``:
T_cam_lidar. ``camera_*``: the camera's pose in the lidar frame and ``sigma_camera_*`` its
standard deviations; ``sigma_*_deg``, ``sigma_*_m``: the estimate's own (about the lidar axes,
as extrinsic.yaml gives them; see :func:`icpnp.fleet.batch.result_columns`). ``*_s``: seconds
per stage on the worker (``total_s``: the whole task; ``cpu_s``: the CPU time the worker
process spent on it, all threads: what a recording costs whatever else shares the cores).
``results_folder``: relative to RESULTS."""
COUNT_KEYS = ("PASS", "WARN", "FAIL", "bad-input", "error", "worker-died")


def table_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows cut to :data:`COLUMNS` (in order), missing values as None."""
    return [{name: tables.cell(row.get(name), kind) for name, kind in COLUMNS} for row in rows]


def parquet_bytes(rows: Sequence[dict[str, Any]]) -> bytes:
    """The rows (:func:`table_rows`) as a Parquet file with the schema of :data:`COLUMNS`."""
    return tables.parquet_bytes(rows, COLUMNS)


def csv_text(rows: Sequence[dict[str, Any]]) -> str:
    """The rows (:func:`table_rows`) as CSV (:func:`icpnp.fleet.tables.csv_text`)."""
    return tables.csv_text(rows, COLUMNS)


def status_counts(rows: Iterable[dict[str, Any]]) -> dict[str, int]:
    """Recordings per outcome: a done row counts under its verdict, the others under their
    status (:data:`COUNT_KEYS`, in that order, zeros included)."""
    counts = dict.fromkeys(COUNT_KEYS, 0)
    for row in rows:
        key = row.get("verdict") if row.get("status") == "done" else row.get("status")
        counts[str(key)] = counts.get(str(key), 0) + 1
    return counts


def write_outputs(out: Path, manifest: Manifest, rows: list[dict[str, Any]]) -> dict[str, Path]:
    """Write results.parquet, results.csv and summary.html into ``out`` (each atomically)."""
    table = table_rows(rows)
    files = {"parquet": out / "results.parquet", "csv": out / "results.csv"}
    atomic_write_bytes(files["parquet"], parquet_bytes(table))
    atomic_write_text(files["csv"], csv_text(table))
    files["summary"] = out / "summary.html"
    atomic_write_text(files["summary"], render_summary(manifest, table, out))
    return files


# -- the plots ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Point:
    """One recording in a plot: x (time axis), value and its 1σ, verdict, tooltip text."""

    x: float
    y: float
    sigma: float | None
    verdict: str
    label: str


_TIME_STEPS_S: tuple[int, ...] = (1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600)
_TIME_STEPS_S += (7200, 10800, 21600, 43200, 86400, 172800, 259200, 604800, 1209600, 2592000)
_TIME_STEPS_S += (7776000,)
_TIME_STEPS_S += (31536000,)


def time_ticks(lo_s: float, hi_s: float, max_ticks: int = 4) -> list[tuple[float, str]]:
    """Ticks of a UTC datetime axis spanning POSIX seconds [lo_s, hi_s], as (seconds, text):
    steps of round durations (a minute, an hour, a day, ...), labelled by the step's scale."""
    span = max(hi_s - lo_s, 1.0)
    year = _TIME_STEPS_S[-1]
    step = next((s for s in _TIME_STEPS_S if span / s <= max_ticks), year * math.ceil(span / year))
    fmt = "%Y-%m-%d" if step >= 86400 else "%m-%d %H:%M" if step >= 60 else "%H:%M:%S"
    first = math.ceil(lo_s / step)
    ticks = [k * step for k in range(first, int(hi_s // step) + 1)]
    return [(float(t), datetime.fromtimestamp(t, timezone.utc).strftime(fmt)) for t in ticks]


_W, _H = 380, 200
_PLOT = (62.0, 28.0, _W - 28.0, _H - 34.0)  # x0, y0, x1, y1


def _y_range(points: Sequence[Point]) -> tuple[float, float]:
    """The PASS and WARN values with their ±1σ (every value when there is no PASS or WARN): a
    FAIL result, which may be anywhere (a wrong minimum 170 deg away), runs off the plot (clipped,
    listed in the table) rather than squash the trusted points into a line."""
    trusted = [p for p in points if p.verdict != "FAIL"] or list(points)
    lows = [p.y - (p.sigma or 0.0) if p.verdict != "FAIL" else p.y for p in trusted]
    highs = [p.y + (p.sigma or 0.0) if p.verdict != "FAIL" else p.y for p in trusted]
    lo, hi = min(lows), max(highs)
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(lo) * 0.01, 1e-3)
    return lo - pad, hi + pad


@dataclass(frozen=True)
class _Scale:
    """Values [lo, hi] onto pixels [a, b] (b < a for a y axis: pixels grow downwards)."""

    lo: float
    hi: float
    a: float
    b: float

    def __call__(self, value: float) -> float:
        return self.a + (value - self.lo) / (self.hi - self.lo) * (self.b - self.a)


def _x_scale(
    points: Sequence[Point], time_kind: TimeKind
) -> tuple[_Scale, list[tuple[float, str]]]:
    """The time axis of a plot and its ticks (dates, seconds or row numbers)."""
    lo, hi = min(p.x for p in points), max(p.x for p in points)
    if hi - lo <= 0:
        half = 3600.0 if time_kind == "datetime" else 1.0
        lo, hi = lo - half, hi + half
    pad = 0.08 * (hi - lo)
    scale = _Scale(lo - pad, hi + pad, _PLOT[0], _PLOT[2])
    if time_kind == "datetime":
        return scale, time_ticks(scale.lo, scale.hi)
    values = nice_ticks(scale.lo, scale.hi, 5, 1.0 if time_kind == "order" else 0.0)
    return scale, [(v, tick_text(v, values)) for v in values]


def _frame_svg(title: str, sx: _Scale, sy: _Scale, xticks: list[tuple[float, str]]) -> list[str]:
    """Title, grid lines, ticks and their labels, and the plot's border."""
    x0, y0, x1, y1 = _PLOT
    yvalues = nice_ticks(sy.lo, sy.hi, 4)
    out = [f'<text x="{x0}" y="17" class="ct">{escape(title)}</text>']
    for v in yvalues:
        y = sy(v)
        out.append(f'<line x1="{x0}" y1="{y:.1f}" x2="{x1}" y2="{y:.1f}" class="grid"/>')
        label = escape(tick_text(v, yvalues))
        out.append(f'<text x="{x0 - 6}" y="{y + 4:.1f}" text-anchor="end">{label}</text>')
    for v, label in xticks:
        x = sx(v)
        out.append(f'<line x1="{x:.1f}" y1="{y1}" x2="{x:.1f}" y2="{y1 + 4}" class="ax"/>')
        out.append(f'<text x="{x:.1f}" y="{y1 + 17}" text-anchor="middle">{escape(label)}</text>')
    out.append(
        f'<rect x="{x0}" y="{y0}" width="{x1 - x0:.1f}" height="{y1 - y0:.1f}" class="frame"/>'
    )
    return out


def _marks_svg(points: Sequence[Point], sx: _Scale, sy: _Scale, unit: str) -> list[str]:
    """The trend line, the ±1σ bars and the points (a tooltip each)."""
    line = " ".join(f"{sx(p.x):.1f},{sy(p.y):.1f}" for p in points)
    out = [f'<polyline points="{line}" class="trend"/>']
    for p in points:
        if p.sigma is not None and math.isfinite(p.sigma):
            x, ya, yb = sx(p.x), sy(p.y - p.sigma), sy(p.y + p.sigma)
            color = VERDICT_COLORS.get(p.verdict, "#6b7280")
            out.append(
                f'<path d="M{x:.1f},{ya:.1f}V{yb:.1f}M{x - 3:.1f},{ya:.1f}h6M{x - 3:.1f},'
                f'{yb:.1f}h6" stroke="{color}" class="bar"/>'
            )
    for p in points:
        color = VERDICT_COLORS.get(p.verdict, "#6b7280")
        sigma = f" ± {p.sigma:.4g}" if p.sigma is not None else ""
        tip = escape(f"{p.label}: {p.y:.5g}{sigma} {unit} ({p.verdict})")
        out.append(
            f'<circle cx="{sx(p.x):.1f}" cy="{sy(p.y):.1f}" r="3.6" fill="{color}">'
            f"<title>{tip}</title></circle>"
        )
    return out


def chart_svg(
    title: str, points: Sequence[Point], time_kind: TimeKind, clip_id: str, unit: str
) -> str:
    """One quantity of one rig over time: points coloured by verdict, ±1σ bars, a thin line
    in time order; an inline ``<svg>`` (text escaped; ``clip_id`` unique in the page)."""
    x0, y0, x1, y1 = _PLOT
    sx, xticks = _x_scale(points, time_kind)
    sy = _Scale(*_y_range(points), y1, y0)
    clip = (
        f'<defs><clipPath id="{clip_id}"><rect x="{x0}" y="{y0}" width="{x1 - x0:.1f}" '
        f'height="{y1 - y0:.1f}"/></clipPath></defs>'
    )
    return "\n".join(
        [
            f'<svg class="chart" viewBox="0 0 {_W} {_H}" role="img" aria-label="{escape(title)}">',
            clip,
            *_frame_svg(title, sx, sy, xticks),
            f'<g clip-path="url(#{clip_id})">',
            *_marks_svg(points, sx, sy, unit),
            "</g></svg>",
        ]
    )


QUANTITIES = (
    *((f"camera_{a}_deg", f"sigma_camera_{a}_deg", f"{a}, deg", "deg") for a in _RPY),
    *((f"camera_{a}_m", f"sigma_camera_{a}_m", f"{a}, m", "m") for a in _XYZ),
)
"""The plotted columns: (value, its sigma, title, unit)."""
_WRAPPING = ("camera_roll_deg", "camera_yaw_deg")  # in [-180, 180]: unwrapped along the time axis


def _x_of(row: dict[str, Any], index: int, time_kind: TimeKind) -> float:
    return float(index + 1) if time_kind == "order" else float(row["time_s"])


def rig_points(
    rows: Sequence[tuple[int, dict[str, Any]]], time_kind: TimeKind
) -> dict[str, list[Point]]:
    """The plotted column -> points of one rig's done rows (``(manifest index, row)``), in
    time order; roll and yaw unwrapped so that a camera looking backwards does not jump
    between +180 and -180."""
    done = [(i, r) for i, r in rows if r["status"] == "done" and r.get("camera_x_m") is not None]
    done.sort(key=lambda item: _x_of(item[1], item[0], time_kind))
    out: dict[str, list[Point]] = {}
    for value, sigma, _, _ in QUANTITIES:
        ys = np.array([float(r[value]) for _, r in done])
        if value in _WRAPPING and len(ys):
            ys = np.unwrap(ys, period=360.0)
        out[value] = [
            Point(_x_of(r, i, time_kind), float(y), r.get(sigma), str(r["verdict"]), r["id"])
            for (i, r), y in zip(done, ys, strict=True)
        ]
    return out


# -- the page -------------------------------------------------------------------------------

CSS = """
:root{--ink:#1f2328;--muted:#5b6570;--line:#d8dee4;--bg:#f3f5f7}
*{box-sizing:border-box}
body{margin:0;background:var(--bg);color:var(--ink);
font:14px/1.5 "Segoe UI",Roboto,"Helvetica Neue","Liberation Sans","DejaVu Sans",Arial,sans-serif}
header{background:#111827;color:#e5e7eb;padding:14px 32px}
header b{font-size:20px}header span{color:#9ca3af;margin-left:18px;overflow-wrap:anywhere}
main{max-width:1240px;margin:0 auto;padding:20px 28px 32px}
h2{font-size:16px;margin:0 0 10px}
.card{background:#fff;border:1px solid var(--line);border-radius:10px;padding:16px 20px;
margin-bottom:16px}
.charts{display:grid;grid-template-columns:repeat(auto-fit,minmax(340px,1fr));gap:8px}
svg.chart{width:100%;height:auto;font-size:11px;font-family:inherit}
svg.chart text{fill:#374151}svg.chart .ct{font-weight:600;font-size:12.5px}
svg.chart .grid{stroke:#e5e7eb}svg.chart .ax{stroke:#6b7280}
svg.chart .frame{fill:none;stroke:#9ca3af}svg.chart .trend{fill:none;stroke:#cbd5e1}
svg.chart .bar{fill:none;stroke-width:1.4}
table{border-collapse:collapse;width:100%}
td,th{padding:4px 10px;text-align:left;border-bottom:1px solid #eef1f4;vertical-align:top}
th{color:var(--muted);font-weight:600}
td.n{text-align:right;font-variant-numeric:tabular-nums}
.tag{display:inline-block;padding:0 7px;border-radius:4px;color:#fff;font-weight:700;
font-size:12px}
.PASS{background:#15803d}.WARN{background:#d97706}.FAIL{background:#b91c1c}
.other{background:#6b7280}
.legend span{margin-right:16px}.dot{display:inline-block;width:10px;height:10px;
border-radius:50%;margin-right:4px}
.note{color:var(--muted);font-size:12.5px}
td{white-space:nowrap}td.why{max-width:620px;overflow-wrap:anywhere;white-space:normal;
font-size:12.5px}
"""


def _tag(row: dict[str, Any]) -> str:
    done = row["status"] == "done"
    text = escape(str(row["verdict"] if done else row["status"]))
    return f'<span class="tag {text if done else "other"}">{text}</span>'


def _links(row: dict[str, Any], out: Path) -> str:
    """Relative links to the recording's report (or extrinsic) and its batch.json."""
    folder = row.get("results_folder")
    links = []
    if folder:
        for name in ("report.html", "extrinsic.yaml"):
            if (out / folder / name).is_file():
                links.append(f'<a href="{quote(f"{folder}/{name}")}">{name}</a>')
                break
    row_file = quote(f"recordings/{row['id']}/batch.json")
    links.append(f'<a href="{row_file}">batch.json</a>')
    return " ".join(links)


def _recordings_table(indexed: Sequence[tuple[int, dict[str, Any]]], out: Path) -> str:
    head = "".join(f"<th>{h}</th>" for h in ("id", "rig", "time", "outcome", "why", "files"))
    body = []
    for _, r in indexed:
        why = r["reasons"] if r["status"] == "done" else r["error"]
        body.append(
            f"<tr><td>{escape(r['id'])}</td><td>{escape(r['rig'] or '')}</td>"
            f"<td>{escape(r['time'] or '')}</td><td>{_tag(r)}</td>"
            f'<td class="why">{escape(why or "")}</td><td>{_links(r, out)}</td></tr>'
        )
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _rig_section(
    rig: str, indexed: Sequence[tuple[int, dict[str, Any]]], time_kind: TimeKind, k: int
) -> str:
    points = rig_points(indexed, time_kind)
    shown = len(points[QUANTITIES[0][0]])
    left_out = len(indexed) - shown
    note = (
        f'<p class="note">{left_out} of {len(indexed)} recordings not plotted (no result: '
        "see the table below).</p>"
        if left_out
        else ""
    )
    if not shown:
        return f'<section class="card"><h2>rig {escape(rig)}</h2>{note}</section>'
    charts = "".join(
        chart_svg(title, points[value], time_kind, f"clip-{k}-{j}", unit)
        for j, (value, _, title, unit) in enumerate(QUANTITIES)
    )
    return (
        f'<section class="card"><h2>rig {escape(rig)} <span class="note">{shown} '
        f"result{'s' if shown > 1 else ''}; the camera's pose in the lidar frame</span></h2>"
        f'<div class="charts">{charts}</div>{note}</section>'
    )


def render_summary(manifest: Manifest, rows: Sequence[dict[str, Any]], out: Path) -> str:
    """The page of a batch (rows as :func:`table_rows` gives them, manifest order)."""
    indexed = list(enumerate(rows))
    rigs: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for i, r in indexed:
        rigs.setdefault(str(r["rig"]), []).append((i, r))
    for members in rigs.values():
        members.sort(key=lambda item: _x_of(item[1], item[0], manifest.time_kind))
    counts = status_counts(rows)
    cells = "".join(f'<td class="n">{n}</td><th>{escape(k)}</th>' for k, n in counts.items() if n)
    axis = {
        "datetime": "recording time (UTC)",
        "seconds": "recording time (seconds)",
        "order": "the manifest's row order (no times given)",
    }[manifest.time_kind]
    legend = "".join(
        f'<span><i class="dot" style="background:{c}"></i>{v}</span>'
        for v, c in VERDICT_COLORS.items()
        if v in ("PASS", "WARN", "FAIL")
    )
    sections = "".join(
        _rig_section(rig, members, manifest.time_kind, k)
        for k, (rig, members) in enumerate(rigs.items())
    )
    ordered = [item for members in rigs.values() for item in members]
    generated = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>icpnp batch: {escape(manifest.path.name)}</title><style>{CSS}</style></head>"
        f"<body><header><b>icpnp batch</b><span>{escape(str(manifest.path))}</span>"
        f"<span>{len(rows)} recordings</span><span>{generated}, icpnp {__version__}</span>"
        f'</header><main><section class="card"><h2>outcomes</h2><table style="width:auto">'
        f'<tr>{cells}</tr></table><p class="note legend">{legend}<span>bars: ±1σ (the '
        "calibration's own uncertainty; a weak result's bar may run off its plot)</span>"
        f"<span>x axis: {escape(axis)}</span></p>"
        '<p class="note">roll, pitch, yaw: the camera body frame (x forward, y left, z up) in '
        "the lidar frame, fixed axes x-y-z; x, y, z: the camera's position in the lidar frame "
        "(x forward, y left, z up). Hover a point for its recording.</p></section>"
        f'{sections}<section class="card"><h2>recordings</h2>'
        f"{_recordings_table(ordered, out)}</section></main></body></html>\n"
    )
