"""Tests of icpnp.camera: projection against OpenCV, undistortion, Jacobians, validity, sizes."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from icpnp.camera import DISTORTION_MODELS, MIN_DEPTH_M, Camera
from icpnp.errors import ConfigError
from icpnp.geometry import random_T, transform_points


def _K(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


# Realistic lenses. Every image corner of these is reachable by the lens model.
LENSES: dict[str, Camera] = {
    "pinhole_vga": Camera(640, 480, _K(525.0, 525.0, 319.5, 239.5)),
    "pinhole_skew": Camera(1280, 720, _K(900.0, 905.0, 641.0, 361.0, skew=1.5)),
    "plumb_bob_webcam": Camera(
        1280, 720, _K(700.0, 702.0, 641.2, 358.7), "plumb_bob", (-0.28, 0.07, 3e-4, -2e-4, 0.0)
    ),
    # four coefficients, as many ROS drivers publish them
    "plumb_bob_4": Camera(
        1920, 1200, _K(1400.0, 1398.0, 955.0, 604.0), "plumb_bob", (-0.1, 0.02, 1e-3, 5e-4)
    ),
    # strong barrel (action camera): the corners sit at 96 % of the fold of the polynomial
    "plumb_bob_strong_barrel": Camera(
        1920,
        1080,
        _K(1000.0, 1000.0, 960.5, 539.5),
        "plumb_bob",
        (-0.35, 0.12, 1e-3, -8e-4, -0.015),
    ),
    "rational_azure": Camera(
        2048,
        1536,
        _K(975.0, 975.0, 1022.0, 777.0),
        "rational_polynomial",
        (0.47, -2.5, 3e-4, -1e-4, 1.4, 0.35, -2.35, 1.35),
    ),
    # wide rational lens: corners at ~85 degrees off axis
    "rational_wide": Camera(
        1280,
        800,
        _K(420.0, 421.0, 640.0, 400.0),
        "rational_polynomial",
        (2.5, 0.8, 1e-4, -2e-4, 0.02, 2.9, 1.6, 0.15),
    ),
    "fisheye": Camera(
        1280, 1024, _K(600.0, 602.0, 640.0, 512.0), "equidistant", (0.02, -0.01, 0.003, -5e-4)
    ),
    "fisheye_skew": Camera(
        1280,
        1024,
        _K(560.0, 562.0, 641.0, 511.0, skew=2.5),
        "equidistant",
        (0.02, -0.01, 0.003, -5e-4),
    ),
}

# Lenses whose image corners lie beyond what the model reaches (black corners / folded polynomial).
# "fisheye_t265" is a circular fisheye (RealSense T265-like); the others fold back at finite angles.
FOLDING: dict[str, Camera] = {
    "fisheye_t265": Camera(
        848, 800, _K(286.0, 286.5, 421.0, 400.0), "equidistant", (-0.0035, 0.0378, -0.0366, 0.006)
    ),
    "plumb_bob_black_corners": Camera(
        1920,
        1080,
        _K(1000.0, 1000.0, 960.5, 539.5),
        "plumb_bob",
        (-0.38, 0.16, 1e-3, -8e-4, -0.03),
    ),
    # nearly distortion-free telephoto lens: the cubic folds only ~87 degrees off axis
    "plumb_bob_telephoto": Camera(
        1280, 720, _K(2500.0, 2500.0, 640.0, 360.0), "plumb_bob", (-0.0008, 0.0, 0.0, 0.0, 0.0)
    ),
    # rational model whose denominator vanishes at r = 1.91 (62 degrees)
    "rational_pole": Camera(
        1280,
        720,
        _K(600.0, 600.0, 640.0, 360.0),
        "rational_polynomial",
        (0.05, 0.0, 0.0, 0.0, 0.0, -0.2, -0.02, 0.0),
    ),
    # fisheye with a negative k4: theta_d turns back at ~63 degrees
    "fisheye_fold": Camera(
        1280, 720, _K(400.0, 400.0, 640.0, 360.0), "equidistant", (0.0, 0.0, 0.0, -0.05)
    ),
}

ALL = {**LENSES, **FOLDING}
BLACK_CORNERS = ("fisheye_t265", "plumb_bob_black_corners", "fisheye_fold")
FOLDS_AT_FINITE_ANGLE = [name for name in FOLDING if name != "fisheye_t265"]


def _corners(cam: Camera) -> np.ndarray:
    w, h = cam.width - 0.5, cam.height - 0.5
    return np.array([[-0.5, -0.5], [w, -0.5], [-0.5, h], [w, h]])


def _border(cam: Camera, n: int = 40) -> np.ndarray:
    """Pixels on the image border (the corners included)."""
    u = np.linspace(-0.5, cam.width - 0.5, n)
    v = np.linspace(-0.5, cam.height - 0.5, n)
    return np.concatenate(
        [
            np.stack([u, np.full(n, -0.5)], 1),
            np.stack([u, np.full(n, cam.height - 0.5)], 1),
            np.stack([np.full(n, -0.5), v], 1),
            np.stack([np.full(n, cam.width - 0.5), v], 1),
        ]
    )


def _view_limit_rad(cam: Camera) -> float:
    """Half field of view to sample (a bit beyond the image, inside the valid range)."""
    lim = min(cam.max_view_angle_rad * 1.02, 0.999 * np.arctan(cam.max_valid_radius))
    return min(lim, np.radians(88.0))


def _points_in_view(cam: Camera, n: int, rng: np.random.Generator) -> np.ndarray:
    """Random points (n, 3) spread uniformly over the camera's viewing cone, 0.3-60 m away."""
    cos_th = rng.uniform(np.cos(_view_limit_rad(cam)), 1.0, n)
    sin_th = np.sqrt(1.0 - cos_th**2)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    dirs = np.stack([sin_th * np.cos(phi), sin_th * np.sin(phi), cos_th], 1)
    return dirs * rng.uniform(0.3, 60.0, (n, 1))


