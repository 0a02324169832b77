"""Writers of the calibration result for other tools, all from one place.

Every writer takes ``T_cam_lidar`` (4, 4), the transform icpnp estimates: it maps lidar points into
the camera optical frame, ``p_cam = R @ p_lidar + t``, metres. Each returns the text of a file
that spells out its own convention (comments, or a ``convention`` key where the format has no
comments); :func:`write_export` and :func:`write_all` write them atomically.

Formats (:data:`FORMATS`):

- ``icpnp``: the extrinsic YAML of :mod:`icpnp.dataset.extrinsic` (read back by ``read_extrinsic``).
- ``ros1`` / ``ros2``: ``tf2_ros static_transform_publisher`` commands. A static transform
  PARENT -> CHILD is the pose of the child frame in the parent frame: it maps child coordinates to
  parent coordinates, ``p_parent = T_parent_child @ p_child``. With the lidar as parent that is
  ``T_lidar_cam = inv(T_cam_lidar)``; with the camera as parent it is ``T_cam_lidar`` itself.
- ``urdf``: fixed ``<joint>`` elements (``<origin xyz rpy>`` is the same child-in-parent pose).
- ``kitti``: ``Tr_velo_to_cam`` (3x4 row-major of T_cam_lidar); ``kitti-raw``: the ``R:`` / ``T:``
  lines of KITTI raw's ``calib_velo_to_cam.txt``.
- ``opencv-yaml`` (cv2.FileStorage) / ``opencv-json``: ``rvec`` (Rodrigues, rad), ``tvec`` (m),
  ``R``, ``T``: the lidar -> camera transform that ``cv2.projectPoints(points_lidar, rvec, tvec,
  K, D)`` expects.

Frames: lidar x forward, y left, z up; camera optical x right, y down, z forward; camera body
(REP 103, ``camera_link``) x forward, y left, z up. Roll-pitch-yaw are fixed axes x-y-z as in
URDF and tf2's ``setRPY``: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from icpnp.dataset.extrinsic import dump_extrinsic
from icpnp.dataset.files import atomic_write_text
from icpnp.errors import ConfigError
from icpnp.geometry import (
    T_BODY_OPTICAL,
    FloatArray,
    invert_T,
    is_rigid,
    quat_xyzw_from_T,
    rpy_deg_from_R,
)

CONVENTION = (
    "T_cam_lidar maps lidar points into the camera optical frame: p_cam = R p_lidar + t (metres)",
    "lidar frame: x forward, y left, z up; camera optical frame: x right, y down, z forward",
)
STATIC_TF = (
    "a static transform PARENT -> CHILD is the pose of CHILD in PARENT: it maps child coordinates",
    "to parent coordinates, p_parent = T_parent_child p_child (x y z in metres, unit quaternion)",
    "rpy / yaw pitch roll: radians, fixed axes x-y-z, R = Rz(yaw) Ry(pitch) Rx(roll)",
)
BODY_NOTE = (
    "camera body frame (REP 103, e.g. camera_link): x forward, y left, z up; the optical frame is",
    "its child by the fixed rotation optical z = body x, optical x = body -y, optical y = body -z",
)
_FRAME_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_./-]*")


@dataclass(frozen=True)
class Frames:
    """Frame names and tree of the ROS and URDF exports.

    Attributes:
        lidar: the lidar's frame id.
        camera: the camera optical frame id (x right, y down, z forward).
        body: the camera body frame id (x forward, y left, z up, e.g. ``camera_link``), or None.
            When set, the camera side of the lidar-camera transform is the body frame, and the
            optical frame hangs below it by the fixed rotation :data:`T_BODY_OPTICAL`.
        parent: which sensor is the parent of the tree, ``"lidar"`` or ``"camera"``.
    """

    lidar: str = "lidar"
    camera: str = "camera_optical_frame"
    body: str | None = None
    parent: str = "lidar"

    def __post_init__(self) -> None:
        if self.parent not in ("lidar", "camera"):
            raise ConfigError(f"parent must be 'lidar' or 'camera', got {self.parent!r}")
        names = [self.lidar, self.camera] + ([self.body] if self.body is not None else [])
        for name in names:
            if not _FRAME_NAME.fullmatch(name):
                raise ConfigError(
                    f"frame name {name!r}: use letters, digits and _ . / - (no spaces, no quotes)"
                )
        if len(set(names)) != len(names):
            raise ConfigError(f"frame names must differ, got {names}")


@dataclass(frozen=True)
class StaticTransform:
    """One edge of the tf tree: the pose of ``child`` in ``parent``."""

    parent: str
    child: str
    T_parent_child: FloatArray = field(repr=False)
    """(4, 4) ``p_parent = T_parent_child @ p_child``."""
    meaning: str
    """What the transform is, in the calibration's terms (one line)."""


