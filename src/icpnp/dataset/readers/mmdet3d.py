"""mmdetection3d info files (``--format mmdet3d``): samples described by a ``.pkl``.

mmdetection3d (v1.1+ "info" format) describes each sample by a dict::

    {"data_list": [{"images": {CAM: {"img_path", "cam2img", "lidar2cam", ...}, ...},
                    "lidar_points": {"lidar_path", "num_pts_feats", ...}, "timestamp"?, ...}],
     "metainfo": {...}}

``cam2img`` is the camera's projection (3x3 K, or KITTI's 4x4 P2 whose last column holds the
offset from rectified camera 0), ``lidar2cam`` the lidar -> camera transform (for KITTI with
R0_rect folded in, to rectified camera 0). As for KITTI (:mod:`icpnp.dataset.readers.kitti_calib`),
``cam2img = K [I | K^-1 p4]`` gives the pinhole K and the reference extrinsic
``T_cam_lidar = [I | K^-1 p4] · lidar2cam``. Scans are float32 records of ``num_pts_feats``
values (x y z intensity, then ring for nuScenes' ``.pcd.bin``); scans without a ring (KITTI's)
get one recovered from their point order (:mod:`icpnp.rings`).

The camera is ``ReadOptions.kitti_camera`` read as a camera key of the file (``CAM_BACK``,
``CAM3``), ``image_0K`` meaning ``CAMK``; the default picks ``CAM_FRONT`` (nuScenes) or ``CAM2``
(KITTI). Frame stems are the chosen camera's image file stems. Paths in the file are looked up
beside the ``.pkl`` (as given, then by file name). Only the samples a mask source (``--masks``,
``--boxes``) covers are read (all without one), at most ``max_frames`` of them, evenly spaced;
they must share the calibration (checked before any scan is read).

Without a mask source, the chosen camera's 2D boxes in the file are the observations
(:func:`sample_boxes`): KITTI's ``instances`` (CAM2; KITTI's labels, left and right drawn in
the image) or nuScenes' ``cam_instances`` (every camera's; projected 3D boxes, so no side is
evidence of the object's outline and calibrating from them alone is refused with the reason).

The file is unpickled with a restricted unpickler that builds only plain containers and numpy
scalars/arrays (no mmdetection3d import, no arbitrary code): only read files you trust anyway.
"""

from __future__ import annotations

import io
import logging
import os
import pickle
import pickletools
import re
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.images import image_size_of, read_image
from icpnp.dataset.limits import (
    MAX_INFO_BYTES,
    MAX_SCAN_BYTES,
    as_float,
    as_int,
    charge,
    read_bytes,
)
from icpnp.dataset.masks.boxes import KITTI_OCCLUSION, KITTI_SIDES_DRAWN, Box
from icpnp.dataset.masks.sources import select_frames
from icpnp.dataset.readers.kitti_calib import split_projection
from icpnp.dataset.readers.scanlines import with_scan_lines
from icpnp.dataset.types import Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError
from icpnp.geometry import is_rigid, orthonormalize_T

log = logging.getLogger(__name__)

_ALLOWED_GLOBALS = {
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("_codecs", "encode"),
}
"""The only globals an info file may reference (numpy scalars and arrays)."""

DEFAULT_CAMERAS = ("CAM_FRONT", "CAM2")
"""Cameras chosen, in this order, when ``kitti_camera`` is left at its default."""
MAX_SECONDS = 1e11
"""Largest timestamp accepted, seconds since the epoch (year 5138)."""
FIELD_NAMES = ("intensity", "ring")
"""Names of the scan's values after x y z (further ones are ``value<k>``)."""


MAX_POINT_VALUES = 64
"""Most float32 values a point of an info file's scan may have (``num_pts_feats``)."""


def _checked_dtype(*args: Any) -> np.dtype[Any]:
    dtype = np.dtype(*args)
    if dtype.hasobject:
        raise pickle.UnpicklingError("refusing a numpy array of Python objects")
    return dtype


