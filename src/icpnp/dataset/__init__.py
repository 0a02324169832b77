"""Dataset readers and writers: on-disk layouts -> :class:`Dataset` (camera + frames).

Readers are registered by name in :data:`READERS`; :func:`load_dataset` picks one by ``format`` or
by asking each reader whether it recognises the path.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.limits import dataset_budget
from icpnp.dataset.masks.sources import apply_mask_sources
from icpnp.dataset.readers.calibanything import looks_like_calibanything, read_calibanything
from icpnp.dataset.readers.folder import (
    folder_stems,
    looks_like_folder_layout,
    read_folder,
    write_folder,
)
from icpnp.dataset.readers.kitti import (
    kitti_object_cameras,
    kitti_raw_cameras,
    kitti_raw_stems,
    looks_like_kitti_object,
    looks_like_kitti_raw,
    read_kitti_object,
    read_kitti_raw,
)
from icpnp.dataset.readers.kitti360 import (
    kitti360_cameras,
    kitti360_stems,
    looks_like_kitti360,
    read_kitti360,
)
from icpnp.dataset.readers.kitti_odometry import (
    kitti_odometry_cameras,
    kitti_odometry_stems,
    looks_like_kitti_odometry,
    read_kitti_odometry,
)
from icpnp.dataset.readers.mmdet3d import looks_like_mmdet3d, mmdet3d_cameras, read_mmdet3d
from icpnp.dataset.readers.rosbag import looks_like_rosbag, read_rosbag, rosbag_cameras
from icpnp.dataset.readers.sustech import looks_like_sustech, read_sustech, sustech_cameras
from icpnp.dataset.types import SINGLE_OBJECT, Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError


@dataclass(frozen=True)
class Reader:
    """A dataset format: a name, a detector and a read function.

    ``cameras`` lists the cameras a source holds (None: one camera), each read by
    :meth:`camera_options`. ``stereo_links``: the relative pose of two cameras' reference
    extrinsics is the dataset's own camera-to-camera calibration (KITTI's stereo rectification),
    measured without the lidar, so a rig may use it as a known link.
    """

    name: str
    detect: Callable[[Path], bool]
    read: Callable[[Path, ReadOptions], Dataset]
    description: str
    cameras: Callable[[Path, ReadOptions], list[str]] | None = None
    stereo_links: bool = False
    stems: Callable[[Path, ReadOptions], list[str]] | None = None
    """The frames the reader would read, listed without decoding any (None: the reader cannot
    list them cheaply); with :attr:`ReadOptions.stems` a long recording is read a window at a
    time (:func:`icpnp.dataset.readers.stream.stream_frames`)."""

    def camera_options(self, options: ReadOptions, camera: str) -> ReadOptions:
        """``options`` reading camera ``camera`` (a bag's image topic; else ``kitti_camera``)."""
        if self.name == "rosbag":
            return dataclasses.replace(options, image_topic=camera)
        return dataclasses.replace(options, kitti_camera=camera)


def _read_calibanything(path: Path, options: ReadOptions) -> Dataset:
    """A CalibAnything frame; ``options.camera`` replaces the K and D of its calib.txt."""
    dataset = read_calibanything(path)
    if options.camera is None:
        return dataset
    camera = read_camera_info(options.camera)
    frame = dataset.frames[0]
    if frame.image is not None and frame.image.shape[:2] != (camera.height, camera.width):
        raise DatasetError(
            f"{frame.sources.get('image', path)}: image is {frame.image.shape[1]}x"
            f"{frame.image.shape[0]} but {options.camera} says {camera.width}x{camera.height}"
        )
    return dataclasses.replace(dataset, camera=camera)


READERS: dict[str, Reader] = {
    "folder": Reader(
        "folder",
        looks_like_folder_layout,
        lambda p, o: read_folder(p, o),
        "camera.yaml + lidar/ + masks/ (+ images/, objects/, times.txt): the icpnp layout",
        stems=lambda p, o: folder_stems(p, o),
    ),
    "calibanything": Reader(
        "calibanything",
        looks_like_calibanything,
        _read_calibanything,
        "one CalibAnything frame folder: calib.txt (K, D, T) + calib.pcd + calib.jpg|png + masks/",
    ),
    "rosbag": Reader(
        "rosbag",
        looks_like_rosbag,
        lambda p, o: read_rosbag(p, o),
        "ROS1 .bag, ROS2 bag folder (sqlite3 or mcap) or .db3/.mcap file: PointCloud2 + Image/"
        "CompressedImage + CameraInfo topics paired by stamp (needs icpnp[ros])",
        lambda p, o: rosbag_cameras(p, o),
    ),
    "kitti-raw": Reader(
        "kitti-raw",
        looks_like_kitti_raw,
        lambda p, o: read_kitti_raw(p, o),
        "KITTI raw drive folder ..._sync/: image_02/data/*.png + velodyne_points/data/*.bin, "
        "calib_cam_to_cam.txt + calib_velo_to_cam.txt there or in the date folder "
        "(--kitti-camera picks image_00..03); masks from --masks/--boxes",
        lambda p, o: kitti_raw_cameras(p),
        stereo_links=True,
        stems=lambda p, o: kitti_raw_stems(p, o),
    ),
    "kitti-object": Reader(
        "kitti-object",
        looks_like_kitti_object,
        lambda p, o: read_kitti_object(p, o),
        "KITTI object folder (velodyne/, image_2/, calib/, label_2/; or one frame's file in it; "
        "or flat <stem>.bin/.png/.txt): one calib for all frames read; the label_2 boxes are "
        "the observations unless --masks/--boxes",
        lambda p, o: kitti_object_cameras(p),
        stereo_links=True,
    ),
    "kitti-odometry": Reader(
        "kitti-odometry",
        looks_like_kitti_odometry,
        lambda p, o: read_kitti_odometry(p, o),
        "KITTI odometry sequence sequences/SS/ (or its root): calib.txt (P0..P3, Tr) + "
        "image_K/*.png + velodyne/*.bin + times.txt (--kitti-camera image_02 reads image_2); "
        "scans are motion compensated; masks from --masks/--boxes",
        lambda p, o: kitti_odometry_cameras(p),
        stereo_links=True,
        stems=lambda p, o: kitti_odometry_stems(p, o),
    ),
    "kitti360": Reader(
        "kitti360",
        looks_like_kitti360,
        lambda p, o: read_kitti360(p, o),
        "KITTI-360 root (calibration/, data_2d_raw/DRIVE/image_00/data_rect, data_3d_raw/DRIVE/"
        "velodyne_points) or a drive folder: rectified perspective image_00 (or --kitti-camera "
        "image_01); masks from --masks/--boxes",
        lambda p, o: kitti360_cameras(p),
        stereo_links=True,
        stems=lambda p, o: kitti360_stems(p, o),
    ),
    "sustech": Reader(
        "sustech",
        looks_like_sustech,
        lambda p, o: read_sustech(p, o),
        "SUSTechPOINTS scene (lidar/*.pcd, camera/<cam>/*.jpg, calib/camera/<cam>.json, "
        "label/*.json): --kitti-camera front (default), left, right...; masks from --masks/--boxes",
        lambda p, o: sustech_cameras(p),
    ),
    "mmdet3d": Reader(
        "mmdet3d",
        looks_like_mmdet3d,
        lambda p, o: read_mmdet3d(p, o),
        "mmdetection3d info .pkl (or a folder with one) and the scans/images beside it: "
        "cam2img + lidar2cam per camera (CAM_FRONT/CAM2 by default, --kitti-camera CAM_BACK...); "
        "its 2D boxes are the observations unless --masks/--boxes",
        lambda p, o: mmdet3d_cameras(p),
    ),
}
"""Registered formats, by the name ``--format`` accepts."""


def load_dataset(
    path: str | os.PathLike[str], format: str | None = None, options: ReadOptions | None = None
) -> Dataset:
    """Read a dataset.

    Args:
        path: a dataset folder (or file, for formats that are files).
        format: one of :data:`READERS`; detected from the path when None.
        options: reader options (topics, mask sources, camera override); defaults when None.
            The mask sources (``masks``, ``boxes``) apply to every reader's frames
            (:func:`icpnp.dataset.masks.sources.apply_mask_sources`), then ``max_frames``
            keeps evenly spaced frames (readers of long recordings apply it before decoding too).

    Everything decoded (images, masks, scans) counts against one budget,
    :data:`icpnp.dataset.limits.MAX_DATASET_BYTES`.

    Raises:
        DatasetError: unknown format, unrecognised layout, or a bad file (named in the message).
    """
    with dataset_budget():
        return _load(Path(path), format, options or ReadOptions())


def _load(p: Path, format: str | None, opts: ReadOptions) -> Dataset:
    return _finish(reader_of(p, format).read(p, opts), opts)


def reader_of(path: str | os.PathLike[str], format: str | None = None) -> Reader:
    """The reader of ``format``, or the one that recognises ``path``.

    Raises:
        DatasetError: no such path, an unknown format, or a layout no reader recognises.
    """
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder")
    if format is not None:
        if format not in READERS:
            raise DatasetError(
                f"unknown dataset format {format!r}; choose one of {', '.join(READERS)}"
            )
        return READERS[format]
    for reader in READERS.values():
        if reader.detect(p):
            return reader
    if p.is_dir() and any((p / n).exists() for n in ("camera.yaml", "lidar", "masks")):
        # an incomplete icpnp layout: let the reader name what is missing
        return READERS["folder"]
    raise DatasetError(
        f"{p}: not a recognised dataset (the icpnp layout needs camera.yaml and lidar/ and "
        "masks/ folders)"
    )


def list_cameras(
    path: str | os.PathLike[str], format: str | None = None, options: ReadOptions | None = None
) -> list[str]:
    """The cameras a source holds, by the names a rig gives them (KITTI ``image_00`` ..
    ``image_03``, nuScenes ``CAM_FRONT`` ..., SUSTech ``front`` ..., a bag's image topics).

    Raises:
        DatasetError: the path cannot be read, or its format has one camera only (named).
    """
    reader = reader_of(path, format)
    if reader.cameras is None:
        raise DatasetError(f"{path}: a {reader.name} dataset holds one camera, not a rig")
    return reader.cameras(Path(path), options or ReadOptions())


def _finish(dataset: Dataset, options: ReadOptions) -> Dataset:
    """The mask sources applied, then at most ``max_frames`` evenly spaced frames kept."""
    dataset = apply_mask_sources(dataset, options)
    keep = options.keep(len(dataset.frames))
    if len(keep) == len(dataset.frames):
        return dataset
    return dataclasses.replace(dataset, frames=[dataset.frames[i] for i in keep])


__all__ = [
    "READERS",
    "SINGLE_OBJECT",
    "Dataset",
    "Frame",
    "ReadOptions",
    "Reader",
    "list_cameras",
    "load_dataset",
    "reader_of",
    "write_folder",
]