def _checked(T_cam_lidar: Any) -> FloatArray:
    T = np.asarray(T_cam_lidar, dtype=float)
    if not is_rigid(T):
        raise ConfigError(f"T_cam_lidar is not a finite rigid 4x4 transform: {T.tolist()}")
    return T


def static_transforms(T_cam_lidar: Any, frames: Frames | None = None) -> list[StaticTransform]:
    """The tf edges that express T_cam_lidar in the tree ``frames`` describes, parent first.

    Raises:
        ConfigError: T_cam_lidar is not a finite rigid transform.
    """
    T = _checked(T_cam_lidar)
    f = frames or Frames()
    if f.body is None:
        if f.parent == "lidar":
            return [
                StaticTransform(
                    f.lidar,
                    f.camera,
                    invert_T(T),
                    "T_lidar_cam = inv(T_cam_lidar) (the camera's pose)",
                )
            ]
        return [
            StaticTransform(
                f.camera, f.lidar, T, "T_cam_lidar (the lidar's pose in the camera frame)"
            )
        ]
    T_body_lidar = T_BODY_OPTICAL @ T
    optical = StaticTransform(
        f.body,
        f.camera,
        np.array(T_BODY_OPTICAL),
        "fixed REP 103 rotation T_BODY_OPTICAL (optical in body)",
    )
    if f.parent == "lidar":
        lidar_edge = StaticTransform(
            f.lidar,
            f.body,
            invert_T(T_body_lidar),
            "T_lidar_body = T_lidar_cam @ inv(T_BODY_OPTICAL)",
        )
    else:
        lidar_edge = StaticTransform(
            f.body, f.lidar, T_body_lidar, "T_body_lidar = T_BODY_OPTICAL @ T_cam_lidar"
        )
    return [lidar_edge, optical]


# --------------------------------------------------------------------------------- formatting
def _num(value: float) -> str:
    """Shortest text that reads back to the same double (no "-0.0")."""
    return repr(float(value) + 0.0)


def _nums(values: Any) -> str:
    return " ".join(_num(v) for v in np.asarray(values, dtype=float).ravel())


def _comments(prefix: str, *blocks: tuple[str, ...]) -> str:
    return "".join(f"{prefix}{line}\n".replace(" \n", "\n") for b in blocks for line in b)


def _pose_args(T: FloatArray) -> tuple[str, str, str]:
    """(x y z, qx qy qz qw, yaw pitch roll in radians) of a child-in-parent transform."""
    roll, pitch, yaw = np.radians(rpy_deg_from_R(T[:3, :3]))
    return _nums(T[:3, 3]), _nums(quat_xyzw_from_T(T)), _nums([yaw, pitch, roll])


def _tree_lines(edges: list[StaticTransform]) -> tuple[str, ...]:
    return tuple(f"{e.parent} -> {e.child}: {e.meaning}" for e in edges)


# ------------------------------------------------------------------------------------- writers
def to_icpnp_yaml(T_cam_lidar: Any, extra: dict[str, Any] | None = None) -> str:
    """icpnp's extrinsic YAML (every field of :mod:`icpnp.dataset.extrinsic`, plus ``extra``)."""
    return dump_extrinsic(_checked(T_cam_lidar), extra)


def to_ros1(T_cam_lidar: Any, frames: Frames | None = None) -> str:
    """A ``sh`` script of ROS 1 ``rosrun tf2_ros static_transform_publisher`` commands."""
    return ros1_text(static_transforms(T_cam_lidar, frames))


