"""KITTI readers: raw drives and the object benchmark (calibration files in
:mod:`icpnp.dataset.readers.kitti_calib`).

KITTI raw drive (``--format kitti-raw``)::

    DATE/calib_cam_to_cam.txt             (or in the drive folder itself)
    DATE/calib_velo_to_cam.txt
    DATE/DATE_drive_NNNN_sync/image_0K/data/<stem>.png       K = 0..3, timestamps.txt beside data/
    DATE/DATE_drive_NNNN_sync/velodyne_points/data/<stem>.bin   float32 x y z reflectance

The camera is ``ReadOptions.kitti_camera`` (``image_02``, the left colour camera, by default;
``image_03``, or the grey ``image_00``/``image_01``, read as BGR): a rectified pinhole from
P_rect_0K and S_rect_0K. Frames pair the image and the scan of one file stem (``0000000000``);
``timestamp_ns`` comes from the camera's ``timestamps.txt`` (the velodyne's when it has none; read
as UTC: KITTI writes local time without a zone).

KITTI object benchmark (``--format kitti-object``)::

    ROOT/velodyne/<stem>.bin    ROOT/image_2/<stem>.png    ROOT/calib/<stem>.txt
    ROOT/label_2/<stem>.txt

(``image_3`` with ``--kitti-camera image_03``), or a flat folder ``<stem>.bin``, ``<stem>.png``,
``<stem>.txt`` (the calib, or only a projection matrix as mmdetection3d's demo, which gives no
reference extrinsic; a flat folder with an mmdetection3d ``.pkl`` is detected as ``mmdet3d``).
Object frames are unrelated scenes from different drives, each with its own calib file, while a
calibration needs one rig: frames whose calibrations differ are an error
(``velodyne/<stem>.bin`` or ``calib/<stem>.txt`` as the path reads that one frame; mask and box
sources select frames too, and frames that share a calib read together). Without ``--masks`` or
``--boxes``, the ``label_2`` boxes (image_2 only) are the observations (:attr:`Frame.boxes`;
GrabCut masks inside them with ``--box-masks``, :mod:`icpnp.dataset.masks.boxes`), objects named
``<Type>-<k>``.

Both readers read only the frames a given mask source (``--masks``, ``--boxes``) covers (a drive
has hundreds of scans), at most ``ReadOptions.max_frames`` of them (evenly spaced), and expose
the reference extrinsic as ``Dataset.T_cam_lidar_reference``. KITTI's scans have no ring field:
each scan gets one recovered from its point order (laser by laser; :mod:`icpnp.rings`). Raw
drives' scans are not motion compensated (:mod:`icpnp.deskew`). A ``timestamps.txt`` line left
empty (KITTI's missing scans) is a frame without a stamp: line N stays frame N.
"""

from __future__ import annotations

import calendar
import dataclasses
import logging
import os
import re
from datetime import datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.clouds.pointcloud import read_point_cloud
from icpnp.dataset.images import image_size_of, read_image
from icpnp.dataset.limits import read_text
from icpnp.dataset.listing import cached_listing
from icpnp.dataset.masks.boxes import read_label_2_file
from icpnp.dataset.masks.sources import select_frames
from icpnp.dataset.readers.kitti_calib import object_calibration, raw_calibration, split_projection
from icpnp.dataset.readers.scanlines import with_scan_lines
from icpnp.dataset.types import Dataset, Frame, ReadOptions
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import orthonormalize_T

log = logging.getLogger(__name__)

KITTI_CAMERAS = ("image_00", "image_01", "image_02", "image_03")
"""Values of ``ReadOptions.kitti_camera`` (index = KITTI camera number)."""
CAM_TO_CAM, VELO_TO_CAM = "calib_cam_to_cam.txt", "calib_velo_to_cam.txt"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
OBJECT_FOLDERS = ("velodyne", "calib", "label_2", "image_0", "image_1", "image_2", "image_3")
_STAMP = re.compile(r"^(\d{4}-\d{2}-\d{2}) (\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?$")


