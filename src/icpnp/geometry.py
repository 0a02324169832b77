"""SE(3) helpers on scipy's Rotation and the error metrics of the paper's Table 2.

Transforms are 4x4 homogeneous float64 arrays named ``T_<to>_<from>``:
``p_to = T_to_from @ p_from``. Compose by cancelling frames:
``T_cam_world = T_cam_lidar @ T_lidar_world``.
Quaternions are ``quat_xyzw`` (scipy's order). Roll-pitch-yaw are the extrinsic x-y-z angles of the
lidar/body convention (x forward, y left, z up): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from icpnp.errors import ConfigError

FloatArray = NDArray[np.float64]


def make_T(R: ArrayLike | Rotation, t: ArrayLike) -> FloatArray:
    """Build a 4x4 transform from a rotation ((3, 3) matrix or Rotation) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R.as_matrix() if isinstance(R, Rotation) else np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_T(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid transform: ``invert_T(T_a_b) == T_b_a``."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    return make_T(R.T, -R.T @ T[:3, 3])


def transform_points(T_to_from: ArrayLike, points_from: ArrayLike) -> FloatArray:
    """Apply a transform to points (N, 3) expressed in frame ``from``; returns (N, 3) in ``to``."""
    T = np.asarray(T_to_from, dtype=float)
    p = np.asarray(points_from, dtype=float).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


def finite_rows(a: NDArray[np.float64]) -> NDArray[np.bool_]:
    """True where every column of a row of ``a`` (N, k) is finite: ``np.isfinite(a).all(axis=1)``
    by columns (numpy's reduction along a short last axis is 7x slower on 16k points, and the
    solver asks this at every projection)."""
    f = np.isfinite(a)
    out = f[:, 0].copy()
    for k in range(1, f.shape[1]):
        out &= f[:, k]
    return out


def T_from_quat_xyzw(quat_xyzw: ArrayLike, translation: ArrayLike) -> FloatArray:
    """Transform from a quaternion (x, y, z, w), normalised here, and a translation (3,), metres."""
    q = np.asarray(quat_xyzw, dtype=float).reshape(4)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise ConfigError(f"quaternion {q.tolist()} is not a valid rotation")
    return make_T(Rotation.from_quat(q / np.linalg.norm(q)), translation)


def quat_xyzw_from_T(T: ArrayLike) -> FloatArray:
    """Unit quaternion (x, y, z, w) of a transform's rotation, with w >= 0."""
    q = Rotation.from_matrix(np.asarray(T, dtype=float)[:3, :3]).as_quat()
    return q if q[3] >= 0 else -q


def rpy_deg_from_R(R: ArrayLike) -> FloatArray:
    """Roll, pitch, yaw in degrees (extrinsic x-y-z: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``).

    Pitch lies in [-90, 90], roll and yaw in [-180, 180]. Recomposing gives R back to rounding
    also at and near pitch +-90 deg (gimbal lock, where scipy's ``as_euler`` loses up to 1e-8 and
    warns): yaw comes from the first column, then roll and pitch from ``Rz(-yaw) @ R``, which is
    ``Ry(pitch) @ Rx(roll)`` for any yaw when the first column is (0, 0, +-1); yaw is 0 there.
    """
    R = np.asarray(R, dtype=float).reshape(3, 3)
    yaw = np.arctan2(R[1, 0], R[0, 0]) if np.hypot(R[1, 0], R[0, 0]) > 1e-12 else 0.0
    c, s = np.cos(yaw), np.sin(yaw)
    # Rz(-yaw) @ R = [[cp, sp sr, sp cr], [0, cr, -sr], [-sp, cp sr, cp cr]]
    cos_pitch = c * R[0, 0] + s * R[1, 0]
    cos_roll = c * R[1, 1] - s * R[0, 1]
    sin_roll = s * R[0, 2] - c * R[1, 2]
    pitch = np.arctan2(-R[2, 0], cos_pitch)
    roll = np.arctan2(sin_roll, cos_roll)
    return np.degrees(np.array([roll, pitch, yaw])) + 0.0  # + 0.0: no "-0.0" in files


def R_from_rpy_deg(rpy_deg: ArrayLike) -> FloatArray:
    """Rotation matrix from roll, pitch, yaw in degrees (extrinsic x-y-z)."""
    return Rotation.from_euler("xyz", np.asarray(rpy_deg, dtype=float), degrees=True).as_matrix()


T_BODY_OPTICAL: FloatArray = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""Camera optical frame -> camera body frame (REP 103/105; ROS ``camera_link`` ->
``camera_optical_frame``): ``p_body = T_BODY_OPTICAL @ p_optical``. Optical axes x right, y down,
z forward; body axes x forward, y left, z up; so optical z = body x, optical x = body -y, optical
y = body -z (quaternion xyzw (-0.5, 0.5, -0.5, 0.5), rpy (-90, 0, -90) deg)."""
T_BODY_OPTICAL.setflags(write=False)


def T_from_rotvec(rotvec_rad: ArrayLike, translation: ArrayLike) -> FloatArray:
    """Transform from a rotation vector (axis * angle, radians) and a translation."""
    return make_T(Rotation.from_rotvec(np.asarray(rotvec_rad, dtype=float)), translation)


def left_perturb(T: ArrayLike, delta: ArrayLike) -> FloatArray:
    """Apply a 6-vector increment ``delta = (rotvec_rad(3), translation_m(3))`` on the left.

    ``left_perturb(T_cam_lidar, d)`` moves the estimate in the camera frame:
    ``T' = [R(d[:3]) | d[3:]] @ T``. This is the parameterisation the optimisers use.
    """
    d = np.asarray(delta, dtype=float)
    return T_from_rotvec(d[:3], d[3:]) @ np.asarray(T, dtype=float)


def is_rigid(T: ArrayLike, tol: float = 1e-6) -> bool:
    """True when T is a finite 4x4 rigid transform (orthonormal R, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(R @ R.T, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0, 0, 0, 1], atol=tol)
    )