def _normalised_in_view(cam: Camera, n: int, rng: np.random.Generator) -> np.ndarray:
    p = _points_in_view(cam, n, rng)
    return p[:, :2] / p[:, 2:]


def _pixels(cam: Camera, xy: np.ndarray) -> np.ndarray:
    """Pixels of undistorted normalised coordinates, without any validity logic."""
    xyd = cam.distort_normalized(xy)
    return xyd @ cam.K[:2, :2].T + cam.K[:2, 2]


def _opencv_project(cam: Camera, points: np.ndarray) -> np.ndarray:
    zero = np.zeros(3)
    if cam.distortion_model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(
            points.reshape(-1, 1, 3), zero, zero, cam.K, cam.D_opencv(), alpha=cam.K[0, 1] / cam.fx
        )
    else:
        assert cam.K[0, 1] == 0.0, "cv2.projectPoints ignores the skew"
        uv, _ = cv2.projectPoints(points, zero, zero, cam.K, cam.D_opencv())
    return uv.reshape(-1, 2)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


def _opencv_cases() -> list[str]:
    return [
        name
        for name, cam in ALL.items()
        if cam.distortion_model == "equidistant" or cam.K[0, 1] == 0.0
    ]


# ---------------------------------------------------------------------------------------- OpenCV
@pytest.mark.parametrize("name", _opencv_cases())
def test_project_matches_opencv(name: str, rng: np.random.Generator) -> None:
    cam = ALL[name]
    points = _points_in_view(cam, 3000, rng)
    uv, valid = cam.project(points)
    assert valid.all()
    # the sample covers the image, corners included, and spills a little past its border
    inside = cam.in_image(uv)
    assert inside.mean() > 0.3
    assert name not in LENSES or inside.mean() < 1.0
    np.testing.assert_allclose(uv, _opencv_project(cam, points), rtol=0, atol=1e-6)


