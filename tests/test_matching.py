"""MaskField look-ups against brute force, and the paper's eq. (5) affine pre-map."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from icpnp.errors import CalibrationError
from icpnp.matching import MaskField, affine_premap


def _blob_mask(h=120, w=160):
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (70, 60), (40, 22), 20, 0, 360, 1, -1)
    cv2.rectangle(m, (100, 20), (130, 90), 1, -1)
    return m.astype(bool)


def test_closest_pixel_matches_a_kdtree_exactly():
    m = _blob_mask()
    f = MaskField.from_mask(m)
    rng = np.random.default_rng(0)
    uv = np.stack([rng.integers(0, m.shape[1], 2000), rng.integers(0, m.shape[0], 2000)], 1).astype(
        float
    )
    got = f.closest_pixel(uv)
    v, u = np.nonzero(m)
    pts = np.stack([u, v], 1)
    d_ref, _ = cKDTree(pts).query(uv)
    d_got = np.linalg.norm(got - uv, axis=1)
    assert np.allclose(d_got, d_ref, atol=1e-9)  # ties may pick another pixel at the same distance
    assert m[got[:, 1].astype(int), got[:, 0].astype(int)].all()
    inside = m[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    assert np.array_equal(got[inside], uv[inside])  # a pixel inside the mask is its own closest


def test_signed_distance_sign_zero_crossing_and_gradient():
    m = np.zeros((50, 60), bool)
    m[10:40, 20:45] = True  # columns 20..44: the outline is at u = 19.5 and u = 44.5
    f = MaskField.from_mask(m)
    u = np.linspace(10, 55, 451)
    d, g = f.signed_distance(np.stack([u, np.full_like(u, 25.0)], 1))
    assert np.all(d[u < 19.0] > 0) and np.all(d[(u > 21) & (u < 43)] < 0)
    zero_left = u[np.argmin(np.abs(d[u < 30]))]
    zero_right = u[u > 30][np.argmin(np.abs(d[u > 30]))]
    assert abs(zero_left - 19.5) < 0.05 and abs(zero_right - 44.5) < 0.05
    assert np.allclose(d[np.isclose(u, 15.0)], 4.5, atol=1e-6)
    assert g[np.isclose(u, 15.0)][0, 0] < -0.9  # distance grows to the left


def test_points_off_the_image_are_pulled_back_and_cut_borders_are_flagged():
    m = np.zeros((50, 60), bool)
    m[10:40, 0:20] = True  # touches the left border
    f = MaskField.from_mask(m)
    d, g = f.signed_distance(np.array([[80.0, 25.0]]))
    assert d[0] > 50 and g[0, 0] > 0.9
    assert f.is_cut(np.array([[-10.0, 25.0], [0.0, 25.0]])).all()
    assert not f.is_cut(np.array([[19.0, 25.0], [70.0, 25.0]])).any()
    outline = f.outline_uv(step_px=1)
    assert len(outline) and not (outline[:, 0] < 2).any()  # the border is not the object's outline


def test_empty_or_full_masks_are_rejected():
    with pytest.raises(CalibrationError):
        MaskField.from_mask(np.zeros((10, 10), bool))
    with pytest.raises(CalibrationError):
        MaskField.from_mask(np.ones((10, 10), bool))


def test_affine_premap_recovers_a_rotation_and_two_scales():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(500, 2)) * [30.0, 8.0]
    base -= base.mean(0)
    _, vecs = np.linalg.eigh(np.cov(base.T))
    base = base @ vecs[:, ::-1]  # exactly decorrelated: the principal axes are x and y
    th = np.radians(25)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    mask_set = (base * [1.3, 0.7]) @ R.T + [200.0, 120.0]
    proj = base + np.array([50.0, 40.0])
    mapped = affine_premap(proj, mask_set)
    assert np.allclose(mapped, mask_set, atol=1e-6)


def test_affine_premap_does_not_rotate_by_the_axis_of_a_round_set():
    rng = np.random.default_rng(2)
    disc = rng.normal(size=(400, 2)) * 10
    mapped = affine_premap(disc + 5.0, disc + 7.0)
    assert np.allclose(mapped.mean(0), (disc + 7.0).mean(0))
    assert (
        np.corrcoef((mapped - mapped.mean(0)).ravel(), (disc - disc.mean(0)).ravel())[0, 1] > 0.95
    )