def _checked_reconstruct(cls: Any, shape: Any, dtype: Any) -> Any:
    """numpy's ``_reconstruct``, which allocates ``shape`` at once: refused beyond the file's
    own size (numpy writes ``(0,)`` here and the data after) and for object arrays."""
    from numpy._core.multiarray import _reconstruct

    count = 1
    for side in shape if isinstance(shape, tuple) else (shape,):
        count *= int(side)
    if not 0 <= count <= MAX_INFO_BYTES or _checked_dtype(dtype).itemsize * count > MAX_INFO_BYTES:
        raise pickle.UnpicklingError(f"refusing an array of shape {str(shape)[:40]}")
    return _reconstruct(cls, shape, dtype)


class _InfoUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}")
        if name == "dtype":
            return _checked_dtype
        if name == "_reconstruct":
            return _checked_reconstruct
        return super().find_class(module, name)


def load_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Unpickle an mmdetection3d info file (restricted: containers and numpy values only; at
    most :data:`~icpnp.dataset.limits.MAX_INFO_BYTES`, read into memory first so that no
    opcode can ask the file for more than it holds).

    Raises:
        DatasetError: missing, corrupt, referencing other classes, or without ``data_list``.
    """
    p = Path(path)
    blob = read_bytes(p, MAX_INFO_BYTES, "info file")
    try:
        # every length an opcode states must fit in the file, checked by walking the opcodes
        # first: the C unpickler would allocate a BYTES8 of 2**60 before reading it
        for _ in pickletools.genops(blob):
            pass
        info = _InfoUnpickler(io.BytesIO(blob)).load()
    except Exception as err:  # a corrupt pickle raises assorted errors; no code of it runs
        why = str(err).strip().splitlines()[0][:160] if str(err).strip() else type(err).__name__
        raise DatasetError(f"{p}: not a readable mmdetection3d info file ({why})") from err
    if not isinstance(info, dict) or not isinstance(info.get("data_list"), list):
        raise DatasetError(f"{p}: not an mmdetection3d info file (no 'data_list' list)")
    if not info["data_list"]:
        raise DatasetError(f"{p}: the info file's data_list is empty")
    return info


def _info_file(path: Path) -> Path | None:
    if path.is_file():
        return path if path.suffix == ".pkl" else None
    if path.is_dir():
        pkls = sorted(path.glob("*.pkl"))
        return pkls[0] if len(pkls) == 1 else None
    return None


def looks_like_mmdet3d(path: Path) -> bool:
    """True for a ``.pkl`` file, or a folder holding exactly one."""
    return _info_file(path) is not None


def read_float_records(path: Path, n_values: int) -> PointCloud:
    """A scan of float32 records (x y z and ``n_values - 3`` more), as KITTI's and nuScenes'
    ``.bin`` files; integral ``ring`` values become uint16."""
    if not 3 <= n_values <= MAX_POINT_VALUES:
        raise DatasetError(f"{path}: {n_values} values a point is outside 3..{MAX_POINT_VALUES}")
    blob = read_bytes(path, MAX_SCAN_BYTES, "scan")
    if len(blob) % (4 * n_values):
        raise DatasetError(
            f"{path}: size {len(blob)} bytes is not a whole number of {n_values} float32 values"
        )
    charge(len(blob) // (4 * n_values) * 24 + len(blob), path)
    table = np.frombuffer(blob, "<f4").reshape(-1, n_values)
    table = table[np.isfinite(table[:, :3]).all(axis=1)]
    fields: dict[str, NDArray[Any]] = {}
    for k in range(3, n_values):
        name = FIELD_NAMES[k - 3] if k - 3 < len(FIELD_NAMES) else f"value{k}"
        col = table[:, k].copy()
        exact = np.isfinite(col).all() and np.all(col == np.round(col))
        if name == "ring" and exact and col.min(initial=0) >= 0 and col.max(initial=0) < 65536:
            fields[name] = col.astype(np.uint16)
        else:
            fields[name] = col
    return PointCloud(table[:, :3].astype(np.float64), fields)


def seconds_to_ns(seconds: object) -> int:
    """Float seconds as integer nanoseconds, by the float's shortest decimal form (so that
    1532402927.647951 s is ...647951000 ns, not the nearest float's ...647950848)."""
    return round(Decimal(repr(float(seconds))) * 1_000_000_000)  # type: ignore[arg-type]


