"""Scan lines of the real HDL-64E scans in ../shared/data (KITTI raw, object, odometry, KITTI-360,
mmdetection3d's cropped KITTI frame), none of which has a ring field. Skipped when absent.

Measured (this code, 38 scans): every whole scan gives 64 lines from the point order, each line's
points within 0.011 gap (1.48 MAD) of its cone, 100% of the points on a line; the lower 32 lines
fire from ~0.12 m above the origin, the upper 32 from ~0.20 m; the tables of raw (2011), object
and KITTI-360 (2013) agree within 0.005 degrees (one sensor).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from icpnp.rings import ScanLines, gaps_to_neighbours, line_spread, recover_scan_lines

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
RAW = DATA / "kitti-raw-0926-0009" / "2011_09_26" / "2011_09_26_drive_0009_sync"
KITTI360 = DATA / "kitti360-seq3000" / "data_3d_raw" / "2013_05_28_drive_0000_sync"
OBJECT = DATA / "kitti-object" / "training"
ODOMETRY = DATA / "kitti-odometry-04" / "sequences" / "04"
CROP = DATA / "mmdet3d-demo" / "kitti" / "000008.bin"

pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")


def _scans(folder: Path) -> list[Path]:
    if not folder.is_dir():
        pytest.skip(f"{folder} absent")
    return sorted(folder.glob("*.bin"))


def _points(path: Path) -> np.ndarray:
    return np.fromfile(path, "<f4").reshape(-1, 4)[:, :3].astype(float)


@functools.lru_cache(maxsize=64)
def _lines(path: Path) -> ScanLines:
    lines = recover_scan_lines(_points(path))
    assert lines is not None, path
    return lines


def _check_hdl64e(path: Path) -> None:
    points, lines = _points(path), _lines(path)
    assert lines.method == "order" and lines.n_lines == 64, path
    e = np.degrees(lines.elevation_rad)
    assert np.all(np.diff(e) > 0.2)  # ascending; the HDL-64E's lines are >= 0.25 deg apart
    assert -25.5 < e[0] < -24.5 and 1.5 < e[-1] < 2.5
    assert lines.assigned_fraction() > 0.99
    spread = line_spread(points, lines.ring, lines.elevation_rad, lines.height_m)
    assert np.all(spread < 0.1 * gaps_to_neighbours(lines.elevation_rad)), path
    # two laser blocks firing from different heights above the origin
    blocks = np.median(lines.height_m[32:]) - np.median(lines.height_m[:32])
    assert 0.05 < blocks < 0.12


WHOLE_SCANS = [RAW / "velodyne_points" / "data", KITTI360 / "velodyne_points" / "data"]
WHOLE_SCANS.append(OBJECT / "velodyne")
WHOLE_IDS = ["raw", "kitti360", "object"]


@pytest.mark.parametrize("folder", WHOLE_SCANS, ids=WHOLE_IDS)
def test_64_lines_of_the_hdl64e_in_every_scan(folder: Path) -> None:
    scans = _scans(folder)
    assert len(scans) >= 3
    for path in scans:
        _check_hdl64e(path)


def test_one_sensor_one_table() -> None:
    """KITTI raw (2011), object and KITTI-360 (2013) scans give one beam table."""
    tables = [
        _lines(p).elevation_rad
        for folder in (RAW / "velodyne_points" / "data", KITTI360 / "velodyne_points" / "data")
        for p in _scans(folder)[:4]
    ] + [_lines(p).elevation_rad for p in _scans(OBJECT / "velodyne")]
    spread = np.degrees(np.ptp(np.array(tables), axis=0))
    assert spread.max() < 0.02


@pytest.mark.parametrize("folder", WHOLE_SCANS, ids=WHOLE_IDS)
def test_an_unordered_scan_gives_the_same_lines(folder: Path) -> None:
    path = _scans(folder)[0]
    points = _points(path)
    perm = np.random.default_rng(0).permutation(len(points))
    shuffled = recover_scan_lines(points[perm])
    assert shuffled is not None and shuffled.method == "elevation" and shuffled.n_lines == 64
    np.testing.assert_allclose(shuffled.elevation_rad, _lines(path).elevation_rad, atol=1e-3)
    assert (shuffled.ring == _lines(path).ring[perm]).mean() > 0.99


def test_the_cropped_mmdet3d_cloud() -> None:
    """17k points cropped to the camera's view: the lines in view, each one of the full table."""
    if not CROP.is_file():
        pytest.skip("mmdet3d sample absent")
    points = _points(CROP)
    lines = recover_scan_lines(points)
    assert lines is not None and lines.method == "order"
    assert lines.n_lines >= 40  # 46: the lowest 18 lasers hit the road below the image
    assert lines.assigned_fraction() > 0.99
    table = _lines(_scans(OBJECT / "velodyne")[0]).elevation_rad
    k = np.argmin(np.abs(lines.elevation_rad[:, None] - table[None, :]), axis=1)
    assert np.array_equal(k, np.arange(k[0], k[0] + lines.n_lines))  # consecutive lasers
    off = np.degrees(np.abs(lines.elevation_rad - table[k]))
    assert np.median(off) < 0.01 and off.max() < 0.3


def test_motion_compensated_odometry_scans_keep_their_lasers() -> None:
    """KITTI odometry's scans were motion compensated: near points moved by up to one line
    spacing in elevation, but the point order still gives every point its laser."""
    for path in _scans(ODOMETRY / "velodyne"):
        lines = _lines(path)
        assert lines.method == "order" and lines.n_lines == 64
        assert np.all(np.diff(lines.elevation_rad) > 0)
        # the upper lines (far, little moved) are as in raw scans
        raw = _lines(_scans(RAW / "velodyne_points" / "data")[0]).elevation_rad
        assert np.degrees(np.abs(lines.elevation_rad[48:] - raw[48:])).max() < 0.1


def test_points_near_the_lidar_get_their_laser_without_a_ring_field() -> None:
    """What the silhouette needs on a real scan: points of objects 0-10 m ahead, given alone,
    go to their laser (the one the point order says) by the nearest cone; by the elevation seen
    from the origin they would not (measured: 100% against 2%)."""
    from icpnp.dataset.clouds.pointcloud import PointCloud
    from icpnp.silhouette import ScanGeometry, object_beams

    path = _scans(RAW / "velodyne_points" / "data")[0]
    points = _points(path)
    geometry = ScanGeometry.from_cloud(PointCloud(points))
    near = (np.hypot(points[:, 0], points[:, 1]) < 10) & (points[:, 2] > -1.4) & (points[:, 0] > 0)
    assert near.sum() > 10_000
    beams = object_beams(points[near], None, geometry)
    assert (beams == _lines(path).ring[near]).mean() > 0.99
    el = np.arctan2(points[near, 2], np.hypot(points[near, 0], points[near, 1]))
    naive = np.argmin(np.abs(el[:, None] - geometry.elevations_rad[None, :]), axis=1)
    assert (naive == _lines(path).ring[near]).mean() < 0.5
