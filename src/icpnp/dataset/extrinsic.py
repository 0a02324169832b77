"""The extrinsic YAML file: input of ``--init``, output of ``calibrate``.

Schema (reading needs only ``T_cam_lidar``, or ``translation`` + ``quaternion_xyzw``, or
``T_lidar_cam``; writing fills every field)::

    T_cam_lidar:             # 4x4 rows: p_cam = T_cam_lidar * p_lidar
      - [r00, r01, r02, tx]
      - ...
    translation: [x, y, z]   # metres, translation of T_cam_lidar (lidar origin in the camera frame)
    quaternion_xyzw: [x, y, z, w]   # rotation of T_cam_lidar
    T_lidar_cam: ...         # the inverse: the camera's pose in the lidar frame
    camera_in_lidar:         # the same pose, as people measure a mounting
      position_m: [x, y, z]  # camera optical centre in lidar axes (x forward, y left, z up)
      quaternion_xyzw: [...]

Frames: lidar x forward, y left, z up; camera optical x right, y down, z forward.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icpnp.dataset.files import atomic_write_text
from icpnp.errors import DatasetError
from icpnp.geometry import (
    T_from_quat_xyzw,
    invert_T,
    is_rigid,
    orthonormalize_T,
    quat_xyzw_from_T,
)

HEADER = (
    "# icpnp extrinsic: p_cam = T_cam_lidar * p_lidar\n"
    "# camera optical frame: x right, y down, z forward; lidar frame: x forward, y left, z up\n"
    "# T_lidar_cam is the inverse (the camera's pose in the lidar frame); units: metres\n"
)


def _as_T(value: Any, key: str, path: Path) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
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


def extrinsic_from_dict(doc: Any, path: Path) -> np.ndarray:
    """T_cam_lidar (4, 4) from a parsed extrinsic mapping (see the module docstring)."""
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not an extrinsic YAML mapping")
    T = None
    if "T_cam_lidar" in doc:
        T = _as_T(doc["T_cam_lidar"], "T_cam_lidar", path)
    elif "T_lidar_cam" in doc:
        T = invert_T(_as_T(doc["T_lidar_cam"], "T_lidar_cam", path))
    if "translation" in doc and "quaternion_xyzw" in doc:
        try:
            Tq = T_from_quat_xyzw(doc["quaternion_xyzw"], doc["translation"])
        except (ValueError, TypeError) as err:
            raise DatasetError(f"{path}: invalid translation / quaternion_xyzw ({err})") from err
        if T is None:
            T = Tq
        elif not np.allclose(T, Tq, atol=1e-4):
            raise DatasetError(
                f"{path}: T_cam_lidar and translation/quaternion_xyzw disagree; keep one of them"
            )
    if T is None:
        raise DatasetError(
            f"{path}: no T_cam_lidar (or translation + quaternion_xyzw) in the extrinsic file"
        )
    return T


def read_extrinsic(path: str | os.PathLike[str]) -> np.ndarray:
    """Read T_cam_lidar (4, 4) from an extrinsic YAML file."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        doc = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from err
    return extrinsic_from_dict(doc, path)


def _rows(T: np.ndarray) -> list[list[float]]:
    return [[float(f"{v:.12g}") for v in row] for row in T]


def extrinsic_to_dict(
    T_cam_lidar: np.ndarray, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Every field of the schema for T_cam_lidar, plus ``extra`` keys (appended)."""
    T = np.asarray(T_cam_lidar, dtype=float)
    T_lidar_cam = invert_T(T)
    doc: dict[str, Any] = {
        "T_cam_lidar": _rows(T),
        "translation": [float(f"{v:.12g}") for v in T[:3, 3]],
        "quaternion_xyzw": [float(f"{v:.12g}") for v in quat_xyzw_from_T(T)],
        "T_lidar_cam": _rows(T_lidar_cam),
        "camera_in_lidar": {
            "position_m": [float(f"{v:.12g}") for v in T_lidar_cam[:3, 3]],
            "quaternion_xyzw": [float(f"{v:.12g}") for v in quat_xyzw_from_T(T_lidar_cam)],
        },
    }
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
    """Write the extrinsic YAML file (atomically)."""
    atomic_write_text(path, dump_extrinsic(T_cam_lidar, extra))
