"""The real KITTI raw, KITTI odometry, KITTI-360 and SUSTechPOINTS samples in ../shared/data read
with their reference extrinsics (checked against the numbers ../shared/data/README.md prints).
Skipped when the folder is absent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import icpnp.dataset.readers.kitti360 as k360
from icpnp.dataset import ReadOptions, load_dataset
from icpnp.dataset.readers.kitti import read_timestamps
from icpnp.dataset.readers.kitti_odometry import odometry_lidar_poses
from icpnp.dataset.readers.sustech import read_sustech, read_sustech_labels
from icpnp.geometry import transform_points

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
RAW = DATA / "kitti-raw-0926-0009" / "2011_09_26" / "2011_09_26_drive_0009_sync"
ODOMETRY = DATA / "kitti-odometry-04"
KITTI360 = DATA / "kitti360-seq3000"
SUSTECH = DATA / "sustech-3cam"

pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")


def _need(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"{path} absent")


def _close(T: np.ndarray | None, rows: list[list[float]], t_add: tuple = (0.0, 0.0, 0.0)) -> None:
    """T (3x4 part) equals the README's 4-decimal numbers (plus a camera offset)."""
    assert T is not None
    want = np.array(rows)
    want[:, 3] += t_add
    np.testing.assert_allclose(T[:3], want, atol=1.5e-4)


def test_kitti_raw_0926_0009() -> None:
    _need(RAW)
    ds = load_dataset(RAW)
    assert [f.stem for f in ds.frames] == [f"{k:010d}" for k in range(0, 15, 2)]
    assert ds.camera.size == (1242, 375)
    np.testing.assert_allclose(ds.camera.K[0, 0], 721.5377)
    rect0 = [
        [0.0002, -0.9999, -0.0106, -0.0028],
        [0.0104, 0.0106, -0.9999, -0.0751],
        [0.9999, 0.0001, 0.0105, -0.2721],
    ]
    _close(ds.T_cam_lidar_reference, rect0, (0.0598, -0.0004, 0.0027))  # image_02
    assert [len(f.cloud) for f in ds.frames[:3]] == [122_320, 118_963, 114_801]
    for f in ds.frames:
        ring = f.cloud.field("ring")
        assert ring is not None and len(np.unique(ring)) == 64
    stamps = read_timestamps(RAW / "image_02" / "timestamps.txt")
    assert [f.timestamp_ns for f in ds.frames] == [stamps[k] for k in range(0, 15, 2)]
    # the velodyne stamps keep the empty lines of the missing scans 177-180
    velo = read_timestamps(RAW / "velodyne_points" / "timestamps.txt")
    assert len(velo) == 447 and velo[177:181] == [None] * 4 and velo[181] is not None
    grey = load_dataset(RAW, options=ReadOptions(kitti_camera="image_00", max_frames=2))
    assert [f.stem for f in grey.frames] == ["0000000000", "0000000014"]
    _close(grey.T_cam_lidar_reference, rect0)


def test_kitti_odometry_04() -> None:
    _need(ODOMETRY)
    ds = load_dataset(ODOMETRY)
    assert [f.stem for f in ds.frames] == [f"{k:06d}" for k in range(16, 23)]
    assert ds.camera.size == (1226, 370)
    tr = [
        [-0.0019, -1.0000, -0.0080, -0.0048],
        [-0.0065, 0.0081, -0.9999, -0.0734],
        [1.0000, -0.0018, -0.0065, -0.3340],
    ]
    _close(ds.T_cam_lidar_reference, tr, (0.0610, -0.0014, 0.0062))
    assert ds.frames[1].timestamp_ns is not None and ds.frames[0].timestamp_ns is not None
    assert abs(ds.frames[1].timestamp_ns - ds.frames[0].timestamp_ns - 104e6) < 1e6
    poses = odometry_lidar_poses(ODOMETRY)
    step = poses["000017"][:3, 3] - poses["000016"][:3, 3]
    assert 1.3 < step[0] < 1.45 and abs(step[1]) < 0.05  # 1.37 m forward a frame
    grey = load_dataset(ODOMETRY, options=ReadOptions(kitti_camera="image_00", max_frames=1))
    _close(grey.T_cam_lidar_reference, tr)
    assert grey.frames[0].image is not None and grey.frames[0].image.shape == (370, 1226, 3)


