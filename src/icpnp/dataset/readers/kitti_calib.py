"""KITTI calibration files: ``key: numbers`` text, projection matrices and the extrinsic they imply.

KITTI raw drives (``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``) and the object benchmark
(``calib/<stem>.txt``) give a rectified projection ``P`` (3x4) per camera, the rectifying rotation
of camera 0 and the velodyne -> camera 0 transform. A point projects into camera k as
``x = P_k · R_rect_00 · [R|T]_velo_to_cam · X_velo``. Writing ``P_k = K [I | K^-1 p4]``
(K = P_k[:, :3], p4 = P_k[:, 3]: the camera's offset from rectified camera 0, its stereo
baseline) splits this into a pinhole camera K without distortion (the images are rectified) and

    T_cam_lidar = [I | K^-1 p4] · R_rect_00 · [R|T]_velo_to_cam,

the extrinsic of camera k's optical frame (x right, y down, z forward; metres).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.limits import check_image_size, read_text
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import is_rigid, make_T, orthonormalize_T

FloatArray = NDArray[np.float64]

TEXT_KEYS = ("calib_time",)
"""Keys whose value is text (skipped); every other value must be numbers."""

OBJECT_ALIASES = {
    "R_rect": "R0_rect",
    "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_imu_velo": "Tr_imu_to_velo",
}
"""KITTI tracking's names of the object benchmark's keys."""


def read_calib_file(path: str | os.PathLike[str]) -> dict[str, FloatArray]:
    """Parse a KITTI calibration text file: ``key: v1 v2 ...`` a line (``key v1 v2 ...`` as in
    KITTI tracking is accepted too; blank lines are skipped).

    Returns:
        key -> the line's numbers (flat float64 array).
    Raises:
        DatasetError: missing or unreadable file, a line without a key, a repeated key, or a
            non-number (the file and line are named).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such calibration file")
    text = read_text(path, what="calibration file")
    out: dict[str, FloatArray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            key, _, rest = line.strip().partition(" ")
        key = key.strip()
        if not key or len(key.split()) != 1:
            raise DatasetError(f"{path}: line {lineno} is not 'key: numbers': {line.strip()!r}")
        if key in out:
            raise DatasetError(f"{path}: line {lineno} repeats key {key}")
        if key in TEXT_KEYS:
            continue
        try:
            values = np.array([float(v) for v in rest.split()], dtype=float)
        except ValueError as err:
            raise DatasetError(f"{path}: line {lineno} ({key}) holds a non-number") from err
        if not np.all(np.isfinite(values)):
            raise DatasetError(f"{path}: line {lineno} ({key}) holds a NaN or infinite value")
        out[key] = values
    return out


def get_matrix(
    calib: dict[str, FloatArray], key: str, shape: tuple[int, int], path: Path
) -> FloatArray:
    """Entry ``key`` of a parsed calibration file as a ``shape`` matrix (row-major)."""
    if key not in calib:
        have = ", ".join(sorted(calib)) or "nothing"
        raise DatasetError(f"{path}: no {key} line (the file has {have})")
    values = calib[key]
    if values.size != shape[0] * shape[1]:
        raise DatasetError(
            f"{path}: {key} must hold {shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), "
            f"got {values.size}"
        )
    return values.reshape(shape)


def rigid(R: FloatArray, t: FloatArray, what: str, path: Path) -> FloatArray:
    """``[R | t]`` as a 4x4 transform; R must be a rotation (to KITTI's 7 digits)."""
    T = make_T(R, t)
    if not is_rigid(T, tol=1e-4):
        raise DatasetError(f"{path}: {what} is not a rotation (not orthonormal or det != 1)")
    return T


def split_projection(
    P: FloatArray, width: int, height: int, path: Path, name: str = "camera"
) -> tuple[Camera, FloatArray]:
    """Split a rectified projection ``P = K [I | K^-1 p4]`` (3x4 or 4x4).

    Returns:
        The pinhole camera (K, no distortion, ``width`` x ``height``) and the (4, 4) transform
        ``T_cam_rect = [I | K^-1 p4]`` from the rectified reference frame to this camera.
    Raises:
        DatasetError: K is not an intrinsic matrix (the file is named).
    """
    check_image_size(width, height, path, f"{name} image")
    P = np.asarray(P, dtype=float)[:3, :]
    K = P[:, :3]
    p4 = np.zeros(3) if P.shape[1] == 3 else P[:, 3]
    try:
        camera = Camera(width, height, K, "none", (), name=name)
    except ConfigError as err:
        raise DatasetError(f"{path}: {err}") from err
    return camera, make_T(np.eye(3), np.linalg.solve(K, p4))


def raw_calibration(cam_to_cam: Path, velo_to_cam: Path, index: int) -> tuple[Camera, FloatArray]:
    """Camera ``index`` (0..3) of a KITTI raw drive and its reference extrinsic.

    Args:
        cam_to_cam: ``calib_cam_to_cam.txt`` (P_rect_0k, S_rect_0k, R_rect_00).
        velo_to_cam: ``calib_velo_to_cam.txt`` (R, T: velodyne -> camera 0).
        index: the camera (2 = image_02, the left colour camera).
    Returns:
        The rectified pinhole camera (size S_rect_0k) and T_cam_lidar (4, 4), see the module
        docstring.
    """
    cc = read_calib_file(cam_to_cam)
    vc = read_calib_file(velo_to_cam)
    P = get_matrix(cc, f"P_rect_0{index}", (3, 4), cam_to_cam)
    size = get_matrix(cc, f"S_rect_0{index}", (1, 2), cam_to_cam)[0]
    if not np.all(np.abs(size) < 1e9):
        raise DatasetError(f"{cam_to_cam}: S_rect_0{index} {size.tolist()} is not an image size")
    width, height = round(size[0]), round(size[1])
    R_rect = rigid(
        get_matrix(cc, "R_rect_00", (3, 3), cam_to_cam), np.zeros(3), "R_rect_00", cam_to_cam
    )
    T_velo = rigid(
        get_matrix(vc, "R", (3, 3), velo_to_cam),
        get_matrix(vc, "T", (3, 1), velo_to_cam)[:, 0],
        "R",
        velo_to_cam,
    )
    camera, T_cam_rect = split_projection(P, width, height, cam_to_cam, f"image_0{index}")
    return camera, orthonormalize_T(T_cam_rect @ R_rect @ T_velo)


def object_calibration(path: Path, index: int) -> tuple[FloatArray, FloatArray | None]:
    """Projection and reference extrinsic of camera ``index`` in a KITTI object calib file.

    Args:
        path: ``calib/<stem>.txt`` with P0..P3, R0_rect, Tr_velo_to_cam (KITTI tracking's names
            R_rect, Tr_velo_cam accepted); or a file holding only one projection matrix (12 or
            16 numbers, as mmdetection3d's demo ``000008.txt``), which gives no extrinsic.
        index: the camera (2 = image_2).
    Returns:
        P (3, 4) and ``T_cam_lidar_without_P`` (4, 4) = R0_rect · Tr_velo_to_cam (None for a
        projection-only file); :func:`split_projection` turns P into the camera and the
        remaining offset.
    """
    calib = _object_calib(path)
    if set(calib) == {"P"}:
        P = calib["P"].reshape(-1, 4)[:3]
        return P, None
    P = get_matrix(calib, f"P{index}", (3, 4), path)
    R0 = rigid(get_matrix(calib, "R0_rect", (3, 3), path), np.zeros(3), "R0_rect", path)
    Tr = get_matrix(calib, "Tr_velo_to_cam", (3, 4), path)
    return P, R0 @ rigid(Tr[:, :3], Tr[:, 3], "Tr_velo_to_cam", path)


def _object_calib(path: Path) -> dict[str, FloatArray]:
    if path.is_file():
        numbers = read_text(path, what="calibration file").split()
        if len(numbers) in (12, 16) and all(_is_number(x) for x in numbers):
            P = np.array([float(x) for x in numbers])
            if len(numbers) == 16 and not np.array_equal(P[12:], [0.0, 0.0, 0.0, 1.0]):
                raise DatasetError(f"{path}: a 4x4 projection must end with the row 0 0 0 1")
            return {"P": P}
    calib = read_calib_file(path)
    return {OBJECT_ALIASES.get(k, k): v for k, v in calib.items()}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
