"""Known camera-to-camera extrinsics of a rig (``--links``), and the rig file a rig run writes.

Links file (YAML; a rig run's ``rig.yaml`` is one too: its ``links`` are read back)::

    links:
      - from: image_02            # camera names as the rig names them
        to: image_03
        T_to_from:                # 4x4 rows: p_to = T_to_from p_from (optical frames)
          - [1, 0, 0, -0.537]
          - ...
        # or: quaternion_xyzw: [x, y, z, w] and translation: [x, y, z] (of T_to_from)
        sigma_rotation_deg: 0.05  # optional (default: rig.link_sigma_rotation_deg)
        sigma_translation_m: 0.002  # optional (default: rig.link_sigma_translation_m)

Camera optical frames: x right, y down, z forward; metres.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.dataset.extrinsic import _as_pose, _as_T
from icpnp.dataset.files import read_yaml
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import invert_T, is_rigid, quat_xyzw_from_T

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraLink:
    """A known camera-to-camera extrinsic: ``p_to = T_to_from @ p_from`` (optical frames).

    Attributes:
        to / from_: the two cameras' names (as the rig names them).
        T_to_from: (4, 4) rigid transform from camera ``from_``'s optical frame to ``to``'s.
        sigma_rotation_deg / sigma_translation_m: how well it is known (per axis).
        source: where it came from (a file, ``calib_cam_to_cam.txt``), for messages.
    """

    to: str
    from_: str
    T_to_from: FloatArray = field(repr=False)
    sigma_rotation_deg: float = 0.05
    sigma_translation_m: float = 0.002
    source: str = ""

    def __post_init__(self) -> None:
        where = f"{self.source}: " if self.source else ""
        if self.to == self.from_:
            raise ConfigError(f"{where}link {self.from_} -> {self.to}: a camera to itself")
        if not is_rigid(np.asarray(self.T_to_from, float), 1e-5):
            raise ConfigError(f"{where}link {self.from_} -> {self.to}: not a rigid transform")
        if not (self.sigma_rotation_deg > 0 and self.sigma_translation_m > 0):
            raise ConfigError(f"{where}link {self.from_} -> {self.to}: sigmas must be > 0")

    @property
    def label(self) -> str:
        return f"{self.from_} -> {self.to}"

    def error(self, T_to_lidar: FloatArray, T_from_lidar: FloatArray) -> FloatArray:
        """(6,) rotation vector (rad) then translation (m) of
        ``inv(T_to_from) @ T_to_lidar @ inv(T_from_lidar)``: zero when the two extrinsics
        agree with the link."""
        E = invert_T(self.T_to_from) @ T_to_lidar @ invert_T(T_from_lidar)
        return np.r_[Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]]

    def residual(self, T_to_lidar: FloatArray, T_from_lidar: FloatArray) -> FloatArray:
        """(6,) :meth:`error` in the link's sigmas."""
        scale = np.r_[np.full(3, np.radians(self.sigma_rotation_deg)),
                      np.full(3, self.sigma_translation_m)]  # fmt: skip
        return self.error(T_to_lidar, T_from_lidar) / scale

    def as_dict(self) -> dict[str, Any]:
        """The link as the links file writes it."""
        T = np.asarray(self.T_to_from, float)
        return {
            "from": self.from_,
            "to": self.to,
            "T_to_from": [[float(v) for v in row] for row in T],
            "quaternion_xyzw": [float(v) for v in quat_xyzw_from_T(T)],
            "translation": [float(v) for v in T[:3, 3]],
            "sigma_rotation_deg": float(self.sigma_rotation_deg),
            "sigma_translation_m": float(self.sigma_translation_m),
        }


def links_from_references(
    references: dict[str, FloatArray | None],
    sigma_rotation_deg: float,
    sigma_translation_m: float,
    source: str,
) -> list[CameraLink]:
    """Links from every camera to the first, from their reference extrinsics (only for sources
    whose references share one lidar calibration and differ by the camera-to-camera one, as
    KITTI's: :attr:`icpnp.dataset.Reader.stereo_links`)."""
    named = [(n, T) for n, T in references.items() if T is not None]
    if len(named) < 2:
        return []
    first, T_first = named[0]
    return [
        CameraLink(n, first, T @ invert_T(T_first), sigma_rotation_deg, sigma_translation_m, source)
        for n, T in named[1:]
    ]


def _number(entry: dict[str, Any], key: str, default: float, where: str) -> float:
    value = entry.get(key, default)
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{where}: {key} is not a number ({value!r})") from err
    if not (np.isfinite(v) and v > 0):
        raise DatasetError(f"{where}: {key} must be a positive number, got {value!r}")
    return v


def read_links(
    path: str | os.PathLike[str], sigma_rotation_deg: float, sigma_translation_m: float
) -> list[CameraLink]:
    """The links of a links file (or of a rig run's ``rig.yaml``); the sigmas are the defaults
    of links that state none.

    Raises:
        DatasetError: an unreadable file, no ``links`` list, or a bad entry (named).
    """
    p = Path(path)
    doc = read_yaml(p)
    items = doc.get("links") if isinstance(doc, dict) else None
    if not isinstance(items, list):
        raise DatasetError(f"{p}: no 'links' list (each entry: from, to, T_to_from)")
    out = []
    for k, entry in enumerate(items):
        where = f"{p}: links[{k}]"
        if not isinstance(entry, dict) or not all(
            isinstance(entry.get(n), str) and entry.get(n) for n in ("from", "to")
        ):
            raise DatasetError(f"{where}: needs 'from' and 'to' camera names")
        if "T_to_from" in entry:
            T = _as_T(entry["T_to_from"], "T_to_from", Path(where))
        elif "quaternion_xyzw" in entry and "translation" in entry:
            T = _as_pose(entry["quaternion_xyzw"], entry["translation"], "link", Path(where))
        else:
            raise DatasetError(f"{where}: needs T_to_from, or quaternion_xyzw and translation")
        try:
            out.append(
                CameraLink(
                    entry["to"],
                    entry["from"],
                    T,
                    _number(entry, "sigma_rotation_deg", sigma_rotation_deg, where),
                    _number(entry, "sigma_translation_m", sigma_translation_m, where),
                    str(p),
                )
            )
        except ConfigError as err:
            raise DatasetError(str(err)) from None
    return out
