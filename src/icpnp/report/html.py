"""``report.html``: one self-contained page (inline CSS, pictures as data URIs, no scripts).

Every piece of text that comes from the data (paths, frame and object names, warnings) goes
through :func:`html.escape`.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from html import escape
from typing import Any

import numpy as np

from icpnp.config import QualityConfig
from icpnp.dataset.types import Dataset
from icpnp.geometry import invert_T, pose_error, quat_xyzw_from_T, rpy_deg_from_R
from icpnp.report.style import CSS, reading_guide
from icpnp.result import CalibrationResult

VERDICT_TEXT = {
    "PASS": "passed every check: use it",
    "WARN": "usable: passed its checks, but read the warnings",
    "FAIL": "failed a check: do not use it",
}


@dataclass
class Picture:
    """An embedded picture: encoded bytes, their MIME type and a caption."""

    data: bytes
    mime: str
    caption: str
    alt: str

    def img(self) -> str:
        uri = f"data:{self.mime};base64,{base64.b64encode(self.data).decode('ascii')}"
        return (
            f'<figure><img src="{uri}" alt="{escape(self.alt)}" loading="lazy">'
            f"<figcaption>{self.caption}</figcaption></figure>"
        )


@dataclass
class FrameSection:
    """The pictures of one frame (captions are HTML, already escaped)."""

    stem: str
    before: Picture
    after: Picture
    scan: Picture
    scene: tuple[Picture, Picture] | None = None
    """The scene pictures (depth edges on image edges) at the objects' result and the final
    one, when the scene stage ran."""


@dataclass
class ReportPage:
    """Everything the page shows besides the result itself."""

    dataset: Dataset
    result: CalibrationResult
    frames: list[FrameSection]
    charts_svg: list[str]
    inputs: dict[str, Any] = field(default_factory=dict)
    quality: QualityConfig = field(default_factory=QualityConfig)
    version: str = ""
    created: str = ""
    frames_left_out: int = 0
    stages: int = 1


def num(v: Any, digits: int = 3) -> str:
    """A number for a table cell (``—`` for NaN/None)."""
    if v is None:
        return "—"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return escape(str(v))
    return "—" if not math.isfinite(f) else f"{f:.{digits}f}"


def _rows(pairs: Iterable[tuple[str, str]]) -> str:
    return "".join(f'<tr><th scope="row">{k}</th><td>{v}</td></tr>' for k, v in pairs)


def _vec(values: Iterable[float], digits: int, unit: str = "") -> str:
    inner = ", ".join(f"{v:+.{digits}f}" for v in values)
    return f'<span class="mono">[{inner}]</span>{" " + unit if unit else ""}'


def verdict_banner(page: ReportPage) -> str:
    r = page.result
    verdict = r.verdict
    reasons = "".join(
        f'<li class="{"fail" if x in r.quality_reasons else "warn"}">{escape(x)}</li>'
        for x in r.verdict_reasons
    )
    facts = (
        f"method <b>{escape(r.method)}</b> · "
        f"{'converged' if r.converged else '<b>did not converge</b>'} after {r.iterations} "
        f"iterations · {len(r.observations)} observations in {len(page.dataset.frames)} frames · "
        f"mean IoU {num(r.mean_iou, 2)}"
    )
    return (
        f'<section class="verdict {escape(verdict)}" id="verdict">'
        f'<div class="badge">{escape(verdict)}</div><div class="vtext">'
        f'<div class="vhead">{escape(VERDICT_TEXT.get(verdict, ""))}</div>'
        f'<div class="facts">{facts}</div>'
        f"{f'<ul class=reasons>{reasons}</ul>' if reasons else ''}</div></section>"
    )


def _comparisons(result: CalibrationResult, reference: Any) -> str:
    """How far the estimate is from the initial guess and from the dataset's reference."""
    pairs = [("initial guess", result.T_init)]
    if reference is not None:
        pairs.append(("the dataset's reference extrinsic", reference))
    rows = []
    for name, T_other in pairs:
        e = pose_error(result.T_cam_lidar, np.asarray(T_other, dtype=float))
        rows.append(
            (f"from {name}", f"{e.rotation_deg:.3f} deg, {100 * e.translation_m:.2f} cm apart")
        )
    return f'<h3>Compared</h3><table class="kv">{_rows(rows)}</table>'


