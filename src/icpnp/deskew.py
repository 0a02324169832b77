"""Deskewing a spinning lidar's sweep: every point moved to where it would be at one instant.

A spinning lidar measures its points over a whole turn (~0.1 s) while the vehicle moves: a point
measured at time ``t`` is in the lidar's frame *at t*. Under a constant body velocity (a twist
``xi = (v, w)`` in the lidar's own frame: linear m/s, angular rad/s), the lidar's pose at ``t``
seen from its pose at ``t_ref`` is ``T_ref_t = exp((t - t_ref) xi)``, and the point in the lidar
frame at ``t_ref`` is ``p_ref = T_ref_t p``.

Per-point time comes from a timestamp field where the scan has one (CalibAnything's and
SUSTechPOINTS' PCDs: float64 seconds) or from the azimuth (:func:`times_from_azimuth`): KITTI's
HDL-64E turns clockwise seen from above (azimuth falling with time) in 103.4 ms, from the rear
(``timestamps_start.txt``) through the left, the front (``timestamps.txt``, when it triggers the
cameras) and the right. Measured on KITTI odometry's compensated scans (KITTI moved each point by
its time; rings about the lidar show a 1.4 m step at the rear, one sweep at 13.1 m/s) and by
every CalibAnything sweep's timestamp field (time against azimuth: correlation -1.00). KITTI's
``.bin`` files store each laser's points starting at the front instead: their order is not the
time order.

The velocity comes from the vehicle (:func:`motion_from_velocities`, e.g. KITTI's OXTS) or from
registering consecutive scans (:func:`motion_from_relative_pose`). Pure numpy, no file access.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from icpnp.errors import ConfigError

FloatArray = NDArray[np.float64]

KITTI_SWEEP_S = 0.1034
"""One HDL-64E sweep of KITTI raw (timestamps_end - timestamps_start, median), seconds."""
KITTI_SEAM_RAD = float(np.pi)
"""Azimuth where a KITTI sweep starts: the rear (lidar x forward, y left)."""


@dataclass(frozen=True)
class EgoMotion:
    """A constant body velocity of the lidar, in its own frame.

    Attributes:
        linear_mps: (3,) velocity of the lidar origin, lidar frame, m/s.
        angular_radps: (3,) angular velocity, lidar frame, rad/s.
    """

    linear_mps: FloatArray
    angular_radps: FloatArray

    def __post_init__(self) -> None:
        for name in ("linear_mps", "angular_radps"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"EgoMotion.{name} must be 3 finite numbers, got {v.tolist()}")
            object.__setattr__(self, name, v)

    @property
    def speed_mps(self) -> float:
        """|v|, m/s."""
        return float(np.linalg.norm(self.linear_mps))


def times_from_azimuth(
    points: ArrayLike,
    sweep_s: float = KITTI_SWEEP_S,
    seam_rad: float = KITTI_SEAM_RAD,
    clockwise: bool = True,
) -> FloatArray:
    """Time of each point since the sweep start, from its azimuth, seconds (N,).

    Args:
        points: (N, 3) lidar frame, metres.
        sweep_s: duration of one turn.
        seam_rad: azimuth (``atan2(y, x)``) the sweep starts at.
        clockwise: the lidar turns clockwise seen from above (azimuth falling with time), as
            Velodyne's and Hesai's do.
    Returns:
        t in [0, sweep_s): 0 at the seam, sweep_s / 2 opposite it (KITTI: straight ahead).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    az = np.arctan2(p[:, 1], p[:, 0])
    turned = (seam_rad - az) if clockwise else (az - seam_rad)
    return np.mod(turned, 2 * np.pi) / (2 * np.pi) * sweep_s


def _hat(w: FloatArray) -> FloatArray:
    """(N, 3, 3) skew matrices of (N, 3) vectors."""
    z = np.zeros(len(w))
    return np.stack(
        [
            np.stack([z, -w[:, 2], w[:, 1]], -1),
            np.stack([w[:, 2], z, -w[:, 0]], -1),
            np.stack([-w[:, 1], w[:, 0], z], -1),
        ],
        axis=-2,
    )


