"""KITTI odometry, KITTI-360 and SUSTechPOINTS readers on tiny datasets written in their real
on-disk formats (tests/dataset/layout_writers.py) from a simulated scene, then broken."""

from __future__ import annotations

import dataclasses
import functools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from kitti_writer import BASELINE_M, kitti_stem, stamp_text, write_kitti_raw
from layout_writers import (
    KITTI360_STAMP_NS,
    kitti360_files,
    write_kitti360,
    write_kitti_odometry,
    write_sustech,
    write_sustech_pcd,
)

import icpnp.dataset.readers.kitti as kitti
from icpnp.dataset import ReadOptions, load_dataset
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.readers.kitti360 import read_kitti360
from icpnp.dataset.readers.kitti_odometry import odometry_lidar_poses, read_kitti_odometry
from icpnp.dataset.readers.sustech import read_sustech, read_sustech_labels, read_sustech_pcd
from icpnp.dataset.types import Dataset
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import invert_T, make_T
from icpnp.simulate import Simulation, named_scenario, simulate


@functools.lru_cache(maxsize=1)
def _sim() -> Simulation:
    return simulate(named_scenario("car", n_frames=3, images=True), seed=1)


@functools.lru_cache(maxsize=1)
def _scene() -> Dataset:
    """The simulated frames without their ring field (as KITTI stores them)."""
    sim = _sim()
    frames = [
        dataclasses.replace(
            f, cloud=PointCloud(f.cloud.points, {"intensity": f.cloud.fields["intensity"]})
        )
        for f in sim.dataset.frames
    ]
    return Dataset(sim.dataset.camera, frames, None, sim.T_cam_lidar_true)


def _f32(points: np.ndarray) -> np.ndarray:
    return points.astype(np.float32).astype(np.float64)


def _counting_scans(monkeypatch: pytest.MonkeyPatch, module: object, name: str) -> list[Path]:
    read: list[Path] = []
    real = getattr(module, name)

    def counting(path: Path, *a: object) -> object:
        read.append(Path(path))
        return real(path, *a)

    monkeypatch.setattr(module, name, counting)
    return read


# --- KITTI odometry ---------------------------------------------------------------------------


@pytest.fixture
def sequence(tmp_path: Path) -> Path:
    sim = _sim()
    poses = [sim.T_world_lidar[f.stem] for f in sim.dataset.frames]
    return write_kitti_odometry(_scene(), sim.T_cam_lidar_true, tmp_path / "odometry", poses)


def test_odometry_sequence_reads_back(sequence: Path) -> None:
    scene, sim = _scene(), _sim()
    for path in (sequence, sequence.parent.parent):  # the sequence folder, or its root
        ds = load_dataset(path, options=ReadOptions(masks=None))
        assert [f.stem for f in ds.frames] == ["000016", "000017", "000018"]
        assert ds.camera.size == scene.camera.size and ds.camera.distortion_model == "none"
        np.testing.assert_allclose(ds.camera.K, scene.camera.K, atol=1e-6)
        assert ds.T_cam_lidar_reference is not None
        np.testing.assert_allclose(ds.T_cam_lidar_reference, sim.T_cam_lidar_true, atol=2e-6)
        for k, (got, want) in enumerate(zip(ds.frames, scene.frames, strict=True)):
            np.testing.assert_array_equal(got.cloud.points, _f32(want.cloud.points))
            np.testing.assert_array_equal(got.image, want.image)
            assert got.timestamp_ns == round(float(f"{0.1041284 * (16 + k):e}") * 1e9)
            assert got.cloud.field("ring") is not None  # recovered from the point order


def test_odometry_other_cameras_and_poses(sequence: Path) -> None:
    sim = _sim()
    for cam, k in (("image_00", 0), ("image_03", 3)):
        ds = read_kitti_odometry(sequence, ReadOptions(kitti_camera=cam))
        T_k = make_T(np.eye(3), BASELINE_M[k] - BASELINE_M[2]) @ sim.T_cam_lidar_true
        assert ds.T_cam_lidar_reference is not None
        np.testing.assert_allclose(ds.T_cam_lidar_reference, T_k, atol=2e-6)
        image = ds.frames[0].image
        assert image is not None and (k != 0 or np.array_equal(image[..., 0], image[..., 2]))
    poses = odometry_lidar_poses(sequence)
    first = sim.T_world_lidar[sim.dataset.frames[0].stem]
    for k, f in enumerate(sim.dataset.frames):
        want = invert_T(first) @ sim.T_world_lidar[f.stem]
        np.testing.assert_allclose(poses[f"{16 + k:06d}"], want, atol=1e-5)


