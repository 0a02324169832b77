"""Tests of icpnp.geometry: SE(3) round trips, rpy and quaternion conventions, pose errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from icpnp.errors import ConfigError
from icpnp.geometry import (
    PoseError,
    R_from_rpy_deg,
    T_from_quat_xyzw,
    T_from_rotvec,
    invert_T,
    is_rigid,
    left_perturb,
    make_T,
    orthonormalize_T,
    perturb_T_cam_lidar,
    pose_error,
    quat_xyzw_from_T,
    random_T,
    rotation_angle_deg,
    rpy_deg_from_R,
    transform_points,
)

N_RANDOM = 300

# The usual mounting: camera looking along lidar x, optical x = -lidar y, optical y = -lidar z.
R_CAM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_CAM_LIDAR = make_T(R_CAM_LIDAR, [0.05, -0.12, 0.2])


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def _random_transforms(rng: np.random.Generator, n: int = N_RANDOM) -> list[np.ndarray]:
    return [random_T(rng, 180.0, 5.0) for _ in range(n)]


# -------------------------------------------------------------------------- basic SE(3) algebra
def test_random_T_is_rigid_and_bounded(rng: np.random.Generator) -> None:
    for _ in range(N_RANDOM):
        T = random_T(rng, max_angle_deg=30.0, max_translation_m=0.5)
        assert T.shape == (4, 4) and T.dtype == np.float64
        assert is_rigid(T, tol=1e-12)
        assert np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude()) <= 30.0 + 1e-9
        assert np.abs(T[:3, 3]).max() <= 0.5
    # same seed, same transform
    a = random_T(np.random.default_rng(3))
    b = random_T(np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)


def test_invert_round_trips(rng: np.random.Generator) -> None:
    for T in _random_transforms(rng):
        T_inv = invert_T(T)
        np.testing.assert_allclose(T @ T_inv, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(T_inv @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(T_inv, np.linalg.inv(T), atol=1e-12)
        np.testing.assert_allclose(invert_T(T_inv), T, atol=1e-12)
        assert is_rigid(T_inv, tol=1e-12)


def test_compose_cancels_frames(rng: np.random.Generator) -> None:
    points_world = rng.uniform(-20.0, 20.0, (50, 3))
    for _ in range(N_RANDOM // 3):
        T_cam_lidar, T_lidar_world = random_T(rng, 180.0, 2.0), random_T(rng, 180.0, 30.0)
        T_cam_world = T_cam_lidar @ T_lidar_world
        via_lidar = transform_points(T_cam_lidar, transform_points(T_lidar_world, points_world))
        np.testing.assert_allclose(
            transform_points(T_cam_world, points_world), via_lidar, atol=1e-10
        )
        # inverse of a composition is the reversed composition of inverses
        np.testing.assert_allclose(
            invert_T(T_cam_world), invert_T(T_lidar_world) @ invert_T(T_cam_lidar), atol=1e-10
        )


def test_transform_points_matches_homogeneous_product(rng: np.random.Generator) -> None:
    for T in _random_transforms(rng, 50):
        p = rng.uniform(-10.0, 10.0, (20, 3))
        ph = np.column_stack([p, np.ones(20)])
        np.testing.assert_allclose(transform_points(T, p), (T @ ph.T).T[:, :3], atol=1e-12)
        back = transform_points(invert_T(T), transform_points(T, p))
        np.testing.assert_allclose(back, p, atol=1e-12)
    # a single point, lists and an empty array are accepted
    np.testing.assert_allclose(transform_points(T_CAM_LIDAR, [1.0, 0.0, 0.0]), [[0.05, -0.12, 1.2]])
    assert transform_points(np.eye(4), np.empty((0, 3))).shape == (0, 3)


def test_transform_points_follows_the_frame_conventions() -> None:
    """Lidar x forward is the camera's z (depth); lidar y left is camera -x; lidar z up is -y."""
    T = make_T(R_CAM_LIDAR, np.zeros(3))
    lidar = np.array([[5.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(transform_points(T, lidar), [[0, 0, 5], [-1, 0, 0], [0, -1, 0]])


def test_make_T_accepts_matrices_and_rotations(rng: np.random.Generator) -> None:
    rot = Rotation.from_rotvec(rng.normal(size=3))
    t = rng.normal(size=3)
    A, B = make_T(rot, t), make_T(rot.as_matrix(), list(t))
    np.testing.assert_array_equal(A, B)
    np.testing.assert_array_equal(A[3], [0, 0, 0, 1])
    np.testing.assert_allclose(T_from_rotvec(rot.as_rotvec(), t), A, atol=1e-12)


# --------------------------------------------------------------------------------- quaternions
def test_quaternion_round_trips(rng: np.random.Generator) -> None:
    for T in _random_transforms(rng):
        q = quat_xyzw_from_T(T)
        assert q.shape == (4,) and q[3] >= 0.0
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(T_from_quat_xyzw(q, T[:3, 3]), T, atol=1e-12)
        # -q is the same rotation; an unnormalised quaternion is normalised
        np.testing.assert_allclose(T_from_quat_xyzw(-3.0 * q, T[:3, 3]), T, atol=1e-12)


def test_quaternion_order_is_xyzw() -> None:
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    T = T_from_quat_xyzw([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_array_equal(T[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(quat_xyzw_from_T(np.eye(4)), [0, 0, 0, 1])


@pytest.mark.parametrize(
    "quat", [[0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0], [0.0, np.inf, 0.0, 1.0]]
)
def test_invalid_quaternions_raise(quat: list[float]) -> None:
    with pytest.raises(ConfigError, match="quaternion"):
        T_from_quat_xyzw(quat, [0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------ roll pitch yaw
def test_rpy_round_trips(rng: np.random.Generator) -> None:
    for _ in range(N_RANDOM):
        rpy = rng.uniform([-180.0, -89.0, -180.0], [180.0, 89.0, 180.0])
        R = R_from_rpy_deg(rpy)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rpy_deg_from_R(R), rpy, atol=1e-9)
    for T in _random_transforms(rng):
        np.testing.assert_allclose(R_from_rpy_deg(rpy_deg_from_R(T[:3, :3])), T[:3, :3], atol=1e-9)


def test_rpy_is_extrinsic_xyz_with_body_axes() -> None:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll); positive yaw turns x (forward) towards y (left)."""

    def Rx(a: float) -> np.ndarray:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    def Ry(a: float) -> np.ndarray:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])

    def Rz(a: float) -> np.ndarray:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    roll, pitch, yaw = 10.0, -20.0, 30.0
    np.testing.assert_allclose(
        R_from_rpy_deg([roll, pitch, yaw]), Rz(yaw) @ Ry(pitch) @ Rx(roll), atol=1e-15
    )
    np.testing.assert_allclose(R_from_rpy_deg([0, 0, 90]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # positive pitch about y (left) tips the forward axis down
    np.testing.assert_allclose(R_from_rpy_deg([0, 90, 0]) @ [1, 0, 0], [0, 0, -1], atol=1e-15)


# -------------------------------------------------------------------- rigidity and perturbation
def test_is_rigid_rejects_what_it_should(rng: np.random.Generator) -> None:
    T = random_T(rng)
    assert is_rigid(T)
    reflected = T.copy()
    reflected[:3, 0] *= -1.0
    scaled = T.copy()
    scaled[:3, :3] *= 1.01
    bottom = T.copy()
    bottom[3, 0] = 0.1
    nan = T.copy()
    nan[0, 3] = np.nan
    for bad in (reflected, scaled, bottom, nan, T[:3], np.eye(3)):
        assert not is_rigid(bad)
    nearly = T.copy()
    nearly[:3, :3] += 1e-5
    assert not is_rigid(nearly) and is_rigid(nearly, tol=1e-3)


def test_orthonormalize_T_projects_onto_SE3(rng: np.random.Generator) -> None:
    for T in _random_transforms(rng, 100):
        noisy = T.copy()
        noisy[:3, :3] += rng.normal(scale=1e-4, size=(3, 3))
        fixed = orthonormalize_T(noisy)
        assert is_rigid(fixed, tol=1e-12)
        np.testing.assert_array_equal(fixed[:3, 3], T[:3, 3])
        assert rotation_angle_deg(fixed[:3, :3], T[:3, :3]) < 0.05
        np.testing.assert_allclose(orthonormalize_T(T), T, atol=1e-12)
    # a reflection is turned into the nearest proper rotation, never returned
    assert np.linalg.det(orthonormalize_T(np.diag([1.0, 1.0, -1.0, 1.0]))[:3, :3]) > 0


def test_left_perturb_moves_in_the_camera_frame(rng: np.random.Generator) -> None:
    T = random_T(rng)
    delta = np.array([0.01, -0.02, 0.03, 0.1, 0.2, -0.3])
    expected = make_T(Rotation.from_rotvec(delta[:3]), delta[3:]) @ T
    np.testing.assert_allclose(left_perturb(T, delta), expected, atol=1e-15)
    np.testing.assert_allclose(left_perturb(T, np.zeros(6)), T, atol=1e-15)


def test_pose_error_of_a_perturbation_returns_the_perturbation(rng: np.random.Generator) -> None:
    for _ in range(N_RANDOM):
        T = random_T(rng, 180.0, 2.0)
        rpy = rng.uniform([-60.0, -60.0, -60.0], [60.0, 60.0, 60.0])
        t = rng.uniform(-0.5, 0.5, 3)
        e = pose_error(perturb_T_cam_lidar(T, rpy, t), T)
        np.testing.assert_allclose(e.rpy_deg, rpy, atol=1e-9)
        np.testing.assert_allclose(e.translation_xyz_m, t, atol=1e-12)
        np.testing.assert_allclose(e.translation_cam_m, T[:3, :3] @ t, atol=1e-12)
        assert e.translation_m == pytest.approx(np.linalg.norm(t), abs=1e-12)
        angle = np.degrees(Rotation.from_matrix(R_from_rpy_deg(rpy)).magnitude())
        assert e.rotation_deg == pytest.approx(angle, abs=1e-9)


def test_pose_error_the_papers_perturbation() -> None:
    """45 degrees in each of roll, pitch and yaw, 0.5 m on each lidar axis."""
    e = pose_error(perturb_T_cam_lidar(T_CAM_LIDAR, [45, 45, 45], [0.5, 0.5, 0.5]), T_CAM_LIDAR)
    np.testing.assert_allclose(e.rpy_deg, [45, 45, 45], atol=1e-12)
    np.testing.assert_allclose(e.translation_xyz_m, [0.5, 0.5, 0.5], atol=1e-15)
    # in the camera's axes: lidar x forward -> +z, y left -> -x, z up -> -y
    np.testing.assert_allclose(e.translation_cam_m, [-0.5, -0.5, 0.5], atol=1e-15)
    assert e.translation_m == pytest.approx(np.sqrt(0.75))


def test_pose_error_is_zero_for_identical_transforms(rng: np.random.Generator) -> None:
    for T in _random_transforms(rng, 50):
        e = pose_error(T, T.copy())
        assert e.translation_m == pytest.approx(0.0, abs=1e-12)
        assert e.rotation_deg == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(e.rpy_deg, 0.0, atol=1e-12)
        np.testing.assert_allclose(e.translation_xyz_m, 0.0, atol=1e-12)
        assert e.translation_cam_m == (0.0, 0.0, 0.0)


def test_pose_error_types_and_dict() -> None:
    e = pose_error(perturb_T_cam_lidar(T_CAM_LIDAR, [1, 2, 3], [0.1, 0, 0]), T_CAM_LIDAR)
    assert isinstance(e, PoseError)
    assert all(isinstance(v, float) for v in (e.translation_m, e.rotation_deg))
    assert all(isinstance(v, float) for v in e.rpy_deg + e.translation_xyz_m)
    d = e.as_dict()
    assert set(d) == {"translation_m", "translation_xyz_m", "translation_cam_m"} | {
        "rotation_deg",
        "rpy_deg",
    }
    assert isinstance(d["rpy_deg"], list) and len(d["rpy_deg"]) == 3
    assert d["translation_m"] == e.translation_m


def test_rotation_angle_deg(rng: np.random.Generator) -> None:
    for _ in range(N_RANDOM):
        Ra, Rb = random_T(rng)[:3, :3], random_T(rng)[:3, :3]
        angle = rotation_angle_deg(Ra, Rb)
        assert angle == rotation_angle_deg(Rb, Ra)  # symmetric
        assert 0.0 <= angle <= 180.0
        expected = np.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude())
        assert angle == pytest.approx(expected, abs=1e-9)
        assert rotation_angle_deg(Ra, Ra) == pytest.approx(0.0, abs=1e-12)
    # exact for tiny angles and near 180 degrees
    for deg in (1e-9, 1e-6, 0.01, 90.0, 179.99, 180.0):
        R = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, 0.0, 0.8])).as_matrix()
        assert rotation_angle_deg(np.eye(3), R) == pytest.approx(deg, rel=1e-7, abs=1e-12)
