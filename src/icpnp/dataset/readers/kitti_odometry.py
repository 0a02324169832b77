"""KITTI odometry sequences (``--format kitti-odometry``).

Layout, as KITTI ships the odometry benchmark::

    ROOT/sequences/SS/calib.txt              P0..P3 (3x4), Tr (3x4: velodyne -> rectified camera 0)
    ROOT/sequences/SS/times.txt              seconds since the sequence start, one line per frame
    ROOT/sequences/SS/image_K/NNNNNN.png     K = 0..3 (0, 1 grey; 2, 3 colour), rectified
    ROOT/sequences/SS/velodyne/NNNNNN.bin    float32 x y z reflectance
    ROOT/poses/SS.txt                        optional: camera 0's pose per frame (3x4 a line)

The path is the sequence folder ``sequences/SS`` (or ``ROOT`` when it holds one sequence). The
camera is ``ReadOptions.kitti_camera``: ``image_02`` (the default) reads ``image_2``, ``image_00``
reads ``image_0``, and so on. ``P_k = K [I | K^-1 p4]`` gives the rectified pinhole (no
distortion; size from the first image) and the reference extrinsic
``T_cam_lidar = [I | K^-1 p4] · Tr``. ``timestamp_ns`` is ``times.txt``'s (since the sequence
start, not the epoch). Scans get a ``ring`` field recovered from their point order.

KITTI's odometry scans are motion compensated (unlike raw drives): do not deskew them again.
Only the frames a mask source covers are read (all without one), at most ``max_frames`` of them,
evenly spaced, chosen before any scan or image is decoded.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.images import image_size_of, read_image
from icpnp.dataset.masks.sources import select_frames
from icpnp.dataset.readers.kitti import IMAGE_SUFFIXES, _files, _pick, camera_index, read_scan
from icpnp.dataset.readers.kitti_calib import get_matrix, read_calib_file, rigid, split_projection
from icpnp.dataset.types import Dataset, ReadOptions
from icpnp.errors import DatasetError
from icpnp.geometry import invert_T, orthonormalize_T

FloatArray = NDArray[np.float64]


def _sequence(path: Path) -> Path | None:
    """The sequence folder of ``path`` (itself, or ROOT's only ``sequences/SS``)."""
    if (path / "calib.txt").is_file() and (path / "velodyne").is_dir():
        return path
    seqs = (
        [p for p in sorted((path / "sequences").iterdir()) if (p / "calib.txt").is_file()]
        if (path / "sequences").is_dir()
        else []
    )
    return seqs[0] if len(seqs) == 1 else None


def looks_like_kitti_odometry(path: Path) -> bool:
    """True for an odometry sequence folder (calib.txt + velodyne/ + image_K/), or a root with
    one such ``sequences/SS``."""
    if not path.is_dir():
        return False
    seq = _sequence(path)
    return seq is not None and any((seq / f"image_{k}").is_dir() for k in range(4))


def read_odometry_times(path: Path) -> list[int]:
    """``times.txt``: nanoseconds since the sequence start, one per frame (line N = frame N)."""
    try:
        lines = path.read_text().split()
        return [round(float(v) * 1e9) for v in lines]
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: cannot read the frame times ({err})") from err
    except ValueError as err:
        raise DatasetError(f"{path}: a frame time is not a number of seconds") from err


def read_odometry_poses(path: str | os.PathLike[str]) -> list[FloatArray]:
    """``poses/SS.txt``: per frame, T_cam0start_cam0 (4, 4), camera 0's pose in its frame at the
    first frame (KITTI's ground truth, metres).

    Raises:
        DatasetError: unreadable, or a line without 12 numbers (named).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{p}: cannot read the poses ({err})") from err
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            v = np.array([float(x) for x in line.split()])
        except ValueError as err:
            raise DatasetError(f"{p}: line {lineno} holds a non-number") from err
        if v.size != 12:
            raise DatasetError(f"{p}: line {lineno} has {v.size} numbers, a pose has 12 (3x4)")
        out.append(np.vstack([v.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]]))
    return out


def odometry_lidar_poses(path: str | os.PathLike[str]) -> dict[str, FloatArray]:
    """The lidar's pose per frame stem, T_lidar0_lidar (4, 4): the sequence's ground-truth poses
    (camera 0, from ``poses/SS.txt`` beside ``sequences/``) moved to the velodyne by ``Tr``.
    Empty when the sequence has no pose file. For motion models and deskewing checks, never
    for the calibration itself (it derives from KITTI's reference extrinsic)."""
    seq = _sequence(Path(path))
    if seq is None:
        raise DatasetError(f"{path}: not a KITTI odometry sequence folder")
    pose_file = seq.parent.parent / "poses" / f"{seq.name}.txt"
    if not pose_file.is_file():
        return {}
    calib_file = seq / "calib.txt"
    Tr = get_matrix(read_calib_file(calib_file), "Tr", (3, 4), calib_file)
    T_cam0_lidar = rigid(Tr[:, :3], Tr[:, 3], "Tr", calib_file)
    T_lidar_cam0 = invert_T(T_cam0_lidar)
    stems = sorted(_files(seq / "velodyne", (".bin",)))
    poses = read_odometry_poses(pose_file)
    return {
        s: T_lidar_cam0 @ poses[int(s)] @ T_cam0_lidar
        for s in stems
        if s.isdigit() and int(s) < len(poses)
    }


def kitti_odometry_cameras(path: Path) -> list[str]:
    """The sequence's cameras (``image_K`` read as ``image_0K``)."""
    seq = _sequence(path)
    return [f"image_0{k}" for k in range(4) if seq is not None and (seq / f"image_{k}").is_dir()]


def kitti_odometry_stems(
    path: str | os.PathLike[str], options: ReadOptions | None = None
) -> list[str]:
    """The frames :func:`read_kitti_odometry` would read (before ``max_frames``), none decoded."""
    opts = options or ReadOptions()
    seq = _sequence(Path(path))
    if seq is None:
        raise DatasetError(f"{path}: not a KITTI odometry sequence")
    images = _files(seq / f"image_{camera_index(opts)}", IMAGE_SUFFIXES)
    scans = _files(seq / "velodyne", (".bin",))
    return select_frames(sorted(set(images) & set(scans)), dataclasses.replace(opts, stems=None))


def read_kitti_odometry(
    path: str | os.PathLike[str], options: ReadOptions | None = None
) -> Dataset:
    """Read a KITTI odometry sequence (see the module docstring).

    Returns:
        Frames of the chosen camera's images and the scans (velodyne frame, metres; a recovered
        ring field), the rectified camera (``options.camera`` replaces it) and the reference
        T_cam_lidar (4, 4).
    Raises:
        DatasetError: no sequence, a missing or malformed calib.txt or times.txt (named),
            images of different sizes, or no frame with both an image and a scan.
    """
    opts = options or ReadOptions()
    seq = _sequence(Path(path))
    if seq is None:
        raise DatasetError(
            f"{path}: not a KITTI odometry sequence (needs calib.txt and velodyne/, or "
            "sequences/SS/ holding them)"
        )
    index = camera_index(opts)
    cam = f"image_{index}"
    calib_file = seq / "calib.txt"
    calib = read_calib_file(calib_file)
    P = get_matrix(calib, f"P{index}", (3, 4), calib_file)
    Tr = get_matrix(calib, "Tr", (3, 4), calib_file)
    T_rect_lidar = rigid(Tr[:, :3], Tr[:, 3], "Tr", calib_file)
    images = _files(seq / cam, IMAGE_SUFFIXES)
    scans = _files(seq / "velodyne", (".bin",))
    if not images:
        raise DatasetError(f"{seq / cam}: no image (is --kitti-camera right?)")
    stems = _pick(sorted(set(images) & set(scans)), opts)
    if not stems:
        raise DatasetError(f"{seq}: no frame with both {cam}/<stem>.png and velodyne/<stem>.bin")
    width, height = image_size_of(images[stems[0]])
    camera, T_cam_rect = split_projection(P, width, height, calib_file, cam)
    what = f"the first image {images[stems[0]].name}"
    if opts.camera is not None:
        camera, what = read_camera_info(opts.camera), str(opts.camera)
    times_file = seq / "times.txt"
    times = read_odometry_times(times_file) if times_file.is_file() else None
    frames = []
    for stem in stems:
        frame = read_scan(scans[stem])
        frame.image = read_image(images[stem], (camera.width, camera.height), what)
        frame.sources.update(image=images[stem], calib=calib_file)
        if times is not None:
            if not stem.isdigit() or int(stem) >= len(times):
                raise DatasetError(f"{times_file}: no time for frame '{stem}' ({len(times)} lines)")
            frame.timestamp_ns = times[int(stem)]
        frames.append(frame)
    T_ref = orthonormalize_T(T_cam_rect @ T_rect_lidar)
    return Dataset(camera, frames, seq, T_ref)


__all__ = [
    "looks_like_kitti_odometry",
    "odometry_lidar_poses",
    "read_kitti_odometry",
    "read_odometry_poses",
]