def test_kitti360_seq3000(monkeypatch: pytest.MonkeyPatch) -> None:
    _need(KITTI360)
    read: list[Path] = []
    real = k360.read_scan
    monkeypatch.setattr(k360, "read_scan", lambda p: read.append(p) or real(p))
    ds = load_dataset(KITTI360, options=ReadOptions(max_frames=3))
    assert [f.stem for f in ds.frames] == ["0000000100", "0000001461", "0000002939"]
    assert len(read) == 3  # 3 of 20 scans decoded
    assert ds.camera.size == (1408, 376)
    np.testing.assert_allclose(ds.camera.K[[0, 1, 0], [0, 1, 2]], [552.5543, 552.5543, 682.0495])
    _close(
        ds.T_cam_lidar_reference,
        [
            [0.0436, -0.9990, -0.0045, 0.2632],
            [-0.0912, 0.0005, -0.9958, -0.1031],
            [0.9949, 0.0438, -0.0911, -0.8295],
        ],
    )
    line = read_timestamps(
        KITTI360 / "data_2d_raw" / "2013_05_28_drive_0000_sync" / "image_00" / "timestamps.txt"
    )
    assert len(line) == 11_518
    assert [f.timestamp_ns for f in ds.frames] == [line[100], line[1461], line[2939]]
    assert all(len(np.unique(f.cloud.fields["ring"])) == 64 for f in ds.frames)


def test_sustech_3cam_pcd_fields_and_cameras() -> None:
    _need(SUSTECH)
    ds = read_sustech(SUSTECH)
    assert [f.stem for f in ds.frames] == ["000965", "000970", "000975"]
    assert [len(f.cloud) for f in ds.frames] == [66_781, 66_899, 67_153]
    c = ds.frames[0].cloud
    t, ring, inten = c.fields["timestamp"], c.fields["ring"], c.fields["intensity"]
    assert 1820.29 < t.min() < t.max() < 1820.41 and 0.098 < np.ptp(t) < 0.1
    assert ring.min() == 0 and ring.max() == 39 and len(np.unique(ring)) == 40
    assert np.all(inten == np.round(inten)) and inten.max() <= 255
    # the sweep turns clockwise from the rear (+y): time falls with the azimuth
    az = np.unwrap(np.arctan2(c.points[:, 1], c.points[:, 0]))
    assert np.corrcoef(t, az)[0, 1] < -0.99
    assert ds.camera.size == (2048, 1536)
    cams = {
        cam: read_sustech(SUSTECH, ReadOptions(kitti_camera=cam, max_frames=1))
        for cam in ("left", "right")
    }
    # each camera looks where the README says: front along -y, left +x, right -x (lidar frame)
    axes = {"front": ds, **cams}
    for name, want in (("front", [0, -1, 0]), ("left", [1, 0, 0]), ("right", [-1, 0, 0])):
        T = axes[name].T_cam_lidar_reference
        assert T is not None and T[2, :3] @ np.array(want) > 0.99


def test_sustech_labels_fit_the_sweep_and_project_into_the_front_camera() -> None:
    _need(SUSTECH)
    ds = read_sustech(SUSTECH, ReadOptions(max_frames=1))
    f = ds.frames[0]
    boxes = {b.track_id: b for b in read_sustech_labels(f.sources["label"])}
    assert len(boxes) == 21
    car = boxes["1"]  # Car 1, 12-16 m ahead in the front camera
    inside = car.contains(f.cloud.points, margin_m=0.1)
    assert inside.sum() > 100
    assert ds.T_cam_lidar_reference is not None
    uv, ok = ds.camera.project(transform_points(ds.T_cam_lidar_reference, f.cloud.points[inside]))
    assert ok.mean() > 0.95 and np.all((uv[ok] >= 0) & (uv[ok] < [2048, 1536]))
