"""The icpnp folder layout (a public contract: users and outside tools write it)::

    DATA/camera.yaml                        ROS camera_info YAML
    DATA/lidar/<stem>.pcd|.ply|.bin|.npy    one scan per frame (.bin = KITTI float32 x y z i)
    DATA/images/<stem>.png|.jpg             optional when masks are given
    DATA/masks/<stem>.png                   nonzero = the target object
    DATA/masks/<stem>/<name>.png            or several objects in one frame, one file each
                                            (with --mask-id: instance-id PNGs, objects id<k>)
    DATA/objects/<stem>.pcd                 optional: the object's own lidar points (any cloud
    DATA/objects/<stem>/<name>.pcd          format); when given, extraction is skipped for it

Frames pair by stem. A scan without masks is skipped with a warning; masks without a scan too.
With ``--masks`` or ``--boxes`` masks/ is not needed (nor read): those sources give the masks.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import read_camera_info, write_camera_info
from icpnp.dataset.files import atomic_write_bytes
from icpnp.dataset.masks import (
    check_ids_seen,
    check_mask_ids,
    read_mask_file,
    select_frames,
)
from icpnp.dataset.pointcloud import PointCloud, read_point_cloud, write_point_cloud
from icpnp.dataset.types import SINGLE_OBJECT, Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError

log = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".pcd", ".ply", ".bin", ".npy")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def looks_like_folder_layout(path: Path) -> bool:
    """True when ``path`` is a folder with camera.yaml and a lidar/ folder."""
    return path.is_dir() and (path / "camera.yaml").is_file() and (path / "lidar").is_dir()


def _by_stem(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    found: dict[str, Path] = {}
    if not folder.is_dir():
        return found
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in suffixes and not p.name.startswith("."):
            if p.stem in found:
                raise DatasetError(
                    f"{p}: two files for frame '{p.stem}' ({found[p.stem].name}, {p.name})"
                )
            found[p.stem] = p
    return found


def read_mask(path: Path, camera: Camera) -> NDArray[np.bool_]:
    """A binary mask PNG: nonzero (in any channel) = object. Checks size and emptiness."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot read the mask image (missing, corrupt or not an image)")
    if img.ndim == 3 and img.shape[2] == 4 and not img[:, :, :3].any():
        mask = img[:, :, 3] != 0  # an alpha-only mask
    else:
        mask = img[:, :, :3].any(axis=2) if img.ndim == 3 else img != 0
    if mask.shape != (camera.height, camera.width):
        raise DatasetError(
            f"{path}: mask is {mask.shape[1]}x{mask.shape[0]} but camera.yaml says "
            f"{camera.width}x{camera.height}"
        )
    if not mask.any():
        raise DatasetError(
            f"{path}: mask is empty (no nonzero pixel); remove it or fix the segmentation"
        )
    return np.asarray(mask, dtype=bool)


