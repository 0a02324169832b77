"""``icpnp batch``: the manifest, the Dask engine (local clusters on the loopback interface),
resume, a worker killed mid-task, the tables and summary.html, the command line."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import sim
from icpnp.cli import app
from icpnp.dataset.extrinsic import read_extrinsic
from icpnp.errors import ConfigError, DatasetError, IcpnpError
from icpnp.fleet.batch import (
    ROW_FILE,
    camera_pose,
    camera_pose_sigmas,
    read_attempts,
    run_batch,
)
from icpnp.fleet.manifest import read_manifest
from icpnp.fleet.plot import nice_ticks
from icpnp.fleet.summary import COLUMNS, time_ticks
from icpnp.geometry import T_from_quat_xyzw, make_T
from icpnp.methods.initialization import mounting_rotation
from icpnp.pipeline import run_calibration
from icpnp.simulate.writer import write_simulation

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

GOOD_SEEDS = (0, 1, 2, 3)


@dataclasses.dataclass
class Fleet:
    root: Path
    data: dict[str, Path]  # recording name -> data folder
    manifest: Path
    out: Path
    outcome: object


def _write_recordings(root: Path) -> dict[str, Path]:
    """Four good recordings (3 frames each: ~1 s a calibration), one of a single frame (a FAIL
    verdict: one observation), one with a truncated lidar scan (bad input)."""
    data = {
        f"good{s}": write_simulation(sim("demo", s, n_frames=3), root / f"good{s}")
        for s in GOOD_SEEDS
    }
    data["one-frame"] = write_simulation(sim("demo", 5, n_frames=1), root / "one-frame")
    data["corrupt"] = write_simulation(sim("demo", 6, n_frames=3), root / "corrupt")
    scan = data["corrupt"] / "lidar" / "000001.pcd"
    scan.write_bytes(scan.read_bytes()[:300])
    return data


def _manifest(root: Path) -> Path:
    """Two rigs, ISO times, defaults, a relative init, a set item, derived and given ids."""
    doc = {
        "defaults": {"rig": "van-1", "set": ["quality.max_init_offset_m=2.5"]},
        "recordings": [
            {"path": "good0/data", "time": "2024-05-01T08:00:00Z"},
            {"id": "b", "path": "good1/data", "time": "2024-05-02T08:00:00Z"},
            {"id": "c", "path": "good2/data", "time": "2024-05-03T08:00:00Z",
             "init": "good2/init.yaml"},
            {"id": "d", "path": "good3/data", "time": "2024-05-01T09:00:00Z", "rig": "van-2"},
            {"id": "one-frame", "path": "one-frame/data", "time": "2024-05-02T09:00:00Z",
             "rig": "van-2"},
            {"id": "corrupt", "path": "corrupt/data", "time": "2024-05-03T09:00:00Z",
             "rig": "van-2"},
        ],
    }  # fmt: skip
    path = root / "fleet.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Fleet:
    """The six recordings calibrated by a local cluster of two workers."""
    root = tmp_path_factory.mktemp("fleet")
    data = _write_recordings(root)
    manifest = _manifest(root)
    out = root / "results"
    outcome = run_batch(read_manifest(manifest), out, workers=2, report=False)
    return Fleet(root, data, manifest, out, outcome)


def _T_of(row: dict) -> np.ndarray:
    quat = [row[f"quat_xyzw_{a}"] for a in "xyzw"]
    return T_from_quat_xyzw(quat, [row[f"translation_{a}_m"] for a in "xyz"])


def _rows(outcome) -> dict[str, dict]:
    return {r["id"]: r for r in outcome.rows}


# -- the engine -----------------------------------------------------------------------------


def test_the_batch_gives_what_one_by_one_calibrations_give(fleet, tmp_path):
    """Every row equals run_calibration run here on the same inputs: extrinsic, verdict and
    reasons; a corrupt recording is bad-input naming the file; a single frame is a FAIL."""
    rows = _rows(fleet.outcome)
    manifest = read_manifest(fleet.manifest)
    assert list(rows) == [r.id for r in manifest.recordings] == [
        "good0-data", "b", "c", "d", "one-frame", "corrupt"
    ]  # fmt: skip
    for rec in manifest.recordings:
        row = rows[rec.id]
        try:
            ref = run_calibration(
                rec.path,
                tmp_path / rec.id,
                init=rec.init,
                method=rec.method,
                mounting=rec.mounting,
                start=rec.start,
                config_path=rec.config,
                config_changes=dict(rec.config_changes),
                dataset_format=rec.format,
                read_options=rec.read_options,
                report=False,
            )
        except IcpnpError as err:
            assert row["status"] == "bad-input", row
            assert row["error"] == f"{type(err).__name__}: {err}"
            continue
        assert row["status"] == "done", row
        assert row["verdict"] == ref.verdict and row["reasons"] == "; ".join(ref.verdict_reasons)
        np.testing.assert_allclose(_T_of(row), ref.T_cam_lidar, rtol=0, atol=1e-9)
        written = read_extrinsic(fleet.out / row["results_folder"] / "extrinsic.yaml")
        np.testing.assert_allclose(written, ref.T_cam_lidar, rtol=0, atol=1e-9)
        assert row["sigma_roll_deg"] == pytest.approx(ref.uncertainty.sigma_rpy_deg[0], abs=1e-9)
    assert (
        rows["one-frame"]["verdict"] == "FAIL" and "one observation" in rows["one-frame"]["reasons"]
    )
    assert rows["corrupt"]["status"] == "bad-input"
    assert str(fleet.data["corrupt"] / "lidar" / "000001.pcd") in rows["corrupt"]["error"]
    good = [rows[i] for i in ("good0-data", "b", "c", "d")]
    assert all(r["verdict"] in ("PASS", "WARN") for r in good)
    assert len({r["worker"] for r in rows.values()}) == 2  # both workers took recordings
    assert all(r["attempts"] == 1 and r["total_s"] > 0 for r in rows.values())


def test_the_tables_hold_every_recording_with_the_same_columns(fleet):
    import pyarrow.parquet as pq

    names = [name for name, _ in COLUMNS]
    table = pq.read_table(fleet.out / "results.parquet")
    assert table.column_names == names and table.num_rows == 6
    parquet = table.to_pylist()
    with open(fleet.out / "results.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == names
        text = list(reader)
    rows = _rows(fleet.outcome)
    assert [r["id"] for r in parquet] == [r["id"] for r in text] == list(rows)
    for p, c in zip(parquet, text, strict=True):
        assert p["status"] == c["status"] == rows[p["id"]]["status"]
        for name, kind in COLUMNS:
            if kind == "float" and p[name] is not None:
                assert float(c[name]) == p[name]  # the CSV keeps full precision
            elif p[name] is None:
                assert c[name] == ""
    by_id = {r["id"]: r for r in parquet}
    assert by_id["corrupt"]["verdict"] is None and by_id["corrupt"]["quat_xyzw_w"] is None
    assert by_id["d"]["rig"] == "van-2" and by_id["b"]["rig"] == "van-1"  # defaults, overridden
    assert by_id["b"]["time"] == "2024-05-02T08:00:00+00:00"
    assert by_id["b"]["time_s"] == pytest.approx(1714636800.0)
    # the camera sits ahead of the lidar, looking along +x, upright: what the simulator mounts
    assert 0.1 < by_id["b"]["camera_x_m"] < 0.4 and abs(by_id["b"]["camera_roll_deg"]) < 5
    saved = json.loads((fleet.out / "recordings" / "b" / ROW_FILE).read_text())
    assert saved["translation_x_m"] == by_id["b"]["translation_x_m"]


def test_the_summary_plots_the_done_recordings_per_rig(fleet):
    html = (fleet.out / "summary.html").read_text()
    assert "http://" not in html and "https://" not in html and "<script" not in html
    assert html.count('<svg class="chart"') == 12  # 6 quantities x 2 rigs
    charts = html.split('<svg class="chart"')[1:]
    # van-1: 3 results; van-2: the good one and the FAIL one (the bad input is not plotted)
    assert [c.count("<circle") for c in charts] == [3] * 6 + [2] * 6
    assert all(c.count('fill="#b91c1c"') == 1 for c in charts[6:])  # the FAIL, in red
    assert "1 of 3 recordings not plotted" in html
    assert "000001.pcd" in html and 'href="recordings/corrupt/batch.json"' in html
    assert 'href="recordings/b/extrinsic.yaml"' in html  # --no-report: no report to link


def test_a_second_run_keeps_finished_recordings_and_force_reruns(fleet, tmp_path):
    out = tmp_path / "results"
    shutil.copytree(fleet.out, out)
    marker = {p: p.stat().st_mtime_ns for p in out.glob(f"recordings/*/{ROW_FILE}")}
    again = run_batch(read_manifest(fleet.manifest), out, report=False)
    assert again.ran == [] and len(again.kept) == 6
    assert {p: p.stat().st_mtime_ns for p in marker} == marker  # no task ran
    assert [r["status"] for r in again.rows] == [r["status"] for r in fleet.outcome.rows]
    # a subset: b unchanged, c's inputs changed (max_frames), the corrupt one retried
    doc = yaml.safe_load(fleet.manifest.read_text())
    doc["recordings"] = [doc["recordings"][i] for i in (1, 2, 5)]
    doc["recordings"][1]["max_frames"] = 2
    subset = fleet.manifest.with_name("subset.yaml")
    subset.write_text(yaml.safe_dump(doc))
    retried = run_batch(read_manifest(subset), out, workers=1, report=False, retry_failed=True)
    assert retried.ran == ["c", "corrupt"] and retried.kept == ["b"]
    assert [r["id"] for r in retried.rows] == ["b", "c", "corrupt"]
    b = out / "recordings" / "b" / ROW_FILE
    assert b.stat().st_mtime_ns == marker[b]
    assert _rows(retried)["c"]["n_observations"] == 2  # rerun with 2 of its 3 frames
    forced = run_batch(read_manifest(subset), out, workers=1, report=False, force=True)
    assert forced.ran == ["b", "c", "corrupt"] and b.stat().st_mtime_ns != marker[b]
    np.testing.assert_allclose(_T_of(_rows(forced)["b"]), _T_of(_rows(fleet.outcome)["b"]),
                               rtol=0, atol=1e-9)  # fmt: skip


def _kill_first_start(folder: Path, done: threading.Event) -> threading.Thread:
    """Kill (SIGKILL) the worker process that starts the recording of ``folder``, once: the
    task notes its start (pid) in batch.attempts before it reads anything."""

    def watch() -> None:
        while not done.is_set():
            starts = read_attempts(folder)
            if starts:
                os.kill(int(starts[0]["pid"]), signal.SIGKILL)
                return
            time.sleep(0.005)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize("worker_retries", [1, 0])
def test_a_worker_killed_mid_task_loses_no_recording(fleet, tmp_path, worker_retries):
    """Retried on another worker (done, 2 attempts), or, with no retry left, worker-died; the
    other recordings finish either way."""
    same = {"set": ["quality.max_init_offset_m=2.5"]}  # as the fleet's manifest: row b's twin
    doc = {"recordings": [{"id": n, "path": str(fleet.data[n])} for n in ("good0", "good3")]}
    doc["recordings"].append({"id": "victim", "path": str(fleet.data["good1"]), **same})
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump(doc))
    out = tmp_path / "results"
    done = threading.Event()
    watcher = _kill_first_start(out / "recordings" / "victim", done)
    try:
        outcome = run_batch(
            read_manifest(manifest), out, workers=2, worker_retries=worker_retries, report=False
        )
    finally:
        done.set()
        watcher.join()
    rows = _rows(outcome)
    assert rows["good0"]["status"] == rows["good3"]["status"] == "done"
    starts = read_attempts(out / "recordings" / "victim")
    victim = rows["victim"]
    if worker_retries:
        assert victim["status"] == "done" and victim["attempts"] == 2, victim
        assert starts[0]["pid"] != starts[1]["pid"]
        twin = _rows(fleet.outcome)["b"]
        assert victim["verdict"] == twin["verdict"]
        np.testing.assert_allclose(_T_of(victim), _T_of(twin), rtol=0, atol=1e-9)
    else:
        assert victim["status"] == "worker-died" and victim["attempts"] == 1, victim
        assert "KilledWorker" in victim["error"] and victim["worker"] == starts[0]["worker"]
        assert json.loads((out / "recordings" / "victim" / ROW_FILE).read_text())["status"] == (
            "worker-died"
        )
    assert len(outcome.rows) == 3


def _wait_for(path: Path, procs: list[subprocess.Popen], timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while not path.exists():
        dead = [p for p in procs if p.poll() is not None]
        assert not dead and time.monotonic() < end, f"the dask processes did not start: {dead}"
        time.sleep(0.1)


def test_an_existing_cluster_by_its_address_gives_the_same_results(fleet, tmp_path):
    """A scheduler and a worker started as on a real cluster (``dask scheduler``, ``dask
    worker``, on the loopback interface), then ``--scheduler ADDRESS``: the same rows as the
    embedded cluster's, the tasks run in that worker."""
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)], **quiet,
        )
    ]  # fmt: skip
    try:
        _wait_for(sched_file, procs)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(
            subprocess.Popen(
                [*dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                 "--no-dashboard", "--host", "127.0.0.1"], **quiet,
            )
        )  # fmt: skip
        import distributed

        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)
            theirs = set(client.scheduler_info()["workers"])
        same = {"set": ["quality.max_init_offset_m=2.5"]}  # as the fleet manifest's defaults
        doc = {
            "recordings": [
                {"id": n, "path": str(fleet.data[n]), **same} for n in ("good0", "corrupt")
            ]
        }
        manifest = tmp_path / "m.yaml"
        manifest.write_text(yaml.safe_dump(doc))
        outcome = run_batch(
            read_manifest(manifest), tmp_path / "out", scheduler=address, report=False
        )
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    rows = _rows(outcome)
    ref = _rows(fleet.outcome)
    assert rows["good0"]["status"] == "done" and rows["good0"]["worker"] in theirs
    np.testing.assert_allclose(_T_of(rows["good0"]), _T_of(ref["good0-data"]), rtol=0, atol=1e-9)
    assert rows["good0"]["verdict"] == ref["good0-data"]["verdict"]
    assert (
        rows["corrupt"]["status"] == "bad-input"
        and rows["corrupt"]["error"] == ref["corrupt"]["error"]
    )


