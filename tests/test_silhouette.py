"""Scan-line edges: positions, phase groups, no fake edges with staggered beams."""

from __future__ import annotations

import numpy as np

from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.silhouette import (
    LEFT,
    RIGHT,
    TOP,
    ScanGeometry,
    azimuth_step,
    beam_phase,
    cluster_rings,
    extract_silhouette,
    object_beams,
)

STEP = 2 * np.pi / 1024
ELEV = np.radians(np.linspace(-15, 15, 16))


def _wall_scan(stagger: np.ndarray, az_range=(-0.1, 0.1), top_beam=10, dist=5.0, round_=False):
    """A flat wall facing the lidar (or a cylinder around it), hit by beams 0..top_beam."""
    pts, ring = [], []
    for b in range(top_beam + 1):
        az = np.arange(-512, 512) * STEP + stagger[b] * STEP
        az = az[(az >= az_range[0]) & (az <= az_range[1])]
        r = (np.full_like(az, dist) if round_ else dist / np.cos(az)) / np.cos(ELEV[b])
        pts.append(
            np.stack(
                [
                    r * np.cos(ELEV[b]) * np.cos(az),
                    r * np.cos(ELEV[b]) * np.sin(az),
                    r * np.sin(ELEV[b]),
                ],
                1,
            )
        )
        ring.append(np.full(len(az), b))
    return np.concatenate(pts), np.concatenate(ring)


def _geometry(stagger):
    return ScanGeometry(ELEV.copy(), STEP, (np.asarray(stagger) % 1.0) * STEP)


def test_left_right_edges_are_half_a_column_beyond_the_last_hits():
    stagger = np.zeros(16)
    p, ring = _wall_scan(stagger)
    sil = extract_silhouette(p, ring.astype(np.int64), _geometry(stagger))
    az = np.arctan2(sil.points_lidar[:, 1], sil.points_lidar[:, 0])
    az_anchor = np.arctan2(sil.anchor_lidar[:, 1], sil.anchor_lidar[:, 0])
    left, right = sil.kind == LEFT, sil.kind == RIGHT
    assert left.sum() == right.sum() == 11
    assert np.allclose(az[left] - az_anchor[left], STEP / 2)
    assert np.allclose(az[right] - az_anchor[right], -STEP / 2)
    miss_az = np.arctan2(sil.miss_lidar[:, 1], sil.miss_lidar[:, 0])
    assert np.allclose(miss_az[left] - az_anchor[left], STEP)
    # aligned beams share one sampling phase: one group per side
    assert len(np.unique(sil.group[left])) == 1


def test_top_edges_only_on_the_top_ring_even_with_staggered_beams():
    rng = np.random.default_rng(0)
    stagger = rng.uniform(0, 1, 16)
    p, ring = _wall_scan(stagger, top_beam=10)
    sil = extract_silhouette(p, ring.astype(np.int64), _geometry(stagger))
    top = sil.kind == TOP
    el_anchor = np.arctan2(sil.anchor_lidar[top, 2], np.hypot(*sil.anchor_lidar[top, :2].T))
    assert top.sum() > 20
    assert np.allclose(el_anchor, ELEV[10], atol=1e-9)  # no fake tops inside the wall
    el_mid = np.arctan2(sil.points_lidar[top, 2], np.hypot(*sil.points_lidar[top, :2].T))
    gap = ELEV[11] - ELEV[10]
    assert np.all(el_mid > el_anchor)  # looking up: the top is at the hit's range
    assert np.allclose(el_mid, ELEV[10] + gap / 2)
    # staggered beams: left ends of different rings are separate groups
    assert len(np.unique(sil.group[sil.kind == LEFT])) >= 4


def test_no_top_edge_where_the_object_reaches_the_top_beam():
    stagger = np.zeros(16)
    p, ring = _wall_scan(stagger, top_beam=15)
    sil = extract_silhouette(p, ring.astype(np.int64), _geometry(stagger))
    assert not (sil.kind == TOP).any()


def test_scan_geometry_from_a_cloud_with_and_without_ring_field():
    rng = np.random.default_rng(3)
    stagger = rng.uniform(0, 1, 16)
    p, ring = _wall_scan(stagger, az_range=(-np.pi, np.pi), top_beam=15, round_=True)
    with_ring = ScanGeometry.from_cloud(PointCloud(p, {"ring": ring.astype(np.uint16)}))
    without = ScanGeometry.from_cloud(PointCloud(p))
    for g in (with_ring, without):
        assert np.allclose(g.elevations_rad, ELEV, atol=1e-9)
        assert abs(g.azimuth_step_rad - STEP) < 1e-9
        d = np.angle(np.exp(1j * 2 * np.pi * (g.phase_rad / STEP - stagger)))
        assert np.abs(d).max() < 1e-6
    assert np.array_equal(object_beams(p, None, without), ring)


def test_ring_helpers():
    el = np.concatenate([np.full(5, 0.1), np.full(3, 0.2), np.full(4, -0.3)])
    labels = cluster_rings(el)
    assert len(np.unique(labels)) == 3
    az = np.arange(10) * STEP + 0.3 * STEP
    assert abs(beam_phase(az, STEP) - 0.3 * STEP) < 1e-12
    pts = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1)
    assert abs(azimuth_step(pts, np.zeros(10, np.int64)) - STEP) < 1e-12


def test_a_missing_return_inside_the_object_is_not_a_top_edge():
    """Glass or black paint returns nothing: the point under such a hole is not the outline.
    Only the end of each column (no object point in any beam above) makes a top edge."""
    stagger = np.zeros(16)
    p, ring = _wall_scan(stagger)
    az = np.arctan2(p[:, 1], p[:, 0])
    hole = (ring == 6) & (np.abs(az) < 0.03)  # a window: beam 6 returns nothing there
    sil = extract_silhouette(p[~hole], ring[~hole].astype(np.int64), _geometry(stagger))
    top = sil.kind == TOP
    anchors_el = np.arctan2(sil.anchor_lidar[top, 2], np.hypot(*sil.anchor_lidar[top, :2].T))
    assert np.allclose(anchors_el, ELEV[10])  # every top edge on the real top, none at beam 5
    full = extract_silhouette(p, ring.astype(np.int64), _geometry(stagger))
    assert top.sum() == (full.kind == TOP).sum()
