"""ROS camera_info YAML (the file ROS camera_calibration writes) <-> :class:`~icpnp.camera.Camera`.

Format::

    image_width: 640
    image_height: 480
    camera_name: realsense
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob          # or rational_polynomial, equidistant
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

icpnp uses ``camera_matrix`` and the distortion (the raw image model). ``rectification_matrix`` and
``projection_matrix`` describe a rectified stereo image and are written for completeness only.
A flat variant (``K``/``D``/``width``/``height`` keys, as sensor_msgs/CameraInfo dumped by
``rostopic echo``) is also read.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icpnp.camera import Camera
from icpnp.dataset.files import atomic_write_text, read_yaml
from icpnp.errors import ConfigError, DatasetError


def _matrix(doc: dict[str, Any], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    node = doc.get(key)
    data = node.get("data") if isinstance(node, dict) else node
    try:
        arr = np.asarray(data, dtype=float).reshape(shape)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{path}: '{key}' must hold {shape[0] * shape[1]} numbers") from err
    return arr


def camera_from_dict(doc: dict[str, Any], path: Path) -> Camera:
    """Parse a camera_info mapping (nested ROS calibration YAML or flat CameraInfo message)."""
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not a camera_info YAML mapping")
    try:
        if "camera_matrix" in doc:
            w, h = doc["image_width"], doc["image_height"]
            K = _matrix(doc, "camera_matrix", (3, 3), path)
            dnode = doc.get("distortion_coefficients", {"data": []})
            D = (dnode.get("data") if isinstance(dnode, dict) else dnode) or []
        elif "K" in doc or "k" in doc:
            w, h = doc.get("width"), doc.get("height")
            K = _matrix(doc, "K" if "K" in doc else "k", (3, 3), path)
            D = doc.get("D", doc.get("d")) or []
        else:
            raise DatasetError(f"{path}: no camera_matrix (or K) key: not a ROS camera_info YAML")
        model = doc.get("distortion_model") or ("plumb_bob" if len(D) else "none")
        return Camera(
            int(w),
            int(h),
            K,
            str(model),
            tuple(float(x) for x in D),
            name=str(doc.get("camera_name") or "camera"),
        )
    except ConfigError as err:
        raise DatasetError(f"{path}: {err}") from err
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{path}: missing or invalid camera_info field ({err})") from err


def read_camera_info(path: str | os.PathLike[str]) -> Camera:
    """Read a ROS camera_info YAML file."""
    path = Path(path)
    return camera_from_dict(read_yaml(path), path)


def camera_to_dict(camera: Camera) -> dict[str, Any]:
    """The ROS camera_calibration YAML mapping of a camera (P = K with zero baseline, R = I)."""
    K = camera.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    return {
        "image_width": camera.width,
        "image_height": camera.height,
        "camera_name": camera.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in K.ravel()]},
        "distortion_model": camera.distortion_model
        if camera.distortion_model != "none"
        else "plumb_bob",
        "distortion_coefficients": {
            "rows": 1,
            "cols": max(len(camera.D), 5) if camera.distortion_model == "none" else len(camera.D),
            "data": [float(x) for x in camera.D] or [0.0] * 5,
        },
        "rectification_matrix": {
            "rows": 3,
            "cols": 3,
            "data": [float(x) for x in np.eye(3).ravel()],
        },
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(x) for x in P.ravel()]},
    }


def write_camera_info(path: str | os.PathLike[str], camera: Camera) -> None:
    """Write a ROS camera_info YAML file (atomically).

    ROS has no "none" model: a distortion-free camera is written as plumb_bob with zero
    coefficients, which projects identically.
    """
    atomic_write_text(
        path, yaml.safe_dump(camera_to_dict(camera), sort_keys=False, default_flow_style=None)
    )
