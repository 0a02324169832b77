"""The icpnp folder layout (a public contract: users and outside tools write it)::

    DATA/camera.yaml                        ROS camera_info YAML
    DATA/lidar/<stem>.pcd|.ply|.bin|.npy    one scan per frame (.bin = KITTI float32 x y z i)
    DATA/images/<stem>.png|.jpg             optional when masks are given
    DATA/masks/<stem>.png                   nonzero = the target object
    DATA/masks/<stem>/<name>.png            or several objects in one frame, one file each
                                            (with --mask-id: instance-id PNGs, objects id<k>)
    DATA/objects/<stem>.pcd                 optional: the object's own lidar points (any cloud
    DATA/objects/<stem>/<name>.pcd          format); when given, extraction is skipped for it
    DATA/times.txt                          optional: "<stem> <time_ns>" per line, each frame's
                                            acquisition time (nanoseconds)

Frames pair by stem. A scan without masks is skipped with a warning; masks without a scan too.
With ``--masks`` or ``--boxes`` masks/ is not needed (nor read): those sources give the masks.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import read_camera_info, write_camera_info
from icpnp.dataset.clouds.pointcloud import PointCloud, read_point_cloud, write_point_cloud
from icpnp.dataset.files import atomic_write_bytes
from icpnp.dataset.images import IMAGE_SUFFIXES, by_stem, read_image
from icpnp.dataset.listing import cached_listing
from icpnp.dataset.masks.sources import (
    check_ids_seen,
    check_mask_ids,
    mask_entries,
    read_entry_masks,
    select_frames,
)
from icpnp.dataset.types import SINGLE_OBJECT, Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError

log = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".pcd", ".ply", ".bin", ".npy")


def looks_like_folder_layout(path: Path) -> bool:
    """True when ``path`` is a folder with camera.yaml and a lidar/ folder."""
    return path.is_dir() and (path / "camera.yaml").is_file() and (path / "lidar").is_dir()


def _masks_of(
    entries: list[tuple[str, Path]], camera: Camera, source: str, mask_id: tuple[int, ...] | None
) -> tuple[dict[str, NDArray[np.bool_]], dict[str, Path]]:
    return read_entry_masks(entries, camera.width, camera.height, mask_id, source)


def _object_clouds_of(root: Path, stem: str, names: list[str] | None) -> dict[str, PointCloud]:
    """Object clouds of a frame; each must have a mask among ``names`` (None: not checked, the
    masks come later from a mask source, which keeps the clouds of its objects)."""
    base = root / "objects"
    if not base.is_dir():
        return {}
    out: dict[str, PointCloud] = {}
    single = by_stem(base, CLOUD_SUFFIXES).get(stem)
    per_name = by_stem(base / stem, CLOUD_SUFFIXES)
    if single is not None:
        per_name = {SINGLE_OBJECT: single, **per_name}
    for name, p in per_name.items():
        if names is not None and name not in names:
            raise DatasetError(f"{p}: object cloud '{name}' has no mask in frame '{stem}'")
        out[name] = read_point_cloud(p)
    return out


def _own_mask_stems(
    root: Path, scans: dict[str, Path], mask_stems: set[str], only: tuple[str, ...] | None
) -> list[str]:
    """Stems with both a scan and masks/ entries (the others are logged and skipped), of
    ``only`` when given (a window of a long recording: only its frames are logged)."""
    scan_stems = set(scans) if only is None else set(scans) & set(only)
    masked = mask_stems if only is None else mask_stems & set(only)
    for stem in sorted(scan_stems - masked):
        log.warning("%s: no mask for this scan; frame '%s' skipped", scans[stem], stem)
    for stem in sorted(masked - set(scans)):
        log.warning("%s: masks without a lidar scan; frame '%s' skipped", root / "masks", stem)
    return sorted(scan_stems & masked)


def read_folder(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read a dataset in the folder layout (see the module docstring).

    ``options.camera`` replaces camera.yaml when given. With a mask source (``options.masks``
    or ``options.boxes``, applied by :func:`icpnp.dataset.load_dataset`) masks/ is not read: the
    frames are the scans that source covers.
    """
    root = Path(path)
    opts = options or ReadOptions()
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder")
    camera_file = Path(opts.camera or root / "camera.yaml")
    camera = read_camera_info(camera_file)
    if not (root / "lidar").is_dir():
        raise DatasetError(f"{root / 'lidar'}: missing folder of lidar scans")
    scans = by_stem(root / "lidar", CLOUD_SUFFIXES)
    images = by_stem(root / "images", IMAGE_SUFFIXES)
    own = opts.masks is None and opts.boxes is None
    if own and opts.mask_id is not None:
        check_mask_ids(opts.mask_id)
    entries = mask_entries(root / "masks", required=False) if own else {}
    stems = (
        _own_mask_stems(root, scans, set(entries), opts.stems)
        if own
        else select_frames(sorted(scans), opts)
    )
    if own:  # the frames max_frames keeps are known: read only those (applying it again keeps all)
        stems = [stems[i] for i in opts.keep(len(stems))]
    times = read_times(root / TIMES_FILE)
    frames, seen = [], set()
    size = (camera.width, camera.height)
    for stem in stems:
        masks, sources = (
            _masks_of(entries[stem], camera, str(camera_file), opts.mask_id) if own else ({}, {})
        )
        seen |= set(masks)
        if own and not masks:
            what = "none of the requested instance ids" if opts.mask_id else "empty mask folder"
            log.warning("%s: %s; frame '%s' skipped", root / "masks" / stem, what, stem)
            continue
        cloud = read_point_cloud(scans[stem])
        if len(cloud) == 0:
            raise DatasetError(f"{scans[stem]}: the scan has no valid point")
        image = read_image(images[stem], size, str(camera_file)) if stem in images else None
        sources["lidar"] = scans[stem]
        if stem in images:
            sources["image"] = images[stem]
        objects = _object_clouds_of(root, stem, list(masks) if own else None)
        frames.append(Frame(stem, cloud, masks, image, objects, times.get(stem), sources))
    if opts.stems is not None:  # a window of a long recording: it may have no usable frame
        return Dataset(camera, frames, root)
    if own and opts.mask_id is not None:
        check_ids_seen(root / "masks", opts.mask_id, seen)
    if not frames and not own:
        given = " and ".join(str(p) for p in (opts.masks, opts.boxes) if p is not None)
        raise DatasetError(f"{given}: no frame of the dataset gets a mask (none of {root})")
    if not frames:
        raise DatasetError(
            f"{root}: no frame has both lidar/<stem>.{{pcd,ply,bin,npy}} and masks/<stem>.png "
            "(or masks/<stem>/<name>.png)"
        )
    return Dataset(camera, frames, root)


