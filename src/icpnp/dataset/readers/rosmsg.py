"""Decoding of the sensor_msgs a bag holds: PointCloud2, Image, CompressedImage, CameraInfo.

The functions take deserialized messages (the dataclasses of a ``rosbags`` typestore, or any
object with the same attribute names, ROS1 or ROS2 spelling) and return numpy arrays and icpnp
types; they do not import ``rosbags`` themselves. ``where`` names the message in errors (e.g.
``run.bag:/os_cloud@1690000000123456789``). Every problem raises a one-line
:class:`~icpnp.errors.DatasetError`.
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import check_distortion
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.images import decode_bytes, mask_from_pixels, to_bgr, to_uint8
from icpnp.dataset.limits import check_image_size
from icpnp.dataset.types import SINGLE_OBJECT
from icpnp.errors import ConfigError, DatasetError

log = logging.getLogger(__name__)

POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""sensor_msgs/PointField datatype (INT8 .. FLOAT64) -> numpy type code (no byte order)."""

# encoding -> (numpy type code, channels, cv2 conversion to BGR or None when already BGR/grey)
_ENCODINGS: dict[str, tuple[str, int, int | None]] = {
    "bgr8": ("u1", 3, None),
    "rgb8": ("u1", 3, cv2.COLOR_RGB2BGR),
    "bgra8": ("u1", 4, cv2.COLOR_BGRA2BGR),
    "rgba8": ("u1", 4, cv2.COLOR_RGBA2BGR),
    "mono8": ("u1", 1, None),
    "mono16": ("u2", 1, None),
    "8UC1": ("u1", 1, None),
    "8UC3": ("u1", 3, None),
    "8UC4": ("u1", 4, cv2.COLOR_BGRA2BGR),
    "16UC1": ("u2", 1, None),
    # cv_bridge's mapping: OpenCV names a Bayer pattern by the second row's first two pixels
    "bayer_rggb8": ("u1", 1, cv2.COLOR_BayerBG2BGR),
    "bayer_bggr8": ("u1", 1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": ("u1", 1, cv2.COLOR_BayerGR2BGR),
    "bayer_grbg8": ("u1", 1, cv2.COLOR_BayerGB2BGR),
    "uyvy": ("u1", 2, cv2.COLOR_YUV2BGR_UYVY),
    "yuv422": ("u1", 2, cv2.COLOR_YUV2BGR_UYVY),
    "yuyv": ("u1", 2, cv2.COLOR_YUV2BGR_YUYV),
    "yuv422_yuy2": ("u1", 2, cv2.COLOR_YUV2BGR_YUYV),
}
IMAGE_ENCODINGS = tuple(_ENCODINGS)
"""sensor_msgs/Image encodings :func:`image_to_bgr` understands."""


def _rows(data: Any, rows: int, step: int, used: int, where: str, what: str) -> NDArray[np.uint8]:
    """The (rows, used) bytes of a row-padded buffer (``step`` bytes a row), contiguous."""
    if isinstance(data, bytes | bytearray | memoryview):
        buf = np.frombuffer(data, dtype=np.uint8)
    else:
        buf = np.asarray(data, dtype=np.uint8).reshape(-1)
    if step < used:
        raise DatasetError(f"{where}: {what} row step {step} B is shorter than a row ({used} B)")
    if len(buf) < rows * step:
        raise DatasetError(
            f"{where}: {what} data is {len(buf)} B, expected {rows} rows x {step} B (truncated)"
        )
    return np.ascontiguousarray(buf[: rows * step].reshape(rows, step)[:, :used])


# --- PointCloud2 ---------------------------------------------------------------------------


def point_cloud2_dtype(msg: Any, where: str) -> np.dtype[Any]:
    """The numpy structured dtype of one point of a PointCloud2 (its fields, offsets, padding).

    Fields with ``count`` > 1 (arrays, e.g. a descriptor) and repeated names are left out.
    """
    order = ">" if msg.is_bigendian else "<"
    point_step = int(msg.point_step)
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    for f in msg.fields:
        code = POINT_FIELD_TYPES.get(int(f.datatype))
        if code is None:
            raise DatasetError(f"{where}: field {f.name!r} has unknown datatype {f.datatype}")
        count = max(int(f.count), 1)
        if int(f.offset) < 0:
            raise DatasetError(f"{where}: field {f.name!r} has a negative offset {f.offset}")
        if int(f.offset) + count * int(code[1]) > point_step:
            raise DatasetError(
                f"{where}: field {f.name!r} at offset {f.offset} overruns point_step {point_step}"
            )
        name = str(f.name)
        if count != 1 or name in names or not name or len(name.split()) != 1:
            log.debug("%s: skipping field %r (count %d)", where, name, count)
            continue
        names.append(name)
        formats.append(order + code)
        offsets.append(int(f.offset))
    for axis in "xyz":
        if axis not in names:
            raise DatasetError(f"{where}: PointCloud2 has no {axis} field (has: {' '.join(names)})")
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )


