"""SUSTechPOINTS scenes (``--format sustech``): one lidar, several cameras, 3D boxes.

Layout (the annotation tool's)::

    ROOT/lidar/<frame>.pcd              the sweep (PCD; see below)
    ROOT/camera/<cam>/<frame>.jpg       one folder per camera (front, left, right, ...)
    ROOT/calib/camera/<cam>.json        "extrinsic": 16 numbers, 4x4 row-major lidar -> camera;
                                        "intrinsic": 9 numbers, 3x3 row-major K (no distortion)
    ROOT/label/<frame>.json             3D boxes with track ids (:func:`read_sustech_labels`)

The camera is ``ReadOptions.kitti_camera`` read as a camera folder name; the default
(``image_02``) means ``front``. The reference extrinsic is that camera's ``extrinsic`` as is
(the tool projects with ``K · E · [x y z 1]``). The lidar frame is the sensor's own, which on the
example rig points forward along -y (left = +x): the data stay in it, the extrinsic handles it.

Sweeps are PCD files whose header's padding fields (``_``) do not describe the bytes: in the
example scene ``FIELDS x y z _ intensity _ timestamp _ ring _``, ``SIZE 4 4 4 1 4 1 8 1 2 1``,
``COUNT 1 1 1 4 1 0 1 6 1 12`` sums to the right 48-byte record, but puts ``timestamp`` at byte
20 and ``ring`` at 34, where they are at 24 and 32. :func:`read_sustech_pcd` reads exactly
``POINTS`` records (the files end in zero padding), then takes each field at the header's offset
when its values are plausible there and otherwise at the first aligned free offset where they
are. ``timestamp`` is seconds (float64) per point; ``timestamp_ns`` of a frame is its sweep's
median point time.

Only the frames a mask source covers are read (all without one), at most ``max_frames`` of them.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.clouds.pointcloud import PointCloud, read_point_cloud
from icpnp.dataset.images import image_size_of, read_image
from icpnp.dataset.readers.kitti import IMAGE_SUFFIXES, _files, _pick
from icpnp.dataset.readers.kitti_calib import split_projection
from icpnp.dataset.types import Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError
from icpnp.geometry import is_rigid, orthonormalize_T

FloatArray = NDArray[np.float64]

DEFAULT_CAMERA = "front"
"""The camera read when ``kitti_camera`` is left at its default."""
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4"}
_PCD_TYPES |= {("U", 8): "<u8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}
MAX_COORDINATE_M = 10_000.0
"""x y z beyond this are not coordinates (the field is not where the header says)."""
MAX_SWEEP_S = 10.0
"""Point times of one sweep spread over less than this."""
MAX_RING = 1024
"""Ring values are below this (no lidar has more lines)."""


# --- the PCD --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Field:
    name: str
    dtype: str
    count: int
    header_offset: int


def _pcd_header(blob: bytes, where: Path) -> tuple[dict[str, list[str]], int]:
    """Header entries (keyword -> values) and the offset of the data."""
    entries: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = blob.find(b"\n", pos)
        if end < 0:
            raise DatasetError(f"{where}: PCD header without a DATA line")
        try:
            line = blob[pos:end].decode("ascii").strip()
        except UnicodeDecodeError as err:
            raise DatasetError(f"{where}: the PCD header is not text") from err
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key.upper()] = values
        if key.upper() == "DATA":
            return entries, pos


def _fields(entries: dict[str, list[str]], where: Path) -> tuple[list[_Field], int]:
    """The header's fields with their offsets by the SIZE x COUNT sum, and the record size."""
    names = entries.get("FIELDS", [])
    sizes, types = entries.get("SIZE", []), entries.get("TYPE", [])
    counts = entries.get("COUNT", ["1"] * len(names))
    if not names or not (len(names) == len(sizes) == len(types) == len(counts)):
        raise DatasetError(f"{where}: PCD FIELDS, SIZE, TYPE and COUNT do not match in length")
    out, offset = [], 0
    for name, size, kind, count in zip(names, sizes, types, counts, strict=True):
        try:
            n_bytes, n = int(size), int(count)
        except ValueError as err:
            raise DatasetError(f"{where}: PCD SIZE/COUNT of {name} is not a number") from err
        if n < 0 or n_bytes < 1:
            raise DatasetError(f"{where}: PCD field {name} has SIZE {n_bytes}, COUNT {n}")
        dtype = _PCD_TYPES.get((kind.upper(), n_bytes))
        if dtype is None and name != "_":
            raise DatasetError(f"{where}: PCD field {name} has an unknown type {kind}{n_bytes}")
        out.append(_Field(name, dtype or "u1", n, offset))
        offset += n_bytes * n
    return out, offset