# -- the manifest ---------------------------------------------------------------------------


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _error(path: Path) -> str:
    with pytest.raises(IcpnpError) as info:
        read_manifest(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)), message
    return message


def test_manifest_errors_name_the_file_and_the_row(tmp_path):
    m = tmp_path / "m.yaml"
    msg = _error(_write(m, "- {path: a}\n- {id: two, path: b, cmera: cam.yaml}\n"))
    assert "row 2 (id 'two')" in msg and "unknown key 'cmera'" in msg
    msg = _error(_write(m, "- {path: x/a}\n- {path: y/a}\n- {id: x-a, path: z}\n"))
    assert "row 3 (id 'x-a')" in msg and "also row 1" in msg  # a derived id is an id too
    msg = _error(_write(m, "recordings:\n  - {path: a, time: yesterday}\n"))
    assert "row 1" in msg and "time" in msg and "ISO 8601" in msg
    msg = _error(_write(m, "- {path: a, time: 2024-05-01T08:00:00}\n- {path: b, time: 12.5}\n"))
    assert "row 2" in msg and "mixed" in msg
    msg = _error(_write(m, "- {path: a, time: 2024-05-01}\n- {path: b}\n"))
    assert "row 2" in msg and "some rows" in msg
    msg = _error(_write(m, "- {path: a, method: magic}\n"))
    assert "row 1 (id 'a')" in msg and "unknown 'magic'" in msg
    msg = _error(_write(m, "- {path: a, set: [objective.fine_loss=cauhcy]}\n"))
    assert "row 1" in msg and "fine_loss" in msg and "cauhcy" in msg
    msg = _error(_write(m, "- {path: a, init: nowhere.yaml}\n"))
    assert "row 1" in msg and "nowhere.yaml" in msg
    msg = _error(_write(m, "- {path: a, max_frames: 0}\n"))
    assert "max_frames: must be at least 1" in msg
    msg = _error(_write(m, "defaults: {path: a}\nrecordings: [{path: b}]\n"))
    assert "defaults" in msg
    msg = _error(_write(m, "- {path: 'a b/c d'}\n- {id: '../up', path: b}\n"))
    assert "row 2" in msg and "cannot name a folder" in msg
    c = tmp_path / "m.csv"
    msg = _error(_write(c, "id,format\nx,folder\n"))
    assert "row 1 (id 'x')" in msg and "no path" in msg
    msg = _error(_write(c, "path,kamera\na,b\n"))
    assert "unknown column 'kamera'" in msg
    with pytest.raises(DatasetError, match=r"missing\.yaml"):
        read_manifest(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match=r"a manifest is a \.yaml"):
        read_manifest(_write(tmp_path / "m.txt", "path\n"))