def _file(pkl: Path, relative: object, what: str) -> Path:
    """A file an info file names, looked up in its folder: as given when that stays inside the
    folder (no absolute path elsewhere, no ``..`` out of it), else by its file name."""
    if not isinstance(relative, str) or not relative or "\x00" in relative:
        raise DatasetError(f"{pkl}: sample has no {what} path")
    root = pkl.parent
    candidates = [root / Path(relative).name]
    joined = Path(os.path.normpath(root / relative))
    if joined.is_relative_to(Path(os.path.normpath(root))):
        candidates.insert(0, joined)
    for p in candidates:
        try:
            if p.is_file():
                return p
        except OSError:  # a name too long for the file system is no file of the dataset
            continue
    shown = relative if len(relative) <= 80 else relative[:77] + "..."
    raise DatasetError(f"{pkl}: {what} {shown} is not beside the info file (in {root})")


def _matrix(pkl: Path, value: object, what: str) -> NDArray[np.float64]:
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{pkl}: {what} is not a matrix of numbers") from err
    if M.shape not in ((3, 3), (3, 4), (4, 4)) or not np.all(np.isfinite(M)):
        raise DatasetError(f"{pkl}: {what} must be a finite 3x3, 3x4 or 4x4 matrix")
    return M


def choose_camera(pkl: Path, images: dict[str, Any], wanted: str) -> str:
    """The camera key of a sample's ``images`` that ``wanted`` (a kitti_camera value) means."""
    usable = [k for k, v in images.items() if isinstance(v, dict) and "lidar2cam" in v]
    if wanted == "image_02":  # the default: the front camera
        wanted = next((c for c in DEFAULT_CAMERAS if c in usable), "CAM2")
    elif re.fullmatch(r"image_0\d", wanted):
        wanted = f"CAM{wanted[-1]}"
    if wanted not in usable:
        raise DatasetError(
            f"{pkl}: no camera {wanted!r} with img_path and lidar2cam; choose one of "
            f"{', '.join(usable) or 'none'} (--kitti-camera)"
        )
    return wanted


def _sample_calibration(
    pkl: Path, cam: dict[str, Any], width: int, height: int, name: str
) -> tuple[Camera, NDArray[np.float64]]:
    P = _matrix(pkl, cam.get("cam2img"), f"{name} cam2img")
    lidar2cam = _matrix(pkl, cam.get("lidar2cam"), f"{name} lidar2cam")
    if lidar2cam.shape != (4, 4) or not is_rigid(lidar2cam, tol=1e-4):
        raise DatasetError(f"{pkl}: {name} lidar2cam is not a rigid 4x4 transform")
    camera, T_cam_rect = split_projection(P, width, height, pkl, name)
    return camera, orthonormalize_T(T_cam_rect @ lidar2cam)


def _seconds_ns(pkl: Path, value: object, what: str) -> int:
    """A timestamp of the info file (float seconds) as nanoseconds."""
    try:
        return seconds_to_ns(as_float(value, what, pkl, MAX_SECONDS))
    except DatasetError as err:
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
        raise DatasetError(
            f"{pkl}: {what} is not a number of seconds within ±{MAX_SECONDS:g}: {shown}"
        ) from err


def _frame(pkl: Path, sample: dict[str, Any], cam_name: str, image_path: Path) -> Frame:
    cam = sample["images"][cam_name]
    lidar = sample.get("lidar_points")
    if not isinstance(lidar, dict):
        raise DatasetError(f"{pkl}: sample has no lidar_points")
    scan_path = _file(pkl, lidar.get("lidar_path"), "lidar_path")
    n_values = as_int(lidar.get("num_pts_feats", 4), "num_pts_feats", pkl, 3, MAX_POINT_VALUES)
    cloud = with_scan_lines(read_float_records(scan_path, n_values))  # KITTI's: no ring field
    if len(cloud) == 0:
        raise DatasetError(f"{scan_path}: the scan has no valid point")
    stamp = sample.get("timestamp")
    stamp_ns = None if stamp is None else _seconds_ns(pkl, stamp, "timestamp")
    frame = Frame(
        _stem(image_path),
        cloud,
        timestamp_ns=stamp_ns,
        sources={"lidar": scan_path, "image": image_path, "calib": pkl},
    )
    if stamp_ns is not None and cam.get("timestamp") is not None:
        offset_ms = (_seconds_ns(pkl, cam["timestamp"], f"{cam_name} timestamp") - stamp_ns) / 1e6
        if abs(offset_ms) > 1.0:
            log.warning(
                "%s: the %s image is %.1f ms %s the lidar sweep (not compensated)",
                image_path,
                cam_name,
                abs(offset_ms),
                "before" if offset_ms < 0 else "after",
            )
    return frame


