"""Drift monitoring: the change detector, the simulated drive, streaming reads, the monitor and
``icpnp monitor``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from icpnp.cli import app
from icpnp.config import CalibrationConfig, MonitorConfig, override
from icpnp.dataset import load_dataset
from icpnp.dataset.readers.stream import stream_frames
from icpnp.dataset.types import ReadOptions
from icpnp.errors import ConfigError, DatasetError
from icpnp.fleet.change import detect_changes
from icpnp.geometry import perturb_T_cam_lidar, pose_error
from icpnp.quality.covariance import error_lidar_axes
from icpnp.simulate.drive import drive_config, drive_frames, drive_truth, write_drive

# --- the change detector ----------------------------------------------------------------------


def _series(n: int, step_at: int | None, step: np.ndarray, seed: int = 0, sigma: float = 0.05):
    rng = np.random.default_rng(seed)
    times = np.arange(n) * 2.5
    sig = np.full((n, 6), sigma)
    values = rng.normal(0.0, sigma, (n, 6))
    if step_at is not None:
        values[step_at:] += step
    return times, values, sig


def test_a_steady_series_raises_no_alarm() -> None:
    cfg = MonitorConfig()
    for seed in range(20):
        times, values, sig = _series(60, None, np.zeros(6), seed)
        det = detect_changes(times, values, sig, np.ones(60, bool), cfg)
        assert det.changes == [], (seed, det.changes)


def test_a_step_is_found_with_its_onset_axis_and_size() -> None:
    step = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])  # 0.5 deg of pitch, 10 sigma
    times, values, sig = _series(40, 20, step)
    det = detect_changes(times, values, sig, np.ones(40, bool), MonitorConfig())
    assert len(det.changes) == 1
    c = det.changes[0]
    assert c.axis == "pitch" and c.onset_window == 20 and 20 <= c.alarm_window <= 22
    assert c.onset_after_s == times[19] and c.onset_time_s == times[20]
    assert c.settled and abs(c.size - 0.5) < 0.05
    assert "pitch changed by +0.5" in c.describe()


def test_a_second_change_is_found_after_the_new_baseline_and_bad_windows_are_skipped() -> None:
    step = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.03])  # 3 cm along z
    times, values, sig = _series(80, 20, step, sigma=0.004)
    values[50:, 0] -= 0.4  # then 0.4 deg of roll
    valid = np.ones(80, bool)
    values[30] = 99.0  # a FAIL window's estimate: not used
    valid[30] = False
    det = detect_changes(times, values, sig, valid, MonitorConfig())
    assert [c.axis for c in det.changes] == ["z", "roll"]
    assert abs(det.changes[0].size - 0.03) < 0.005 and abs(det.changes[1].size + 0.4) < 0.05
    assert np.isnan(det.z[30]).all()


def test_a_given_reference_is_used_from_the_first_window() -> None:
    times, values, sig = _series(10, None, np.zeros(6))
    values[:, 2] += 1.0  # the camera sits 1 deg of yaw away from the fleet's calibration
    det = detect_changes(times, values, sig, np.ones(10, bool), MonitorConfig(), np.zeros(6))
    # one window alone never raises a change: the second one does
    assert det.changes and det.changes[0].axis == "yaw" and det.changes[0].alarm_window == 1


# --- the drive simulator ----------------------------------------------------------------------

SMALL = {
    "duration_s": 6.0,
    "lidar": "os1-32",
    "camera": "realsense",
    "lidar_height_m": 1.2,
    "images": False,
}


def test_a_drive_is_deterministic_and_its_knock_changes_only_the_camera_after_it() -> None:
    steady = drive_config(SMALL)
    knocked = drive_config(SMALL | {"knock_time_s": 3.0, "knock_rpy_deg": (0.0, 1.0, 0.0)})
    a = list(drive_frames(steady, 3, 4, 8))
    b = list(drive_frames(knocked, 3, 4, 8))
    again = list(drive_frames(steady, 3, 5, 6))  # a frame is the same whatever came before
    assert np.array_equal(a[1].frame.cloud.points, again[0].frame.cloud.points)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.frame.cloud.points, y.frame.cloud.points)  # same scans
        same_masks = all(
            np.array_equal(x.frame.masks[n], y.frame.masks.get(n)) for n in x.frame.masks
        )
        assert same_masks == (x.time_s < 3.0)
    assert a[0].frame.masks and all(n.startswith("car") for n in a[0].frame.masks)
    e = pose_error(b[-1].T_cam_lidar_true, a[-1].T_cam_lidar_true)
    assert abs(e.rpy_deg[1] - 1.0) < 1e-9 and e.translation_m < 1e-12
    truth = drive_truth(knocked, 3)
    assert np.array_equal(truth.at(2.5), truth.T_cam_lidar_before)
    assert np.array_equal(truth.at(3.0), truth.T_cam_lidar_after)
    with pytest.raises(ConfigError, match=r"drive\.duration_s"):
        drive_config({"duration_s": -1.0})


def test_a_written_drive_reads_back_in_chunks_with_its_times(tmp_path: Path) -> None:
    cfg = drive_config(SMALL | {"duration_s": 3.0})
    root = write_drive(cfg, 1, tmp_path / "drive")
    stream = stream_frames(root)
    assert stream.streamed and len(stream.stems) >= 5
    chunks = list(stream.chunks(2))
    assert [len(c.frames) for c in chunks[:-1]] == [2] * (len(chunks) - 1)
    stems = [f.stem for c in chunks for f in c.frames]
    assert stems == stream.stems
    times = [f.timestamp_ns for c in chunks for f in c.frames]
    assert times == [int(s) * 500_000_000 for s in stems]
    whole = load_dataset(root)
    assert [f.stem for f in whole.frames] == stems
    assert stream_frames(root, stride=2).stems == stems[::2]
    # a knocked drive linked to the steady one: the frames before the knock are shared
    knocked = drive_config(SMALL | {"duration_s": 3.0, "knock_time_s": 2.0})
    other = write_drive(knocked, 1, tmp_path / "knocked", None, (root, 4))
    assert (other / "lidar" / "000000.pcd").is_symlink()
    assert not (other / "lidar" / "000005.pcd").is_symlink()
    (root / "times.txt").write_text("000000 12\n000001 twelve\n")
    with pytest.raises(DatasetError, match=r"times.txt: line 2"):
        load_dataset(root)


def test_reading_a_window_decodes_only_its_frames(tmp_path: Path) -> None:
    cfg = drive_config(SMALL | {"duration_s": 2.0})
    root = write_drive(cfg, 2, tmp_path / "drive")
    stems = stream_frames(root).stems
    part = load_dataset(root, None, ReadOptions(stems=tuple(stems[1:3])))
    assert [f.stem for f in part.frames] == stems[1:3]
    # with a mask folder given apart from the data (as for KITTI): only the window's masks
    masks = tmp_path / "masks"
    (root / "masks").rename(masks)
    part = load_dataset(root, None, ReadOptions(masks=masks, stems=(stems[0],)))
    assert [f.stem for f in part.frames] == [stems[0]] and part.frames[0].masks


# --- the monitor ------------------------------------------------------------------------------

DRIVE = {
    "duration_s": 12.0,
    "frame_period_s": 1.0,
    "lidar": "os1-64",
    "camera": "realsense",
    "lidar_height_m": 1.2,
    "images": False,
    "knock_time_s": 6.0,
    "knock_rpy_deg": (0.0, 0.0, 1.5),
}
MONITOR = ["--window", "4", "--every", "2", "--set", "monitor.baseline_windows=2"]


@pytest.mark.slow
def test_icpnp_monitor_finds_a_knock_reading_one_chunk_at_a_time(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pyarrow.parquet as pq

    from icpnp.dataset.extrinsic import write_extrinsic
    from icpnp.dataset.readers import stream as stream_module

    cfg = drive_config(DRIVE)
    root = write_drive(cfg, 5, tmp_path / "drive")
    truth = drive_truth(cfg, 5)
    init = tmp_path / "init.yaml"
    write_extrinsic(init, perturb_T_cam_lidar(truth.T_cam_lidar_before, (1, 1, -1), (0.03,) * 3))
    decoded: list[int] = []
    chunks = stream_module.FrameStream.chunks

    def counting(self, size):  # what each read decodes
        for chunk in chunks(self, size):
            decoded.append(len(chunk.frames))
            yield chunk

    monkeypatch.setattr(stream_module.FrameStream, "chunks", counting)
    out = tmp_path / "out"
    args = ["monitor", str(root), "--out", str(out), "--init", str(init), *MONITOR, "--quiet"]
    r = CliRunner().invoke(app, [*args, "--fail-on-change"])
    assert r.exit_code == 1, r.output  # a change was found
    assert decoded and max(decoded) <= 2  # never more than one chunk of scans at once
    for name in ("monitor.parquet", "monitor.csv", "monitor.json", "monitor.html"):
        assert (out / name).is_file()
    rows = pq.read_table(out / "monitor.parquet").to_pylist()
    doc = json.loads((out / "monitor.json").read_text())
    assert len(rows) == doc["windows"] >= 5 and all(r["n_frames"] <= 4 for r in rows)
    assert {"time_s", "verdict", "d_yaw_deg", "sigma_yaw_deg", "quat_w"} <= set(rows[0])
    # one change: the knock's, about yaw, flagged after it, about its size
    assert len(doc["changes"]) == 1, doc["changes"]
    change = doc["changes"][0]
    true = np.degrees(error_lidar_axes(truth.T_cam_lidar_after, truth.T_cam_lidar_before)[:3])
    assert change["axis"] == "yaw" and 6.0 <= change["alarm_time_s"] <= 11.0
    assert abs(change["sizes"][2] - true[2]) < 0.4
    assert sum(r["change_flagged"] for r in rows) == 1
    # the windows before the knock and wholly after it: close to the truth of their time
    for row in rows:
        if row["verdict"] not in ("PASS", "WARN") or row["first_time_s"] < 6.0 <= row["time_s"]:
            continue
        T = truth.at(row["time_s"])
        est = np.r_[row["translation_x_m"], row["translation_y_m"], row["translation_z_m"]]
        assert np.linalg.norm(est - T[:3, 3]) < 0.1, row
    html = (out / "monitor.html").read_text()
    assert "yaw changed by" in html and "<svg" in html
    # bad input: one line, exit 2, and the results stay
    before = (out / "monitor.json").read_bytes()
    r = CliRunner().invoke(app, ["monitor", str(tmp_path / "nowhere"), "--out", str(out)])
    assert r.exit_code == 2 and "nowhere" in r.output and "Traceback" not in r.output
    assert (out / "monitor.json").read_bytes() == before


def test_too_short_a_recording_is_a_clear_error(tmp_path: Path) -> None:
    from icpnp.errors import CalibrationError
    from icpnp.fleet.monitor import monitor

    root = write_drive(drive_config(SMALL | {"duration_s": 1.0}), 0, tmp_path / "drive")
    cfg = override(CalibrationConfig(), {"monitor.window_frames": 4})
    with pytest.raises(CalibrationError, match="than one window"):
        monitor(root, config=cfg)


def test_icpnp_simulate_drive_writes_a_drive_to_monitor(tmp_path: Path) -> None:
    out = tmp_path / "drive"
    args = ["simulate-drive", str(out), "--duration", "2", "--knock-time", "1"]
    args += ["--set", "lidar=os1-32", "--set", "camera=realsense"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "3 frames" in r.output
    assert (out / "init.yaml").is_file() and (out / "truth.yaml").is_file()
    assert len(load_dataset(out).frames) == 3
    r = CliRunner().invoke(app, ["simulate-drive", str(tmp_path / "x"), "--set", "colour=red"])
    assert r.exit_code == 2 and "colour" in r.output