def test_manifest_rows_resolve_against_the_manifest_folder(tmp_path):
    folder = tmp_path / "lists"
    folder.mkdir()
    m = _write(
        folder / "m.csv",
        "\ufeffid,path,masks,mask_id,box_masks,max_frames,set,rig,time\n"
        "r1,../drives/a,../masks/a,3;7,yes,4,objective.fine_loss=huber;solver.max_iterations=7,"
        "truck,30.5\n"
        ",/abs/b,,,,,,,12\n",
    )
    manifest = read_manifest(m)
    r1, r2 = manifest.recordings
    assert r1.path == folder / ".." / "drives" / "a" and r1.read_options.masks == (
        folder / ".." / "masks" / "a"
    )
    assert r1.read_options.mask_id == (3, 7) and r1.read_options.box_masks is True
    assert r1.read_options.max_frames == 4 and r1.rig == "truck" and r1.time_s == 30.5
    assert r1.config_changes == {"objective.fine_loss": "huber", "solver.max_iterations": 7}
    assert r2.id == "abs-b" and r2.path == Path("/abs/b") and r2.rig == "default"
    assert manifest.time_kind == "seconds"
    y = _write(
        folder / "m.yaml",
        "defaults: {method: closest, set: [solver.max_iterations=9], mounting: front}\n"
        "recordings:\n"
        "  - {path: a, set: [objective.fine_loss=huber], time: 2024-05-01T10:00:00+02:00}\n"
        "  - {path: b, method: default, time: 2024-05-01}\n",
    )
    a, b = read_manifest(y).recordings
    assert a.method == "closest" and b.method == "default" and a.mounting == "front"
    assert a.config_changes == {"solver.max_iterations": 9, "objective.fine_loss": "huber"}
    assert a.time_s == pytest.approx(1714550400.0) and a.time == "2024-05-01T10:00:00+02:00"
    assert b.time == "2024-05-01T00:00:00+00:00"  # a date without a zone: midnight UTC