def extrinsic_card(result: CalibrationResult, reference: Any = None) -> str:
    T = np.asarray(result.T_cam_lidar, dtype=float)
    matrix = "".join("<tr>" + "".join(f"<td>{v:+.6f}</td>" for v in row) + "</tr>" for row in T)
    T_lc = invert_T(T)
    rows = _rows(
        [
            ("translation", _vec(T[:3, 3], 4, "m")),
            ("quaternion xyzw", _vec(quat_xyzw_from_T(T), 6)),
            ("roll, pitch, yaw", _vec(rpy_deg_from_R(T[:3, :3]), 3, "deg")),
        ]
    )
    rows_lc = _rows(
        [
            ("position", _vec(T_lc[:3, 3], 4, "m")),
            ("roll, pitch, yaw", _vec(rpy_deg_from_R(T_lc[:3, :3]), 3, "deg")),
        ]
    )
    return (
        '<div class="card"><h2>Extrinsic <span class="sub">T_cam_lidar: p_cam = T · p_lidar'
        f'</span></h2><table class="mat mono">{matrix}</table>'
        f'<table class="kv">{rows}</table>'
        '<h3>Camera in the lidar frame <span class="sub">T_lidar_cam (x forward, y left, z up)'
        f'</span></h3><table class="kv">{rows_lc}</table>{_comparisons(result, reference)}</div>'
    )


def uncertainty_card(result: CalibrationResult, quality: QualityConfig) -> str:
    u = result.uncertainty

    def cells(values: Sequence[float], limit: float, scale: float, digits: int) -> str:
        return "".join(
            f'<td class="weak">{num(scale * v, digits)}</td>'
            if v > limit
            else f"<td>{num(scale * v, digits)}</td>"
            for v in values
        )

    rot_lim, tr_lim = quality.max_sigma_rotation_deg, quality.max_sigma_translation_m
    corr = u.strongest_correlation
    names = " and ".join(escape(str(n)) for n in corr.get("between", []))  # type: ignore[attr-defined]
    coef = float(corr.get("coefficient", float("nan")))  # type: ignore[arg-type]
    return (
        '<div class="card"><h2>Uncertainty <span class="sub">one standard deviation</span></h2>'
        '<table class="unc"><tr><th></th><th>x / roll</th><th>y / pitch</th><th>z / yaw</th></tr>'
        f'<tr><th scope="row">rotation, deg</th>{cells(u.sigma_rpy_deg, rot_lim, 1, 3)}</tr>'
        f'<tr><th scope="row">translation (lidar axes), cm</th>'
        f"{cells(u.sigma_xyz_m, 1e9, 100, 2)}</tr>"
        '<tr><th scope="row">translation (camera: sideways, vertical, depth), cm</th>'
        f"{cells(u.sigma_cam_xyz_m, tr_lim, 100, 2)}</tr>{_bootstrap_rows(u)}</table>"
        f'<p class="note">Strongest rotation-translation correlation: {names} '
        f"(<b>{num(coef, 3)}</b>); near ±1 the two trade off and the data cannot separate "
        f"them. Residual scale {num(u.residual_scale, 2)} (1 = the noise model fits). "
        f"Shaded: above the warning limit ({rot_lim:g} deg; {100 * tr_lim:g} cm, checked in "
        "camera axes).</p>"
        f"{correlation_table(u.covariance)}</div>"
    )


AXES = ("roll", "pitch", "yaw", "x", "y", "z")


def correlation_table(covariance: Any) -> str:
    """The 6x6 correlation matrix of (roll, pitch, yaw, x, y, z), shaded by magnitude."""
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (6, 6) or not np.isfinite(cov).all():
        return ""
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-30))
    corr = cov / np.outer(sd, sd)
    head = "".join(f"<th>{a}</th>" for a in AXES)
    rows = []
    for i, a in enumerate(AXES):
        cells = []
        for j in range(6):
            c = float(np.clip(corr[i, j], -1.0, 1.0))
            alpha = 0.0 if i == j else abs(c) ** 2
            rgb = "180,83,9" if abs(c) > 0.9 and i != j else "37,99,235"
            cells.append(f'<td style="background:rgba({rgb},{0.85 * alpha:.2f})">{c:+.2f}</td>')
        rows.append(f'<tr><th scope="row">{a}</th>{"".join(cells)}</tr>')
    return (
        '<h3>Correlations <span class="sub">of the estimate\'s errors; |c| near 1: the data '
        f'cannot tell the two apart</span></h3><table class="corr"><tr><th></th>{head}</tr>'
        f"{''.join(rows)}</table>"
    )


