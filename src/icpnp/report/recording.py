"""A rerun recording of a calibration (``OUTDIR/recording.rrd``; the ``[viz]`` extra).

Open it with ``rerun OUTDIR/recording.rrd``. Entities (timeline ``frame``, one step per frame):

- ``world``: the lidar frame (x forward, y left, z up);
- ``world/scan``: the whole scan, coloured by range; ``world/objects/<name>``: each object's points;
- ``world/camera``: the camera at the calibrated pose (``T_lidar_cam``) as a pinhole, with
  ``world/camera/image`` and the masks as ``world/camera/masks`` (a segmentation image);
- ``world/camera_init``: the camera at the initial guess.

Rerun's pinhole has no lens distortion: with a distorted camera the 3D points drawn into the
image view are off near the borders (the report's pictures are distortion-aware).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from icpnp.camera import Camera
from icpnp.dataset.files import atomic_write_bytes
from icpnp.dataset.types import Dataset, Frame
from icpnp.errors import ConfigError
from icpnp.geometry import invert_T
from icpnp.report.overlay import OBJECT_COLORS_BGR, depth_colors, object_points
from icpnp.result import CalibrationResult

RERUN_FILE = "recording.rrd"
INSTALL_HINT = 'pip install "icpnp[viz]"'
MIN_VERSION = (0, 20)


def require_rerun() -> Any:
    """The ``rerun`` module, or a ConfigError that names the extra to install."""
    try:
        import rerun as rr
    except ImportError as err:
        if err.name in ("rerun", "rerun_sdk"):
            raise ConfigError(f"the rerun recording needs rerun-sdk: {INSTALL_HINT}") from err
        raise ConfigError(f"rerun-sdk is installed but cannot be imported: {err}") from err
    version = tuple(int(p) for p in re.findall(r"\d+", str(rr.__version__))[:2])
    if version < MIN_VERSION:
        raise ConfigError(
            f"rerun-sdk {rr.__version__} is too old (need >= 0.20): {INSTALL_HINT} --upgrade"
        )
    return rr


def _entity(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", name) or "object"


def _new_recording(rr: Any) -> Any:
    """A recording stream that is nobody's default (rerun < 0.22 builds it with a function)."""
    if hasattr(rr, "new_recording"):
        return rr.new_recording("icpnp")
    return rr.RecordingStream("icpnp")


def _set_frame(rec: Any, index: int) -> None:
    if hasattr(rec, "set_time"):  # rerun >= 0.23
        rec.set_time("frame", sequence=index)
    else:
        rec.set_time_sequence("frame", index)


def _log_camera(rr: Any, rec: Any, path: str, camera: Camera, T_cam_lidar: Any) -> None:
    T_lidar_cam = invert_T(T_cam_lidar)
    pose = rr.Transform3D(translation=T_lidar_cam[:3, 3], mat3x3=T_lidar_cam[:3, :3])
    rec.log(path, pose, static=True)
    rec.log(
        path,
        rr.Pinhole(
            image_from_camera=np.asarray(camera.K, dtype=float),
            resolution=[camera.width, camera.height],
            camera_xyz=rr.ViewCoordinates.RDF,
        ),
        static=True,
    )


def _log_frame(
    rr: Any, rec: Any, frame: Frame, result: CalibrationResult, names: list[str]
) -> None:
    pts = frame.cloud.points
    rng = np.linalg.norm(pts, axis=1)
    near_far = (
        (float(np.percentile(rng, 2)), float(np.percentile(rng, 98)) + 0.5) if len(pts) else (0, 1)
    )
    rgb = depth_colors(rng, near_far)[:, ::-1]
    rec.log("world/scan", rr.Points3D(pts, colors=rgb, radii=0.02))
    rec.log("world/objects", rr.Clear(recursive=True))  # objects absent from this frame
    for name, obj in object_points(frame, result).items():
        color = OBJECT_COLORS_BGR[names.index(name) % len(OBJECT_COLORS_BGR)][::-1]
        rec.log(f"world/objects/{_entity(name)}", rr.Points3D(obj, colors=color, radii=0.05))
    if frame.image is not None:
        rec.log("world/camera/image", rr.Image(np.ascontiguousarray(frame.image[..., ::-1])))
    if frame.masks:
        first = next(iter(frame.masks.values()))
        seg = np.zeros(first.shape, np.uint16)
        for name, mask in frame.masks.items():
            seg[mask] = names.index(name) + 1
        rec.log("world/camera/masks", rr.SegmentationImage(seg, opacity=0.5))


def write_rerun(path: str | os.PathLike[str], dataset: Dataset, result: CalibrationResult) -> Path:
    """Record the scans, object points, images, masks and calibrated camera to a ``.rrd`` file.

    Nothing is spawned or served: the recording is built in memory and written atomically.

    Raises:
        ConfigError: rerun-sdk is not installed (names ``pip install "icpnp[viz]"``).
    """
    rr = require_rerun()
    out = Path(path)
    rec = _new_recording(rr)
    storage = rec.memory_recording()
    names = dataset.object_names()
    rec.log("world", rr.ViewCoordinates.FLU, static=True)
    rec.log(
        "world/camera/masks",
        rr.AnnotationContext(
            [
                (k + 1, n, OBJECT_COLORS_BGR[k % len(OBJECT_COLORS_BGR)][::-1])
                for k, n in enumerate(names)
            ]
        ),
        static=True,
    )
    _log_camera(rr, rec, "world/camera", dataset.camera, result.T_cam_lidar)
    _log_camera(rr, rec, "world/camera_init", dataset.camera, result.T_init)
    for index, frame in enumerate(dataset.frames):
        _set_frame(rec, index)
        _log_frame(rr, rec, frame, result, names)
    if hasattr(rec, "flush"):  # rerun >= 0.22; older versions flush when drained
        rec.flush()
    atomic_write_bytes(out, bytes(storage.drain_as_bytes()))
    return out
