"""Drift monitoring: the change detector, the simulated drive, streaming reads, the monitor and
``icpnp monitor``."""

from __future__ import annotations

import gc
import json
import weakref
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


def _overlapping(n: int, window: int, every: int, seed: int, sigma_frame: float = 0.1):
    """Windows of ``window`` frames every ``every`` frames: each estimate the mean of its
    frames' errors, so that windows that share frames are correlated (as the monitor's are)."""
    rng = np.random.default_rng(seed)
    frames = rng.normal(0.0, sigma_frame, (n * every + window, 6))
    csum = np.vstack([np.zeros(6), np.cumsum(frames, axis=0)])
    ends = np.arange(n) * every + window
    values = (csum[ends] - csum[ends - window]) / window
    sig = np.full((n, 6), sigma_frame / np.sqrt(window))
    return ends.astype(float), values, sig


def test_a_steady_series_raises_no_alarm() -> None:
    cfg = MonitorConfig()
    for seed in range(20):
        times, values, sig = _series(60, None, np.zeros(6), seed)
        det = detect_changes(times, values, sig, np.ones(60, bool), cfg)
        assert det.changes == [], (seed, det.changes)


@pytest.mark.parametrize("every", [5, 2, 1])
def test_overlapping_windows_raise_no_more_alarms_than_independent_ones(every: int) -> None:
    """Windows that share frames are weighed as the independent windows they amount to: 30,000
    steady windows of 10 frames every 5, 2 or 1 frames raise no alarm (their sums, unweighed,
    vary like those of 2, 5 or 10 times as many independent windows)."""
    cfg = MonitorConfig(
        window_frames=10, every_frames=every, sigma_floor_deg=0.0, sigma_floor_m=0.0
    )
    for seed in range(5):
        times, values, sig = _overlapping(6000, 10, every, seed)
        det = detect_changes(times, values, sig, np.ones(len(times), bool), cfg)
        assert det.changes == [], (every, seed, [c.describe() for c in det.changes])


def test_a_step_is_found_with_its_onset_axis_and_size() -> None:
    step = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])  # 0.5 deg of pitch, 10 sigma
    times, values, sig = _series(40, 20, step)
    det = detect_changes(times, values, sig, np.ones(40, bool), MonitorConfig())
    assert len(det.changes) == 1
    c = det.changes[0]
    assert c.axis == "pitch" and c.onset_window == 20 and 20 <= c.alarm_window <= 22
    assert c.onset_after_s == times[19] and c.onset_time_s == times[20]
    assert c.settled and abs(c.size - 0.5) < 0.05
    assert f"pitch changed by {c.size:+.3f} deg" in c.describe()


def test_one_weak_window_in_the_baseline_does_not_blind_the_detector() -> None:
    """A WARN window with a sigma 50x the others' among the baseline's windows: the step is still
    found (with the mean of the pool's variances it never was, and the baseline crept to it)."""
    step = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    for knock_at in (5, 8, 12):
        times, values, sig = _series(40, knock_at, step)
        sig[1] = 2.5
        det = detect_changes(times, values, sig, np.ones(40, bool), MonitorConfig())
        assert len(det.changes) == 1 and det.changes[0].axis == "pitch", knock_at
        assert knock_at <= det.changes[0].alarm_window <= knock_at + 3