def _plausible(name: str, values: NDArray[Any]) -> bool:
    """Whether a column read at some offset looks like the field ``name``."""
    if values.dtype.kind == "f":
        if not np.all(np.isfinite(values)):
            return False
        if name in ("x", "y", "z"):
            return bool(np.abs(values).max(initial=0.0) < MAX_COORDINATE_M)
        if name in ("timestamp", "time", "t"):
            return bool(np.ptp(values) < MAX_SWEEP_S) if len(values) else True
        return bool(np.abs(values).max(initial=0.0) < 1e12)
    if name == "ring":
        return bool(values.max(initial=0) < MAX_RING and len(np.unique(values)) > 1)
    return True


def read_sustech_pcd(path: str | os.PathLike[str]) -> PointCloud:
    """A SUSTechPOINTS sweep: exactly ``POINTS`` records, fields found where their values are
    plausible (see the module docstring); other ``DATA`` kinds by the standard PCD reader.

    Returns:
        x y z (float64, metres, lidar frame) and the other scalar fields (native dtypes), points
        in file order; points with a non-finite coordinate dropped.
    Raises:
        DatasetError: unreadable, a bad header, fewer bytes than ``POINTS`` records, or a field
            whose values are plausible at no offset (named).
    """
    where = Path(path)
    try:
        blob = where.read_bytes()
    except OSError as err:
        raise DatasetError(f"{where}: cannot read: {err.strerror or err}") from err
    entries, start = _pcd_header(blob, where)
    if [v.lower() for v in entries["DATA"]] != ["binary"]:
        return read_point_cloud(where)
    fields, record = _fields(entries, where)
    try:
        n = int(entries.get("POINTS", ["-1"])[0])
    except ValueError as err:
        raise DatasetError(f"{where}: PCD POINTS is not a number") from err
    if n < 0 or len(blob) - start < n * record:
        raise DatasetError(
            f"{where}: {len(blob) - start} data bytes, fewer than POINTS {n} x {record}-byte "
            "records"
        )
    table = np.frombuffer(blob, np.uint8, count=n * record, offset=start).reshape(n, record)
    columns = _locate(table, [f for f in fields if f.name != "_" and f.count == 1], where)
    points = np.column_stack([columns.pop(a) for a in "xyz"]).astype(np.float64)
    cloud = PointCloud(points, columns)
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(points).all(axis=1))
    return cloud if finite.all() else cloud.select(finite)


def _locate(table: NDArray[np.uint8], fields: list[_Field], where: Path) -> dict[str, NDArray]:
    """Each field's column: at its header offset when plausible, else at the first free offset
    (aligned to its size, after the previous field) where it is."""
    record = table.shape[1]
    taken = np.zeros(record, dtype=bool)
    out: dict[str, NDArray] = {}
    prev_end = 0
    for f in fields:
        size = np.dtype(f.dtype).itemsize

        def column(off: int, f: _Field = f, size: int = size) -> NDArray:
            return table[:, off : off + size].copy().view(f.dtype).reshape(-1)

        offsets = [f.header_offset] + [
            o for o in range(prev_end - prev_end % size, record - size + 1, size) if o >= prev_end
        ]
        found = _first_plausible(offsets, taken, size, column, f.name)
        if found is None:
            raise DatasetError(
                f"{where}: PCD field {f.name} is plausible at no offset of the {record}-byte "
                f"record (the header puts it at byte {f.header_offset})"
            )
        off, values = found
        taken[off : off + size] = True
        out[f.name] = values
        prev_end = off + size
    for axis in "xyz":
        if axis not in out:
            raise DatasetError(f"{where}: no {axis} field")
    return out


