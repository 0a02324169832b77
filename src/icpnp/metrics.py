"""Evaluation against a known truth: the paper's Table 2 metrics."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.geometry import invert_T, pose_error, transform_points

FloatArray = NDArray[np.float64]


def frustum_points(
    camera: Camera, depths_m: tuple[float, ...] = (2.0, 4.0, 8.0, 16.0)
) -> FloatArray:
    """Lidar-independent test points (N, 3) in the camera frame: a 16x12 grid of pixel centres
    spanning the image, back-projected to each of ``depths_m`` (along the optical axis)."""
    u = np.linspace(0, camera.width - 1, 16)
    v = np.linspace(0, camera.height - 1, 12)
    uv = np.stack(np.meshgrid(u, v), -1).reshape(-1, 2)
    rays = camera.unproject(uv)
    rays = rays[np.isfinite(rays).all(axis=1)]
    return np.concatenate([rays / rays[:, 2:3] * d for d in depths_m])


def mean_reprojection_error_px(
    camera: Camera, T_est: FloatArray, T_true: FloatArray, points_lidar: FloatArray
) -> float:
    """Mean image distance between points projected with the estimate and with the truth.

    Only points that project into the image under the truth count; a point the estimate puts
    behind the camera counts as the image diagonal.
    """
    points_lidar = np.asarray(points_lidar, dtype=float).reshape(-1, 3)
    uv_t, ok_t = camera.project(transform_points(T_true, points_lidar))
    ok_t &= camera.in_image(uv_t)
    if not ok_t.any():
        return float("nan")
    uv_e, ok_e = camera.project(transform_points(T_est, points_lidar[ok_t]))
    d = np.linalg.norm(uv_e - uv_t[ok_t], axis=1)
    d = np.where(ok_e & np.isfinite(d), d, float(np.hypot(camera.width, camera.height)))
    return float(d.mean())


def table2_metrics(
    T_est: FloatArray,
    T_true: FloatArray,
    camera: Camera | None = None,
    points_lidar: FloatArray | None = None,
) -> dict[str, Any]:
    """Translation error (norm and per axis), rotation error (total, roll/pitch/yaw) and, with a
    camera, the mean pixel error over ``points_lidar`` (default: :func:`frustum_points`)."""
    e = pose_error(T_est, T_true)
    out: dict[str, Any] = e.as_dict()
    if camera is not None:
        pts = (
            points_lidar
            if points_lidar is not None
            else transform_points(invert_T(T_true), frustum_points(camera))
        )
        out["mean_pixel_error_px"] = mean_reprojection_error_px(camera, T_est, T_true, pts)
    return out
