"""The command line end to end: calibrate, evaluate, demo, exit codes, outputs, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import sim
from icpnp import __version__
from icpnp.cli import app
from icpnp.dataset.extrinsic import read_extrinsic, write_extrinsic
from icpnp.geometry import pose_error
from icpnp.simulate.writer import write_simulation


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("sim")
    s = sim("spread", 11, n_frames=4)
    write_simulation(s, out)
    return out, s


def _run(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_version():
    r = _run("--version")
    assert r.exit_code == 0 and __version__ in r.output


def test_calibrate_writes_extrinsic_report_and_config(simulated, tmp_path):
    root, s = simulated
    out = tmp_path / "res"
    r = _run("calibrate", root / "data", "--init", root / "init.yaml", "--out", out)
    assert r.exit_code == 0, r.output
    T = read_extrinsic(out / "extrinsic.yaml")
    e = pose_error(T, s.T_cam_lidar_true)
    assert e.rotation_deg < 0.6 and e.translation_m < 0.03
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    assert doc["icpnp"]["verdict"] in ("PASS", "WARN")
    assert np.allclose(np.array(doc["T_lidar_cam"]) @ np.array(doc["T_cam_lidar"]), np.eye(4))
    report = json.loads((out / "report.json").read_text())
    assert report["converged"] is True
    assert len(report["observations"]) == 4
    assert {"iou", "edge_rms_px", "inside_fraction"} <= set(report["observations"][0])
    assert report["history"] and "cost" in report["history"][0]
    assert {"read", "observations", "solve"} <= set(report["timings_s"])
    assert report["extraction"]["points"]
    assert (out / "config.yaml").is_file()
    r = _run("evaluate", out / "extrinsic.yaml", root / "truth.yaml", "--json")
    assert r.exit_code == 0
    m = json.loads(r.output)
    assert m["rotation_deg"] < 0.6 and m["translation_m"] < 0.03


def test_calibrate_json_output_and_quiet(simulated, tmp_path):
    root, _ = simulated
    r = _run("calibrate", root / "data", "--out", tmp_path / "a", "--json", "--quiet")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output.strip().splitlines()[-1])
    assert doc["verdict"] in ("PASS", "WARN") and len(doc["T_cam_lidar"]) == 4


def test_failed_quality_check_exits_1_and_still_writes(simulated, tmp_path):
    root, _ = simulated
    # the camera looks forward; claiming it looks backward must not pass
    out = tmp_path / "bad"
    r = _run("calibrate", root / "data", "--mounting", "back", "--out", out)
    assert r.exit_code == 1, r.output
    doc = yaml.safe_load((out / "extrinsic.yaml").read_text())
    assert doc["icpnp"]["verdict"] == "FAIL" and doc["icpnp"]["verdict_reasons"]
    assert json.loads((out / "report.json").read_text())["verdict"] == "FAIL"


@pytest.mark.parametrize(
    ("make_bad", "message"),
    [
        (lambda d: (d / "camera.yaml").unlink(), "camera.yaml: no such file"),
        (lambda d: (d / "lidar" / "000001.pcd").write_bytes(b"garbage"), "000001.pcd"),
        (lambda d: (d / "masks" / "000002.png").write_bytes(b"\x89PNG broken"), "000002.png"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_keeps_good_output(
    simulated, tmp_path, make_bad, message
):
    import shutil

    root, _ = simulated
    data = tmp_path / "data"
    shutil.copytree(root / "data", data)
    out = tmp_path / "res"
    out.mkdir()
    good = out / "extrinsic.yaml"
    write_extrinsic(good, np.eye(4))
    before = good.read_bytes()
    make_bad(data)
    r = CliRunner().invoke(app, ["calibrate", str(data), "--out", str(out)])
    assert r.exit_code == 2
    err = r.stderr if hasattr(r, "stderr") else r.output
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in err
    assert good.read_bytes() == before


def test_bad_init_and_bad_options_exit_2(simulated, tmp_path):
    root, _ = simulated
    bad = tmp_path / "init.yaml"
    bad.write_text("T_cam_lidar: [[1, 0], [0, 1]]\n")
    r = _run("calibrate", root / "data", "--init", bad, "--out", tmp_path / "o")
    assert r.exit_code == 2 and "init.yaml" in r.output
    r = _run("calibrate", root / "data", "--method", "magic", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "unknown method" in r.output
    r = _run("calibrate", root / "data", "--mounting", "sideways", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "mounting" in r.output
    r = _run("evaluate", tmp_path / "missing.yaml", root / "truth.yaml")
    assert r.exit_code == 2 and "missing.yaml" in r.output


def test_demo_runs_the_papers_scenario_end_to_end(tmp_path):
    r = _run("demo", "--out", tmp_path / "demo")
    assert r.exit_code in (0, 1), r.output  # 1 is allowed: two frames can be weak geometry
    assert "rotation error" in r.output and "translation error" in r.output
    assert (tmp_path / "demo" / "result" / "extrinsic.yaml").is_file()
    T = read_extrinsic(tmp_path / "demo" / "result" / "extrinsic.yaml")
    truth = read_extrinsic(tmp_path / "demo" / "sim" / "truth.yaml")
    assert pose_error(T, truth).rotation_deg < 5.0


def test_progress_reports_each_stage_and_quiet_prints_nothing(simulated, tmp_path):
    from icpnp.pipeline import run_calibration

    root, _ = simulated
    stages: list[str] = []
    run_calibration(root / "data", tmp_path / "p", init=root / "init.yaml", progress=stages.append)
    text = " | ".join(stages)
    for expected in ("reading", "finding the objects", "solving", "refining", "bootstrap"):
        assert expected in text, text
    r = _run(
        "calibrate", root / "data", "--init", root / "init.yaml", "--out", tmp_path / "q", "--quiet"
    )
    assert r.exit_code == 0 and r.output.strip() == "", r.output


def test_set_values_in_exponent_notation_are_numbers(tmp_path):
    r = _run("simulate", "paper", tmp_path / "s", "--set", "mask_noise_px=1e-1", "--frames", "2")
    assert r.exit_code == 0, r.output
    r = _run("simulate", "paper", tmp_path / "t", "--set", "mask_noise_px=[1")
    assert r.exit_code == 2 and "cannot parse" in r.output


def test_scene_flag(simulated, tmp_path):
    """--scene: a misspelt choice and 'on' without images stop with exit 2 and one line, and
    write nothing; 'off' runs the objects alone."""
    root, _ = simulated  # no images
    r = _run("calibrate", root / "data", "--scene", "sometimes", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "--scene" in r.output and len(r.output.strip().splitlines()) == 1
    r = _run("calibrate", root / "data", "--scene", "on", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "no frame has an image" in r.output
    assert not (tmp_path / "o" / "extrinsic.yaml").exists()
    r = _run("calibrate", root / "data", "--scene", "off", "--out", tmp_path / "o", "--no-report")
    assert r.exit_code in (0, 1), r.output
    assert yaml.safe_load((tmp_path / "o" / "config.yaml").read_text())["scene"]["mode"] == "off"
