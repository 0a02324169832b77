"""Tests of icpnp.metrics: the paper's Table 2 metrics against a known truth."""

from __future__ import annotations

import numpy as np
import pytest

from icpnp.camera import Camera
from icpnp.geometry import (
    invert_T,
    make_T,
    perturb_T_cam_lidar,
    random_T,
    transform_points,
)
from icpnp.metrics import frustum_points, mean_reprojection_error_px, table2_metrics

PINHOLE = Camera(640, 480, np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]))
FISHEYE = Camera(
    1280,
    1024,
    np.array([[600.0, 0.0, 640.0], [0.0, 602.0, 512.0], [0.0, 0.0, 1.0]]),
    "equidistant",
    (0.02, -0.01, 0.003, -5e-4),
)
# camera looking along lidar x (optical x = -lidar y, optical y = -lidar z), slightly offset
T_TRUE = make_T([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], [0.05, -0.1, 0.2])

POSE_KEYS = {"translation_m", "translation_xyz_m", "translation_cam_m", "rotation_deg", "rpy_deg"}


@pytest.mark.parametrize("camera", [None, PINHOLE, FISHEYE])
def test_estimate_equal_to_truth_gives_zeros(camera: Camera | None) -> None:
    m = table2_metrics(T_TRUE.copy(), T_TRUE, camera)
    assert set(m) == POSE_KEYS | ({"mean_pixel_error_px"} if camera else set())
    assert m["translation_m"] == 0.0
    assert m["rotation_deg"] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(m["rpy_deg"], 0.0, atol=1e-12)
    np.testing.assert_allclose(m["translation_xyz_m"], 0.0, atol=1e-15)
    np.testing.assert_allclose(m["translation_cam_m"], 0.0, atol=1e-15)
    if camera is not None:
        assert m["mean_pixel_error_px"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("pitch_deg", [-5.0, 0.5, 3.0, 30.0])
def test_known_pitch_error(pitch_deg: float) -> None:
    T_est = perturb_T_cam_lidar(T_TRUE, [0.0, pitch_deg, 0.0], [0.0, 0.0, 0.0])
    m = table2_metrics(T_est, T_TRUE, PINHOLE)
    np.testing.assert_allclose(m["rpy_deg"], [0.0, pitch_deg, 0.0], atol=1e-9)
    assert m["rotation_deg"] == pytest.approx(abs(pitch_deg), abs=1e-9)
    assert m["translation_m"] == pytest.approx(0.0, abs=1e-12)
    # a pitch about the lidar's y (left) axis is a tilt about the camera's x axis: the image moves
    # vertically by about f * tan(pitch) (exactly so at the principal point)
    assert m["mean_pixel_error_px"] > 0.5 * 500.0 * np.tan(np.radians(abs(pitch_deg)))


def test_known_translation_error_in_lidar_and_camera_axes() -> None:
    t = np.array([0.3, -0.2, 0.1])  # forward, right, up in lidar axes
    m = table2_metrics(perturb_T_cam_lidar(T_TRUE, [0, 0, 0], t), T_TRUE)
    np.testing.assert_allclose(m["translation_xyz_m"], t, atol=1e-15)
    np.testing.assert_allclose(m["translation_cam_m"], [0.2, -0.1, 0.3], atol=1e-15)
    assert m["translation_m"] == pytest.approx(np.linalg.norm(t))
    assert m["rotation_deg"] == 0.0


@pytest.mark.parametrize("dz_m", [0.05, 0.5, -0.3])
def test_translation_along_the_optical_axis(dz_m: float) -> None:
    T_est = T_TRUE.copy()
    T_est[2, 3] += dz_m  # the camera moves along its optical axis: points get farther / nearer
    m = table2_metrics(T_est, T_TRUE, PINHOLE)
    err = m["mean_pixel_error_px"]
    assert np.isfinite(err) and err > 0.0
    # pinhole: a point at depth d, r px from the principal point, moves to r * d / (d + dz)
    pts = frustum_points(PINHOLE)
    uv, _ = PINHOLE.project(pts)
    r_px = np.linalg.norm(uv - [PINHOLE.cx, PINHOLE.cy], axis=1)
    expected = np.mean(r_px * abs(dz_m) / (pts[:, 2] + dz_m))
    assert err == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(m["translation_cam_m"], [0.0, 0.0, dz_m], atol=1e-15)


@pytest.mark.parametrize("camera", [PINHOLE, FISHEYE])
def test_frustum_points_lie_in_front_of_the_camera(camera: Camera) -> None:
    depths = (2.0, 4.0, 8.0, 16.0)
    pts = frustum_points(camera, depths)
    assert pts.shape == (16 * 12 * len(depths), 3)
    assert (pts[:, 2] > 0).all()
    np.testing.assert_allclose(np.unique(np.round(pts[:, 2], 9)), depths)
    uv, valid = camera.project(pts)
    assert valid.all() and camera.in_image(uv).all()
    # the grid spans the image from the first to the last pixel centre
    np.testing.assert_allclose(uv.min(axis=0), [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(uv.max(axis=0), [camera.width - 1, camera.height - 1], atol=1e-6)
    assert frustum_points(camera, (5.0,)).shape == (16 * 12, 3)


def test_frustum_points_skip_pixels_the_lens_does_not_reach() -> None:
    # circular fisheye: the corners of the image are beyond 90 degrees
    t265 = Camera(
        848,
        800,
        np.array([[286.0, 0.0, 421.0], [0.0, 286.5, 400.0], [0.0, 0.0, 1.0]]),
        "equidistant",
        (-0.0035, 0.0378, -0.0366, 0.006),
    )
    pts = frustum_points(t265)
    assert 0 < len(pts) < 16 * 12 * 4
    assert np.isfinite(pts).all() and (pts[:, 2] > 0).all()


def test_points_the_estimate_puts_behind_the_camera_count_as_the_diagonal() -> None:
    pts_lidar = transform_points(invert_T(T_TRUE), frustum_points(PINHOLE, (2.0,)))
    T_est = T_TRUE.copy()
    T_est[2, 3] -= 3.0  # every point ends 1 m behind the camera
    err = mean_reprojection_error_px(PINHOLE, T_est, T_TRUE, pts_lidar)
    assert err == pytest.approx(np.hypot(640, 480))


def test_only_points_in_the_true_image_count() -> None:
    rng = np.random.default_rng(3)
    in_view = frustum_points(PINHOLE, (3.0,))
    behind = in_view * [1.0, 1.0, -1.0]
    outside = in_view + np.array([10.0, 0.0, 0.0])
    T_est = perturb_T_cam_lidar(T_TRUE, [0.2, -0.1, 0.3], [0.01, 0.02, -0.01])
    to_lidar = invert_T(T_TRUE)
    ref = mean_reprojection_error_px(PINHOLE, T_est, T_TRUE, transform_points(to_lidar, in_view))
    mixed = transform_points(to_lidar, rng.permutation(np.concatenate([in_view, behind, outside])))
    assert mean_reprojection_error_px(PINHOLE, T_est, T_TRUE, mixed) == pytest.approx(ref)
    # no point in the true image: no error to report
    none = transform_points(to_lidar, behind)
    assert np.isnan(mean_reprojection_error_px(PINHOLE, T_est, T_TRUE, none))
    assert np.isnan(mean_reprojection_error_px(PINHOLE, T_est, T_TRUE, np.empty((0, 3))))
    # explicit points_lidar reach table2_metrics; plain lists are accepted
    m = table2_metrics(T_est, T_TRUE, PINHOLE, transform_points(to_lidar, in_view).tolist())
    assert m["mean_pixel_error_px"] == pytest.approx(ref)


def test_metrics_are_plain_python_for_yaml() -> None:
    rng = np.random.default_rng(11)
    m = table2_metrics(random_T(rng, 10.0, 0.2) @ T_TRUE, T_TRUE, FISHEYE)
    assert all(isinstance(m[k], float) for k in ("translation_m", "rotation_deg"))
    assert all(isinstance(v, float) for k in ("rpy_deg", "translation_xyz_m") for v in m[k])
    assert isinstance(m["mean_pixel_error_px"], float) and m["mean_pixel_error_px"] > 0