def _has_body(edges: list[StaticTransform]) -> bool:
    return any(e.meaning.startswith("fixed REP 103") for e in edges)


def ros1_text(edges: list[StaticTransform]) -> str:
    """:func:`to_ros1` of any tf edges (a rig's: every camera's)."""
    out = ["#!/bin/sh\n# icpnp extrinsic as ROS 1 static transforms (tf2_ros)\n"]
    out.append(_comments("# ", CONVENTION, STATIC_TF, BODY_NOTE if _has_body(edges) else ()))
    out.append("# arguments: x y z qx qy qz qw frame_id child_frame_id (frame_id = parent)\n")
    for e in edges:
        xyz, quat, ypr = _pose_args(e.T_parent_child)
        frames_args = f"{e.parent} {e.child}"
        out.append(f"#\n# {e.parent} -> {e.child}: {e.meaning}\n")
        out.append(f"rosrun tf2_ros static_transform_publisher {xyz} {quat} {frames_args} &\n")
        out.append(
            "#   the same, yaw-pitch-roll form (x y z yaw pitch roll frame_id child_frame_id):\n"
        )
        out.append(f"#   rosrun tf2_ros static_transform_publisher {xyz} {ypr} {frames_args}\n")
        out.append(
            '#   launch file: <node pkg="tf2_ros" type="static_transform_publisher" '
            f'name="{_joint_name(e)}" args="{xyz} {quat} {frames_args}"/>\n'
        )
    return "".join(out) + "wait\n"


def _ros2_flags(xyz: str, rot: str, names: tuple[str, ...], e: StaticTransform) -> str:
    flags = [f"--{n} {v}" for n, v in zip(names, (*xyz.split(), *rot.split()), strict=True)]
    return " ".join([*flags, f"--frame-id {e.parent}", f"--child-frame-id {e.child}"])


def to_ros2(T_cam_lidar: Any, frames: Frames | None = None) -> str:
    """A ``sh`` script of ROS 2 (Humble and later) ``static_transform_publisher`` commands."""
    return ros2_text(static_transforms(T_cam_lidar, frames))


def ros2_text(edges: list[StaticTransform]) -> str:
    """:func:`to_ros2` of any tf edges (a rig's: every camera's)."""
    out = ["#!/bin/sh\n# icpnp extrinsic as ROS 2 static transforms (tf2_ros, Humble and later)\n"]
    out.append(_comments("# ", CONVENTION, STATIC_TF, BODY_NOTE if _has_body(edges) else ()))
    cmd = "ros2 run tf2_ros static_transform_publisher"
    for e in edges:
        xyz, quat, ypr = _pose_args(e.T_parent_child)
        rpy = " ".join(reversed(ypr.split()))
        quat_flags = _ros2_flags(xyz, quat, ("x", "y", "z", "qx", "qy", "qz", "qw"), e)
        out.append(f"#\n# {e.parent} -> {e.child}: {e.meaning}\n{cmd} {quat_flags} &\n")
        out.append("#   the same with Euler angles (--roll --pitch --yaw, radians):\n")
        rpy_flags = _ros2_flags(xyz, rpy, ("x", "y", "z", "roll", "pitch", "yaw"), e)
        out.append(f"#   {cmd} {rpy_flags}\n")
        out.append(
            "#   deprecated positional form (before Humble; Humble+ still takes it, with a "
            "warning): x y z qx qy qz qw frame_id child_frame_id\n"
        )
        out.append(f"#   {cmd} {xyz} {quat} {e.parent} {e.child}\n")
        out.append(
            '#   launch file: <node pkg="tf2_ros" exec="static_transform_publisher" '
            f'name="{_joint_name(e)}" args="{quat_flags}"/>\n'
        )
    return "".join(out) + "wait\n"


def _joint_name(e: StaticTransform) -> str:
    return f"{e.parent}_to_{e.child}".replace("/", "_").replace(".", "_")