def _first_plausible(
    offsets: list[int],
    taken: NDArray[np.bool_],
    size: int,
    column: Callable[[int], NDArray],
    name: str,
) -> tuple[int, NDArray] | None:
    for off in offsets:
        if off < 0 or off + size > len(taken) or taken[off : off + size].any():
            continue
        values = column(off)
        if _plausible(name, values):
            return off, values
    return None


# --- labels ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Box3D:
    """A labelled 3D box in the lidar frame.

    Attributes:
        track_id: the object's id, the same across frames. kind: its class (Car, Bus, ...).
        center_lidar: (3,) box centre, metres. size_m: (3,) length (along the box x, the
        heading), width, height. R_lidar_box: (3, 3) the box's rotation (``Rx Ry Rz`` of the
        label's Euler angles, radians).
    """

    track_id: str
    kind: str
    center_lidar: FloatArray
    size_m: FloatArray
    R_lidar_box: FloatArray

    def contains(self, points_lidar: FloatArray, margin_m: float = 0.0) -> NDArray[np.bool_]:
        """(N,) True for points (N, 3) inside the box grown by ``margin_m`` on every side."""
        local = (np.asarray(points_lidar, dtype=float) - self.center_lidar) @ self.R_lidar_box
        return np.all(np.abs(local) <= self.size_m / 2 + margin_m, axis=1)


def _rotation_xyz(rx: float, ry: float, rz: float) -> FloatArray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return Rx @ Ry @ Rz


def read_sustech_labels(path: str | os.PathLike[str]) -> list[Box3D]:
    """The boxes of one ``label/<frame>.json`` (for scoring extraction, never for calibrating).

    Raises:
        DatasetError: unreadable, not a list of ``{psr, obj_type, obj_id}`` entries (named).
    """
    p = Path(path)
    try:
        entries = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{p}: not a readable label file ({err})") from err
    if not isinstance(entries, list):
        raise DatasetError(f"{p}: a label file is a JSON list of boxes")
    boxes = []
    for k, e in enumerate(entries):
        try:
            psr = e["psr"]
            c, s, r = (psr[key] for key in ("position", "scale", "rotation"))
            boxes.append(
                Box3D(
                    str(e["obj_id"]),
                    str(e["obj_type"]),
                    np.array([float(c[a]) for a in "xyz"]),
                    np.array([float(s[a]) for a in "xyz"]),
                    _rotation_xyz(*(float(r[a]) for a in "xyz")),
                )
            )
        except (KeyError, TypeError, ValueError) as err:
            raise DatasetError(
                f"{p}: box {k} lacks psr position/scale/rotation, obj_id or obj_type ({err})"
            ) from err
    return boxes


# --- the reader ----------------------------------------------------------------------------


def looks_like_sustech(path: Path) -> bool:
    """True for a folder with lidar/, camera/ and calib/camera/."""
    return path.is_dir() and all(
        (path / sub).is_dir() for sub in ("lidar", "camera", "calib/camera")
    )


def _camera_name(root: Path, options: ReadOptions) -> str:
    names = sorted(p.name for p in (root / "camera").iterdir() if p.is_dir())
    wanted = DEFAULT_CAMERA if options.kitti_camera == "image_02" else options.kitti_camera
    if wanted not in names or not (root / "calib" / "camera" / f"{wanted}.json").is_file():
        raise DatasetError(
            f"{root}: no camera {wanted!r} with camera/{wanted}/ and calib/camera/{wanted}.json; "
            f"choose one of {', '.join(names) or 'none'} (--kitti-camera)"
        )
    return wanted


