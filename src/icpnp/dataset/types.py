"""The typed dataset every reader returns: a camera and frames of lidar points, images and masks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.masks.boxes import Box
from icpnp.errors import ConfigError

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
            An object observed by a 2D box (in ``boxes``) has the filled box here.
        boxes: object name -> its 2D box, for the objects observed by a box instead of a mask
            (their outline is not known, only its extremes: the box's sides). A reader may
            fill it with a dataset's label boxes (KITTI label_2, mmdet3d instances) and no
            mask: :func:`~icpnp.dataset.masks.sources.apply_mask_sources` then makes them
            observations (filled masks) or GrabCut masks.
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
    boxes: dict[str, Box] = field(default_factory=dict)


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


@dataclass(frozen=True)
class ReadOptions:
    """What a reader may need beyond the path (``icpnp calibrate`` flags of the same names).

    Attributes:
        camera: a ROS camera_info YAML; replaces the intrinsics the source carries (or gives
            them, for sources that carry none).
        masks: a folder of masks for sources that carry none (bags, KITTI): ``<stem>.png``
            (one object) or ``<stem>/<name>.png`` (several), stems as the reader names frames.
        boxes: a 2D-box file (icpnp JSON/text, a detector's COCO-style JSON, or a KITTI label_2
            folder): each box is an observation of its own (its sides), or, with
            ``box_masks``, the prompt of a GrabCut mask.
        box_masks: turn ``boxes`` into masks by GrabCut on the image instead (the old way:
            GrabCut refuses many real boxes, and its masks have their own errors).
        mask_id: instance ids to take from instance-id mask PNGs (pixel value = id), each id an
            object named ``id<k>``; None = masks are binary (nonzero = object).
        lidar_topic: PointCloud2 topic of a bag (auto-detected when there is only one).
        image_topic: Image or CompressedImage topic of a bag (auto-detected when only one).
        camera_info_topic: CameraInfo topic of a bag (auto-detected when only one).
        mask_topic: a bag topic of mask images (mono8/16, nonzero or instance ids) paired like
            the images.
        max_offset_ms: largest lidar-image time offset accepted when pairing bag messages.
        kitti_camera: which KITTI camera: ``image_02`` (left colour, default), ``image_03``,
            ``image_00`` or ``image_01`` (grey).
        max_frames: keep at most this many frames, evenly spaced over the recording (first and
            last included); None = all. Readers of long recordings (bags) apply it before
            decoding, so a 10 Hz bag of thousands of scans stays small; see :meth:`keep`.
        stems: read only these frames (by the reader's stems; None = all): a long recording
            read a window at a time (:func:`icpnp.dataset.readers.stream.stream_frames`) by
            the readers that list their frames (:attr:`icpnp.dataset.Reader.stems`).
    """

    camera: Path | None = None
    masks: Path | None = None
    boxes: Path | None = None
    box_masks: bool = False
    mask_id: tuple[int, ...] | None = None
    lidar_topic: str | None = None
    image_topic: str | None = None
    camera_info_topic: str | None = None
    mask_topic: str | None = None
    max_offset_ms: float = 5.0
    kitti_camera: str = "image_02"
    max_frames: int | None = None
    stems: tuple[str, ...] | None = None

    def keep(self, n: int) -> list[int]:
        """Indices (ascending) of the frames :attr:`max_frames` keeps out of ``n`` candidates.

        Keeping again from the kept frames keeps them all, so applying it twice is harmless.

        Raises:
            ConfigError: ``max_frames`` is below 1.
        """
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"max_frames must be at least 1, got {self.max_frames}")
        if self.max_frames is None or n <= self.max_frames:
            return list(range(n))
        if self.max_frames == 1:
            return [0]
        return sorted({round(i * (n - 1) / (self.max_frames - 1)) for i in range(self.max_frames)})