def _bootstrap_rows(u: Any) -> str:
    """Rows of the resampling estimate, when the uncertainty carries one."""
    boot = getattr(u, "bootstrap", None)
    if not isinstance(boot, dict) or "sigma_rpy_deg" not in boot:
        return ""
    n = escape(str(boot.get("samples", "")))
    rot = "".join(f"<td>{num(v, 3)}</td>" for v in boot["sigma_rpy_deg"])
    rows = f'<tr><th scope="row">rotation, deg (bootstrap, {n} resamples)</th>{rot}</tr>'
    if "sigma_xyz_m" in boot:
        tr = "".join(f"<td>{num(100 * v, 2)}</td>" for v in boot["sigma_xyz_m"])
        rows += f'<tr><th scope="row">translation (lidar axes), cm (bootstrap)</th>{tr}</tr>'
    return rows


OBS_COLUMNS = (
    ("frame", "frame", None),
    ("object", "object", None),
    ("n_points", "points", 0),
    ("n_edges", "edge points", 0),
    ("iou", "IoU", 2),
    ("edge_rms_px", "edge rms, px", 2),
    ("edge_rms_ratio", "edge rms / expected", 2),
    ("inside_fraction", "inside mask", -1),
    ("outside_mean_px", "outside mean, px", 2),
    ("in_image_fraction", "in image", -1),
)


def observations_table(result: CalibrationResult, quality: QualityConfig) -> str:
    head = "".join(f"<th>{label}</th>" for _, label, _ in OBS_COLUMNS)
    body = []
    for o in result.observations:
        d = o.as_dict()
        cells = []
        for key, _, digits in OBS_COLUMNS:
            v = d.get(key)
            bad = (key == "iou" and v is not None and v < quality.min_iou) or (
                key == "edge_rms_ratio" and v is not None and v > quality.max_edge_rms_ratio
            )
            if digits is None:
                text = escape(str(v))
            elif digits == -1:
                text = "—" if v is None else f"{100 * float(v):.0f}%"
            else:
                text = num(v, digits)
            cells.append(f'<td class="bad">{text}</td>' if bad else f"<td>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        '<section class="card"><h2>Per observation <span class="sub">residuals under the '
        f"estimate; red: worse than the check limits (IoU ≥ {quality.min_iou:g}, edge rms / "
        f"expected ≤ {quality.max_edge_rms_ratio:g}), which apply to the mean IoU and the "
        "median ratio</span></h2>"
        f'<div class="scroll"><table class="obs"><tr>{head}</tr>{"".join(body)}</table></div>'
        "</section>"
    )


def frames_section(page: ReportPage) -> str:
    if not page.frames:
        return ""
    rows = [
        f'<h3 class="frame">Frame {escape(f.stem)}</h3>'
        f'<div class="pair">{f.before.img()}{f.after.img()}</div>'
        for f in page.frames
    ]
    scans = "".join(f.scan.img() for f in page.frames)
    more = (
        f'<p class="note">{page.frames_left_out} more frames are not drawn.</p>'
        if page.frames_left_out
        else ""
    )
    return (
        '<section class="card"><h2>Alignment per frame <span class="sub">before: the initial '
        "guess; after: the estimate. Large dots: the object's lidar points, small: the rest "
        "of the scan, coloured by depth; outline: the mask</span></h2>"
        f"{''.join(rows)}{more}</section>"
        '<section class="card"><h2>Whole scan after calibration <span class="sub">every scan '
        "point in view, coloured by depth: depth edges should meet image edges</span></h2>"
        f'<div class="pair">{scans}</div></section>'
        f"{scene_section(page)}"
    )