def test_an_input_file_edited_in_place_makes_a_result_out_of_date(tmp_path):
    """Resume compares the inputs' contents too: the same init path with another extrinsic
    in it is another calibration."""
    from icpnp.dataset.extrinsic import write_extrinsic

    init = tmp_path / "init.yaml"
    write_extrinsic(init, make_T(np.eye(3), [0.1, 0.0, 0.0]))
    m = _write(tmp_path / "m.yaml", "- {path: drive, init: init.yaml}\n")
    before = read_manifest(m).recordings[0].calibration_inputs()
    assert read_manifest(m).recordings[0].calibration_inputs() == before
    write_extrinsic(init, make_T(np.eye(3), [0.2, 0.0, 0.0]))
    assert read_manifest(m).recordings[0].calibration_inputs() != before


# -- the columns and the page's axes --------------------------------------------------------


@pytest.mark.parametrize(
    ("mounting", "expected_rpy_deg"), [("front", (0.1, 0.2, 0.3)), ("left", (0.2, 0.1, 0.3))]
)
def test_camera_pose_sigmas_follow_the_cameras_own_axes(mounting, expected_rpy_deg):
    """The covariance's rotation sigmas are about the lidar axes: a camera looking left rolls
    about lidar y and pitches about lidar x, so its own roll and pitch sigmas swap."""
    R_cam_lidar = mounting_rotation(mounting)
    T = make_T(R_cam_lidar, [0.0, 0.0, 0.0])  # at the lidar's origin: no lever arm
    sd = np.r_[np.radians([0.1, 0.2, 0.3]), 0.01, 0.02, 0.03]
    sigmas = camera_pose_sigmas(T, np.diag(sd**2))
    np.testing.assert_allclose(sigmas[:3], [0.01, 0.02, 0.03], rtol=1e-5)
    np.testing.assert_allclose(sigmas[3:], expected_rpy_deg, rtol=1e-5)
    assert camera_pose(T)[5] == pytest.approx(0.0 if mounting == "front" else 90.0)
    # a camera 2 m ahead: a yaw error moves it sideways (the lever arm), 2 m x 0.3 deg
    T_far = make_T(R_cam_lidar, -R_cam_lidar @ np.array([2.0, 0.0, 0.0]))
    sigma_y_m = camera_pose_sigmas(T_far, np.diag(sd**2))[1]
    assert sigma_y_m == pytest.approx(np.hypot(0.02, 2.0 * np.radians(0.3)), rel=1e-5)


