"""The results folder's report: pictures, the self-contained HTML page, the rerun recording."""

from __future__ import annotations

import base64
import dataclasses
import logging
import re
import shutil
import subprocess
from html import escape
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import sim
from icpnp.config import CalibrationConfig
from icpnp.dataset import load_dataset
from icpnp.errors import ConfigError
from icpnp.pipeline import run_calibration, write_report_files
from icpnp.report import write_report
from icpnp.report.chart import chart_png, chart_svg, convergence_charts, log_ticks
from icpnp.report.overlay import (
    BACKGROUND_BGR,
    ProjectedPoints,
    inside_fraction,
    object_points,
    project_frame,
)
from icpnp.report.pictures import frame_pictures
from icpnp.simulate.writer import write_simulation
from icpnp.verdict import FAIL, Check

W, H = 640, 480  # the paper scenario's camera


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The paper scenario (masks only, no images) written to disk and calibrated."""
    root = tmp_path_factory.mktemp("report")
    data = write_simulation(sim("paper", 0), root / "sim")
    out = root / "res"
    result = run_calibration(data, out, init=root / "sim" / "init.yaml")
    return data, out, load_dataset(data), result


def _data_uris(html: str) -> list[bytes]:
    return [
        base64.b64decode(m)
        for m in re.findall(r'<img src="data:image/(?:png|jpeg);base64,([A-Za-z0-9+/=]+)"', html)
    ]


def test_report_is_self_contained_and_shows_the_result(run):
    _, out, dataset, result = run
    html = (out / "report.html").read_text()
    assert "http://" not in html and "https://" not in html
    assert not re.search(r"<(script|link|iframe)\b", html) and "@import" not in html
    srcs = re.findall(r'\b(?:src|href)="([^"]*)"', html)
    assert srcs and all(s.startswith("data:image/") for s in srcs)
    assert f'class="verdict {result.verdict}"' in html and f">{result.verdict}</div>" in html
    for v in result.T_cam_lidar[:3, 3]:
        assert f"{v:+.4f}" in html
    for v in result.uncertainty.sigma_rpy_deg:
        assert f"{v:.3f}" in html
    for o in result.observations:
        assert f"<td>{o.frame}</td>" in html and f"{o.iou:.2f}" in html
    for reason in result.verdict_reasons:
        assert escape(reason) in html
    assert "<svg" in html and "How to read this report" in html
    assert len(_data_uris(html)) == 3 * len(dataset.frames)


def test_every_picture_decodes_at_the_camera_size(run):
    _, out, dataset, _ = run
    html = (out / "report.html").read_text()
    for blob in _data_uris(html):
        img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (H, W, 3)
    names = {p.name for p in (out / "pictures").glob("*.png")}
    stems = [f.stem for f in dataset.frames]
    expected = {f"{s}_{k}.png" for s in stems for k in ("before", "after")}
    assert names == expected | {f"scan_{s}.png" for s in stems} | {"convergence.png"}
    for name in names - {"convergence.png"}:
        img = cv2.imread(str(out / "pictures" / name))
        assert img is not None and img.shape == (H, W, 3)
    chart = cv2.imread(str(out / "pictures" / "convergence.png"))
    assert chart is not None and chart.shape[1] == 760 and chart.std() > 5


def test_after_puts_object_points_inside_the_masks_before_does_not(run):
    _, _, dataset, result = run
    for frame in dataset.frames:
        objects = object_points(frame, result)
        assert objects and all(len(p) >= 6 for p in objects.values())
        for name, pts in objects.items():
            before = project_frame(dataset.camera, frame, {name: pts}, result.T_init)
            after = project_frame(dataset.camera, frame, {name: pts}, result.T_cam_lidar)
            f_before = inside_fraction(before.objects[name], frame.masks[name])
            f_after = inside_fraction(after.objects[name], frame.masks[name])
            assert f_after > 0.9 and f_after > f_before + 0.5, (f_before, f_after)
        pics = frame_pictures(dataset, frame, result)
        assert pics.inside_after["object"] > pics.inside_before["object"] + 0.5
        # the after picture is drawn where the helper projects: object-point pixels changed
        uv = np.rint(after.objects["object"].uv_px[after.objects["object"].valid]).astype(int)
        drawn = pics.after[uv[:, 1], uv[:, 0]].astype(int)
        assert np.abs(drawn - np.array(BACKGROUND_BGR)).sum(axis=1).mean() > 100


def test_after_caption_gives_the_tables_inside_fraction(run):
    """The 'after' caption and the per-observation table count the same points inside the mask
    (the caption once looked up the nearest pixel, the table the outline's signed distance, and
    the page showed e.g. 99% and 98% for one observation)."""
    _, out, dataset, result = run
    html = (out / "report.html").read_text()
    table = {(o.frame, o.object): o.inside_fraction for o in result.observations}
    for frame in dataset.frames:
        pics = frame_pictures(dataset, frame, result)
        for name, got in pics.inside_after.items():
            assert got == pytest.approx(table[(frame.stem, name)], abs=1e-12), (frame.stem, name)
        shown = f"object points inside the mask: <b>{100 * pics.inside_after['object']:.0f}%</b>"
        assert shown in html
    # a point on a mask corner: its nearest pixel is in the mask, the outline passes inside it
    mask = np.zeros((H, W), bool)
    mask[:10, :10] = True
    corner = ProjectedPoints(np.array([[9.45, 9.45], [5.0, 5.0]]), np.ones(2), np.ones(2, bool))
    assert inside_fraction(corner, mask) == 0.5
    assert inside_fraction(corner, np.ones((H, W), bool)) == 1.0
    assert inside_fraction(corner, np.zeros((H, W), bool)) == 0.0


def test_uncertainty_note_names_the_translation_row_it_shades(run, tmp_path):
    """Only the camera-axes translation row is shaded (the check's axes); the note says so, so
    that an unshaded 9 cm in the lidar-axes row does not read as 'within the 2 cm limit'."""
    _, _, dataset, result = run
    u = dataclasses.replace(
        result.uncertainty, sigma_xyz_m=(0.09, 0.09, 0.09), sigma_cam_xyz_m=(0.09, 0.09, 0.09)
    )
    html = write_report(tmp_path, dataset, dataclasses.replace(result, uncertainty=u))[
        "report"
    ].read_text()
    lidar_row = re.search(r"translation \(lidar axes\), cm</th>(.*?)</tr>", html).group(1)
    camera_row = re.search(r"translation \(camera: [^<]*</th>(.*?)</tr>", html).group(1)
    assert "weak" not in lidar_row and camera_row.count('class="weak"') == 3
    assert "2 cm, checked in camera axes" in html


def test_masks_only_frames_are_drawn_on_a_dark_canvas_images_on_the_image(run, tmp_path):
    data, _, dataset, result = run
    pics = frame_pictures(dataset, dataset.frames[0], result)
    assert not pics.has_image
    assert (pics.before == np.array(BACKGROUND_BGR, np.uint8)).all(axis=2).mean() > 0.5
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    yy, xx = np.mgrid[0:H, 0:W]
    photo = np.stack([xx * 255 // W, yy * 255 // H, ((xx // 40 + yy // 40) % 2) * 200], axis=2)
    photo = photo.astype(np.uint8)
    (copy / "images").mkdir(exist_ok=True)
    stem = dataset.frames[0].stem
    cv2.imwrite(str(copy / "images" / f"{stem}.png"), photo)
    with_image = load_dataset(copy)
    frame = next(f for f in with_image.frames if f.stem == stem)
    assert frame.image is not None
    pics = frame_pictures(with_image, frame, result)
    assert pics.has_image
    assert np.median(np.abs(pics.before.astype(int) - (0.8 * photo).astype(int))) <= 1
    assert np.median(np.abs(pics.scan.astype(int) - photo.astype(int))) <= 1
    assert np.array_equal(frame.image, photo)  # drawing never touches the dataset's image


def test_wide_pictures_are_downscaled(run):
    _, _, dataset, result = run
    frame = dataset.frames[0]
    full = frame_pictures(dataset, frame, result)
    small = frame_pictures(dataset, frame, result, max_width_px=320)
    assert small.after.shape == (240, 320, 3) and full.after.shape == (H, W, 3)
    assert small.inside_after == full.inside_after


def test_text_is_escaped_and_the_verdict_coloured(run, tmp_path):
    _, _, dataset, result = run
    bad = dataclasses.replace(
        result, checks=[Check("x", FAIL, "<script>alert('x')</script> & more")]
    )
    paths = write_report(tmp_path, dataset, bad, inputs={"data": "<b>odd path</b>"})
    html = paths["report"].read_text()
    assert "<script" not in html and "&lt;script&gt;" in html and "&lt;b&gt;odd path" in html
    assert f'class="verdict {bad.verdict}"' in html


def test_convergence_chart_of_each_method():
    paper = [{"iteration": float(k), "cost_px": 40.0 / (k + 1), "pairs": 50.0} for k in range(8)]
    (chart,) = convergence_charts(paper)
    assert chart.ylabel.startswith("mean distance") and len(chart.series[0].y) == 8
    default = [{"stage": 0.0, "iteration": float(k), "cost": 1e4 / (k + 1)} for k in range(5)]
    default += [{"stage": 1.0, "iteration": float(k), "cost": 5.0} for k in range(3)]
    (chart,) = convergence_charts(default)
    assert [len(s.x) for s in chart.series] == [5, 3] and chart.separators == [4.5]
    img = chart_png(chart)
    assert img.shape == (300, 760, 3) and img.std() > 5
    svg = chart_svg(chart)
    assert svg.count("<polyline") == 2 and "http" not in svg
    assert convergence_charts([{"cost": float("nan")}, {"cost": 0.0}]) == []
    assert log_ticks(20.0, 43000.0) == [100.0, 1000.0, 10000.0]
    assert log_ticks(3.0, 40.0) == [5.0, 10.0, 20.0]


def test_no_report_or_a_failed_one_leaves_no_stale_report(run, tmp_path, monkeypatch, caplog):
    _, out, dataset, result = run
    res = tmp_path / "res"
    shutil.copytree(out, res)
    (res / "recording.rrd").write_bytes(b"RRF-of-an-earlier-run")
    written = write_report_files(res, dataset, result, CalibrationConfig(), {}, report=False)
    assert written == {} and (res / "extrinsic.yaml").is_file()
    assert not (res / "report.html").exists() and not (res / "recording.rrd").exists()
    assert not list((res / "pictures").glob("*.png"))
    assert write_report_files(res, dataset, result, CalibrationConfig(), {})["report"].is_file()

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr("icpnp.report.write_report", broken)
    with caplog.at_level(logging.ERROR):
        assert write_report_files(res, dataset, result, CalibrationConfig(), {}) == {}
    assert (res / "extrinsic.yaml").is_file() and (res / "report.json").is_file()
    assert not (res / "report.html").exists()
    assert "disk on fire" in caplog.text and "extrinsic.yaml" in caplog.text


def test_cli_no_report_flag(run, tmp_path):
    from icpnp.cli import app

    data, _, _, _ = run
    out = tmp_path / "res"
    args = ["calibrate", str(data), "--init", str(data.parent / "init.yaml"), "--out", str(out)]
    (out / "pictures").mkdir(parents=True)
    (out / "report.html").write_text("a report of an earlier run")
    r = CliRunner().invoke(app, [*args, "--no-report", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (out / "extrinsic.yaml").is_file() and not (out / "report.html").exists()


def test_missing_rerun_extra_is_a_config_error_before_anything_is_written(
    run, tmp_path, monkeypatch
):
    import sys

    data, _, _, _ = run
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    with pytest.raises(ConfigError, match=r'pip install "icpnp\[viz\]"'):
        run_calibration(data, tmp_path / "res", init=data.parent / "init.yaml", rerun=True)
    assert not (tmp_path / "res").exists()


def test_rerun_recording(run, tmp_path):
    rr = pytest.importorskip("rerun")
    from icpnp.report import write_rerun

    _, _, dataset, result = run
    path = write_rerun(tmp_path / "recording.rrd", dataset, result)
    assert path.read_bytes()[:3] == b"RRF" and path.stat().st_size > 10_000
    chunk = getattr(rr, "chunk", None)
    if chunk is None or not hasattr(chunk, "RrdReader"):
        return  # older rerun-sdk: no reader to check the entities with
    entities = {c.entity_path for c in chunk.RrdReader(path).stream()}
    expected = {"/world/scan", "/world/camera", "/world/camera/masks", "/world/objects/object"}
    assert expected <= entities


def _screenshot(html: Path, png: Path, tmp: Path) -> list[str]:
    """Render ``html`` in headless Chromium to ``png``; returns what the page wrote to its
    console (messages, uncaught errors, failed loads), one line each."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (.ci/run installs it)")
    cmd = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--enable-logging=stderr",
        "--v=0",
        f"--user-data-dir={tmp / 'chromium-profile'}",
        "--window-size=1280,1400",
        f"--screenshot={png}",
        html.resolve().as_uri(),
    ]
    done = subprocess.run(cmd, check=True, capture_output=True, timeout=120, text=True)
    return [line for line in done.stderr.splitlines() if ":CONSOLE" in line]


def test_the_console_check_sees_a_page_error(tmp_path):
    """The browser test below would miss a broken report if this capture saw nothing."""
    page = tmp_path / "broken.html"
    page.write_text("<html><body><p>x</p><script>undefinedFunction();</script></body></html>")
    console = _screenshot(page, tmp_path / "broken.png", tmp_path)
    assert any("undefinedFunction" in line for line in console), console


def test_report_renders_in_a_browser(run, tmp_path):
    _, out, _, result = run
    png = tmp_path / "shot.png"
    console = _screenshot(out / "report.html", png, tmp_path)
    assert console == [], console  # no error, no message: the page is static
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (1400, 1280, 3)
    assert img.std() > 20  # not blank
    badge_bgr = {"PASS": (61, 128, 21), "WARN": (9, 83, 180), "FAIL": (28, 28, 185)}
    close = np.abs(img.astype(int) - np.array(badge_bgr[result.verdict])).max(axis=2) <= 10
    assert close[:400].sum() > 2000  # the verdict badge, near the top