def test_every_model_is_compared_with_opencv() -> None:
    models = {ALL[name].distortion_model for name in _opencv_cases()}
    assert models == set(DISTORTION_MODELS)
    assert any(ALL[n].distortion_model == "equidistant" and ALL[n].K[0, 1] != 0 for n in ALL)
    assert any(len(ALL[n].D) == 8 for n in _opencv_cases())


@pytest.mark.parametrize("name", ["plumb_bob_webcam", "rational_azure", "fisheye_skew"])
def test_project_after_rigid_transform_matches_opencv(name: str, rng: np.random.Generator) -> None:
    """project(transform_points(T, p)) is OpenCV's projection with rvec/tvec of T."""
    cam = ALL[name]
    points_cam = _points_in_view(cam, 500, rng)
    T_cam_world = random_T(rng, 180.0, 3.0)
    points_world = transform_points(np.linalg.inv(T_cam_world), points_cam)
    uv, valid = cam.project(transform_points(T_cam_world, points_world))
    assert valid.all()
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    tvec = T_cam_world[:3, 3].copy()
    if cam.distortion_model == "equidistant":
        alpha = cam.K[0, 1] / cam.fx
        ref, _ = cv2.fisheye.projectPoints(
            points_world.reshape(-1, 1, 3), rvec, tvec, cam.K, cam.D_opencv(), alpha=alpha
        )
    else:
        ref, _ = cv2.projectPoints(points_world, rvec, tvec, cam.K, cam.D_opencv())
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------- undistortion
@pytest.mark.parametrize("name", list(ALL))
def test_undistort_inverts_projection(name: str, rng: np.random.Generator) -> None:
    cam = ALL[name]
    xy = _normalised_in_view(cam, 3000, rng)
    uv, valid = cam.project(np.column_stack([xy, np.ones(len(xy))]))
    assert valid.all()
    back = cam.undistort(uv)
    scale = np.maximum(1.0, np.hypot(xy[:, 0], xy[:, 1]))[:, None]
    np.testing.assert_array_less(np.abs(back - xy) / scale, 1e-9)


@pytest.mark.parametrize("name", list(LENSES))
def test_undistort_near_the_image_corners(name: str) -> None:
    """Corners and border pixels undistort, and the result projects back onto the same pixel."""
    cam = LENSES[name]
    uv = np.concatenate([_corners(cam), _border(cam)])
    xy = cam.undistort(uv)
    assert np.isfinite(xy).all()
    np.testing.assert_allclose(_pixels(cam, xy), uv, rtol=0, atol=1e-6)
    # and points just inside the corners' rays survive the round trip in normalised coordinates
    xy_c = cam.undistort(_corners(cam))
    for shrink in (1.0, 1.0 - 1e-6, 0.999, 0.99, 0.9):
        xy_s = xy_c * shrink
        back = cam.undistort(_pixels(cam, xy_s))
        scale = np.maximum(1.0, np.hypot(xy_s[:, 0], xy_s[:, 1]))[:, None]
        np.testing.assert_array_less(np.abs(back - xy_s) / scale, 1e-9)


