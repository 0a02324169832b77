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

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icpnp.camera import Camera
from icpnp.dataset.files import atomic_write_text, read_yaml
from icpnp.dataset.limits import as_float, as_int, check_image_size
from icpnp.errors import ConfigError, DatasetError

log = logging.getLogger(__name__)


DISTORTION_COUNTS = {
    "plumb_bob": (4, 5),
    "radtan": (4, 5),
    "rational_polynomial": (8,),
    "equidistant": (4,),
    "fisheye": (4,),
}
"""How many coefficients each model's list may hold (a list of all zeros may be any length).

Any other count is refused rather than padded or cut: plumb_bob with 3 coefficients has lost
one (which?), and an equidistant list of 5 is usually plumb_bob's k1 k2 p1 p2 k3 under the wrong
name; projecting with a guess would calibrate the wrong camera."""
MAX_INTRINSIC = 1e7
"""Largest magnitude of an entry of K or D accepted (pixels for K)."""


def _numbers(data: Any, key: str, path: Path) -> list[float]:
    if not isinstance(data, list | tuple):
        raise DatasetError(f"{path}: invalid {key}: must be a list of numbers, got {_kind(data)}")
    flat: list[Any] = []
    for v in data:
        flat.extend(v if isinstance(v, list) and len(v) <= 16 else [v])  # K as nested rows
    if len(flat) > 64:
        raise DatasetError(f"{path}: invalid {key}: {len(flat)} values")
    return [as_float(v, f"{key} value", path, MAX_INTRINSIC) for v in flat]


def _kind(value: object) -> str:
    return "nothing" if value is None else type(value).__name__


def _matrix(doc: dict[str, Any], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    node = doc.get(key)
    data = node.get("data") if isinstance(node, dict) else node
    values = _numbers(data, key, path)
    if len(values) != shape[0] * shape[1]:
        raise DatasetError(f"{path}: '{key}' must hold {shape[0] * shape[1]} numbers")
    return np.reshape(values, shape)


def _size(doc: dict[str, Any], keys: tuple[str, str], path: Path) -> tuple[int, int]:
    """(width, height) from the two keys, whole numbers within the image caps."""
    for key in keys:
        if doc.get(key) is None:
            raise DatasetError(f"{path}: missing or invalid camera_info field {key!r}")
    w, h = (as_int(doc[k], k, path, -(2**63), 2**63) for k in keys)
    check_image_size(w, h, path, "camera image")
    return w, h


def check_distortion(model: str, D: list[float], path: object) -> tuple[str, tuple[float, ...]]:
    """The model and coefficients, checked against :data:`DISTORTION_COUNTS` (``path`` names
    the source in the error: a file, or a bag's topic)."""
    counts = DISTORTION_COUNTS.get(model)
    if counts is None or len(D) in counts or not any(D):
        if counts is not None and not D:
            log.warning("%s: %s without coefficients: no distortion assumed", path, model)
        return model, tuple(D)
    want = " or ".join(str(n) for n in counts)
    hint = (
        " (5 coefficients are plumb_bob's k1 k2 p1 p2 k3: is distortion_model right?)"
        if model in ("equidistant", "fisheye") and len(D) == 5
        else ""
    )
    raise DatasetError(
        f"{path}: {model} takes {want} distortion coefficients, got {len(D)}: {D}{hint}"
    )


def camera_from_dict(doc: dict[str, Any], path: Path) -> Camera:
    """Parse a camera_info mapping (nested ROS calibration YAML or flat CameraInfo message).

    Numbers are checked for type and range (``image_width: true`` or ``.inf`` is an error, not
    1 or an overflow) and the distortion list's length against the model
    (:data:`DISTORTION_COUNTS`).
    """
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not a camera_info YAML mapping")
    if "camera_matrix" in doc:
        w, h = _size(doc, ("image_width", "image_height"), path)
        K = _matrix(doc, "camera_matrix", (3, 3), path)
        dnode = doc.get("distortion_coefficients", {"data": []})
        raw_d = dnode.get("data") if isinstance(dnode, dict) else dnode
        d_key = "distortion_coefficients"
    elif "K" in doc or "k" in doc:
        w, h = _size(doc, ("width", "height"), path)
        K = _matrix(doc, "K" if "K" in doc else "k", (3, 3), path)
        d_key = "D" if "D" in doc else "d"
        raw_d = doc.get(d_key)
    else:
        raise DatasetError(f"{path}: no camera_matrix (or K) key: not a ROS camera_info YAML")
    D = _numbers(raw_d if raw_d is not None else [], d_key, path)
    model = doc.get("distortion_model") or ("plumb_bob" if D else "none")
    if not isinstance(model, str):
        raise DatasetError(f"{path}: invalid distortion_model: {_kind(model)}, not a name")
    model, coefficients = check_distortion(model, D, path)
    name = doc.get("camera_name") or "camera"
    try:
        return Camera(w, h, K, model, coefficients, name=str(name)[:200])
    except ConfigError as err:
        raise DatasetError(f"{path}: {err}") from err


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
