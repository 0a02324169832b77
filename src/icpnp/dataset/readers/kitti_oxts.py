"""KITTI raw drives' ego motion and sweep timing, for deskewing (:mod:`icpnp.deskew`).

``oxts/data/<stem>.txt`` holds one OXTS packet (30 numbers, described in
``oxts/dataformat.txt``): among them the velocity ``vf vl vu`` (m/s, forward-left-up, parallel
to the earth's surface) and the angular rates ``wf wl wu`` (rad/s) of the IMU. With
``calib_imu_to_velo.txt`` (IMU -> velodyne) they give the lidar's body velocity.
``velodyne_points/timestamps_start.txt``, ``timestamps.txt`` and ``timestamps_end.txt`` give each
sweep's start, its facing-forward instant (the cameras' trigger) and its end.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.readers.kitti import find_raw_calib, read_timestamps
from icpnp.dataset.readers.kitti_calib import get_matrix, read_calib_file, rigid
from icpnp.deskew import EgoMotion, motion_from_velocities
from icpnp.errors import DatasetError

FloatArray = NDArray[np.float64]

IMU_TO_VELO = "calib_imu_to_velo.txt"
OXTS_FIELDS = (
    *("lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu"),
    *("ax", "ay", "az", "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu"),
    *("pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode", "orimode"),
)
"""The 30 values of an OXTS packet, in order (KITTI's dataformat.txt)."""


def read_oxts(path: str | os.PathLike[str]) -> dict[str, float]:
    """One OXTS packet: field name -> value (see :data:`OXTS_FIELDS`).

    Raises:
        DatasetError: unreadable, or not 30 numbers (named).
    """
    p = Path(path)
    try:
        values = [float(v) for v in p.read_text().split()]
    except FileNotFoundError as err:
        raise DatasetError(f"{p}: no such OXTS file") from err
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{p}: cannot read the OXTS packet ({err})") from err
    except ValueError as err:
        raise DatasetError(f"{p}: the OXTS packet holds a non-number") from err
    if len(values) != len(OXTS_FIELDS):
        raise DatasetError(f"{p}: {len(values)} values, an OXTS packet has {len(OXTS_FIELDS)}")
    return dict(zip(OXTS_FIELDS, values, strict=True))


def imu_to_velo(drive: Path) -> FloatArray:
    """T_velo_imu (4, 4) from ``calib_imu_to_velo.txt`` in the drive or its date folder."""
    path = find_raw_calib(drive, IMU_TO_VELO)
    calib = read_calib_file(path)
    R = get_matrix(calib, "R", (3, 3), path)
    t = get_matrix(calib, "T", (3, 1), path)[:, 0]
    return rigid(R, t, "R", path)


def raw_ego_motion(drive: str | os.PathLike[str], stem: str) -> EgoMotion:
    """The lidar's body velocity at frame ``stem`` of a raw drive, from its OXTS packet."""
    d = Path(drive)
    o = read_oxts(d / "oxts" / "data" / f"{stem}.txt")
    return motion_from_velocities(
        [o["vf"], o["vl"], o["vu"]], [o["wf"], o["wl"], o["wu"]], imu_to_velo(d)
    )


@dataclass(frozen=True)
class SweepTiming:
    """One raw sweep's times, nanoseconds since the epoch (KITTI's stamps read as UTC).

    Attributes:
        start_ns: the sweep starts (the lidar faces the rear). forward_ns: it faces forward and
            triggers the cameras. end_ns: it ends (the next sweep's start).
    """

    start_ns: int
    forward_ns: int
    end_ns: int

    @property
    def sweep_s(self) -> float:
        """The sweep's duration, seconds."""
        return (self.end_ns - self.start_ns) / 1e9


def raw_sweep_timing(drive: str | os.PathLike[str], stem: str) -> SweepTiming:
    """The timing of frame ``stem``'s sweep from ``velodyne_points/timestamps*.txt``.

    Raises:
        DatasetError: a missing file, or no stamp for the frame (an empty line: a missing scan).
    """
    folder = Path(drive) / "velodyne_points"
    stamps = []
    for name in ("timestamps_start.txt", "timestamps.txt", "timestamps_end.txt"):
        lines = read_timestamps(folder / name)
        k = int(stem) if stem.isdigit() else -1
        if not 0 <= k < len(lines) or lines[k] is None:
            raise DatasetError(f"{folder / name}: no stamp for frame '{stem}'")
        stamps.append(int(lines[k]))  # type: ignore[arg-type]
    return SweepTiming(*stamps)


__all__ = [
    "OXTS_FIELDS",
    "SweepTiming",
    "imu_to_velo",
    "raw_ego_motion",
    "raw_sweep_timing",
    "read_oxts",
]
