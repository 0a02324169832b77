"""What ``icpnp monitor`` writes: the windows table (Parquet and CSV), ``monitor.json`` and the
self-contained ``monitor.html``."""

from __future__ import annotations

import json
import os
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from icpnp import __version__
from icpnp.dataset.files import atomic_write_text
from icpnp.fleet.change import AXES, UNITS
from icpnp.fleet.monitor import MonitorResult
from icpnp.fleet.plot import VERDICT_COLORS, Marker, Panel, panel_svg
from icpnp.fleet.tables import kinds_of, write_tables
from icpnp.geometry import quat_xyzw_from_T

MONITOR_FILES = ("monitor.parquet", "monitor.csv", "monitor.json", "monitor.html")
"""The files a monitor run writes in its output folder."""


def window_rows(result: MonitorResult) -> list[dict[str, Any]]:
    """One plain row per window (the table's columns; see the README)."""
    det = result.detection
    alarms = {c.alarm_window for c in det.changes}
    rows = []
    for i, w in enumerate(result.windows):
        row: dict[str, Any] = {
            "window": w.index,
            "first_stem": w.first_stem,
            "last_stem": w.last_stem,
            "first_time_s": w.first_time_s,
            "time_s": w.time_s,
            "n_frames": w.n_frames,
            "n_observations": w.n_observations,
            "verdict": w.verdict,
            "reasons": " | ".join(w.reasons),
            "full_calibration": w.full,
        }
        T = w.T_cam_lidar
        q = quat_xyzw_from_T(T) if T is not None else np.full(4, np.nan)
        t = T[:3, 3] if T is not None else np.full(3, np.nan)
        for k, a in enumerate("xyz"):
            row[f"translation_{a}_m"] = float(t[k])
        for k, a in enumerate("xyzw"):
            row[f"quat_{a}"] = float(q[k])
        for k, (axis, unit) in enumerate(zip(AXES, UNITS, strict=True)):
            row[f"d_{axis}_{unit}"] = float(result.values[i, k])
            row[f"sigma_{axis}_{unit}"] = float(result.sigmas[i, k])
            row[f"z_{axis}"] = float(det.z[i, k])
            row[f"cusum_pos_{axis}"] = float(det.cusum_pos[i, k])
            row[f"cusum_neg_{axis}"] = float(det.cusum_neg[i, k])
        row["change_flagged"] = i in alarms
        row["extraction_s"] = float(w.timings_s.get("extraction_s", np.nan))
        row["solve_s"] = float(w.timings_s.get("solve_s", w.timings_s.get("full_s", np.nan)))
        rows.append(row)
    return rows


def write_table(rows: list[dict[str, Any]], base: Path) -> list[Path]:
    """``base``.parquet and ``base``.csv of the windows (:func:`window_rows`)."""
    return write_tables(base, rows, kinds_of(rows[0]) if rows else [])