def decode_point_cloud2(msg: Any, where: str) -> PointCloud:
    """A sensor_msgs/PointCloud2 as a :class:`PointCloud`.

    Any field layout is read: field offsets and INT8..FLOAT64 types, ``point_step`` padding,
    ``row_step`` padding, ``is_bigendian``, organised (``height`` > 1) or not. x y z become
    float64 metres; every other scalar field is kept with its own type (native byte order).
    Points with a non-finite coordinate and points at exactly (0, 0, 0) (the no-return marker of
    organised clouds) are dropped.

    Args:
        msg: the deserialized message.
        where: names the message in errors.
    Raises:
        DatasetError: no x/y/z field, a field beyond ``point_step``, truncated data.
    """
    dtype = point_cloud2_dtype(msg, where)
    height, width = int(msg.height), int(msg.width)
    rows = _rows(msg.data, height, int(msg.row_step), width * dtype.itemsize, where, "cloud")
    table = rows.view(dtype).reshape(-1)
    points = np.column_stack([table[a].astype(np.float64) for a in "xyz"])
    keep = np.isfinite(points).all(axis=1) & (points != 0.0).any(axis=1)
    fields = {
        n: table[n][keep].astype(dtype[n].newbyteorder("="))
        for n in dtype.names or ()
        if n not in ("x", "y", "z")
    }
    if not keep.all():
        log.debug("%s: dropped %d of %d invalid points", where, int((~keep).sum()), len(keep))
    return PointCloud(points[keep], fields)


# --- Image, CompressedImage ---------------------------------------------------------------------


def image_array(msg: Any, where: str) -> NDArray[Any]:
    """The pixels of a sensor_msgs/Image as stored: (H, W) or (H, W, C), native byte order.

    Row padding (``step``) is removed. The encoding must be one of :data:`IMAGE_ENCODINGS`.
    """
    encoding = str(msg.encoding)
    spec = _ENCODINGS.get(encoding) or _ENCODINGS.get(encoding.lower())
    if spec is None:
        raise DatasetError(
            f"{where}: unsupported image encoding {encoding!r} (supported: "
            f"{', '.join(IMAGE_ENCODINGS)})"
        )
    code, channels, _ = spec
    dtype = np.dtype((">" if msg.is_bigendian else "<") + code)
    height, width = int(msg.height), int(msg.width)
    if height <= 0 or width <= 0:
        raise DatasetError(f"{where}: image is {width}x{height}")
    rows = _rows(msg.data, height, int(msg.step), width * channels * dtype.itemsize, where, "image")
    pixels = rows.view(dtype).astype(dtype.newbyteorder("="))
    return pixels.reshape(height, width) if channels == 1 else pixels.reshape(height, width, -1)


def _to_bgr8(pixels: NDArray[Any], conversion: int | None, where: str) -> NDArray[np.uint8]:
    pixels = to_uint8(pixels)  # 16-bit grey: scaled, not cut to its high byte
    if conversion is not None:
        try:
            return np.asarray(cv2.cvtColor(pixels, conversion), dtype=np.uint8)
        except cv2.error as err:  # e.g. a 4:2:2 image of odd width
            why = str(err).strip().splitlines()[-1]
            raise DatasetError(
                f"{where}: cannot convert the {pixels.shape[1]}x{pixels.shape[0]} image ({why})"
            ) from err
    return to_bgr(pixels)


def image_to_bgr(msg: Any, where: str) -> NDArray[np.uint8]:
    """A sensor_msgs/Image as an (H, W, 3) uint8 BGR image (16-bit grey scaled to 8 bits)."""
    pixels = image_array(msg, where)
    spec = _ENCODINGS.get(str(msg.encoding)) or _ENCODINGS[str(msg.encoding).lower()]
    return _to_bgr8(pixels, spec[2], where)


