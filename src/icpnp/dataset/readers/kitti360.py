"""KITTI-360 drives (``--format kitti360``), perspective cameras.

Layout, as KITTI-360 ships it::

    ROOT/calibration/perspective.txt        S_rect_0K, R_rect_0K, P_rect_0K (K = 0, 1)
    ROOT/calibration/calib_cam_to_velo.txt  12 numbers, no key: T_velo_cam00 (camera 0 -> velodyne)
    ROOT/calibration/calib_cam_to_pose.txt  image_0K: 12 numbers, camera K -> vehicle (for image_01)
    ROOT/data_2d_raw/DRIVE/image_0K/data_rect/NNNNNNNNNN.png   + image_0K/timestamps.txt
    ROOT/data_3d_raw/DRIVE/velodyne_points/data/NNNNNNNNNN.bin + velodyne_points/timestamps.txt

The path is ``ROOT`` (with one drive) or a drive folder ``ROOT/data_3d_raw/DRIVE`` or
``ROOT/data_2d_raw/DRIVE``. The camera is ``ReadOptions.kitti_camera``: ``image_00`` (the left
perspective camera; also what the default ``image_02`` means here, since KITTI-360's image_02/03
are fisheyes, not read yet) or ``image_01``. Images are the rectified ``data_rect`` ones, so the
camera is the pinhole ``K = P_rect_0K[:, :3]`` without distortion, of size ``S_rect_0K``.

The reference extrinsic is the chain KITTI-360's devkit uses (``TrVeloToRect``):
``T_cam_lidar = [R_rect_00 0; 0 1] · inv(T_velo_cam00)`` for image_00 (calib_cam_to_velo.txt
is camera -> velodyne: used without inverting it, it puts garbage on the image); for image_01,
``R_rect_01 · inv(T_velo_cam00 · inv(T_pose_cam00) · T_pose_cam01)``.

``timestamp_ns`` is the camera's (``timestamps.txt`` covers the whole drive: line N is frame N).
Scans get a ``ring`` field recovered from their point order. Only the frames a mask source
covers are read (all without one), at most ``max_frames`` of them, evenly spaced, chosen before
any scan or image is decoded (a drive has ~11,000 frames).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.images import read_image
from icpnp.dataset.masks.sources import select_frames
from icpnp.dataset.readers.kitti import (
    IMAGE_SUFFIXES,
    _files,
    _pick,
    _stamp_of,
    read_scan,
    read_timestamps,
)
from icpnp.dataset.readers.kitti_calib import get_matrix, read_calib_file, rigid, split_projection
from icpnp.dataset.types import Dataset, ReadOptions
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import invert_T, orthonormalize_T

FloatArray = NDArray[np.float64]

CAMERAS = ("image_00", "image_01")
"""The perspective cameras this reader reads."""
PERSPECTIVE, CAM_TO_VELO, CAM_TO_POSE = (
    "perspective.txt",
    "calib_cam_to_velo.txt",
    "calib_cam_to_pose.txt",
)


def _layout(path: Path) -> tuple[Path, str] | None:
    """(ROOT, DRIVE) of a KITTI-360 root with one drive or of a drive folder."""
    if path.parent.name in ("data_2d_raw", "data_3d_raw"):
        root, drive = path.parent.parent, path.name
    else:
        root = path
        drives = (
            sorted(p.name for p in (root / "data_3d_raw").iterdir() if p.is_dir())
            if (root / "data_3d_raw").is_dir()
            else []
        )
        if len(drives) != 1:
            return None
        drive = drives[0]
    if not (root / "calibration").is_dir():
        return None
    return root, drive


def looks_like_kitti360(path: Path) -> bool:
    """True for a KITTI-360 root (calibration/, data_3d_raw/ with one drive) or drive folder."""
    if not path.is_dir():
        return False
    found = _layout(path)
    return (
        found is not None
        and (found[0] / "data_3d_raw" / found[1] / "velodyne_points" / "data").is_dir()
    )


def _camera_name(options: ReadOptions) -> str:
    if options.kitti_camera == "image_02":  # the default: the left perspective camera
        return "image_00"
    if options.kitti_camera not in CAMERAS:
        raise ConfigError(
            f"KITTI-360 camera {options.kitti_camera!r} is not read: choose image_00 or image_01 "
            "(perspective; the fisheyes image_02/03 are not supported yet)"
        )
    return options.kitti_camera


def read_rigid_line(path: Path) -> FloatArray:
    """A file holding one 3x4 rigid transform as 12 numbers without a key (calib_cam_to_velo)."""
    try:
        numbers = path.read_text().split()
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: no such calibration file") from err
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: cannot read the calibration file ({err})") from err
    try:
        v = np.array([float(x) for x in numbers])
    except ValueError as err:
        raise DatasetError(
            f"{path}: holds a non-number (expected 12 numbers, a 3x4 transform)"
        ) from err
    if v.size not in (12, 16):
        raise DatasetError(f"{path}: {v.size} numbers, expected 12 (a 3x4 transform)")
    M = v.reshape(-1, 4)[:3]
    return rigid(M[:, :3], M[:, 3], "the transform", path)


def kitti360_calibration(root: Path, cam: str) -> tuple[Camera, FloatArray]:
    """The rectified camera (``image_00`` or ``image_01``) and its reference T_cam_lidar (4, 4),
    from ``ROOT/calibration`` (see the module docstring)."""
    k = CAMERAS.index(cam)
    persp = root / "calibration" / PERSPECTIVE
    calib = read_calib_file(persp)
    P = get_matrix(calib, f"P_rect_0{k}", (3, 4), persp)
    size = get_matrix(calib, f"S_rect_0{k}", (1, 2), persp)[0]
    R_rect = rigid(
        get_matrix(calib, f"R_rect_0{k}", (3, 3), persp), np.zeros(3), f"R_rect_0{k}", persp
    )
    T_velo_cam0 = read_rigid_line(root / "calibration" / CAM_TO_VELO)
    T_velo_cam = T_velo_cam0
    if k == 1:
        to_pose = root / "calibration" / CAM_TO_POSE
        poses = read_calib_file(to_pose)
        T_pose = {
            n: np.vstack([get_matrix(poses, n, (3, 4), to_pose), [0.0, 0.0, 0.0, 1.0]])
            for n in ("image_00", "image_01")
        }
        T_velo_cam = T_velo_cam0 @ invert_T(T_pose["image_00"]) @ T_pose["image_01"]
    # P_rect = K [I | 0] in the devkit's use: the rectified camera is reached through R_rect
    camera, _ = split_projection(P[:, :3], round(size[0]), round(size[1]), persp, cam)
    return camera, orthonormalize_T(R_rect @ invert_T(T_velo_cam))


def kitti360_cameras(path: Path) -> list[str]:
    """The drive's perspective cameras that have rectified images (``image_00``, ``image_01``)."""
    found = _layout(path)
    if found is None:
        return []
    root, drive = found
    return [c for c in CAMERAS if (root / "data_2d_raw" / drive / c / "data_rect").is_dir()]