def test_odometry_reads_only_the_frames_it_keeps(
    sequence: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import icpnp.dataset.readers.kitti_odometry as odo

    read = _counting_scans(monkeypatch, odo, "read_scan")
    ds = read_kitti_odometry(sequence, ReadOptions(max_frames=2))
    assert [f.stem for f in ds.frames] == ["000016", "000018"]
    assert [p.stem for p in read] == ["000016", "000018"]


def test_odometry_broken_files(sequence: Path) -> None:
    calib = sequence / "calib.txt"
    calib.write_text(calib.read_text().replace("Tr:", "Tx:"))
    with pytest.raises(DatasetError, match=re.escape(str(calib)) + ".*no Tr line"):
        read_kitti_odometry(sequence)
    calib.write_text(calib.read_text().replace("Tx:", "Tr:"))
    times = sequence / "times.txt"
    times.write_text("0.0\n0.1\n")
    with pytest.raises(DatasetError, match=re.escape(str(times)) + ".*no time for frame"):
        read_kitti_odometry(sequence)
    with pytest.raises(DatasetError, match="not a KITTI odometry sequence"):
        read_kitti_odometry(sequence / "velodyne")


# --- KITTI-360 --------------------------------------------------------------------------------


@pytest.fixture
def drive360(tmp_path: Path) -> Path:
    return write_kitti360(
        _scene(), _sim().T_cam_lidar_true, tmp_path / "KITTI-360", [100, 250, 360], 400
    )


def test_kitti360_reads_back_with_the_inverted_cam_to_velo(drive360: Path) -> None:
    scene, sim = _scene(), _sim()
    for path in (drive360, drive360 / "data_3d_raw" / "2013_05_28_drive_0000_sync"):
        ds = load_dataset(path)
        assert [f.stem for f in ds.frames] == ["0000000100", "0000000250", "0000000360"]
        assert ds.camera.size == scene.camera.size
        assert ds.T_cam_lidar_reference is not None
        np.testing.assert_allclose(ds.T_cam_lidar_reference, sim.T_cam_lidar_true, atol=1e-6)
        for k, got in zip((100, 250, 360), ds.frames, strict=True):
            assert got.timestamp_ns == KITTI360_STAMP_NS + round(k * 104.45e6)  # line k of 400
        np.testing.assert_array_equal(ds.frames[1].cloud.points, _f32(scene.frames[1].cloud.points))
    # calib_cam_to_velo is camera -> velodyne: the file holds the inverse of the lidar's pose
    velo = np.array(
        (drive360 / "calibration" / "calib_cam_to_velo.txt").read_text().split(), float
    ).reshape(3, 4)
    assert not np.allclose(velo[:, :3], sim.T_cam_lidar_true[:3, :3], atol=1e-3)


def test_kitti360_right_camera_and_fisheyes(drive360: Path) -> None:
    sim = _sim()
    ds = read_kitti360(drive360, ReadOptions(kitti_camera="image_00"))
    assert ds.T_cam_lidar_reference is not None
    b = kitti360_files(sim.T_cam_lidar_true, ds.camera.K, ds.camera.size)["baseline_m"]
    from icpnp.dataset.readers.kitti360 import kitti360_calibration

    _, T1 = kitti360_calibration(drive360, "image_01")
    np.testing.assert_allclose(T1, make_T(np.eye(3), [-b, 0, 0]) @ sim.T_cam_lidar_true, atol=1e-6)
    with pytest.raises(ConfigError, match="fisheyes"):
        read_kitti360(drive360, ReadOptions(kitti_camera="image_02x"))


def test_kitti360_reads_only_the_frames_it_keeps(
    drive360: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import icpnp.dataset.readers.kitti360 as k360

    read = _counting_scans(monkeypatch, k360, "read_scan")
    ds = read_kitti360(drive360, ReadOptions(max_frames=1))
    assert [f.stem for f in ds.frames] == ["0000000100"] and len(read) == 1


def test_kitti360_broken_calibration(drive360: Path) -> None:
    velo = drive360 / "calibration" / "calib_cam_to_velo.txt"
    velo.write_text(" ".join(velo.read_text().split()[:11]))
    with pytest.raises(DatasetError, match=re.escape(str(velo)) + ".*11 numbers"):
        read_kitti360(drive360)
    velo.write_text(" ".join(["1"] * 12))
    with pytest.raises(DatasetError, match=re.escape(str(velo)) + ".*not a rotation"):
        read_kitti360(drive360)
    (drive360 / "data_3d_raw" / "another_drive").mkdir()
    with pytest.raises(DatasetError, match="pass the drive folder"):
        read_kitti360(drive360)


# --- KITTI raw: timestamps with the empty lines of missing scans ------------------------------


def test_raw_timestamps_keep_the_lines_of_missing_scans(tmp_path: Path) -> None:
    scene = _scene()
    frames = [dataclasses.replace(f, stem=kitti_stem(k)) for k, f in enumerate(scene.frames)]
    drive = write_kitti_raw(
        Dataset(scene.camera, frames, None, None), _sim().T_cam_lidar_true, tmp_path / "d"
    )
    for sub in ("image_00", "image_01", "image_02", "image_03"):
        (drive / sub / "timestamps.txt").unlink()
    # frames 0 and 1 of the lines missing (no scan), frame 2 is the stem 0000000002
    stamps = ["", "", stamp_text(10**18 + 2), stamp_text(10**18 + 3)]
    (drive / "velodyne_points" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    for stem in ("0000000000", "0000000001"):
        (drive / "velodyne_points" / "data" / f"{stem}.bin").unlink()
    ds = kitti.read_kitti_raw(drive)
    assert [f.stem for f in ds.frames] == ["0000000002"]
    assert ds.frames[0].timestamp_ns == 10**18 + 2  # not line 0's


# --- SUSTechPOINTS ----------------------------------------------------------------------------


@pytest.fixture
def scene_folder(tmp_path: Path) -> Path:
    sim = _sim()
    with_ring = Dataset(sim.dataset.camera, sim.dataset.frames, None, None)
    return write_sustech(with_ring, sim.T_cam_lidar_true, tmp_path / "example")


def test_sustech_pcd_fields_where_the_bytes_have_them(scene_folder: Path) -> None:
    sim = _sim()
    path = scene_folder / "lidar" / "000965.pcd"
    cloud = read_sustech_pcd(path)
    truth = sim.dataset.frames[0].cloud
    np.testing.assert_array_equal(cloud.points, _f32(truth.points))
    assert set(cloud.fields) == {"intensity", "timestamp", "ring"}
    np.testing.assert_array_equal(cloud.fields["ring"], truth.fields["ring"])
    t = cloud.fields["timestamp"]
    assert t.dtype == np.float64 and t.min() > 1820.30 and np.ptp(t) < 0.1
    # the header's sums would put the timestamp at byte 20: garbage there
    head = path.read_bytes()[: path.read_bytes().index(b"DATA binary\n") + 12]
    at20 = np.frombuffer(path.read_bytes(), "<f8", count=1, offset=len(head) + 20)[0]
    assert not (1820 < at20 < 1821)


def test_sustech_scene_reads_back(scene_folder: Path) -> None:
    sim = _sim()
    ds = load_dataset(scene_folder)  # detected as sustech; "front" by default
    assert [f.stem for f in ds.frames] == ["000965", "000970", "000975"]
    assert ds.camera.size == sim.dataset.camera.size
    np.testing.assert_allclose(ds.camera.K, sim.dataset.camera.K)
    assert ds.T_cam_lidar_reference is not None
    np.testing.assert_allclose(ds.T_cam_lidar_reference, sim.T_cam_lidar_true, atol=1e-9)
    f = ds.frames[1]
    assert f.timestamp_ns is not None and abs(f.timestamp_ns / 1e9 - 1820.85) < 0.06
    boxes = read_sustech_labels(f.sources["label"])
    assert [(b.track_id, b.kind) for b in boxes] == [("7", "Car")]
    assert boxes[0].contains(boxes[0].center_lidar[None, :]).all()
    assert not boxes[0].contains(boxes[0].center_lidar[None, :] + [0.0, 0.0, 0.9]).any()
    with pytest.raises(DatasetError, match="choose one of front"):
        read_sustech(scene_folder, ReadOptions(kitti_camera="rear"))


def test_sustech_broken_files(scene_folder: Path) -> None:
    path = scene_folder / "lidar" / "000965.pcd"
    n = 20
    p = np.random.default_rng(0).normal(size=(n, 3))
    write_sustech_pcd(path, p, np.ones(n), np.full(n, 5.0), np.arange(n, dtype=np.uint16))
    blob = path.read_bytes()
    path.write_bytes(blob[: blob.index(b"DATA binary\n") + 12 + 48 * n - 1])
    with pytest.raises(DatasetError, match=re.escape(str(path)) + ".*fewer than POINTS 20"):
        read_sustech_pcd(path)
    write_sustech_pcd(path, p, np.ones(n), np.full(n, 5.0), np.full(n, 3, np.uint16))
    with pytest.raises(DatasetError, match=re.escape(str(path)) + ".*ring is plausible at no"):
        read_sustech_pcd(path)  # one ring value everywhere: no ring field anywhere
    calib = scene_folder / "calib" / "camera" / "front.json"
    calib.write_text(json.dumps({"extrinsic": [1.0] * 16, "intrinsic": [1.0] * 9}))
    with pytest.raises(DatasetError, match=re.escape(str(calib)) + ".*not a rigid"):
        read_sustech(scene_folder)


# --- KITTI raw: OXTS ego motion and sweep timing ----------------------------------------------


def test_raw_ego_motion_from_oxts_and_sweep_timing(tmp_path: Path) -> None:
    from icpnp.dataset.readers.kitti_oxts import OXTS_FIELDS, raw_ego_motion, raw_sweep_timing

    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0009_sync"
    (drive / "oxts" / "data").mkdir(parents=True)
    values = dict.fromkeys(OXTS_FIELDS, 0.0) | {"vf": 10.0, "wu": 0.1}
    (drive / "oxts" / "data" / "0000000003.txt").write_text(
        " ".join(f"{values[k]:.6f}" for k in OXTS_FIELDS) + "\n"
    )
    (drive.parent / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 16:47:16\nR: 1 0 0 0 1 0 0 0 1\nT: -0.81 0.32 -0.8\n"
    )
    m = raw_ego_motion(drive, "0000000003")
    # the velodyne sits 0.81 m ahead and 0.32 m right of the IMU: turning adds w x r
    np.testing.assert_allclose(m.linear_mps, [10.0 + 0.1 * 0.32, 0.1 * 0.81, 0.0], atol=1e-9)
    np.testing.assert_allclose(m.angular_radps, [0.0, 0.0, 0.1])
    velo = drive / "velodyne_points"
    velo.mkdir()
    for name, offset in (
        ("timestamps_start", 0),
        ("timestamps", 51_700_000),
        ("timestamps_end", 103_400_000),
    ):
        lines = ["", "", "", stamp_text(10**18 + offset)]
        (velo / f"{name}.txt").write_text("\n".join(lines) + "\n")
    timing = raw_sweep_timing(drive, "0000000003")
    assert (
        timing.forward_ns - timing.start_ns == 51_700_000 and abs(timing.sweep_s - 0.1034) < 1e-12
    )
    with pytest.raises(DatasetError, match="no stamp for frame '0000000001'"):
        raw_sweep_timing(drive, "0000000001")  # an empty line: a missing scan
    (drive / "oxts" / "data" / "0000000003.txt").write_text("1 2 3\n")
    with pytest.raises(DatasetError, match="3 values, an OXTS packet has 30"):
        raw_ego_motion(drive, "0000000003")
