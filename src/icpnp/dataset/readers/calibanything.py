"""CalibAnything's sample layout (github.com/OpenCalib/CalibAnything, ``data/<name>/``)::

    FRAME/calib.pcd          the lidar scan (any cloud format icpnp reads; PCD in the samples)
    FRAME/calib.jpg|.png     the raw (distorted) camera image
    FRAME/calib.txt          K: 9 numbers (3x3 row-major), D: 4 or 5 numbers (OpenCV k1 k2 p1 p2
                             [k3], plumb_bob), T: 12 numbers (3x4 row-major, p_cam = T p_lidar)
    FRAME/masks/NNN.png      segment masks (SAM's automatic masks), nonzero = the segment

One folder is one frame. Masks are named by their file stem (``"004"``); which segment is the
target is up to the caller (``mask_names``). ``T`` becomes the dataset's reference extrinsic.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.clouds.pointcloud import read_point_cloud
from icpnp.dataset.images import IMAGE_SUFFIXES, read_image, read_mask
from icpnp.dataset.limits import read_text
from icpnp.dataset.readers.folder import CLOUD_SUFFIXES
from icpnp.dataset.types import Dataset, Frame
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import is_rigid

CALIB_FILE = "calib.txt"
"""Name of the calibration text file in a frame folder."""

_CALIB_KEYS = {"K": (9,), "D": (4, 5), "T": (12,)}
"""Key -> accepted counts of numbers on its line."""


def looks_like_calibanything(path: Path) -> bool:
    """True when ``path`` is a folder with calib.txt and a calib.<cloud> scan."""
    p = Path(path)
    return (
        p.is_dir()
        and (p / CALIB_FILE).is_file()
        and any((p / f"calib{s}").is_file() for s in CLOUD_SUFFIXES)
    )


def read_calib_txt(
    path: str | os.PathLike[str],
) -> tuple[NDArray[np.float64], tuple[float, ...], NDArray[np.float64]]:
    """Parse a CalibAnything ``calib.txt``.

    Returns:
        K: (3, 3) intrinsic matrix, pixels.
        D: 4 or 5 plumb_bob coefficients (OpenCV k1 k2 p1 p2 [k3]), as written.
        T_cam_lidar: (4, 4) the reference extrinsic (p_cam = T p_lidar), metres.
    Raises:
        DatasetError: the file is missing or unreadable, a line is malformed, a key is missing,
            repeated or has the wrong count of numbers, or T is not rigid.
    """
    path = Path(path)
    text = read_text(path, what="calibration file")
    values: dict[str, list[float]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or key not in _CALIB_KEYS:
            raise DatasetError(
                f"{path}: line {lineno} is not 'K: ...', 'D: ...' or 'T: ...': {line.strip()!r}"
            )
        if key in values:
            raise DatasetError(f"{path}: line {lineno} repeats key {key}")
        try:
            numbers = [float(x) for x in rest.split()]
        except ValueError as err:
            raise DatasetError(f"{path}: line {lineno} ({key}) holds a non-number") from err
        if len(numbers) not in _CALIB_KEYS[key] or not np.all(np.isfinite(numbers)):
            counts = " or ".join(str(n) for n in _CALIB_KEYS[key])
            raise DatasetError(
                f"{path}: line {lineno}: {key} must hold {counts} finite numbers, "
                f"got {len(numbers)}"
            )
        values[key] = numbers
    missing = [k for k in _CALIB_KEYS if k not in values]
    if missing:
        raise DatasetError(f"{path}: missing line(s) {', '.join(missing)} (expected K, D and T)")
    T = np.vstack([np.reshape(values["T"], (3, 4)), [0.0, 0.0, 0.0, 1.0]])
    if not is_rigid(T, tol=1e-3):
        raise DatasetError(f"{path}: T is not a rigid transform (rotation not orthonormal)")
    return np.reshape(values["K"], (3, 3)), tuple(values["D"]), T


def _only_file(folder: Path, suffixes: tuple[str, ...], what: str) -> Path:
    found = [
        p
        for p in sorted(folder.iterdir())
        if p.is_file() and p.stem == "calib" and p.suffix.lower() in suffixes
    ]
    if not found:
        raise DatasetError(f"{folder}: no calib{{{','.join(suffixes)}}} {what}")
    if len(found) > 1:
        raise DatasetError(f"{folder}: several {what}s ({', '.join(p.name for p in found)})")
    return found[0]


def _mask_files(folder: Path, mask_names: list[str] | None) -> dict[str, Path]:
    base = folder / "masks"
    files = (
        {p.stem: p for p in sorted(base.iterdir()) if p.is_file() and p.suffix.lower() == ".png"}
        if base.is_dir()
        else {}
    )
    if not files:
        raise DatasetError(f"{base}: no mask PNG (masks/NNN.png)")
    if mask_names is None:
        return files
    unknown = [n for n in mask_names if n not in files]
    if unknown:
        raise DatasetError(
            f"{base}: no mask named {', '.join(unknown)}; masks are {', '.join(files)}"
        )
    return {n: files[n] for n in mask_names}


def read_calibanything(
    folder: str | os.PathLike[str], mask_names: list[str] | None = None
) -> Dataset:
    """Read one CalibAnything frame folder (see the module docstring).

    Args:
        folder: the frame folder (holds calib.txt, calib.pcd, calib.jpg|png, masks/).
        mask_names: mask file stems to keep (e.g. ``["004"]``); None keeps every mask.
    Returns:
        A dataset with one frame (stem = the folder name): the whole scan (lidar frame, metres),
        the BGR image, masks by file stem ((H, W) bool), a plumb_bob camera from K and D whose
        size is the image's, and ``T_cam_lidar_reference`` (4, 4) = T.
    Raises:
        DatasetError: a missing or bad file (named in the message), or an unknown mask name
            (the message lists the masks there are).
    """
    root = Path(folder)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder")
    calib = root / CALIB_FILE
    if not calib.is_file():
        raise DatasetError(f"{calib}: no such file (CalibAnything frames hold K, D and T there)")
    K, D, T_cam_lidar = read_calib_txt(calib)
    image_path = _only_file(root, IMAGE_SUFFIXES, "image")
    image = read_image(image_path)
    height, width = image.shape[:2]
    try:
        camera = Camera(width, height, K, "plumb_bob", D, name=root.name)
    except ConfigError as err:
        raise DatasetError(f"{calib}: {err}") from err
    scan_path = _only_file(root, CLOUD_SUFFIXES, "lidar scan")
    cloud = read_point_cloud(scan_path)
    if len(cloud) == 0:
        raise DatasetError(f"{scan_path}: the scan has no valid point")
    sources = {"lidar": scan_path, "image": image_path, "calib": calib}
    masks = {}
    for name, p in _mask_files(root, mask_names).items():
        masks[name] = read_mask(p, width, height, source=image_path.name)
        sources[f"mask:{name}"] = p
    frame = Frame(root.name, cloud, masks, image, {}, None, sources)
    return Dataset(camera, [frame], root, T_cam_lidar)