def to_urdf(T_cam_lidar: Any, frames: Frames | None = None) -> str:
    """A URDF with the fixed joint(s) of the extrinsic (and bare links, so it parses alone)."""
    return urdf_text(static_transforms(T_cam_lidar, frames))


def urdf_text(edges: list[StaticTransform]) -> str:
    """:func:`to_urdf` of any tf edges (a rig's: every camera's)."""
    notes = (
        "a fixed joint's <origin xyz rpy> is the pose of the child link in the parent link:",
        "p_parent = T p_child; xyz in metres; rpy in radians, fixed axes: roll about x, then",
        "pitch about y, then yaw about z, R = Rz(yaw) Ry(pitch) Rx(roll)",
        "paste the <joint> elements into your robot description (its links replace these)",
    )
    body = BODY_NOTE if _has_body(edges) else ()
    # "--" may not appear inside an XML comment (frame names may hold it)
    text = _comments("  ", CONVENTION, notes, body, _tree_lines(edges)).replace("--", "- -")
    out = ['<?xml version="1.0"?>\n<robot name="icpnp_extrinsic">\n  <!--\n', text, "  -->\n"]
    for name in dict.fromkeys(n for e in edges for n in (e.parent, e.child)):
        out.append(f'  <link name="{name}"/>\n')
    for e in edges:
        xyz = _nums(e.T_parent_child[:3, 3])
        rpy = _nums(np.radians(rpy_deg_from_R(e.T_parent_child[:3, :3])))
        out.append(
            f'  <joint name="{_joint_name(e)}" type="fixed">\n'
            f'    <parent link="{e.parent}"/>\n    <child link="{e.child}"/>\n'
            f'    <origin xyz="{xyz}" rpy="{rpy}"/>\n  </joint>\n'
        )
    return "".join(out) + "</robot>\n"


KITTI_NOTE = (
    "calib_time: written by icpnp export; p_cam = R p_velo + T, metres, into this camera's own "
    "optical frame (x right, y down, z forward; velo x forward, y left, z up), so project with "
    "R0_rect = identity and P = K [I | 0] of this camera\n"
)
"""The convention, in the one text field every KITTI calibration reader skips.

KITTI files have no comment syntax; readers split ``key: numbers`` lines and many reject anything
else (:func:`icpnp.dataset.readers.kitti_calib.read_calib_file` too), but all of them pass over
the text value of ``calib_time``, which KITTI raw's own files carry."""


def to_kitti(T_cam_lidar: Any) -> str:
    """KITTI ``Tr_velo_to_cam: 12 numbers`` (the 3x4 ``[R | t]`` of T_cam_lidar, row-major).

    The data line comes first (readers that pick lines by index find it there), then the
    convention as :data:`KITTI_NOTE`.
    """
    T = _checked(T_cam_lidar)
    return f"Tr_velo_to_cam: {_nums(T[:3, :])}\n" + KITTI_NOTE


def to_kitti_raw(T_cam_lidar: Any) -> str:
    """KITTI raw's ``calib_velo_to_cam.txt``: ``calib_time`` (:data:`KITTI_NOTE`), ``R:`` (9
    numbers, row-major) and ``T:`` (3, metres), in KITTI's own order."""
    T = _checked(T_cam_lidar)
    return KITTI_NOTE + f"R: {_nums(T[:3, :3])}\nT: {_nums(T[:3, 3])}\n"


OPENCV_NOTES = (
    "rvec = Rodrigues(R) (axis * angle, radians), tvec = t (metres): p_cam = R p_lidar + tvec,",
    "the lidar -> camera transform cv2.projectPoints(points_lidar, rvec, tvec, K, D) expects",
    "(objectPoints in the lidar frame)",
    "R: 3x3 rotation; T: 4x4 [R tvec; 0 0 0 1] = T_cam_lidar (not a stereo 3x1 T)",
)


def _rvec(T: FloatArray) -> FloatArray:
    return Rotation.from_matrix(T[:3, :3]).as_rotvec()


def _cv_matrix(name: str, M: Any) -> str:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    data = ", ".join(_num(v) for v in M.ravel())
    return (
        f"{name}: !!opencv-matrix\n   rows: {M.shape[0]}\n   cols: {M.shape[1]}\n   dt: d\n"
        f"   data: [ {data} ]\n"
    )