def summary(result: MonitorResult) -> dict[str, Any]:
    """The run as a plain dict (``monitor.json``)."""
    verdicts: dict[str, int] = {}
    for w in result.windows:
        verdicts[w.verdict] = verdicts.get(w.verdict, 0) + 1
    good = verdicts.get("PASS", 0) + verdicts.get("WARN", 0)
    return {
        "icpnp_version": __version__,
        "source": result.source,
        "frames_read": result.frames_read,
        "windows": len(result.windows),
        "verdicts": verdicts,
        "duration_s": result.duration_s,
        "wall_s": result.wall_s,
        "realtime_factor": result.realtime_factor,
        "T_cam_lidar_reference": result.T_reference.tolist(),
        "reference_given": result.reference_given,
        "reference_from": "given"
        if result.reference_given
        else ("first good window" if good else "none (no good window: the identity)"),
        "changes": [c.as_dict() for c in result.detection.changes],
        "skipped": result.skipped,
        "n_skipped": result.n_skipped,
        "monitor_config": result.config.monitor.to_dict(),
    }


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinity as None (null: JSON has no NaN)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def write_monitor(
    out_dir: str | os.PathLike[str],
    result: MonitorResult,
    truth: list[tuple[float, np.ndarray]] | None = None,
) -> dict[str, Path]:
    """Write the table, ``monitor.json`` and ``monitor.html`` into ``out_dir``.

    ``truth``: (time, true values on the six axes relative to the reference) to draw as a
    dashed line (a simulated drive's knock), or None.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = window_rows(result)
    parquet, csv_path = write_table(rows, out / "monitor")
    doc = summary(result)
    atomic_write_text(out / "monitor.json", json.dumps(_finite(doc), indent=2, allow_nan=False))
    atomic_write_text(out / "monitor.html", render_html(result, doc, truth))
    return {
        "parquet": parquet,
        "csv": csv_path,
        "json": out / "monitor.json",
        "html": out / "monitor.html",
    }


def _panels(result: MonitorResult, truth: list[tuple[float, np.ndarray]] | None) -> list[Panel]:
    times = [w.time_s for w in result.windows]
    colors = [VERDICT_COLORS.get(w.verdict, "#2563eb") for w in result.windows]
    trusted = [w.verdict in ("PASS", "WARN") for w in result.windows]
    markers: list[Marker] = []
    for c in result.detection.changes:
        markers.append(Marker(c.onset_time_s, f"onset: {c.describe()}", "#7c3aed", True))
        markers.append(Marker(c.alarm_time_s, f"flagged: {c.describe()}", "#7c3aed"))
    panels = []
    for k, (axis, unit) in enumerate(zip(AXES, UNITS, strict=True)):
        line = None
        if truth:
            line = ([t for t, _ in truth], [float(v[k]) for _, v in truth])
        panels.append(
            Panel(
                f"{axis}",
                f"{unit}, change from the reference; band: 2 sigma",
                times,
                list(result.values[:, k]),
                list(2.0 * result.sigmas[:, k]),
                colors,
                markers,
                line,
                trusted=trusted,
            )
        )
    det = result.detection
    cusum = np.nanmax(np.maximum(det.cusum_pos, det.cusum_neg), axis=1)
    h = result.config.monitor.cusum_threshold_sigma
    panels.append(
        Panel(
            "largest CUSUM",
            f"sigmas; a change is flagged above {h:g}",
            times,
            list(cusum),
            None,
            colors,
            markers,
            ([times[0], times[-1]], [h, h]) if times else None,
        )
    )
    return panels


def render_html(
    result: MonitorResult, doc: dict[str, Any], truth: list[tuple[float, np.ndarray]] | None
) -> str:
    """The self-contained page: what was found, the six axes over time, the windows."""
    changes = result.detection.changes
    if changes:
        head = "".join(f"<li>{escape(c.describe())}</li>" for c in changes)
        banner = (
            f'<div class="banner warn"><b>{len(changes)} change(s) of the extrinsic</b>'
            f"<ul>{head}</ul></div>"
        )
    else:
        banner = (
            '<div class="banner ok"><b>No change detected</b>: every window agrees with the '
            "reference within the detector's threshold.</div>"
        )
    counts = ", ".join(f"{v} {k}" for k, v in sorted(doc["verdicts"].items()))
    facts = [
        ("recording", escape(result.source)),
        ("frames read", str(result.frames_read)),
        ("windows", f"{len(result.windows)} ({counts})"),
        ("recording time", f"{result.duration_s:.1f} s"),
        ("monitor time", f"{result.wall_s:.1f} s ({result.realtime_factor:.1f}x real time)"),
        (
            "reference",
            "given (--reference)" if result.reference_given else "the first good window",
        ),
    ]
    m = result.config.monitor
    facts.append(
        (
            "detector",
            f"windows of {m.window_frames} frames every {m.every_frames}; two-sided CUSUM, "
            f"k = {m.cusum_drift_sigma:g}, h = {m.cusum_threshold_sigma:g} sigma; sigma floor "
            f"{m.sigma_floor_deg:g} deg / {m.sigma_floor_m:g} m",
        )
    )
    fact_rows = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in facts)
    svgs = "".join(f'<div class="panel">{panel_svg(p)}</div>' for p in _panels(result, truth))
    table_rows = []
    for w, row in zip(result.windows, window_rows(result), strict=True):
        c = VERDICT_COLORS.get(w.verdict, "#333")
        dv = " ".join(
            f"{row[f'd_{a}_{u}']:+.3f}" if np.isfinite(row[f"d_{a}_{u}"]) else "-"
            for a, u in zip(AXES[:3], UNITS[:3], strict=True)
        )
        table_rows.append(
            f"<tr><td>{w.index}</td><td>{w.time_s:.1f}</td><td>{escape(row['first_stem'])}.."
            f"{escape(row['last_stem'])}</td><td>{w.n_observations}</td>"
            f'<td style="color:{c};font-weight:600">{w.verdict}</td><td>{dv}</td>'
            f"<td>{escape(row['reasons'][:160])}</td></tr>"
        )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>icpnp monitor</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em; color: #111; max-width: 1500px; }}
.banner {{ padding: .8em 1em; border-radius: 6px; margin: 1em 0; }}
.ok {{ background: #dcfce7; }} .warn {{ background: #fef3c7; }}
table {{ border-collapse: collapse; font-size: 13px; }}
th, td {{ border-bottom: 1px solid #e5e7eb; padding: 3px 8px; text-align: left; }}
.panels {{ display: flex; flex-wrap: wrap; gap: 8px; }}
.panel {{ border: 1px solid #e5e7eb; border-radius: 4px; }}
</style></head><body>
<h1>icpnp monitor</h1>
{banner}
<table>{fact_rows}</table>
<h2>The extrinsic over time</h2>
<p>Each point is one window's calibration (green PASS, amber WARN, red FAIL, grey skipped),
as a change from the reference about the lidar axes (roll, pitch, yaw) and along them (x, y, z),
with a band of 2 sigma. Purple lines: a change's onset (dashed) and the window that flagged it.</p>
<div class="panels">{svgs}</div>
<h2>Windows</h2>
<table><tr><th>window</th><th>time, s</th><th>frames</th><th>observations</th><th>verdict</th>
<th>d roll / pitch / yaw, deg</th><th>reasons</th></tr>{"".join(table_rows)}</table>
<p style="color:#666">icpnp {escape(__version__)}</p>
</body></html>
"""


__all__ = ["MONITOR_FILES", "render_html", "summary", "window_rows", "write_monitor", "write_table"]