def _numbers(calib: dict[str, Any], key: str, n: int, path: Path) -> FloatArray:
    try:
        v = np.array(calib[key], dtype=float).reshape(-1)
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{path}: no '{key}' list of numbers") from err
    if v.size != n or not np.all(np.isfinite(v)):
        raise DatasetError(f"{path}: '{key}' must hold {n} finite numbers, got {v.size}")
    return v


def sustech_calibration(
    calib_path: Path, width: int, height: int, name: str
) -> tuple[Camera, FloatArray]:
    """The camera (pinhole K, no distortion) and T_cam_lidar (4, 4) of one camera's calibration
    file ``calib/camera/<cam>.json``."""
    try:
        calib = json.loads(calib_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{calib_path}: not a readable calibration ({err})") from err
    if not isinstance(calib, dict):
        raise DatasetError(f"{calib_path}: a calibration is a JSON object")
    E = _numbers(calib, "extrinsic", 16, calib_path).reshape(4, 4)
    K = _numbers(calib, "intrinsic", 9, calib_path).reshape(3, 3)
    if not is_rigid(E, tol=1e-4):
        raise DatasetError(f"{calib_path}: 'extrinsic' is not a rigid 4x4 transform")
    camera, _ = split_projection(K, width, height, calib_path, name)
    return camera, orthonormalize_T(E)


def sustech_cameras(path: Path) -> list[str]:
    """The scene's cameras: ``camera/<cam>/`` folders with a ``calib/camera/<cam>.json``."""
    if not (path / "camera").is_dir():
        return []
    return sorted(
        p.name
        for p in (path / "camera").iterdir()
        if p.is_dir() and (path / "calib" / "camera" / f"{p.name}.json").is_file()
    )


def read_sustech(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read a SUSTechPOINTS scene for one camera (see the module docstring).

    Returns:
        Frames of the camera's images and the sweeps (the lidar's own frame, metres; intensity,
        per-point ``timestamp`` seconds and ``ring`` fields), the camera (``options.camera``
        replaces its K) and the reference T_cam_lidar (4, 4). ``sources["label"]`` names each
        frame's label file when there is one.
    Raises:
        DatasetError: a missing camera, a bad calibration, PCD or image (named), or no frame
            with both a sweep and an image.
    """
    root, opts = Path(path), options or ReadOptions()
    if not looks_like_sustech(root):
        raise DatasetError(
            f"{root}: not a SUSTechPOINTS scene (needs lidar/, camera/, calib/camera/)"
        )
    cam = _camera_name(root, opts)
    images = _files(root / "camera" / cam, IMAGE_SUFFIXES)
    sweeps = _files(root / "lidar", (".pcd",))
    stems = _pick(sorted(set(images) & set(sweeps)), opts)
    if not stems:
        raise DatasetError(
            f"{root}: no frame with both lidar/<frame>.pcd and camera/{cam}/<frame>.jpg"
        )
    calib_path = root / "calib" / "camera" / f"{cam}.json"
    width, height = image_size_of(images[stems[0]])
    camera, T_ref = sustech_calibration(calib_path, width, height, cam)
    what = f"the first image {images[stems[0]].name}"
    if opts.camera is not None:
        camera, what = read_camera_info(opts.camera), str(opts.camera)
    frames = []
    for stem in stems:
        cloud = read_sustech_pcd(sweeps[stem])
        if len(cloud) == 0:
            raise DatasetError(f"{sweeps[stem]}: the sweep has no valid point")
        frame = Frame(stem, cloud, sources={"lidar": sweeps[stem], "image": images[stem]})
        frame.image = read_image(images[stem], (camera.width, camera.height), what)
        frame.sources["calib"] = calib_path
        label = root / "label" / f"{stem}.json"
        if label.is_file():
            frame.sources["label"] = label
        t = cloud.field("timestamp")
        if t is not None and t.dtype.kind == "f":
            frame.timestamp_ns = round(float(np.median(t)) * 1e9)
        frames.append(frame)
    return Dataset(camera, frames, root, T_ref)


__all__ = [
    "Box3D",
    "looks_like_sustech",
    "read_sustech",
    "read_sustech_labels",
    "read_sustech_pcd",
    "sustech_calibration",
]