def scene_section(page: ReportPage) -> str:
    """The scene stage's pictures: each scan's depth edges on the image's edges, at the
    objects' result and at the final one (empty when the stage did not run)."""
    scene = page.result.scene or {}
    drawn = [f for f in page.frames if f.scene is not None]
    if not scene or not drawn:
        return ""
    note = next((c.message for c in page.result.checks if c.code == "scene"), "")
    rows = [
        f'<h3 class="frame">Frame {escape(f.stem)}</h3>'
        f'<div class="pair">{f.scene[0].img()}{f.scene[1].img()}</div>'
        for f in drawn
        if f.scene is not None
    ]
    return (
        '<section class="card"><h2>Scene edges <span class="sub">every depth edge of the scan '
        "(off the ground and the objects): green where an image edge of its orientation is "
        "within reach, red where none is; grey: the image's edges</span></h2>"
        f'<p class="note">{escape(note)}</p>{"".join(rows)}</section>'
    )


def _kv_table(items: dict[str, Any], unit: str = "") -> str:
    rows = []
    for k, v in items.items():
        if isinstance(v, float):
            text = f"{v:.3f}{unit}"
        elif isinstance(v, (list, tuple)):
            text = escape(", ".join(str(x) for x in v))
        else:
            text = escape("—" if v is None else str(v))
        rows.append((escape(str(k)), text))
    return f'<table class="kv">{_rows(rows)}</table>'


def _details(page: ReportPage) -> str:
    """Timings and inputs, side by side."""
    r, cam = page.result, page.dataset.camera
    timings: dict[str, Any] = dict(r.timings_s)
    timings["sum"] = sum(v for v in r.timings_s.values() if isinstance(v, (int, float)))
    inputs = {
        **{k: v for k, v in page.inputs.items() if k != "frames"},
        "frames": len(page.dataset.frames),
        "camera": f"{cam.width}x{cam.height}, {cam.distortion_model}, fx {cam.fx:.1f} px",
        "start": ", ".join(f"{k} {v}" for k, v in r.start.items()),
    }
    return (
        '<div class="grid"><section class="card"><h2>Timings <span class="sub">seconds per '
        f"stage</span></h2>{_kv_table(timings)}</section>"
        f'<section class="card"><h2>Inputs</h2>{_kv_table(inputs)}</section></div>'
    )


def _other_warnings(r: CalibrationResult) -> str:
    """Warnings not already among the verdict's reasons, and what the extraction dropped."""
    dropped = r.extraction.get("dropped") or {}
    notes = [escape(w) for w in r.warnings if w not in r.verdict_reasons] + [
        f"{escape(str(k))}: not used ({escape(str(v))})" for k, v in dropped.items()
    ]
    if not notes:
        return ""
    items = "".join(f"<li>{n}</li>" for n in notes)
    return f'<section class="card"><h2>Other warnings</h2><ul>{items}</ul></section>'


def _convergence(page: ReportPage) -> str:
    charts = "".join(page.charts_svg) or '<p class="note">No iteration history recorded.</p>'
    stages = "; the stages minimise different costs (compare within one)" if page.stages > 1 else ""
    return (
        '<section class="card"><h2>Convergence <span class="sub">cost per iteration, log scale'
        f"{stages}</span></h2>{charts}</section>"
    )


def render(page: ReportPage) -> str:
    """The whole page."""
    r = page.result
    data = escape(str(page.inputs.get("data") or page.dataset.root or "—"))
    version = escape(page.version)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>icpnp {escape(r.verdict)} · {data}</title>
<style>{CSS}</style></head><body>
<header><div class="brand">icpnp <span>calibration report</span></div>
<div class="meta">{data} · {escape(page.created)} · icpnp {version}</div></header><main>
{verdict_banner(page)}
<div class="grid">{extrinsic_card(r, page.dataset.T_cam_lidar_reference)}
{uncertainty_card(r, page.quality)}</div>
{_other_warnings(r)}
{observations_table(r, page.quality)}
{frames_section(page)}
{_convergence(page)}
{_details(page)}
<section class="card guide"><h2>How to read this report</h2>{reading_guide(page.quality)}</section>
</main><footer>Written by icpnp {version} next to extrinsic.yaml, report.json and config.yaml;
the pictures are also in pictures/.</footer></body></html>
"""