def kitti360_stems(path: str | os.PathLike[str], options: ReadOptions | None = None) -> list[str]:
    """The frames :func:`read_kitti360` would read (before ``max_frames``), none decoded."""
    opts = options or ReadOptions()
    found = _layout(Path(path))
    if found is None:
        raise DatasetError(f"{path}: not a KITTI-360 drive")
    root, drive = found
    cam = _camera_name(opts)
    images = _files(root / "data_2d_raw" / drive / cam / "data_rect", IMAGE_SUFFIXES)
    scans = _files(root / "data_3d_raw" / drive / "velodyne_points" / "data", (".bin",))
    return select_frames(sorted(set(images) & set(scans)), dataclasses.replace(opts, stems=None))


def read_kitti360(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read a KITTI-360 drive's perspective camera and scans (see the module docstring).

    Returns:
        Frames of the chosen camera's rectified images and the scans (velodyne frame, metres; a
        recovered ring field), the camera (``options.camera`` replaces it) and the reference
        T_cam_lidar (4, 4).
    Raises:
        ConfigError: a fisheye or unknown camera.
        DatasetError: no KITTI-360 layout, a missing or malformed calibration file (named), an
            image whose size is not S_rect's, or no frame with both an image and a scan.
    """
    opts = options or ReadOptions()
    found = _layout(Path(path))
    if found is None:
        raise DatasetError(
            f"{path}: not a KITTI-360 drive (needs calibration/ and data_3d_raw/DRIVE/; pass the "
            "drive folder when there are several drives)"
        )
    root, drive = found
    cam = _camera_name(opts)
    camera, T_ref = kitti360_calibration(root, cam)
    what = f"S_rect_0{cam[-1]} in {root / 'calibration' / PERSPECTIVE}"
    if opts.camera is not None:
        camera, what = read_camera_info(opts.camera), str(opts.camera)
    image_dir = root / "data_2d_raw" / drive / cam / "data_rect"
    scan_dir = root / "data_3d_raw" / drive / "velodyne_points" / "data"
    images, scans = _files(image_dir, IMAGE_SUFFIXES), _files(scan_dir, (".bin",))
    if not images:
        raise DatasetError(f"{image_dir}: no image")
    stems = _pick(sorted(set(images) & set(scans)), opts)
    if not stems:
        raise DatasetError(f"{root}: no frame with both {cam}/data_rect/<stem>.png and a scan")
    stamp_file = image_dir.parent / "timestamps.txt"
    if not stamp_file.is_file():
        stamp_file = scan_dir.parent / "timestamps.txt"
    stamps = read_timestamps(stamp_file) if stamp_file.is_file() else []
    frames = []
    for stem in stems:
        frame = read_scan(scans[stem])
        frame.image = read_image(images[stem], (camera.width, camera.height), what)
        frame.sources.update(image=images[stem], calib=root / "calibration")
        frame.timestamp_ns = _stamp_of(stem, stamp_file if stamps else None, stamps)
        frames.append(frame)
    return Dataset(camera, frames, root, T_ref)


__all__ = ["kitti360_calibration", "looks_like_kitti360", "read_kitti360"]