KITTI_CLASSES = ("Pedestrian", "Cyclist", "Car", "Van", "Truck", "Person_sitting", "Tram", "Misc")
"""mmdetection3d's KITTI label order (``bbox_label`` indexes it; -1 is DontCare)."""


def _class_names(metainfo: object) -> dict[int, str]:
    """bbox_label -> class name, from the file's ``metainfo`` (nuScenes' ``categories``) or
    mmdetection3d's KITTI order."""
    if isinstance(metainfo, dict) and isinstance(metainfo.get("categories"), dict):
        return {int(v): str(k) for k, v in metainfo["categories"].items() if isinstance(v, int)}
    return dict(enumerate(KITTI_CLASSES))


def sample_boxes(
    pkl: Path, sample: dict[str, Any], cam_name: str, names: dict[int, str]
) -> list[Box]:
    """The 2D boxes a sample gives in camera ``cam_name``'s image: KITTI's ``instances`` (CAM2,
    its labels' tight boxes, with truncation and occlusion) or nuScenes' ``cam_instances``
    (each camera's boxes: the projected hull of each 3D box, not a tight box). DontCare
    (``bbox_label`` -1) is skipped; objects are named ``<class>-<k>``."""
    if isinstance(sample.get("cam_instances"), dict):
        entries, tight = sample["cam_instances"].get(cam_name) or [], False
    elif cam_name == "CAM2":
        entries, tight = sample.get("instances") or [], True
    else:
        return []
    if not isinstance(entries, list):
        raise DatasetError(f"{pkl}: the {cam_name} instances are not a list")
    boxes: list[Box] = []
    counts: dict[str, int] = {}
    for k, inst in enumerate(entries):
        where = f"{cam_name} instance {k}"
        if not isinstance(inst, dict) or "bbox" not in inst:
            continue  # an instance without a 2D box (3D only)
        label = as_int(inst.get("bbox_label", -1), f"{where} bbox_label", pkl, -1, 10_000)
        if label < 0:
            continue
        try:
            x0, y0, x1, y1 = (float(v) for v in inst["bbox"])
        except (TypeError, ValueError) as err:
            raise DatasetError(f"{pkl}: {where}: bbox must be 4 numbers") from err
        if not np.all(np.isfinite([x0, y0, x1, y1])) or not (x1 > x0 and y1 > y0):
            raise DatasetError(f"{pkl}: {where}: bad bbox {[x0, y0, x1, y1]}")
        kind = names.get(label, f"class{label}")
        n = counts.get(kind, 0)
        counts[kind] = n + 1
        truncated = occluded = None
        if tight:
            trunc, occ = inst.get("truncated"), inst.get("occluded")
            if trunc is not None:
                truncated = as_float(trunc, f"{where} truncated", pkl, 1.0) > 0.0
            if occ is not None:
                occluded = KITTI_OCCLUSION.get(as_int(occ, f"{where} occluded", pkl, -1, 3))
        drawn = KITTI_SIDES_DRAWN if tight else (False, False, False, False)
        boxes.append(
            Box(f"{kind}-{n}", (x0, y0, x1, y1), pkl, kind, truncated, occluded, None, drawn)
        )
    return boxes


def _stem(image_path: Path) -> str:
    return image_path.name.split(".")[0]


