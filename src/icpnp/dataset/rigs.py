"""Reading a rig: one lidar and several cameras from one source (``icpnp calibrate-rig``).

Every reader with :attr:`~icpnp.dataset.Reader.cameras` lists the cameras of its source
(:func:`~icpnp.dataset.list_cameras`); :func:`load_rig` reads each of them as its own
:class:`~icpnp.dataset.types.Dataset` (the same scans, that camera's images and masks).

Mask and box sources of a rig hold one entry per camera, named by :func:`camera_folder_name`:

- ``masks``: a folder with a subfolder per camera (``masks/image_02/<stem>.png``);
- ``boxes``: a folder with a box file per camera (``boxes/front.json``, ``.txt``) or a KITTI
  ``label_2`` folder per camera (``boxes/image_02/``).

A camera without an entry is read as its source gives it (mmdet3d's own boxes, a bag's mask
topic).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset import list_cameras, load_dataset, reader_of
from icpnp.dataset.links import CameraLink, links_from_references
from icpnp.dataset.types import Dataset, ReadOptions
from icpnp.errors import DatasetError

log = logging.getLogger(__name__)

BOX_SUFFIXES = (".json", ".txt")


def camera_folder_name(camera: str) -> str:
    """A camera's name as a file or folder name (a bag topic ``/cam/left/image_raw`` ->
    ``cam_left_image_raw``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", camera).strip("_") or "camera"


@dataclass
class RigData:
    """A rig as read: camera name -> its dataset, in the source's camera order.

    Attributes:
        datasets: camera name -> the dataset of that camera.
        stereo_links: links from the source's own camera-to-camera calibration, measured
            without the lidar (KITTI's stereo rectification); empty for other sources.
        reader: the format that read it.
    """

    datasets: dict[str, Dataset]
    stereo_links: list[CameraLink] = field(default_factory=list)
    reader: str = ""

    @property
    def references(self) -> dict[str, NDArray[np.float64] | None]:
        """camera name -> the reference extrinsic its source carries (None: none)."""
        return {n: d.T_cam_lidar_reference for n, d in self.datasets.items()}


def _camera_sources(
    name: str, options: ReadOptions, masks: Path | None, boxes: Path | None
) -> ReadOptions:
    """``options`` with camera ``name``'s entries of the rig's mask and box sources."""
    key = camera_folder_name(name)
    mask_dir = masks / key if masks is not None and (masks / key).is_dir() else None
    box_src = None
    if boxes is not None:
        found = [boxes / f"{key}{s}" for s in BOX_SUFFIXES] + [boxes / key]
        box_src = next((p for p in found if p.exists()), None)
    return dataclasses.replace(options, masks=mask_dir, boxes=box_src)


def load_rig(
    path: str | os.PathLike[str],
    cameras: Sequence[str] | None = None,
    format: str | None = None,
    options: ReadOptions | None = None,
    *,
    masks: str | os.PathLike[str] | None = None,
    boxes: str | os.PathLike[str] | None = None,
    link_sigma_rotation_deg: float = 0.05,
    link_sigma_translation_m: float = 0.002,
) -> RigData:
    """Read every camera of a rig (see the module docstring).

    Args:
        path: a source with several cameras (KITTI raw/odometry/KITTI-360, SUSTech, an
            mmdetection3d nuScenes pkl, a ROS bag).
        cameras: which cameras (the source's names); None: every one it holds.
        format / options: as for :func:`~icpnp.dataset.load_dataset` (the camera choice is
            the rig's, per camera).
        masks / boxes: the rig's mask and box sources (one entry per camera).
        link_sigma_rotation_deg / link_sigma_translation_m: sigmas of the stereo links.
    Raises:
        DatasetError: the source has one camera, a named camera it does not have, a mask or box
            source that is not a folder, or a camera that cannot be read (named).
    """
    opts = options or ReadOptions()
    reader = reader_of(path, format)
    have = list_cameras(path, reader.name, opts)
    if not have:
        raise DatasetError(f"{path}: no camera found in this {reader.name} source")
    chosen = list(cameras) if cameras else have
    unknown = [c for c in chosen if c not in have]
    if unknown:
        raise DatasetError(
            f"{path}: no camera {', '.join(map(repr, unknown))}; it has {', '.join(have)}"
        )
    if len(set(chosen)) != len(chosen):
        raise DatasetError(f"{path}: a camera is named twice in {', '.join(chosen)}")
    for what, src in (("masks", masks), ("boxes", boxes)):
        if src is not None and not Path(src).is_dir():
            raise DatasetError(
                f"{src}: a rig's {what} must be a folder with one entry per camera "
                f"({', '.join(camera_folder_name(c) for c in chosen)})"
            )
    datasets = {}
    for name in chosen:
        o = _camera_sources(
            name,
            reader.camera_options(opts, name),
            Path(masks) if masks else None,
            Path(boxes) if boxes else None,
        )
        if (masks or boxes) and o.masks is None and o.boxes is None:
            log.warning("camera %s: no entry in the rig's masks or boxes", name)
        datasets[name] = load_dataset(path, reader.name, o)
    rig = RigData(datasets, reader=reader.name)
    if reader.stereo_links:
        rig.stereo_links = links_from_references(
            rig.references,
            link_sigma_rotation_deg,
            link_sigma_translation_m,
            f"{path} (the dataset's camera-to-camera calibration)",
        )
    return rig
