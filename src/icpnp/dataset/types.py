"""The typed dataset every reader returns: a camera and frames of lidar points, images and masks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.pointcloud import PointCloud

SINGLE_OBJECT = "object"
"""Object name given to ``masks/<stem>.png`` (one object per frame)."""


@dataclass
class Frame:
    """One synchronized lidar scan and camera image, and what is known of the objects in it.

    Attributes:
        stem: the frame's name (file stem shared by its lidar scan, image and masks).
        cloud: the whole lidar scan, points in the lidar frame (metres) with per-point fields.
        masks: object name -> (H, W) bool mask, True on the object's pixels. An object keeps its
            name across frames (``masks/<stem>/<name>.png``; ``"object"`` for ``masks/<stem>.png``).
        image: (H, W, 3) uint8 BGR image, or None when the dataset has masks only.
        object_clouds: object name -> the object's own lidar points, when the user supplies them
            (``objects/<stem>.pcd`` or ``objects/<stem>/<name>.pcd``); extraction is skipped then.
        timestamp_ns: acquisition time when known.
        sources: what was read for this frame (kind -> path), for messages.
    """

    stem: str
    cloud: PointCloud
    masks: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    image: NDArray[np.uint8] | None = None
    object_clouds: dict[str, PointCloud] = field(default_factory=dict)
    timestamp_ns: int | None = None
    sources: dict[str, Path] = field(default_factory=dict)


@dataclass
class Dataset:
    """A camera and its frames.

    Attributes:
        camera: intrinsics and distortion of the camera that took the images and masks.
        frames: frames in stem order.
        root: the folder (or file) it was read from, if any.
        T_cam_lidar_reference: (4, 4) a reference extrinsic the source carries (KITTI, a simulator
            truth), never used by the calibration itself; None when unknown.
    """

    camera: Camera
    frames: list[Frame]
    root: Path | None = None
    T_cam_lidar_reference: NDArray[np.float64] | None = None

    def object_names(self) -> list[str]:
        """Every object name that has a mask in some frame, sorted."""
        return sorted({name for f in self.frames for name in f.masks})

    def n_observations(self) -> int:
        """Number of (frame, object) pairs with a mask."""
        return sum(len(f.masks) for f in self.frames)