def _exp(xi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """SE(3) exponential of (N, 6) twists (v, w): rotations (N, 3, 3) and translations (N, 3)."""
    v, w = xi[:, :3], xi[:, 3:]
    R = Rotation.from_rotvec(w).as_matrix()
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(th)) / th**2)
    b = np.where(small, 1 / 6 - theta**2 / 120, (th - np.sin(th)) / th**3)
    W = _hat(w)
    V = np.eye(3)[None] + a[:, None, None] * W + b[:, None, None] * (W @ W)
    return R, np.einsum("nij,nj->ni", V, v)


def pose_at(motion: EgoMotion, dt_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The lidar's pose ``dt_s`` (N,) seconds later, in its frame now: T_now_later as rotations
    (N, 3, 3) and translations (N, 3) (constant body velocity)."""
    dt = np.asarray(dt_s, dtype=float).reshape(-1)
    xi = np.concatenate([motion.linear_mps, motion.angular_radps])[None, :] * dt[:, None]
    return _exp(xi)


def deskew(
    points: ArrayLike, times_s: ArrayLike, motion: EgoMotion, t_ref_s: float = 0.0
) -> FloatArray:
    """Each point moved into the lidar frame at ``t_ref_s`` (the module docstring's
    ``p_ref = exp((t - t_ref) xi) p``).

    Args:
        points: (N, 3) points, each in the lidar frame at its own time, metres.
        times_s: (N,) each point's time, seconds (any origin shared with ``t_ref_s``).
        motion: the lidar's constant body velocity during the sweep.
        t_ref_s: the instant to move the points to (a camera's exposure, the sweep's middle).
    Returns:
        (N, 3) points in the lidar frame at ``t_ref_s``.
    Raises:
        ConfigError: points and times of different lengths, or non-finite times.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    t = np.asarray(times_s, dtype=float).reshape(-1)
    if len(t) != len(p):
        raise ConfigError(f"{len(p)} points but {len(t)} times")
    if not np.all(np.isfinite(t)):
        raise ConfigError("point times must be finite")
    R, trans = pose_at(motion, t - t_ref_s)
    return np.einsum("nij,nj->ni", R, p) + trans


def motion_from_velocities(
    linear_mps: ArrayLike, angular_radps: ArrayLike, T_lidar_body: ArrayLike
) -> EgoMotion:
    """The lidar's body velocity from a rigidly attached body's (an IMU/GPS unit's).

    Args:
        linear_mps: (3,) velocity of the body's origin, body frame, m/s (OXTS: vf, vl, vu).
        angular_radps: (3,) its angular velocity, body frame, rad/s (OXTS: wf, wl, wu).
        T_lidar_body: (4, 4) body -> lidar (KITTI: calib_imu_to_velo.txt).
    """
    T = np.asarray(T_lidar_body, dtype=float)
    v_b = np.asarray(linear_mps, dtype=float).reshape(3)
    w_b = np.asarray(angular_radps, dtype=float).reshape(3)
    R = T[:3, :3]
    lever_b = -R.T @ T[:3, 3]  # the lidar's origin in the body frame
    return EgoMotion(R @ (v_b + np.cross(w_b, lever_b)), R @ w_b)


def motion_from_relative_pose(T_prev_curr: ArrayLike, dt_s: float) -> EgoMotion:
    """The constant body velocity that moves the lidar by ``T_prev_curr`` (the current scan's
    pose in the previous scan's lidar frame, e.g. from registering the two) in ``dt_s`` seconds.

    Raises:
        ConfigError: ``dt_s`` not positive, or a rotation of 180 degrees or more.
    """
    if not dt_s > 0:
        raise ConfigError(f"the time between the scans must be positive, got {dt_s}")
    T = np.asarray(T_prev_curr, dtype=float)
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    theta = float(np.linalg.norm(w))
    if theta >= np.pi - 1e-6:
        raise ConfigError("the relative pose turns by 180 degrees or more")
    W = _hat(w[None])[0]
    if theta < 1e-6:
        V_inv = np.eye(3) - 0.5 * W + W @ W / 12
    else:
        c = (1 - theta * np.sin(theta) / (2 * (1 - np.cos(theta)))) / theta**2
        V_inv = np.eye(3) - 0.5 * W + c * W @ W
    return EgoMotion(V_inv @ T[:3, 3] / dt_s, w / dt_s)


__all__ = [
    "KITTI_SEAM_RAD",
    "KITTI_SWEEP_S",
    "EgoMotion",
    "deskew",
    "motion_from_relative_pose",
    "motion_from_velocities",
    "pose_at",
    "times_from_azimuth",
]