def orthonormalize_T(T: ArrayLike) -> FloatArray:
    """Nearest rigid transform (rotation projected onto SO(3) by SVD), for hand-typed matrices."""
    T = np.asarray(T, dtype=float)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return make_T(R, T[:3, 3])


def perturb_T_cam_lidar(
    T_cam_lidar: ArrayLike, rpy_deg: ArrayLike, translation_m: ArrayLike
) -> FloatArray:
    """Perturb an extrinsic by an error expressed in the lidar (body) frame.

    Returns ``T_cam_lidar @ [R(rpy) | t]``, so that :func:`pose_error` of the result against the
    input gives back exactly ``rpy_deg`` and ``translation_m`` (the paper's "45 degrees off in each
    of roll, pitch and yaw, 0.5 m on each axis").
    """
    return np.asarray(T_cam_lidar, dtype=float) @ make_T(R_from_rpy_deg(rpy_deg), translation_m)


@dataclass(frozen=True)
class PoseError:
    """Error of an estimated T_cam_lidar against the truth (the paper's Table 2 metrics).

    The error transform is ``T_err = inv(T_true) @ T_est`` (lidar frame to lidar frame), so the
    per-axis values read in the lidar/body axes: x forward, y left, z up, roll about x, pitch about
    y, yaw about z. ``translation_cam_m`` is the same translation error in the camera optical axes
    (x right, y down, z forward: z is the depth error along the optical axis).
    """

    translation_m: float
    """Norm of the translation error, metres."""
    translation_xyz_m: tuple[float, float, float]
    """Translation error in lidar axes (x forward, y left, z up), metres."""
    translation_cam_m: tuple[float, float, float]
    """Translation error in camera optical axes (x right, y down, z forward), metres."""
    rotation_deg: float
    """Total rotation angle of the error, degrees."""
    rpy_deg: tuple[float, float, float]
    """Roll, pitch, yaw of the error rotation (extrinsic x-y-z in lidar axes), degrees."""

    def as_dict(self) -> dict[str, object]:
        """Plain-Python dict (for JSON/YAML)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def pose_error(T_est_cam_lidar: ArrayLike, T_true_cam_lidar: ArrayLike) -> PoseError:
    """Translation and rotation error of an estimate (see :class:`PoseError` for the axes)."""
    T_est = np.asarray(T_est_cam_lidar, dtype=float)
    T_true = np.asarray(T_true_cam_lidar, dtype=float)
    T_err = invert_T(T_true) @ T_est
    dt_cam = T_est[:3, 3] - T_true[:3, 3]
    rot = Rotation.from_matrix(T_err[:3, :3])
    return PoseError(
        translation_m=float(np.linalg.norm(T_err[:3, 3])),
        translation_xyz_m=tuple(float(v) for v in T_err[:3, 3]),  # type: ignore[arg-type]
        translation_cam_m=tuple(float(v) for v in dt_cam),  # type: ignore[arg-type]
        rotation_deg=float(np.degrees(rot.magnitude())),
        rpy_deg=tuple(float(v) for v in rot.as_euler("xyz", degrees=True)),  # type: ignore[arg-type]
    )


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle of the rotation between two rotation matrices, degrees (symmetric in a, b)."""
    R = np.asarray(R_a, dtype=float).T @ np.asarray(R_b, dtype=float)
    # atan2(sin, cos) keeps full precision near 0 and 180 degrees, where arccos of the trace
    # loses half the digits (it returns 0 for any angle below ~1e-6 degrees)
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos = 0.5 * (np.trace(R) - 1.0)
    return float(np.degrees(np.arctan2(sin, cos)))


def random_T(
    rng: np.random.Generator, max_angle_deg: float = 180.0, max_translation_m: float = 1.0
) -> FloatArray:
    """Random rigid transform: uniform axis, angle <= max_angle_deg, translation in a cube."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_angle_deg))
    t = rng.uniform(-max_translation_m, max_translation_m, size=3)
    return T_from_rotvec(axis * angle, t)