@pytest.mark.parametrize("name", list(ALL))
def test_unproject_gives_unit_rays_through_the_pixel(name: str, rng: np.random.Generator) -> None:
    cam = ALL[name]
    small = cam.with_size(cam.width // 10, cam.height // 10)
    # every pixel of a 1/10 scaled camera, in full-size pixel coordinates, plus random pixels
    uv = np.concatenate(
        [
            (small.pixel_grid() + 0.5) * 10.0 - 0.5,
            rng.uniform(-0.5, [cam.width - 0.5, cam.height - 0.5], (2000, 2)),
        ]
    )
    rays = cam.unproject(uv)
    ok = np.isfinite(rays).all(axis=1)
    if name not in BLACK_CORNERS:
        assert ok.all()
    else:
        assert 0.3 < ok.mean() < 1.0  # the black corners do not unproject
        assert np.isnan(cam.unproject(_corners(cam))).all()
    np.testing.assert_allclose(np.linalg.norm(rays[ok], axis=1), 1.0, rtol=0, atol=1e-12)
    assert (rays[ok, 2] > 0).all()
    depth = rng.uniform(0.5, 30.0, (ok.sum(), 1))
    uv_back, valid = cam.project(rays[ok] * depth)
    assert valid.all()
    np.testing.assert_allclose(uv_back, uv[ok], rtol=0, atol=1e-6)


def test_undistort_pinhole_is_exact_and_handles_skew() -> None:
    cam = LENSES["pinhole_skew"]
    xy = np.array([[0.0, 0.0], [0.3, -0.2], [-0.5, 0.4]])
    uv, _ = cam.project(np.column_stack([xy, np.ones(3)]))
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy])
    np.testing.assert_allclose(uv[1, 0], cam.fx * 0.3 + 1.5 * -0.2 + cam.cx)
    np.testing.assert_allclose(cam.undistort(uv), xy, rtol=0, atol=1e-14)