def _samples(
    pkl: Path, samples: list[Any], opts: ReadOptions
) -> list[tuple[dict[str, Any], str, Path]]:
    """(sample, camera key, image file) of the samples to read: those a mask source covers (all
    without one), then at most ``max_frames`` of them; no scan is read yet."""
    out = []
    for k, sample in enumerate(samples):
        if not isinstance(sample, dict) or not isinstance(sample.get("images"), dict):
            raise DatasetError(f"{pkl}: data_list[{k}] has no 'images' dict")
        cam_name = choose_camera(pkl, sample["images"], opts.kitti_camera)
        cam = sample["images"][cam_name]
        out.append((sample, cam_name, _file(pkl, cam.get("img_path"), f"{cam_name} img_path")))
    stems = [_stem(image_path) for _, _, image_path in out]
    wanted = set(select_frames(stems, opts))
    out = [entry for entry, stem in zip(out, stems, strict=True) if stem in wanted]
    return [out[i] for i in opts.keep(len(out))]


def mmdet3d_cameras(path: str | os.PathLike[str]) -> list[str]:
    """The cameras of the file's first sample that have an image and a ``lidar2cam`` (nuScenes:
    CAM_FRONT, CAM_FRONT_RIGHT, ...; KITTI: CAM2)."""
    p = Path(path)
    pkl = _info_file(p)
    if pkl is None:
        raise DatasetError(f"{p}: no mmdetection3d .pkl here")
    info = load_info(pkl)
    samples = info.get("data_list") or []
    first = samples[0] if samples and isinstance(samples[0], dict) else {}
    images = first.get("images")
    if not isinstance(images, dict):
        raise DatasetError(f"{pkl}: data_list[0] has no 'images' dict")
    return [
        k
        for k, v in images.items()
        if isinstance(v, dict) and v.get("img_path") and v.get("lidar2cam") is not None
    ]


def read_mmdet3d(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read the samples of an mmdetection3d info file (see the module docstring).

    Args:
        path: the ``.pkl``, or a folder holding exactly one.
        options: ``kitti_camera`` picks the camera, ``camera`` replaces its intrinsics; only
            the samples the mask sources cover (all without one) are read, at most
            ``max_frames`` of them.
    Returns:
        One frame per sample (whole scan in the lidar frame, metres; the chosen camera's BGR
        image), the camera (pinhole, no distortion: KITTI and nuScenes images are rectified)
        and its reference extrinsic T_cam_lidar (4, 4).
    Raises:
        DatasetError: an unreadable info file, a missing scan or image, a bad matrix or
            timestamp, an unknown camera, or samples with different calibrations.
    """
    opts = options or ReadOptions()
    pkl = _info_file(Path(path))
    if pkl is None:
        raise DatasetError(f"{path}: not an mmdetection3d info file (.pkl) nor a folder of one")
    info = load_info(pkl)
    chosen = _samples(pkl, info["data_list"], opts)
    if not chosen:  # only when a mask source covers no stem at all
        raise DatasetError(f"{pkl}: the mask source covers none of the info file's samples")
    camera, T_ref = _one_calibration(pkl, chosen)
    what = chosen[0][2].name
    if opts.camera is not None:
        camera, what = read_camera_info(opts.camera), str(opts.camera)
    frames = []
    use_labels = opts.masks is None and opts.boxes is None
    names = _class_names(info.get("metainfo"))
    for sample, cam_name, image_path in chosen:
        frame = _frame(pkl, sample, cam_name, image_path)
        frame.image = read_image(image_path, (camera.width, camera.height), what)
        if use_labels:  # made observations by apply_mask_sources
            frame.boxes = {b.name: b for b in sample_boxes(pkl, sample, cam_name, names)}
        frames.append(frame)
    return Dataset(camera, frames, pkl, T_ref)


def _one_calibration(
    pkl: Path, chosen: list[tuple[dict[str, Any], str, Path]]
) -> tuple[Camera, NDArray[np.float64]]:
    """The camera and reference extrinsic the samples share (checked before any scan is read)."""
    first, name, image_path = chosen[0]
    width, height = image_size_of(image_path)
    camera, T_ref = _sample_calibration(pkl, first["images"][name], width, height, name)
    for sample, name_k, image_k in chosen[1:]:
        cam_k, T_k = _sample_calibration(pkl, sample["images"][name_k], width, height, name_k)
        if not (np.array_equal(camera.K, cam_k.K) and np.array_equal(T_ref, T_k)):
            raise DatasetError(
                f"{pkl}: sample {_stem(image_k)} has another calibration than "
                f"{_stem(image_path)}; one calibration needs one rig"
            )
    return camera, T_ref