def test_ticks_are_round_numbers_and_dates():
    assert nice_ticks(0.231, 0.262) == pytest.approx([0.24, 0.25, 0.26])
    assert nice_ticks(-3.0, 7.0, 5) == pytest.approx([-2, 0, 2, 4, 6])
    assert nice_ticks(0.5, 3.5, 5, min_step=1.0) == [1.0, 2.0, 3.0]
    day = 86400.0
    ticks = time_ticks(1714557600.0, 1714557600.0 + 3 * day)
    assert [label for _, label in ticks] == ["2024-05-02", "2024-05-03", "2024-05-04"]
    assert all(t % day == 0 for t, _ in ticks)
    assert [label for _, label in time_ticks(0.0, 1800.0)][:2] == ["01-01 00:00", "01-01 00:10"]


# -- the command line -----------------------------------------------------------------------


def _screenshot(html: Path, png: Path, tmp: Path) -> list[str]:
    """Render ``html`` in headless Chromium; returns the page's console lines."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (.ci/run installs it)")
    cmd = [
        chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--enable-logging=stderr", "--v=0", f"--user-data-dir={tmp / 'chromium-profile'}",
        "--window-size=1280,1400", f"--screenshot={png}", html.resolve().as_uri(),
    ]  # fmt: skip
    done = subprocess.run(cmd, check=True, capture_output=True, timeout=120, text=True)
    return [line for line in done.stderr.splitlines() if ":CONSOLE" in line]


def test_cli_batch_with_reports_and_a_summary_that_renders(fleet, tmp_path):
    import cv2

    manifest = _write(
        tmp_path / "m.csv",
        f"id,path,rig\nfirst,{fleet.data['good0']},r\nbad,{fleet.data['corrupt']},r\n",
    )
    out = tmp_path / "res"
    r = CliRunner().invoke(app, ["batch", str(manifest), "--out", str(out), "--workers", "1"])
    assert r.exit_code == 0, r.output  # a failed recording does not fail the batch
    assert "PASS" in r.output or "WARN" in r.output
    assert "bad-input" in r.output and "summary.html" in r.output
    assert (out / "recordings" / "first" / "report.html").is_file()
    html = (out / "summary.html").read_text()
    assert 'href="recordings/first/report.html"' in html
    png = tmp_path / "summary.png"
    assert _screenshot(out / "summary.html", png, tmp_path) == []
    img = cv2.imread(str(png))
    assert img is not None and img.std() > 20


def _one_line_error(result) -> str:
    err = result.stderr if hasattr(result, "stderr") else result.output
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("icpnp: error: ")
    return lines[0]


def test_cli_refuses_a_bad_manifest_or_out_in_one_line(tmp_path):
    bad = _write(tmp_path / "m.yaml", "- {path: a}\n- {path: b, cmera: c.yaml}\n")
    line = _one_line_error(CliRunner().invoke(app, ["batch", str(bad), "--out", str(tmp_path)]))
    assert str(bad) in line and "row 2" in line and "cmera" in line
    good = _write(tmp_path / "ok.yaml", "- {path: a}\n")
    blocker = _write(tmp_path / "file", "")
    line = _one_line_error(CliRunner().invoke(app, ["batch", str(good), "--out", str(blocker)]))
    assert "--out must be a folder" in line
    twice = ["batch", str(good), "--out", str(tmp_path / "o"), "--workers", "2"]
    line = _one_line_error(CliRunner().invoke(app, [*twice, "--scheduler", "tcp://127.0.0.1:1"]))
    assert "--workers" in line
    assert not (tmp_path / "o").exists()


def test_without_dask_import_works_and_batch_names_the_extra(tmp_path):
    manifest = _write(tmp_path / "m.yaml", "- {path: a}\n")
    code = (
        "import sys; sys.modules.update(dask=None, distributed=None)\n"
        "import icpnp, icpnp.cli, icpnp.fleet, icpnp.fleet.batch, icpnp.fleet.summary\n"
        "assert 'dask' not in sys.modules or sys.modules['dask'] is None\n"
        f"sys.argv = ['icpnp', 'batch', {str(manifest)!r}, '--out', {str(tmp_path / 'o')!r}]\n"
        "from icpnp.cli import main; main()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    hint = 'icpnp: error: icpnp batch needs dask[distributed]: pip install "icpnp[fleet]"'
    assert done.stderr.strip() == hint
