"""Scan lines recovered without a ring field, on a simulated HDL-64E with known laser ids."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from hdl64e import ELEVATIONS_DEG, HEIGHTS_M, hdl64e_scan, street
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.readers.scanlines import with_scan_lines
from icpnp.rings import gaps_to_neighbours, line_spread, nearest_line, recover_scan_lines
from icpnp.silhouette import ScanGeometry, object_beams


@functools.lru_cache(maxsize=4)
def _scan(order: str) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    return hdl64e_scan(street(rng), rng, order)


def _check_lines(points: np.ndarray, truth: np.ndarray, method: str, min_correct: float) -> None:
    lines = recover_scan_lines(points)
    assert lines is not None and lines.method == method
    assert lines.n_lines == 64
    assert np.all(np.diff(lines.elevation_rad) > 0)
    np.testing.assert_allclose(np.degrees(lines.elevation_rad), ELEVATIONS_DEG, atol=0.05)
    assert lines.assigned_fraction() > 0.99
    assigned = lines.ring >= 0
    assert (lines.ring[assigned] == truth[assigned]).mean() >= min_correct
    spread = line_spread(points, lines.ring, lines.elevation_rad, lines.height_m)
    assert np.all(spread < 0.1 * gaps_to_neighbours(lines.elevation_rad))


def test_laser_by_laser_order_gives_every_point_its_laser() -> None:
    points, truth = _scan("kitti")
    assert len(points) > 100_000
    _check_lines(points, truth, "order", 1.0)
    lines = recover_scan_lines(points)
    assert lines is not None and lines.seam_rad is not None and abs(lines.seam_rad) < 0.01
    # the two laser blocks' origin heights are found (lines whose points span ranges)
    np.testing.assert_allclose(lines.height_m, HEIGHTS_M, atol=0.01)


@pytest.mark.parametrize("order", ["shuffled", "columns"])
def test_elevation_clustering_of_unordered_scans(order: str) -> None:
    points, truth = _scan(order)
    _check_lines(points, truth, "elevation", 0.995)


def test_a_cloud_cropped_to_a_camera_view_keeps_its_lines() -> None:
    points, truth = _scan("kitti")
    az = np.arctan2(points[:, 1], points[:, 0])
    crop = (np.abs(az) < np.radians(40.0)) & (points[:, 0] > 0)
    p, t = points[crop], truth[crop]
    lines = recover_scan_lines(p)
    assert lines is not None and lines.method == "order"
    present = np.unique(t)
    assert lines.n_lines == len(present)
    # line k of the crop is the k-th laser present in it
    assert np.array_equal(present[lines.ring], t)


def test_elevations_seen_from_the_origin_do_not_separate_the_lines() -> None:
    """Why a line model with an origin height: from the origin, the lower block's lines overlap."""
    points, truth = _scan("kitti")
    el0 = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
    lo, hi = np.percentile(el0[truth == 20], [1, 99])
    assert hi - lo > 2 * np.radians(ELEVATIONS_DEG[21] - ELEVATIONS_DEG[20])
    lines = recover_scan_lines(points)
    assert lines is not None
    k = nearest_line(points[truth == 20], lines.elevation_rad, lines.height_m)
    assert (k == 20).mean() > 0.999


def test_geometry_and_object_beams_without_a_ring_field() -> None:
    points, truth = _scan("kitti")
    geometry = ScanGeometry.from_cloud(PointCloud(points))
    assert len(geometry.elevations_rad) == 64 and geometry.ring_ids is None
    np.testing.assert_allclose(geometry.heights, HEIGHTS_M, atol=0.01)
    # a parked car's points alone (no ring field) still get their lasers
    near = (np.hypot(points[:, 0], points[:, 1]) < 8.0) & (points[:, 2] > -1.6)
    assert near.sum() > 2000
    beams = object_beams(points[near], None, geometry)
    assert (beams == truth[near]).mean() > 0.99


def test_with_scan_lines_adds_a_ring_field_once() -> None:
    points, truth = _scan("kitti")
    cloud = with_scan_lines(PointCloud(points, {"intensity": np.ones(len(points), np.float32)}))
    ring = cloud.field("ring")
    assert ring is not None and ring.dtype == np.uint16
    assert np.array_equal(ring, truth)
    geometry = ScanGeometry.from_cloud(cloud)
    assert geometry.ring_ids is not None and np.array_equal(geometry.ring_ids, np.arange(64))
    assert np.array_equal(object_beams(points[:500], ring[:500], geometry), truth[:500])
    # an existing ring field is kept as it is
    own = PointCloud(points, {"ring": np.zeros(len(points), np.uint16)})
    assert with_scan_lines(own) is own


def test_no_lines_in_clouds_without_scan_lines() -> None:
    rng = np.random.default_rng(0)
    assert recover_scan_lines(rng.normal(size=(50, 3))) is None
    blob = rng.uniform(-20, 20, size=(20_000, 3))  # a volume of points: no lines, no order
    assert recover_scan_lines(blob) is None
    cloud = PointCloud(blob)
    assert with_scan_lines(cloud) is cloud