def test_windows_with_nan_sigmas_are_left_out() -> None:
    times, values, sig = _series(30, None, np.zeros(6))
    sig[10, 2] = np.nan
    values[10, 2] = 3.0
    det = detect_changes(times, values, sig, np.ones(30, bool), MonitorConfig())
    assert det.changes == [] and np.isnan(det.z[10]).all()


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
    # one window alone, or the two that share frames, never raise a change: the third does
    assert det.changes and det.changes[0].axis == "yaw" and det.changes[0].alarm_window == 2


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
    "duration_s": 14.0,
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
    alive: list[int] = []  # at each read: scans of earlier reads still held
    scans: list[weakref.ref] = []
    read = stream_module.FrameStream.read

    def counting(self, part):
        gc.collect()
        alive.append(sum(ref() is not None for ref in scans))
        chunk = read(self, part)
        decoded.append(len(chunk.frames))
        scans.extend(weakref.ref(f.cloud) for f in chunk.frames)
        return chunk

    monkeypatch.setattr(stream_module.FrameStream, "read", counting)
    out = tmp_path / "out"
    args = ["monitor", str(root), "--out", str(out), "--init", str(init), *MONITOR, "--quiet"]
    r = CliRunner().invoke(app, [*args, "--fail-on-change"])
    assert r.exit_code == 1, r.output  # a change was found
    # one chunk decoded at a time; scans held: the first window's (4), then none but a chunk's
    assert len(decoded) == -(-cfg.n_frames // 2) and max(decoded) <= 2, decoded
    assert max(alive) <= 4 and alive[-1] == 0, alive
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
    # (three windows at least: the one that straddles the knock, then two more)
    assert change["axis"] == "yaw" and 9.0 <= change["alarm_time_s"] <= 14.0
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


WINDOWS_4_2 = {"monitor.window_frames": 4, "monitor.every_frames": 2, "monitor.baseline_windows": 2}


def test_chunks_without_masks_or_with_a_corrupt_scan_are_skipped_not_fatal(tmp_path: Path) -> None:
    """A stretch of road with no masked object, and a truncated scan: the monitor goes on, the
    windows there are short of frames or skipped, and the result says what was skipped."""
    import shutil

    from icpnp.fleet.monitor import monitor

    cfg = drive_config(SMALL | {"duration_s": 11.0})
    root = write_drive(cfg, 4, tmp_path / "drive")
    for k in (6, 7):  # a chunk of two frames without masks
        shutil.rmtree(root / "masks" / f"{k:06d}")
    scan = root / "lidar" / "000009.pcd"
    scan.write_bytes(scan.read_bytes()[:200])
    truth = drive_truth(cfg, 4)
    T_init = perturb_T_cam_lidar(truth.T_cam_lidar_before, (1, -1, 1), (0.03,) * 3)
    res = monitor(root, T_init=T_init, config=override(CalibrationConfig(), WINDOWS_4_2))
    assert res.n_skipped == 1 and "000009.pcd" in res.skipped[0], res.skipped
    assert res.frames_read == cfg.n_frames - 2 - 2  # the unmasked two, the corrupt chunk's two
    assert res.windows[0].verdict in ("PASS", "WARN")
    stems = {(w.first_stem, w.last_stem) for w in res.windows}
    assert all("000006" not in pair and "000007" not in pair for pair in stems)


def test_windows_that_keep_failing_are_calibrated_from_the_start_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Warm solves that FAIL (as after a knock too big for them to follow): after
    ``reacquire_after_windows`` of them, a window is calibrated in full again."""
    import dataclasses

    from icpnp.fleet import monitor as monitor_module
    from icpnp.verdict import FAIL, Check

    cfg = drive_config(SMALL | {"duration_s": 13.0})
    root = write_drive(cfg, 6, tmp_path / "drive")
    truth = drive_truth(cfg, 6)
    real_solve = monitor_module.solve
    calls = []

    def failing_solve(*args, **kwargs):
        result = real_solve(*args, **kwargs)
        calls.append(1)
        if 2 <= len(calls) <= 3:  # the second and third warm windows fail
            failed = Check("made-to-fail", FAIL, "made to fail")
            return dataclasses.replace(result, checks=[*result.checks, failed])
        return result

    monkeypatch.setattr(monitor_module, "solve", failing_solve)
    T_init = perturb_T_cam_lidar(truth.T_cam_lidar_before, (1, -1, 1), (0.03,) * 3)
    res = monitor_module.monitor(
        root, T_init=T_init, config=override(CalibrationConfig(), WINDOWS_4_2)
    )
    kinds = [("full" if w.full else "warm", w.verdict) for w in res.windows]
    assert kinds[0][0] == "full" and kinds[1][0] == "warm", kinds
    assert kinds[2] == kinds[3] == ("warm", "FAIL"), kinds
    assert kinds[4][0] == "full" and kinds[4][1] in ("PASS", "WARN"), kinds
    assert all(k == "warm" for k, _ in kinds[5:]) and len(kinds) >= 6, kinds


def test_too_short_a_recording_is_a_clear_error(tmp_path: Path) -> None:
    from icpnp.errors import CalibrationError
    from icpnp.fleet.monitor import monitor

    root = write_drive(drive_config(SMALL | {"duration_s": 1.0}), 0, tmp_path / "drive")
    cfg = override(CalibrationConfig(), {"monitor.window_frames": 4, "monitor.every_frames": 2})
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
    # never into a folder that holds something (another drive's frames would mix), nor a file
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2 and "not empty" in r.output and "Traceback" not in r.output
    (tmp_path / "afile").write_text("x")
    r = CliRunner().invoke(app, ["simulate-drive", str(tmp_path / "afile"), "--duration", "1"])
    assert r.exit_code == 2 and "afile" in r.output and "Traceback" not in r.output