def to_opencv_yaml(T_cam_lidar: Any) -> str:
    """YAML for ``cv2.FileStorage``: ``rvec`` (3x1), ``tvec`` (3x1), ``R`` (3x3), ``T`` (4x4)."""
    T = _checked(T_cam_lidar)
    out = ["%YAML:1.0\n---\n# icpnp extrinsic for OpenCV: lidar -> camera optical frame\n"]
    out.append(_comments("# ", CONVENTION, OPENCV_NOTES))
    out.append(_cv_matrix("rvec", _rvec(T).reshape(3, 1)))
    out.append(_cv_matrix("tvec", T[:3, 3].reshape(3, 1)))
    out.append(_cv_matrix("R", T[:3, :3]))
    out.append(_cv_matrix("T", T))
    return "".join(out)


def to_opencv_json(T_cam_lidar: Any) -> str:
    """JSON with ``rvec``, ``tvec``, ``R``, ``T`` (as :func:`to_opencv_yaml`) and ``quat_xyzw``."""
    T = _checked(T_cam_lidar) + 0.0
    doc = {
        "convention": "; ".join((*CONVENTION, *OPENCV_NOTES)).replace(",;", ";"),
        "rvec": (_rvec(T) + 0.0).tolist(),
        "tvec": T[:3, 3].tolist(),
        "R": T[:3, :3].tolist(),
        "T": T.tolist(),
        "quat_xyzw": (quat_xyzw_from_T(T) + 0.0).tolist(),
    }
    # one key a line, each matrix row on one line (plain json.dumps would put a number a line)
    return (
        "{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in doc.items()) + "\n}\n"
    )


# ------------------------------------------------------------------------------------ registry
@dataclass(frozen=True)
class ExportFormat:
    """One output format: its name, the file name ``--to all`` gives it, and its writer."""

    name: str
    filename: str
    description: str
    render: Callable[[FloatArray, Frames, dict[str, Any] | None], str] = field(repr=False)


FORMATS: dict[str, ExportFormat] = {
    f.name: f
    for f in (
        ExportFormat("icpnp", "extrinsic.yaml", "icpnp extrinsic YAML (T, inverse, quat, rpy)",
                     lambda T, fr, ex: to_icpnp_yaml(T, ex)),
        ExportFormat("ros1", "static_transform_ros1.sh", "ROS 1 tf2_ros static_transform_publisher",
                     lambda T, fr, ex: to_ros1(T, fr)),
        ExportFormat("ros2", "static_transform_ros2.sh", "ROS 2 static_transform_publisher (flags)",
                     lambda T, fr, ex: to_ros2(T, fr)),
        ExportFormat("urdf", "extrinsic.urdf", "URDF fixed joint(s) with origin xyz/rpy",
                     lambda T, fr, ex: to_urdf(T, fr)),
        ExportFormat("kitti", "calib_Tr_velo_to_cam.txt", "KITTI Tr_velo_to_cam: 12 numbers",
                     lambda T, fr, ex: to_kitti(T)),
        ExportFormat("kitti-raw", "calib_velo_to_cam.txt", "KITTI raw calib_velo_to_cam.txt R:/T:",
                     lambda T, fr, ex: to_kitti_raw(T)),
        ExportFormat("opencv-yaml", "extrinsic_opencv.yml", "cv2.FileStorage YAML: rvec tvec R T",
                     lambda T, fr, ex: to_opencv_yaml(T)),
        ExportFormat("opencv-json", "extrinsic_opencv.json", "JSON: rvec tvec R T quat_xyzw",
                     lambda T, fr, ex: to_opencv_json(T)),
    )
}  # fmt: skip


