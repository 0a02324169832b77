"""Write ``OUTDIR/report.html`` and ``OUTDIR/pictures/*.png`` for a calibration."""

from __future__ import annotations

import datetime as dt
import os
import re
from html import escape
from pathlib import Path
from typing import Any

from icpnp import __version__
from icpnp.config import CalibrationConfig
from icpnp.dataset.files import atomic_write_bytes, atomic_write_text
from icpnp.dataset.types import Dataset
from icpnp.report.chart import chart_png, chart_svg, convergence_charts, stack
from icpnp.report.html import FrameSection, Picture, ReportPage, render
from icpnp.report.pictures import FramePictures, encode, frame_pictures
from icpnp.report.scene import ScenePictures, scene_pictures
from icpnp.result import CalibrationResult

REPORT_FILE = "report.html"
PICTURES_DIR = "pictures"
MAX_FRAMES = 30
"""Frames drawn by default (the first ones in stem order); the report says how many were left."""


def safe_stem(stem: str) -> str:
    """A frame stem usable as a file name (anything but letters, digits, ``._-`` becomes ``_``)."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", stem) or "frame"


def _inside_caption(inside: dict[str, float]) -> str:
    if len(inside) == 1:
        return f"object points inside the mask: <b>{100 * next(iter(inside.values())):.0f}%</b>"
    parts = ", ".join(f"{escape(n)} <b>{100 * v:.0f}%</b>" for n, v in sorted(inside.items()))
    return f"object points inside their masks: {parts}" if parts else "no object points"


def _section(fp: FramePictures, files: dict[str, bytes]) -> FrameSection:
    """Embed a frame's pictures: JPEG for photographs (a fraction of the PNG's size), the PNG
    files themselves for masks-only canvases."""

    def pic(kind: str, caption: str) -> Picture:
        img = {"before": fp.before, "after": fp.after, "scan": fp.scan}[kind]
        if fp.has_image:
            return Picture(encode(img, ".jpg", 88), "image/jpeg", caption, f"{fp.stem} {kind}")
        return Picture(files[kind], "image/png", caption, f"{fp.stem} {kind}")

    lo, hi = fp.near_far_m
    stem = escape(fp.stem)
    return FrameSection(
        fp.stem,
        pic("before", f"<b>before</b> · initial guess · {_inside_caption(fp.inside_before)}"),
        pic("after", f"<b>after</b> · estimate · {_inside_caption(fp.inside_after)}"),
        pic(
            "scan",
            f"<b>{stem}</b> · {fp.n_scan_visible:,} of {fp.n_scan:,} scan points in view · "
            f"depth {lo:.1f}-{hi:.1f} m (red near, blue far)",
        ),
    )


def _scene_pictures(sp: ScenePictures) -> tuple[Picture, Picture]:
    n = f"{sp.n_edges:,} depth edges"
    return (
        Picture(
            encode(sp.before, ".jpg", 88),
            "image/jpeg",
            f"<b>objects only</b> · {n}, {100 * sp.matched_before:.0f}% on an image edge",
            f"{sp.stem} scene before",
        ),
        Picture(
            encode(sp.after, ".jpg", 88),
            "image/jpeg",
            f"<b>with the scene stage</b> · {n}, {100 * sp.matched_after:.0f}% on an image edge",
            f"{sp.stem} scene after",
        ),
    )


def write_report(
    out_dir: str | os.PathLike[str],
    dataset: Dataset,
    result: CalibrationResult,
    *,
    inputs: dict[str, Any] | None = None,
    config: CalibrationConfig | None = None,
    max_width_px: int = 1280,
    max_frames: int = MAX_FRAMES,
) -> dict[str, Path]:
    """Draw the pictures and write the self-contained HTML report of a calibration.

    Args:
        out_dir: the results folder (``OUTDIR``); created when missing.
        dataset: the dataset that was calibrated (camera, frames with scans, masks, images).
        result: its calibration.
        inputs: what the run was given (shown in the report), e.g. the pipeline's inputs.
        config: the run's configuration (its check limits are quoted); None = defaults.
        max_width_px: pictures wider than this are drawn downscaled.
        max_frames: draw at most this many frames (the first in stem order).
    The pictures folder belongs to the report: PNG files of an earlier run that this one did not
    write (other frames) are removed.

    Returns:
        name -> written path: ``report`` (``OUTDIR/report.html``), ``convergence`` (when the
        result has a history) and ``<stem>_before``, ``<stem>_after``, ``scan_<stem>`` for
        ``OUTDIR/pictures/<stem>_before.png``, ``<stem>_after.png``, ``scan_<stem>.png``, and
        when the scene stage ran, ``scene_<stem>_before`` / ``scene_<stem>_after`` (its depth
        edges on the image's edges at the objects' result and at the final one).
    """
    out = Path(out_dir)
    written: dict[str, Path] = {}
    sections = []
    for frame in dataset.frames[:max_frames]:
        fp = frame_pictures(dataset, frame, result, max_width_px)
        stem = safe_stem(frame.stem)
        files: dict[str, bytes] = {}
        for kind, img, name in (
            ("before", fp.before, f"{stem}_before"),
            ("after", fp.after, f"{stem}_after"),
            ("scan", fp.scan, f"scan_{stem}"),
        ):
            files[kind] = encode(img, ".png")
            written[name] = out / PICTURES_DIR / f"{name}.png"
            atomic_write_bytes(written[name], files[kind])
        section = _section(fp, files)
        sp = scene_pictures(dataset, frame, result, config, max_width_px)
        if sp is not None:
            section.scene = _scene_pictures(sp)
            for kind, img in (("before", sp.before), ("after", sp.after)):
                name = f"scene_{stem}_{kind}"
                written[name] = out / PICTURES_DIR / f"{name}.png"
                atomic_write_bytes(written[name], encode(img, ".png"))
        sections.append(section)
    charts = convergence_charts(result.history)
    if charts:
        written["convergence"] = out / PICTURES_DIR / "convergence.png"
        atomic_write_bytes(written["convergence"], encode(stack([chart_png(c) for c in charts])))
    page = ReportPage(
        dataset=dataset,
        result=result,
        frames=sections,
        charts_svg=[chart_svg(c) for c in charts],
        inputs=dict(inputs or {}),
        quality=(config or CalibrationConfig()).quality,
        version=__version__,
        created=dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        frames_left_out=max(len(dataset.frames) - max_frames, 0),
        stages=max((len(c.series) for c in charts), default=0),
    )
    written["report"] = out / REPORT_FILE
    atomic_write_text(written["report"], render(page))
    _remove_stale(out / PICTURES_DIR, set(written.values()))
    return written


def _remove_stale(folder: Path, keep: set[Path]) -> None:
    """Remove the pictures of an earlier run (other frames) from ``folder``."""
    if folder.is_dir():
        for p in folder.glob("*.png"):
            if p not in keep:
                p.unlink(missing_ok=True)


def remove_report(out_dir: str | os.PathLike[str]) -> None:
    """Remove ``report.html`` and ``pictures/*.png`` of an earlier run from a results folder."""
    out = Path(out_dir)
    (out / REPORT_FILE).unlink(missing_ok=True)
    _remove_stale(out / PICTURES_DIR, set())