TIMES_FILE = "times.txt"
"""Optional file of the folder layout: each frame's time, ``<stem> <time_ns>`` per line."""


@cached_listing
def read_times(path: Path) -> dict[str, int]:
    """The frame times of a ``times.txt`` (stem -> nanoseconds); empty when there is none.

    Raises:
        DatasetError: a line that is not ``<stem> <integer nanoseconds>`` (named with its number).
    """
    if not path.is_file():
        return {}
    from icpnp.dataset.limits import read_text

    out: dict[str, int] = {}
    for k, line in enumerate(read_text(path).splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            if len(parts) != 2:
                raise ValueError
            out[parts[0]] = int(parts[1])
        except ValueError:
            raise DatasetError(
                f"{path}: line {k}: expected '<stem> <time_ns>', got {line.strip()[:60]!r}"
            ) from None
    return out


def folder_stems(path: str | os.PathLike[str], options: ReadOptions | None = None) -> list[str]:
    """The frames :func:`read_folder` would read (before ``max_frames``), without decoding any:
    the scans with masks (or those the mask sources cover)."""
    root = Path(path)
    opts = options or ReadOptions()
    if not (root / "lidar").is_dir():
        raise DatasetError(f"{root / 'lidar'}: missing folder of lidar scans")
    scans = by_stem(root / "lidar", CLOUD_SUFFIXES)
    if opts.masks is None and opts.boxes is None:
        entries = mask_entries(root / "masks", required=False)
        return sorted(set(scans) & set(entries))
    return select_frames(sorted(scans), dataclasses.replace(opts, stems=None))


def png_bytes(img: NDArray[np.uint8]) -> bytes:
    """A PNG file's bytes of an image (grey or BGR)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise DatasetError("cannot encode a PNG image")
    return bytes(buf.tobytes())


def write_folder(dataset: Dataset, path: str | os.PathLike[str]) -> Path:
    """Write a dataset in the folder layout (scans as binary PCD, masks 0/255 PNG)."""
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    write_camera_info(root / "camera.yaml", dataset.camera)
    (root / "lidar").mkdir(exist_ok=True)
    for f in dataset.frames:
        write_point_cloud(root / "lidar" / f"{f.stem}.pcd", f.cloud)
        if f.image is not None:
            atomic_write_bytes(root / "images" / f"{f.stem}.png", png_bytes(f.image))
        single = list(f.masks) == [SINGLE_OBJECT]
        for name, mask in f.masks.items():
            p = root / "masks" / (f"{f.stem}.png" if single else f"{f.stem}/{name}.png")
            atomic_write_bytes(p, png_bytes(mask.astype(np.uint8) * 255))
        for name, cloud in f.object_clouds.items():
            p = root / "objects" / (f"{f.stem}.pcd" if single else f"{f.stem}/{name}.pcd")
            p.parent.mkdir(parents=True, exist_ok=True)
            write_point_cloud(p, cloud)
    return root