def test_undistort_nan_pixels_give_nan_without_warnings() -> None:
    cam = LENSES["plumb_bob_strong_barrel"]
    uv = np.array([[np.nan, 3.0], [100.0, np.inf], [1e12, 1e12], [960.5, 539.5]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        xy = cam.undistort(uv)
    assert np.isnan(xy[:3]).all()
    np.testing.assert_allclose(xy[3], [0.0, 0.0], atol=1e-15)


# ------------------------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("name", list(ALL))
def test_jacobian_matches_central_differences(name: str, rng: np.random.Generator) -> None:
    cam = ALL[name]
    p = _points_in_view(cam, 300, rng)
    uv, valid, J = cam.project_with_jacobian(p)
    uv0, valid0 = cam.project(p)
    np.testing.assert_array_equal(uv, uv0)
    np.testing.assert_array_equal(valid, valid0)
    assert J.shape == (len(p), 2, 3)
    J_fd = np.empty_like(J)
    h = 1e-6 * np.linalg.norm(p, axis=1)
    for k in range(3):
        step = np.zeros_like(p)
        step[:, k] = h
        J_fd[:, :, k] = (cam.project(p + step)[0] - cam.project(p - step)[0]) / (2 * h[:, None])
    scale = np.abs(J).max(axis=(1, 2))[:, None, None]
    np.testing.assert_array_less(np.abs(J - J_fd) / scale, 1e-6)


def test_jacobian_is_zero_for_points_that_do_not_project() -> None:
    cam = LENSES["plumb_bob_webcam"]
    p = np.array([[0.0, 0.0, -1.0], [0.1, 0.1, 0.0], [np.nan, 0.0, 1.0], [0.2, 0.1, 2.0]])
    uv, valid, J = cam.project_with_jacobian(p)
    np.testing.assert_array_equal(valid, [False, False, False, True])
    assert np.isnan(uv[:3]).all()
    assert (J[:3] == 0.0).all()
    assert np.isfinite(J[3]).all() and np.abs(J[3]).max() > 0


# ------------------------------------------------------------------------------------- validity
@pytest.mark.parametrize("name", list(ALL))
def test_points_behind_at_or_near_z0_and_nan_are_not_valid(name: str) -> None:
    cam = ALL[name]
    p = np.array(
        [
            [0.0, 0.0, -1.0],  # behind
            [0.5, -0.2, -10.0],  # behind, off axis
            [1.0, 1.0, 0.0],  # in the principal plane
            [0.0, 0.0, 0.0],  # at the camera centre
            [0.01, 0.0, MIN_DEPTH_M / 2],  # closer than MIN_DEPTH_M
            [np.nan, 0.0, 1.0],
            [0.0, np.nan, 1.0],
            [0.0, 0.0, np.nan],
            [np.inf, 0.0, 1.0],
            [0.0, 0.0, np.inf],
            [0.0, 0.0, 1.0],  # the only valid one
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        uv, valid = cam.project(p)
        _, valid_j, _ = cam.project_with_jacobian(p)
    assert valid.tolist() == [False] * 10 + [True]
    assert np.isnan(uv[:10]).all()
    np.testing.assert_allclose(uv[10], [cam.cx, cam.cy])
    np.testing.assert_array_equal(valid_j, valid)
    assert not cam.in_image(uv[:10]).any()


@pytest.mark.parametrize("name", FOLDS_AT_FINITE_ANGLE)
def test_far_off_axis_points_that_fold_back_into_the_image_are_rejected(name: str) -> None:
    cam = FOLDING[name]
    r_max = cam.max_valid_radius
    assert np.isfinite(r_max)
    # radii beyond the fold, in many directions; the plain polynomial maps some into the image
    r = r_max * np.geomspace(1.0 + 1e-6, 1e3, 3000)
    phi = np.linspace(0.0, 2 * np.pi, 7, endpoint=False)
    xy = (r[:, None, None] * np.stack([np.cos(phi), np.sin(phi)], -1)[None]).reshape(-1, 2)
    naive = _pixels(cam, xy)
    folds_in = cam.in_image(naive)
    assert folds_in.sum() > 10, "the test lens must fold back into the image"
    uv, valid = cam.project(np.column_stack([xy, np.ones(len(xy))]) * 5.0)
    assert not valid.any()
    assert np.isnan(uv).all()
    assert not cam.in_image(uv).any()
    # just inside the fold the points are valid and project where the polynomial says
    xy_in = xy[:7] / (1.0 + 1e-6) * (1.0 - 1e-6)
    uv_in, valid_in = cam.project(np.column_stack([xy_in, np.ones(7)]))
    assert valid_in.all()
    np.testing.assert_allclose(uv_in, _pixels(cam, xy_in), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", list(ALL))
def test_no_wrong_pixel_inside_the_image(name: str, rng: np.random.Generator) -> None:
    """Points from every direction: whatever projects into the image undistorts back to itself."""
    cam = ALL[name]
    d = rng.normal(size=(20000, 3))
    d[:, 2] = np.abs(d[:, 2]) * rng.choice([1e-3, 0.1, 1.0], 20000)  # many far off axis
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 50.0, (20000, 1))
    uv, valid = cam.project(p)
    assert np.isnan(uv[~valid]).all()
    shown = valid & cam.in_image(uv)
    assert shown.sum() > 100
    xy = p[shown, :2] / p[shown, 2:]
    back = cam.undistort(uv[shown])
    scale = np.maximum(1.0, np.hypot(xy[:, 0], xy[:, 1]))[:, None]
    np.testing.assert_array_less(np.abs(back - xy) / scale, 1e-8)


@pytest.mark.parametrize("name", list(ALL))
def test_max_valid_radius_is_inside_the_monotonic_range(name: str) -> None:
    cam = ALL[name]
    r_max = cam.max_valid_radius
    top = r_max if np.isfinite(r_max) else 1e6
    r = np.geomspace(1e-6, top, 40001)
    for phi in np.linspace(0.0, 2 * np.pi, 8, endpoint=False):
        # along every direction, tangential terms included, the distorted radius grows
        rd = np.linalg.norm(cam.distort_normalized(r[:, None] * [np.cos(phi), np.sin(phi)]), axis=1)
        assert (np.diff(rd) > 0.0).all()


@pytest.mark.parametrize("name", FOLDS_AT_FINITE_ANGLE)
def test_max_valid_radius_is_the_fold(name: str) -> None:
    """Without tangential terms the radius is exactly where the radial map turns (or explodes)."""
    cam = ALL[name]
    D = np.array(cam.D)
    if cam.distortion_model != "equidistant":
        D[2:4] = 0.0
    radial = Camera(cam.width, cam.height, cam.K, cam.distortion_model, tuple(D))
    r_max = radial.max_valid_radius
    assert np.isfinite(r_max)
    assert r_max >= cam.max_valid_radius
    rd = radial.distort_normalized([[r_max * (1 - 1e-4), 0], [r_max * (1 - 1e-7), 0]])[:, 0]
    after = radial.distort_normalized([[r_max * (1 + 1e-4), 0.0]])[0, 0]
    assert rd[0] < rd[1]
    assert after < rd[1]  # past the fold the radius shrinks (or the pole flips it)
    # and the exact root is where a dense scan of the old kind finds the turn
    r = np.linspace(0.0, 2 * r_max, 400001)
    rd_scan = radial.distort_normalized(np.column_stack([r, np.zeros_like(r)]))[:, 0]
    turn = r[np.nonzero(np.diff(rd_scan) <= 0)[0][0]]
    assert turn == pytest.approx(r_max, rel=1e-4)


def test_tangential_terms_shrink_the_valid_radius_of_a_wide_rational_lens() -> None:
    """rational_wide never folds radially, but its tangential terms would bring 89.7 degree rays
    back into the image; the valid radius stops short of that and well beyond the corners."""
    cam = LENSES["rational_wide"]
    radial = Camera(
        cam.width, cam.height, cam.K, cam.distortion_model, (2.5, 0.8, 0, 0, *cam.D[4:])
    )
    assert radial.max_valid_radius == np.inf
    r_corner = np.hypot(*cam.undistort(_corners(cam)).T).max()
    assert 3 * r_corner < cam.max_valid_radius < 195.0


@pytest.mark.parametrize("name", list(LENSES))
def test_realistic_lenses_are_monotonic_over_their_image(name: str) -> None:
    cam = LENSES[name]
    r_corner = np.hypot(*cam.undistort(_corners(cam)).T).max()
    assert r_corner < cam.max_valid_radius


# ------------------------------------------------------------------------ image bounds and sizes
def test_in_image_pixel_centre_conventions() -> None:
    cam = Camera(4, 3, _K(10.0, 10.0, 1.5, 1.0))
    eps = 1e-9
    uv = np.array(
        [
            [0.0, 0.0],  # first pixel centre
            [3.0, 2.0],  # last pixel centre
            [-0.5, -0.5],  # top-left corner of the image: inside
            [3.5 - eps, 2.5 - eps],  # just inside the bottom-right corner
            [3.5, 1.0],  # right edge: outside
            [1.0, 2.5],  # bottom edge: outside
            [-0.5 - eps, 1.0],
            [1.0, -0.5 - eps],
            [np.nan, 1.0],
            [1.0, np.inf],
        ]
    )
    expected = [True] * 4 + [False] * 6
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cam.in_image(uv).tolist() == expected
    # a margin shrinks every side
    assert cam.in_image([[0.5, 0.5], [0.49, 1.0], [2.5, 1.0], [2.51, 1.0]], 1.0).tolist() == [
        True,
        False,
        False,
        False,
    ]
    assert cam.in_image(np.empty((0, 2))).shape == (0,)
    # the image centre in pixel coordinates is ((W - 1) / 2, (H - 1) / 2)
    grid = cam.pixel_grid()
    assert grid.shape == (12, 2)
    np.testing.assert_array_equal(grid[:5], [[0, 0], [1, 0], [2, 0], [3, 0], [0, 1]])
    assert cam.in_image(grid).all()
    np.testing.assert_allclose(grid.mean(axis=0), [1.5, 1.0])


@pytest.mark.parametrize("scale", [(0.5, 0.5), (0.25, 0.25), (2.0, 2.0), (0.5, 0.25)])
@pytest.mark.parametrize("name", list(ALL))
def test_with_size_keeps_pixel_centres(
    name: str, scale: tuple[float, float], rng: np.random.Generator
) -> None:
    cam = ALL[name]
    sx, sy = scale
    w, h = round(cam.width * sx), round(cam.height * sy)
    sx, sy = w / cam.width, h / cam.height
    small = cam.with_size(w, h)
    assert small.size == (w, h)
    assert small.distortion_model == cam.distortion_model and small.D == cam.D
    assert small.name == cam.name
    p = _points_in_view(cam, 500, rng)
    uv, valid = cam.project(p)
    uv_s, valid_s = small.project(p)
    np.testing.assert_array_equal(valid_s, valid)
    expected = np.column_stack([(uv[:, 0] + 0.5) * sx - 0.5, (uv[:, 1] + 0.5) * sy - 0.5])
    np.testing.assert_allclose(uv_s, expected, rtol=0, atol=1e-9)
    # the image border maps onto the image border: same in/out decisions (away from the edge)
    np.testing.assert_array_equal(small.in_image(uv_s), cam.in_image(uv))
    back = cam.with_size(w, h).with_size(cam.width, cam.height)
    assert back.is_close(cam)


def test_with_size_intrinsics_for_a_pinhole_camera() -> None:
    cam = Camera(640, 480, _K(500.0, 510.0, 319.5, 239.5, skew=2.0))
    half = cam.with_size(320, 240)
    np.testing.assert_allclose(half.K, [[250.0, 1.0, 159.5], [0.0, 255.0, 119.5], [0, 0, 1]])
    # the centre of pixel (0, 0) at half size is the corner shared by full-size pixels 0 and 1
    p = np.column_stack([half.undistort([[0.0, 0.0]]), [1.0]])
    np.testing.assert_allclose(cam.project(p)[0], [[0.5, 0.5]], atol=1e-12)


# ------------------------------------------------------------------------------ view angle, misc
def test_max_view_angle_of_a_pinhole_camera() -> None:
    cam = LENSES["pinhole_vga"]
    # the farthest border point is a corner: (320, 240) px from the principal point
    expected = np.arctan(np.hypot(320.0, 240.0) / 525.0)
    assert cam.max_view_angle_rad == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("name", list(LENSES))
def test_max_view_angle_is_the_widest_corner_ray(name: str) -> None:
    cam = LENSES[name]
    rays = cam.unproject(_corners(cam))
    widest = np.arccos(rays[:, 2].min())
    assert cam.max_view_angle_rad >= widest - 1e-12
    assert cam.max_view_angle_rad < widest + np.radians(0.5)


def test_max_view_angle_with_corners_beyond_the_fold() -> None:
    """Black corners: the widest ray that reaches the image is the one at the fold."""
    cam = FOLDING["plumb_bob_black_corners"]
    assert np.isnan(cam.unproject(_corners(cam))).all()
    assert cam.max_view_angle_rad == pytest.approx(np.arctan(cam.max_valid_radius))
    # and it is wider than every border ray that does unproject
    rays = cam.unproject(_border(cam, 200))
    ok = np.isfinite(rays).all(axis=1)
    assert cam.max_view_angle_rad > np.arccos(rays[ok, 2].min())
    # a point slightly inside that angle projects into the image
    th = cam.max_view_angle_rad * 0.999
    uv, valid = cam.project([[np.sin(th), 0.0, np.cos(th)]])
    assert valid[0] and cam.in_image(uv)[0]
    # the circular fisheye sees (almost) a half space
    assert FOLDING["fisheye_t265"].max_view_angle_rad > np.radians(85.0)


def test_aliases_padding_and_accessors() -> None:
    cam = Camera(640.0, 480, _K(500.0, 501.0, 320.0, 240.0), "radtan", [-0.1, 0.01, 0.0, 0.0])
    assert cam.distortion_model == "plumb_bob"
    assert cam.D == (-0.1, 0.01, 0.0, 0.0, 0.0)
    assert isinstance(cam.width, int) and cam.size == (640, 480)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (500.0, 501.0, 320.0, 240.0)
    np.testing.assert_array_equal(cam.D_opencv(), cam.D)
    fisheye = Camera(64, 48, np.eye(3).ravel(), "fisheye")  # K as ROS's flat list of 9
    assert fisheye.distortion_model == "equidistant" and fisheye.D == (0.0, 0.0, 0.0, 0.0)
    assert Camera(64, 48, _K(50.0, 50.0, 32, 24), "").distortion_model == "none"
    assert Camera(64, 48, _K(50.0, 50.0, 32, 24), "pinhole").distortion_model == "none"
    # trailing zeros (e.g. OpenCV's 14-coefficient vector of a plain lens) are accepted
    rat = Camera(64, 48, _K(50.0, 50.0, 32, 24), "rational_polynomial", [0.1] + [0.0] * 13)
    assert len(rat.D) == 8
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0  # K is read-only
    assert "plumb_bob" in repr(cam) and "640x480" in repr(cam)


def test_is_close() -> None:
    cam = LENSES["plumb_bob_webcam"]
    same = Camera(cam.width, cam.height, cam.K.copy(), cam.distortion_model, cam.D, name="other")
    assert cam.is_close(same)
    assert not cam.is_close(cam.with_size(640, 360))
    assert not cam.is_close(
        Camera(cam.width, cam.height, cam.K, "plumb_bob", (-0.2, 0.07, 3e-4, -2e-4))
    )
    assert not cam.is_close(Camera(cam.width, cam.height, cam.K))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"distortion_model": "kannala_brandt"}, "distortion_model"),
        ({"distortion_model": "PLUMB_BOB"}, "distortion_model"),
        ({"K": _K(-500.0, 500.0, 320.0, 240.0)}, "K"),
        ({"K": _K(500.0, 0.0, 320.0, 240.0)}, "K"),
        ({"K": np.diag([500.0, 500.0, 2.0])}, "K"),
        ({"K": _K(500.0, np.nan, 320.0, 240.0)}, "K"),
        ({"K": _K(500.0, 500.0, np.inf, 240.0)}, "K"),
        ({"K": np.array([[500.0, 0, 320], [0, 500, 240], [1e-3, 0, 1]])}, "K"),
        ({"K": np.array([[500.0, 0, 320], [3.0, 500, 240], [0, 0, 1]])}, "K"),
        ({"K": np.eye(2)}, "K"),
        ({"K": [500.0, 500.0, 320.0, 240.0]}, "K"),
        ({"K": "not a matrix"}, "K"),
        ({"distortion_model": "none", "D": (0.1,)}, "coefficients"),
        ({"distortion_model": "plumb_bob", "D": (0.1,) * 6}, "coefficients"),
        ({"distortion_model": "rational_polynomial", "D": (0.1,) * 9}, "coefficients"),
        ({"distortion_model": "equidistant", "D": (0.1,) * 5}, "coefficients"),
        ({"distortion_model": "plumb_bob", "D": (0.1, np.nan)}, "finite"),
        ({"distortion_model": "equidistant", "D": (0.1, 0.0, np.inf, 0.0)}, "finite"),
        ({"distortion_model": "plumb_bob", "D": (0.1, 0, 0, 0, 0, np.nan)}, "finite"),
        ({"distortion_model": "plumb_bob", "D": ("a", 0.0)}, "coefficients"),
        ({"width": 0}, "size"),
        ({"height": -480}, "size"),
    ],
)
def test_invalid_cameras_raise_config_error(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"width": 640, "height": 480, "K": _K(500.0, 500.0, 320.0, 240.0)}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        Camera(**args)  # type: ignore[arg-type]
