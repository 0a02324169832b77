"""The extrinsic YAML file: input of ``--init``, output of ``calibrate``.

Schema (reading needs only ``T_cam_lidar``, or ``translation`` + ``quaternion_xyzw``, or
``T_lidar_cam``, or ``camera_in_lidar`` / ``camera_link_in_lidar`` with ``position_m`` and
``quaternion_xyzw`` or ``rpy_deg``; when several are given they must agree to 1e-4; writing fills
every field, at full float64 precision)::

    T_cam_lidar:             # 4x4 rows: p_cam = T_cam_lidar * p_lidar
      - [r00, r01, r02, tx]
      - ...
    translation: [x, y, z]   # metres, translation of T_cam_lidar (lidar origin in the camera frame)
    quaternion_xyzw: [x, y, z, w]   # rotation of T_cam_lidar
    T_lidar_cam: ...         # the inverse: the camera's pose in the lidar frame
    camera_in_lidar:         # the same pose, as people measure a mounting
      position_m: [x, y, z]  # camera optical centre in lidar axes (x forward, y left, z up)
      quaternion_xyzw: [...]
      rpy_deg: [roll, pitch, yaw]   # fixed axes x-y-z (URDF/ROS): R = Rz(yaw) Ry(pitch) Rx(roll)
    camera_link_in_lidar:    # pose of the camera body frame (ROS camera_link), same fields
      position_m: [...]      # (= camera_in_lidar's: the body frame shares the optical origin)
      quaternion_xyzw: [...]
      rpy_deg: [...]         # (0, 0, 0) for a camera looking along lidar x, upright

Frames: lidar x forward, y left, z up; camera optical x right, y down, z forward; camera body
(REP 103, ``camera_link``) x forward, y left, z up: ``T_lidar_cam = T_lidar_camlink @
T_BODY_OPTICAL`` (:data:`icpnp.geometry.T_BODY_OPTICAL`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icpnp.dataset.files import atomic_write_text, read_yaml
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import (
    T_BODY_OPTICAL,
    R_from_rpy_deg,
    T_from_quat_xyzw,
    invert_T,
    is_rigid,
    make_T,
    orthonormalize_T,
    quat_xyzw_from_T,
    rpy_deg_from_R,
)

HEADER = (
    "# icpnp extrinsic: p_cam = T_cam_lidar * p_lidar\n"
    "# camera optical frame: x right, y down, z forward; lidar frame: x forward, y left, z up\n"
    "# T_lidar_cam is the inverse (the camera's pose in the lidar frame); units: metres\n"
    "# camera_in_lidar: that pose as position + rotation; camera_link_in_lidar: the pose of the\n"
    "# camera body frame (ROS camera_link: x forward, y left, z up) in the lidar frame\n"
    "# rpy_deg: roll, pitch, yaw in degrees, fixed axes x-y-z as in URDF/ROS,\n"
    "# R = Rz(yaw) Ry(pitch) Rx(roll)\n"
)


def _as_T(value: Any, key: str, path: Path) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as err:
        raise DatasetError(f"{path}: '{key}' is not a numeric matrix") from err
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DatasetError(
            f"{path}: '{key}' must be a finite 4x4 (or 3x4) matrix, got shape {T.shape}"
        )
    if not is_rigid(T, tol=1e-3):
        raise DatasetError(f"{path}: '{key}' is not a rigid transform (rotation not orthonormal)")
    return orthonormalize_T(T)


def _as_pose(quat_xyzw: Any, translation: Any, key: str, path: Path) -> np.ndarray:
    """T from a quaternion (x, y, z, w) and a translation (3,), both finite."""
    try:
        q = np.asarray(quat_xyzw, dtype=float).reshape(4)
        t = np.asarray(translation, dtype=float).reshape(3)
    except (TypeError, ValueError, OverflowError) as err:
        raise DatasetError(
            f"{path}: '{key}' needs a translation of 3 numbers and a quaternion_xyzw of 4"
        ) from err
    if not np.all(np.isfinite(t)):
        raise DatasetError(f"{path}: the translation of '{key}' is not finite: {t.tolist()}")
    try:
        return T_from_quat_xyzw(q, t)
    except ConfigError as err:
        raise DatasetError(f"{path}: '{key}': {err}") from err


def _as_rpy_pose(rpy_deg: Any, translation: Any, key: str, path: Path) -> np.ndarray:
    """T from roll, pitch, yaw in degrees (fixed axes x-y-z) and a translation (3,), finite."""
    try:
        rpy = np.asarray(rpy_deg, dtype=float).reshape(3)
        t = np.asarray(translation, dtype=float).reshape(3)
    except (TypeError, ValueError, OverflowError) as err:
        raise DatasetError(
            f"{path}: '{key}' needs a position_m of 3 numbers and an rpy_deg of 3"
        ) from err
    if not np.all(np.isfinite(rpy)) or not np.all(np.isfinite(t)):
        raise DatasetError(
            f"{path}: '{key}' is not finite: position_m {t.tolist()}, rpy_deg {rpy.tolist()}"
        )
    return make_T(R_from_rpy_deg(rpy), t)


def _mounting_poses(doc: dict[str, Any], path: Path) -> list[tuple[str, np.ndarray]]:
    """T_cam_lidar of the camera_in_lidar / camera_link_in_lidar blocks (quaternion, rpy)."""
    found: list[tuple[str, np.ndarray]] = []
    for block, T_frame_cam in (
        ("camera_in_lidar", np.eye(4)),
        ("camera_link_in_lidar", T_BODY_OPTICAL),
    ):
        pose = doc.get(block)
        if not isinstance(pose, dict) or "position_m" not in pose:
            continue
        if "quaternion_xyzw" in pose:
            T_lidar_frame = _as_pose(pose["quaternion_xyzw"], pose["position_m"], block, path)
            found.append((block, invert_T(T_lidar_frame @ T_frame_cam)))
        if "rpy_deg" in pose:
            key = f"{block}.rpy_deg"
            T_lidar_frame = _as_rpy_pose(pose["rpy_deg"], pose["position_m"], key, path)
            found.append((key, invert_T(T_lidar_frame @ T_frame_cam)))
    return found


def _representations(doc: dict[str, Any], path: Path) -> list[tuple[str, np.ndarray]]:
    """Every T_cam_lidar the mapping spells out, in order of precedence."""
    found: list[tuple[str, np.ndarray]] = []
    if "T_cam_lidar" in doc:
        found.append(("T_cam_lidar", _as_T(doc["T_cam_lidar"], "T_cam_lidar", path)))
    if "T_lidar_cam" in doc:
        found.append(("T_lidar_cam", invert_T(_as_T(doc["T_lidar_cam"], "T_lidar_cam", path))))
    if "translation" in doc and "quaternion_xyzw" in doc:
        key = "translation + quaternion_xyzw"
        found.append((key, _as_pose(doc["quaternion_xyzw"], doc["translation"], key, path)))
    return found + _mounting_poses(doc, path)


def extrinsic_from_dict(doc: Any, path: Path) -> np.ndarray:
    """T_cam_lidar (4, 4) from a parsed extrinsic mapping (see the module docstring).

    Any of the representations may be given; when several are, they must agree (a file edited
    in one place only is rejected rather than read half-changed).
    """
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not an extrinsic YAML mapping")
    found = _representations(doc, path)
    if not found:
        raise DatasetError(
            f"{path}: no T_cam_lidar (or translation + quaternion_xyzw, T_lidar_cam, "
            "camera_in_lidar, camera_link_in_lidar) in the extrinsic file"
        )
    key, T = found[0]
    for other, T_other in found[1:]:
        if not np.allclose(T, T_other, atol=1e-4):
            raise DatasetError(f"{path}: {key} and {other} disagree; keep one of them")
    if "translation" in doc and "quaternion_xyzw" not in doc:
        # a lone translation next to a matrix must still be the matrix's translation
        t = _as_pose([0.0, 0.0, 0.0, 1.0], doc["translation"], "translation", path)[:3, 3]
        if not np.allclose(t, T[:3, 3], atol=1e-4):
            raise DatasetError(f"{path}: {key} and translation disagree; keep one of them")
    return T


def read_extrinsic(path: str | os.PathLike[str]) -> np.ndarray:
    """Read T_cam_lidar (4, 4) from an extrinsic YAML file."""
    path = Path(path)
    return extrinsic_from_dict(read_yaml(path), path)


def _floats(values: np.ndarray) -> list[float]:
    # full precision (YAML writes the shortest repr that reads back to the same double): a
    # rounded file would not read back to the transform that was written
    return [float(v) for v in values]


def _rows(T: np.ndarray) -> list[list[float]]:
    return [_floats(row) for row in T]


def _pose(T_lidar_frame: np.ndarray) -> dict[str, list[float]]:
    return {
        "position_m": _floats(T_lidar_frame[:3, 3]),
        "quaternion_xyzw": _floats(quat_xyzw_from_T(T_lidar_frame)),
        "rpy_deg": _floats(rpy_deg_from_R(T_lidar_frame[:3, :3])),
    }


def extrinsic_to_dict(
    T_cam_lidar: np.ndarray, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Every field of the schema for T_cam_lidar, plus ``extra`` keys (appended).

    Raises:
        ValueError: an ``extra`` key would replace one of the schema's fields.
    """
    T = np.asarray(T_cam_lidar, dtype=float)
    T_lidar_cam = invert_T(T)
    doc: dict[str, Any] = {
        "T_cam_lidar": _rows(T),
        "translation": _floats(T[:3, 3]),
        "quaternion_xyzw": _floats(quat_xyzw_from_T(T)),
        "T_lidar_cam": _rows(T_lidar_cam),
        "camera_in_lidar": _pose(T_lidar_cam),
        "camera_link_in_lidar": _pose(T_lidar_cam @ invert_T(T_BODY_OPTICAL)),
    }
    clash = sorted(set(doc) & set(extra or {}))
    if clash:
        raise ValueError(f"extra keys {clash} would overwrite fields of the extrinsic schema")
    doc.update(extra or {})
    return doc


def dump_extrinsic(T_cam_lidar: np.ndarray, extra: dict[str, Any] | None = None) -> str:
    """The YAML text of :func:`extrinsic_to_dict`, with the convention spelled out in comments."""
    body = yaml.safe_dump(
        extrinsic_to_dict(T_cam_lidar, extra), sort_keys=False, default_flow_style=None, width=120
    )
    return HEADER + body


def write_extrinsic(
    path: str | os.PathLike[str], T_cam_lidar: np.ndarray, extra: dict[str, Any] | None = None
) -> None:
    """Write the extrinsic YAML file (atomically: a failure leaves any previous file intact).

    Raises:
        DatasetError: T_cam_lidar is not a finite rigid 4x4 transform (it could not be read back).
    """
    T = np.asarray(T_cam_lidar, dtype=float)
    if not is_rigid(T):
        raise DatasetError(
            f"{path}: refusing to write a T_cam_lidar that is not a finite rigid "
            f"transform: {T.tolist()}"
        )
    atomic_write_text(path, dump_extrinsic(T, extra))