def read_image(path: Path, camera: Camera) -> NDArray[np.uint8]:
    """A colour image (BGR uint8) of the camera's size."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{path}: cannot read the image (missing, corrupt or not an image)")
    if img.shape[:2] != (camera.height, camera.width):
        raise DatasetError(
            f"{path}: image is {img.shape[1]}x{img.shape[0]} but camera.yaml says "
            f"{camera.width}x{camera.height}"
        )
    return np.asarray(img, dtype=np.uint8)


def _masks_of(
    root: Path, stem: str, camera: Camera, mask_id: tuple[int, ...] | None = None
) -> tuple[dict[str, NDArray[np.bool_]], dict[str, Path]]:
    # the same (case-insensitive) suffix match that found the frame's masks in read_folder
    single = _by_stem(root / "masks", IMAGE_SUFFIXES).get(stem)
    folder = root / "masks" / stem
    if single is not None and folder.is_dir():
        raise DatasetError(f"{folder}: both {single.name} and a folder of masks for frame '{stem}'")
    files = {SINGLE_OBJECT: single} if single is not None else _by_stem(folder, IMAGE_SUFFIXES)
    masks, sources = {}, {}
    for name, p in files.items():
        if mask_id is None:
            found = {name: read_mask(p, camera)}
        else:  # instance-id PNGs: one object id<k> per requested id present in the file
            found = read_mask_file(p, camera.width, camera.height, mask_id, name)
        masks.update(found)
        sources.update({f"mask:{key}": p for key in found})
    return masks, sources


def _object_clouds_of(root: Path, stem: str, names: list[str] | None) -> dict[str, PointCloud]:
    """Object clouds of a frame; each must have a mask among ``names`` (None: not checked, the
    masks come later from a mask source, which keeps the clouds of its objects)."""
    base = root / "objects"
    if not base.is_dir():
        return {}
    out: dict[str, PointCloud] = {}
    single = _by_stem(base, CLOUD_SUFFIXES).get(stem)
    per_name = _by_stem(base / stem, CLOUD_SUFFIXES)
    if single is not None:
        per_name = {SINGLE_OBJECT: single, **per_name}
    for name, p in per_name.items():
        if names is not None and name not in names:
            raise DatasetError(f"{p}: object cloud '{name}' has no mask in frame '{stem}'")
        out[name] = read_point_cloud(p)
    return out


def _own_mask_stems(root: Path, scans: dict[str, Path]) -> list[str]:
    """Stems with both a scan and masks/ entries (the others are logged and skipped)."""
    mask_stems = set(_by_stem(root / "masks", IMAGE_SUFFIXES))
    if (root / "masks").is_dir():
        mask_stems |= {p.name for p in (root / "masks").iterdir() if p.is_dir()}
    for stem in sorted(set(scans) - mask_stems):
        log.warning("%s: no mask for this scan; frame '%s' skipped", scans[stem], stem)
    for stem in sorted(mask_stems - set(scans)):
        log.warning("%s: masks without a lidar scan; frame '%s' skipped", root / "masks", stem)
    return sorted(set(scans) & mask_stems)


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
    camera = read_camera_info(opts.camera or root / "camera.yaml")
    if not (root / "lidar").is_dir():
        raise DatasetError(f"{root / 'lidar'}: missing folder of lidar scans")
    scans = _by_stem(root / "lidar", CLOUD_SUFFIXES)
    images = _by_stem(root / "images", IMAGE_SUFFIXES)
    own = opts.masks is None and opts.boxes is None
    if own and opts.mask_id is not None:
        check_mask_ids(opts.mask_id)
    frames, seen = [], set()
    for stem in _own_mask_stems(root, scans) if own else select_frames(sorted(scans), opts):
        masks, sources = _masks_of(root, stem, camera, opts.mask_id) if own else ({}, {})
        seen |= set(masks)
        if own and not masks:
            what = "none of the requested instance ids" if opts.mask_id else "empty mask folder"
            log.warning("%s: %s; frame '%s' skipped", root / "masks" / stem, what, stem)
            continue
        cloud = read_point_cloud(scans[stem])
        if len(cloud) == 0:
            raise DatasetError(f"{scans[stem]}: the scan has no valid point")
        image = read_image(images[stem], camera) if stem in images else None
        sources["lidar"] = scans[stem]
        if stem in images:
            sources["image"] = images[stem]
        objects = _object_clouds_of(root, stem, list(masks) if own else None)
        frames.append(Frame(stem, cloud, masks, image, objects, None, sources))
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


def _png(img: NDArray[np.uint8]) -> bytes:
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
            atomic_write_bytes(root / "images" / f"{f.stem}.png", _png(f.image))
        single = list(f.masks) == [SINGLE_OBJECT]
        for name, mask in f.masks.items():
            p = root / "masks" / (f"{f.stem}.png" if single else f"{f.stem}/{name}.png")
            atomic_write_bytes(p, _png(mask.astype(np.uint8) * 255))
        for name, cloud in f.object_clouds.items():
            p = root / "objects" / (f"{f.stem}.pcd" if single else f"{f.stem}/{name}.pcd")
            p.parent.mkdir(parents=True, exist_ok=True)
            write_point_cloud(p, cloud)
    return root