def export_text(
    T_cam_lidar: Any,
    fmt: str,
    frames: Frames | None = None,
    extra: dict[str, Any] | None = None,
) -> str:
    """The text of one format (``extra`` keys go into the ``icpnp`` YAML only).

    Raises:
        ConfigError: unknown format, or T_cam_lidar is not a finite rigid transform.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"unknown export format {fmt!r}; choose from {', '.join(FORMATS)}")
    return FORMATS[fmt].render(_checked(T_cam_lidar), frames or Frames(), extra)


def write_export(
    path: str | os.PathLike[str],
    T_cam_lidar: Any,
    fmt: str,
    frames: Frames | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write one format to ``path`` atomically (a failure leaves any previous file intact)."""
    text = export_text(T_cam_lidar, fmt, frames, extra)
    atomic_write_text(path, text)
    return Path(path)


def write_all(
    folder: str | os.PathLike[str],
    T_cam_lidar: Any,
    frames: Frames | None = None,
    extra: dict[str, Any] | None = None,
) -> list[Path]:
    """Write every format into ``folder`` (file names from :data:`FORMATS`); returns the paths.

    Every text is rendered before the first file is written, and each file is written atomically.
    """
    texts = {f.filename: export_text(T_cam_lidar, f.name, frames, extra) for f in FORMATS.values()}
    paths = []
    for name, text in texts.items():
        atomic_write_text(Path(folder) / name, text)
        paths.append(Path(folder) / name)
    return paths


# ------------------------------------------------------------------------------------- rigs
RIG_TREE_FORMATS = {"ros1": ros1_text, "ros2": ros2_text, "urdf": urdf_text}
"""Formats that hold a whole rig in one file (every camera's edges of one tf tree)."""


def rig_frames(camera: str, lidar: str = "lidar", body: bool = False) -> Frames:
    """The frames of one rig camera: ``<camera>_optical_frame`` (and ``<camera>_link`` with
    ``body``) under the shared ``lidar`` frame (a bag topic's slashes become underscores)."""
    key = re.sub(r"[^A-Za-z0-9_.-]+", "_", camera).strip("_") or "camera"
    if body:
        return Frames(lidar=lidar, camera=f"{key}_optical_frame", body=f"{key}_link")
    return Frames(lidar=lidar, camera=f"{key}_optical_frame")


def rig_text(
    T_cam_lidar: dict[str, Any], fmt: str, lidar: str = "lidar", body: bool = False
) -> str:
    """One tf-tree file (ros1, ros2, urdf) with every camera of a rig under the lidar.

    Raises:
        ConfigError: a format that holds one camera per file, or a transform that is not rigid.
    """
    keys = [rig_frames(n).camera for n in T_cam_lidar]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"camera names {', '.join(map(repr, T_cam_lidar))} share frame names")
    if fmt not in RIG_TREE_FORMATS:
        raise ConfigError(
            f"a rig in one {fmt} file is not possible: choose {', '.join(RIG_TREE_FORMATS)}, "
            "or --to all --out FOLDER (one folder per camera)"
        )
    edges = [
        e
        for name, T in T_cam_lidar.items()
        for e in static_transforms(T, rig_frames(name, lidar, body))
    ]
    return RIG_TREE_FORMATS[fmt](edges)


def write_rig_all(
    folder: str | os.PathLike[str],
    T_cam_lidar: dict[str, Any],
    lidar: str = "lidar",
    body: bool = False,
    extras: dict[str, dict[str, Any]] | None = None,
) -> list[Path]:
    """Every format for a rig: the tf-tree formats once for the whole rig (``rig_<file>``), and
    each camera's every format in ``folder/<camera>/`` (``extras``: camera -> the keys its
    icpnp YAML carries, e.g. its verdict); all rendered before the first write."""
    texts: dict[Path, str] = {}
    out = Path(folder)
    for fmt in RIG_TREE_FORMATS:
        texts[out / f"rig_{FORMATS[fmt].filename}"] = rig_text(T_cam_lidar, fmt, lidar, body)
    for name, T in T_cam_lidar.items():
        frames = rig_frames(name, lidar, body)
        sub = out / frames.camera.removesuffix("_optical_frame")
        for f in FORMATS.values():
            texts[sub / f.filename] = export_text(T, f.name, frames, (extras or {}).get(name))
    for path, text in texts.items():
        atomic_write_text(path, text)
    return list(texts)