def camera_index(options: ReadOptions) -> int:
    """KITTI camera number of ``options.kitti_camera`` (``image_02`` -> 2)."""
    if options.kitti_camera not in KITTI_CAMERAS:
        raise ConfigError(
            f"unknown KITTI camera {options.kitti_camera!r}; choose {', '.join(KITTI_CAMERAS)}"
        )
    return KITTI_CAMERAS.index(options.kitti_camera)


@cached_listing
def _files(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    if not folder.is_dir():
        return {}
    return {
        p.stem: p
        for p in sorted(folder.iterdir())
        if p.is_file() and p.suffix.lower() in suffixes and not p.name.startswith(".")
    }


def read_scan(path: Path) -> Frame:
    """A frame holding one KITTI velodyne scan (no image yet), with a ``ring`` field recovered
    from the point order (:func:`icpnp.dataset.readers.scanlines.with_scan_lines`)."""
    cloud = read_point_cloud(path)
    if len(cloud) == 0:
        raise DatasetError(f"{path}: the scan has no valid point")
    return Frame(path.stem, with_scan_lines(cloud), sources={"lidar": path})


def _pick(stems: list[str], options: ReadOptions, only: str | None = None) -> list[str]:
    """The frames to read: ``only``, else those a mask source covers, then ``max_frames``."""
    chosen = [s for s in stems if s == only] if only is not None else select_frames(stems, options)
    return [chosen[i] for i in options.keep(len(chosen))]


# --- raw drives -------------------------------------------------------------------------------


def looks_like_kitti_raw(path: Path) -> bool:
    """True for a KITTI raw drive folder (velodyne_points/data and an image_0K/data folder)."""
    return (
        path.is_dir()
        and (path / "velodyne_points" / "data").is_dir()
        and any((path / c / "data").is_dir() for c in KITTI_CAMERAS)
    )


def find_raw_calib(drive: Path, name: str) -> Path:
    """A raw calibration file in the drive folder or its parent (the date folder)."""
    for folder in (drive, drive.parent):
        if (folder / name).is_file():
            return folder / name
    raise DatasetError(
        f"{drive}: no {name} in the drive folder or in {drive.parent} (KITTI keeps it in the "
        "date folder)"
    )


def parse_timestamp_ns(text: str) -> int | None:
    """``2011-09-26 13:02:25.964389445`` as nanoseconds since the epoch (read as UTC)."""
    m = _STAMP.match(text.strip())
    if m is None:
        return None
    try:
        day = datetime.strptime(m.group(1), "%Y-%m-%d")
    except ValueError:
        return None
    h, mi, s = (int(m.group(k)) for k in (2, 3, 4))
    seconds = calendar.timegm(day.timetuple()) + 3600 * h + 60 * mi + s
    return seconds * 1_000_000_000 + int((m.group(5) or "0").ljust(9, "0"))


@cached_listing
def read_timestamps(path: Path) -> list[int | None]:
    """The timestamps of a KITTI ``timestamps.txt``, nanoseconds; line N is frame N (0-based).

    An empty line is a frame without a stamp (None): KITTI leaves the lines of missing scans
    empty (drive 2011_09_26_0009's velodyne stamps, frames 177-180), and skipping them would
    shift every later frame's stamp.
    """
    lines = read_text(path, what="timestamps file").splitlines()
    out: list[int | None] = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            out.append(None)
            continue
        ns = parse_timestamp_ns(line)
        if ns is None:
            raise DatasetError(
                f"{path}: line {lineno} is not 'YYYY-MM-DD hh:mm:ss.fffffffff': {line.strip()!r}"
            )
        out.append(ns)
    return out


def _raw_stamps(drive: Path, cam: str) -> tuple[Path | None, list[int | None]]:
    for p in (drive / cam / "timestamps.txt", drive / "velodyne_points" / "timestamps.txt"):
        if p.is_file():
            return p, read_timestamps(p)
    return None, []


def _stamp_of(stem: str, path: Path | None, stamps: list[int | None]) -> int | None:
    if path is None:
        return None
    if not stem.isdigit() or int(stem) >= len(stamps):
        raise DatasetError(
            f"{path}: no timestamp for frame '{stem}' ({len(stamps)} lines; frame stems are "
            "line indices)"
        )
    return stamps[int(stem)]


def kitti_raw_cameras(path: Path) -> list[str]:
    """The drive's cameras (``image_00`` .. ``image_03`` with a ``data`` folder)."""
    return [c for c in KITTI_CAMERAS if (path / c / "data").is_dir()]


def _raw_files(drive: Path, cam: str) -> tuple[dict[str, Path], dict[str, Path]]:
    """A drive's images of camera ``cam`` and its scans, by stem."""
    images = _files(drive / cam / "data", IMAGE_SUFFIXES)
    return images, _files(drive / "velodyne_points" / "data", (".bin",))


def kitti_raw_stems(path: str | os.PathLike[str], options: ReadOptions | None = None) -> list[str]:
    """The frames :func:`read_kitti_raw` would read (before ``max_frames``), none decoded."""
    opts = options or ReadOptions()
    images, scans = _raw_files(Path(path), KITTI_CAMERAS[camera_index(opts)])
    return select_frames(sorted(set(images) & set(scans)), dataclasses.replace(opts, stems=None))


def read_kitti_raw(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read a KITTI raw drive folder (see the module docstring).

    Returns:
        Frames of the chosen camera's images and the scans (velodyne frame, metres), the
        rectified camera (``options.camera`` replaces it when given) and the reference
        extrinsic T_cam_lidar (4, 4).
    Raises:
        DatasetError: a missing calibration file or folder, a malformed file (named), an image
            whose size is not S_rect's, or no frame with both an image and a scan.
    """
    drive, opts = Path(path), options or ReadOptions()
    index = camera_index(opts)
    cam = KITTI_CAMERAS[index]
    if not looks_like_kitti_raw(drive):
        raise DatasetError(
            f"{drive}: not a KITTI raw drive (needs velodyne_points/data/ and {cam}/data/)"
        )
    cc = find_raw_calib(drive, CAM_TO_CAM)
    camera, T_cam_lidar = raw_calibration(cc, find_raw_calib(drive, VELO_TO_CAM), index)
    what = f"S_rect_0{index} in {cc}"
    if opts.camera is not None:
        camera, what = read_camera_info(opts.camera), str(opts.camera)
    images, scans = _raw_files(drive, cam)
    if not images:
        raise DatasetError(f"{drive / cam / 'data'}: no image (is --kitti-camera right?)")
    unpaired = sorted(set(images) ^ set(scans))
    if unpaired:
        log.warning("%s: %d files without their image or scan skipped", drive, len(unpaired))
    stamp_file, stamps = _raw_stamps(drive, cam)
    frames = []
    for stem in _pick(sorted(set(images) & set(scans)), opts):
        frame = read_scan(scans[stem])
        frame.image = read_image(images[stem], (camera.width, camera.height), what)
        frame.sources.update(image=images[stem], calib=cc)
        frame.timestamp_ns = _stamp_of(stem, stamp_file, stamps)
        frames.append(frame)
    if not frames:
        raise DatasetError(f"{drive}: no frame with both {cam}/data/<stem>.png and a scan")
    return Dataset(camera, frames, drive, T_cam_lidar)


# --- object benchmark -------------------------------------------------------------------------


def _flat_stems(folder: Path) -> set[str]:
    bins, txts = _files(folder, (".bin",)), _files(folder, (".txt",))
    return set(bins) & set(txts) & set(_files(folder, IMAGE_SUFFIXES))


def _object_root(path: Path) -> tuple[Path, str | None]:
    """The object folder and, for a path to one frame's file, that frame's stem."""
    if path.is_file() and path.parent.name in OBJECT_FOLDERS:
        return path.parent.parent, path.stem
    if path.is_file():
        return path.parent, path.name.split(".")[0]
    return path, None


def looks_like_kitti_object(path: Path) -> bool:
    """True for a KITTI object folder (velodyne/ + calib/), a file in one, or a flat folder of
    ``<stem>.bin`` + ``<stem>.txt`` + ``<stem>.png`` without an mmdetection3d ``.pkl``."""
    root, only = _object_root(path)
    if (root / "velodyne").is_dir() and (root / "calib").is_dir():
        return only is None or path.parent.name in OBJECT_FOLDERS
    if not root.is_dir() or any(root.glob("*.pkl")):
        return False  # mmdetection3d's info file describes such a folder: the mmdet3d reader
    stems = _flat_stems(root)
    return bool(stems) and (only is None or only in stems)


def _object_files(root: Path, index: int) -> tuple[dict[str, Path], ...]:
    if (root / "velodyne").is_dir():
        labels = _files(root / "label_2", (".txt",)) if index == 2 else {}
        return (
            _files(root / "velodyne", (".bin",)),
            _files(root / f"image_{index}", IMAGE_SUFFIXES),
            _files(root / "calib", (".txt",)),
            labels,
        )
    flat = _flat_stems(root)  # once: per .txt file it made reading a big folder quadratic
    return (
        _files(root, (".bin",)),
        _files(root, IMAGE_SUFFIXES),
        {s: p for s, p in _files(root, (".txt",)).items() if s in flat},
        {},
    )


def _one_rig(
    stems: list[str], calibs: dict[str, Path], index: int
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    first = stems[0]
    P, T = object_calibration(calibs[first], index)
    for stem in stems[1:]:
        P2, T2 = object_calibration(calibs[stem], index)
        same_T = (T is None and T2 is None) or (
            T is not None and T2 is not None and np.array_equal(T, T2)
        )
        if not (np.array_equal(P, P2) and same_T):
            raise DatasetError(
                f"{calibs[stem]}: frame '{stem}' has another calibration than frame '{first}' "
                "(KITTI object frames come from different drives; one calibration needs one "
                "rig): read one frame (its velodyne/<stem>.bin as the path), or only frames that "
                "share a calib (select them with --masks or --boxes)"
            )
    return P, T


def kitti_object_cameras(path: Path) -> list[str]:
    """The object folder's cameras (``image_2`` / ``image_3`` read as ``image_02`` /
    ``image_03``); a flat folder has one."""
    root, _ = _object_root(path)
    found = [f"image_0{k}" for k in (2, 3) if (root / f"image_{k}").is_dir()]
    return found or ["image_02"]


def read_kitti_object(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read KITTI object frames (see the module docstring).

    Args:
        path: the object folder (``training/``), a flat folder, or one frame's file in it.
        options: ``kitti_camera`` (image_02/image_03), ``camera`` (replaces K), mask sources.
    Returns:
        The frames (scans in the velodyne frame, metres; BGR images; label_2 GrabCut masks when
        no mask source is given), the rectified camera and the reference extrinsic (None for a
        projection-only calib).
    Raises:
        DatasetError: frames with different calibrations, a malformed or missing file (named),
            images of different sizes, or no frame with a scan, an image and a calib.
    """
    root, only = _object_root(Path(path))
    opts = options or ReadOptions()
    index = camera_index(opts)
    scans, images, calibs, labels = _object_files(root, index)
    stems = _pick(sorted(set(scans) & set(images) & set(calibs)), opts, only)
    if not stems:
        raise DatasetError(
            f"{root}: no KITTI object frame{f' {only!r}' if only else ''} with a scan, an "
            f"image_{index} image and a calib"
        )
    P, T_rest = _one_rig(stems, calibs, index)
    w, h = image_size_of(images[stems[0]])
    camera, T_cam_rect = split_projection(P, w, h, calibs[stems[0]], f"image_{index}")
    what = f"the first image {images[stems[0]].name}"
    if opts.camera is not None:
        camera, what = read_camera_info(opts.camera), str(opts.camera)
    use_labels = opts.masks is None and opts.boxes is None
    frames = []
    for stem in stems:
        frame = read_scan(scans[stem])
        frame.image = read_image(images[stem], (camera.width, camera.height), what)
        frame.sources.update(image=images[stem], calib=calibs[stem])
        if use_labels and stem in labels:  # made observations by apply_mask_sources
            frame.boxes = {b.name: b for b in read_label_2_file(labels[stem])}
            frame.sources.update({f"box:{name}": labels[stem] for name in frame.boxes})
        frames.append(frame)
    T_ref = None if T_rest is None else orthonormalize_T(T_cam_rect @ T_rest)
    return Dataset(camera, frames, root, T_ref)


__all__ = [
    "KITTI_CAMERAS",
    "looks_like_kitti_object",
    "looks_like_kitti_raw",
    "read_kitti_object",
    "read_kitti_raw",
]