def compressed_array(msg: Any, where: str, size: tuple[int, int] | None = None) -> NDArray[Any]:
    """The decoded pixels of a sensor_msgs/CompressedImage (JPEG, PNG, ...): grey, BGR or BGRA.

    ``size`` (width, height), when given, is checked against the encoded header before any
    pixel is decoded (:func:`icpnp.dataset.images.decode_bytes`).
    """
    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower():
        raise DatasetError(
            f"{where}: compressedDepth images are not supported (format {fmt[:40]!r})"
        )
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if not len(data):
        raise DatasetError(f"{where}: cannot decode the compressed image (no data)")
    return decode_bytes(data.tobytes(), size, where)


def compressed_to_bgr(
    msg: Any, where: str, size: tuple[int, int] | None = None
) -> NDArray[np.uint8]:
    """A sensor_msgs/CompressedImage as an (H, W, 3) uint8 BGR image (``size`` as in
    :func:`compressed_array`)."""
    return _to_bgr8(compressed_array(msg, where, size), None, where)


# --- masks -----------------------------------------------------------------------------------


def masks_from_pixels(
    pixels: NDArray[Any], mask_id: tuple[int, ...] | None, where: str, lossy: bool = False
) -> dict[str, NDArray[np.bool_]]:
    """Object masks from a mask image: nonzero = the object, or one mask per instance id.

    Args:
        pixels: (H, W) (or (H, W, C), binary masks only) values of a mask image.
        mask_id: instance ids to take (object ``id<k>`` where the pixel equals k); None = binary.
        where: names the message in errors.
        lossy: the image came JPEG-compressed: binary masks are thresholded at half range,
            instance ids cannot be read.
    Returns:
        object name -> (H, W) bool mask; objects with no pixel in this image are left out.
    """
    if mask_id is None:
        mask = mask_from_pixels(pixels, lossy)
        return {SINGLE_OBJECT: mask} if mask.any() else {}
    if lossy:
        raise DatasetError(
            f"{where}: instance ids cannot be read from a JPEG-compressed mask (JPEG changes "
            "ids along every outline); publish the id image as PNG or raw"
        )
    if pixels.ndim != 2:
        raise DatasetError(f"{where}: instance ids need a single-channel mask image (mono8/16)")
    out = {f"id{k}": np.asarray(pixels == k, dtype=bool) for k in mask_id}
    return {name: m for name, m in out.items() if m.any()}


# --- CameraInfo ------------------------------------------------------------------------------


def _field(msg: Any, ros2: str, ros1: str) -> Any:
    return getattr(msg, ros2) if hasattr(msg, ros2) else getattr(msg, ros1)


def camera_from_info(msg: Any, where: str, rectified: bool = False) -> Camera:
    """A sensor_msgs/CameraInfo as a :class:`Camera` (K, D, distortion model, image size).

    ``rectified``: the images are image_proc's rectified output; their camera is P's left 3x3
    (fx', fy', cx', cy') without distortion, as the CameraInfo message defines it.

    Raises:
        DatasetError: an all-zero K (or P, rectified) (an uncalibrated camera: give a
            camera_info YAML instead), a zero image size, or intrinsics :class:`Camera` rejects.
    """
    K = np.asarray(_field(msg, "k", "K"), dtype=float).reshape(-1)
    D = tuple(float(x) for x in np.asarray(_field(msg, "d", "D"), dtype=float).reshape(-1))
    if rectified:
        P = np.asarray(_field(msg, "p", "P"), dtype=float).reshape(-1)
        if P.size != 12 or not P.any():
            raise DatasetError(
                f"{where}: CameraInfo P is all zero, so rectified images have no intrinsics; "
                "give them as a camera_info YAML (--camera)"
            )
        K, D = P.reshape(3, 4)[:, :3].reshape(-1), ()
    if K.size != 9 or not K.any():
        raise DatasetError(
            f"{where}: CameraInfo K is all zero (the camera was not calibrated); give the "
            "intrinsics as a camera_info YAML (--camera)"
        )
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise DatasetError(f"{where}: CameraInfo image size is {width}x{height}")
    check_image_size(width, height, where, "CameraInfo image")
    if rectified:
        model = "none"
    else:
        model = str(msg.distortion_model) or ("plumb_bob" if any(D) else "none")
        model, D = check_distortion(model, list(D), where)  # the camera_info YAML's count rule
    name = str(getattr(msg.header, "frame_id", "") or "camera")
    try:
        return Camera(width, height, K.reshape(3, 3), model, D, name=name)
    except ConfigError as err:
        raise DatasetError(f"{where}: {err}") from err
