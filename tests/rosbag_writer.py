"""Test helper: ROS1 and ROS2 (sqlite3, mcap) bags of a dataset, written with rosbags' own writers.

Each frame k of the dataset becomes, at header stamp ``T0_NS + k * 100 ms``: a PointCloud2 (in one
of several field layouts), a CameraInfo, an image (Image or CompressedImage) ``image_offset_ns``
later, a mask image with the image's stamp, and a distractor image and empty mask 50 ms later
(which pairing must not pick). Bag (record) times are the stamps plus 10 ms of latency.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from icpnp.dataset.types import Dataset, Frame

T0_NS = 1_700_000_000_000_000_000
FRAME_PERIOD_NS = 100_000_000
LATENCY_NS = 10_000_000
DISTRACTOR_NS = 50_000_000
ORGANISED_ROWS = 4

PC2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"


@dataclass(frozen=True)
class BagSpec:
    """What to write.

    kind: ros1, sqlite3 or mcap. cloud: packed (x y z intensity float32, unorganised), organised
    (4 rows with NaN holes, point_step and row padding, uint16 ring, uint32 t) or organised-be
    (the same, big-endian). image: bgr8, rgb8 (row padding), png or jpeg (CompressedImage).
    mask: mono8 (0/255), mono16 (instance id MASK_ID, big-endian), png (CompressedImage) or None.
    """

    kind: str = "ros1"
    cloud: str = "packed"
    image: str = "bgr8"
    mask: str | None = "mono8"
    image_offset_ns: tuple[int, ...] = (1_500_000, -2_000_000)
    zero_stamps: bool = False
    zero_k: bool = False
    camera_info: bool = True
    extra_lidar_topic: str | None = None
    extra_image_topic: str | None = None


MASK_ID = 300
LIDAR_TOPIC = "/os_cloud_node/points"
INFO_TOPIC = "/camera/color/camera_info"
MASK_TOPIC = "/camera/mask"


def image_topic(spec: BagSpec) -> str:
    return "/camera/color/image_raw" + ("/compressed" if spec.image in ("png", "jpeg") else "")


def lidar_stamp_ns(k: int) -> int:
    return T0_NS + k * FRAME_PERIOD_NS


def bag_path(root: Path, spec: BagSpec) -> Path:
    return root / ("run.bag" if spec.kind == "ros1" else f"run_{spec.kind}")


class _Msgs:
    def __init__(self, spec: BagSpec) -> None:
        self.ros1 = spec.kind == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        self.spec = spec

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        T = self.ts.types
        if self.spec.zero_stamps:
            stamp_ns = 0
        stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        extra = {"seq": 0} if self.ros1 else {}
        return T["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame_id)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return bytes(self.ts.serialize_ros1(msg, msgtype))
        return bytes(self.ts.serialize_cdr(msg, msgtype))


def cloud_records(frame: Frame, layout: str) -> tuple[np.ndarray, int, int, int]:
    """The point records of a layout: (data bytes as uint8, height, width, row_step)."""
    cloud = frame.cloud
    n = len(cloud)
    if layout == "packed":
        rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
        for i, a in enumerate("xyz"):
            rec[a] = cloud.points[:, i]
        rec["intensity"] = cloud.fields["intensity"]
        return rec.view(np.uint8).reshape(-1), 1, n, rec.itemsize * n
    order = ">" if layout == "organised-be" else "<"
    dtype = organised_dtype(order)
    slots = n + n // 6 + 10  # a NaN hole every 7 slots, NaN slots at the end of the grid
    width = -(-slots // ORGANISED_ROWS)
    grid = np.zeros(ORGANISED_ROWS * width, dtype=dtype)
    grid["x"] = grid["y"] = grid["z"] = np.nan
    holes = np.arange(len(grid)) % 7 == 3
    where = np.flatnonzero(~holes)[:n]
    for i, a in enumerate("xyz"):
        grid[a][where] = cloud.points[:, i]
    grid["intensity"][where] = cloud.fields["intensity"]
    grid["ring"][where] = cloud.fields["ring"]
    grid["t"][where] = organised_t(n)
    row_step = width * dtype.itemsize + 16
    rows = np.zeros((ORGANISED_ROWS, row_step), dtype=np.uint8)
    rows[:, : width * dtype.itemsize] = grid.view(np.uint8).reshape(ORGANISED_ROWS, -1)
    rows[:, width * dtype.itemsize :] = 0xAB  # row padding must be skipped
    return rows.reshape(-1), ORGANISED_ROWS, width, row_step


def organised_dtype(order: str) -> np.dtype:
    """x y z float32 at 0 4 8, intensity float32 at 16, ring uint16 at 20, t uint32 at 24."""
    return np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "t"],
            "formats": [order + "f4"] * 4 + [order + "u2", order + "u4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )


def organised_t(n: int) -> np.ndarray:
    return (np.arange(n, dtype=np.uint32) * 97) % 100_000


def _point_cloud2(m: _Msgs, frame: Frame, stamp_ns: int) -> Any:
    T = m.ts.types
    data, height, width, row_step = cloud_records(frame, m.spec.cloud)
    PF = T["sensor_msgs/msg/PointField"]
    if m.spec.cloud == "packed":
        fields = [PF(name=a, offset=4 * i, datatype=7, count=1) for i, a in enumerate("xyz")]
        fields.append(PF(name="intensity", offset=12, datatype=7, count=1))
        step = 16
    else:
        fields = [PF(name=a, offset=4 * i, datatype=7, count=1) for i, a in enumerate("xyz")]
        fields += [
            PF(name="intensity", offset=16, datatype=7, count=1),
            PF(name="ring", offset=20, datatype=4, count=1),
            PF(name="t", offset=24, datatype=6, count=1),
        ]
        step = 32
    return T[PC2](
        header=m.header(stamp_ns, "os_lidar"),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=m.spec.cloud == "organised-be",
        point_step=step,
        row_step=row_step,
        data=data,
        is_dense=m.spec.cloud == "packed",
    )


def _raw_image(m: _Msgs, stamp_ns: int, pixels: np.ndarray, encoding: str, pad: int = 0) -> Any:
    big = encoding == "mono16"
    arr = pixels.astype(">u2" if big else pixels.dtype)
    h, w = arr.shape[:2]
    rows = arr.reshape(h, -1).view(np.uint8).reshape(h, -1)
    step = rows.shape[1] + pad
    data = np.zeros((h, step), dtype=np.uint8)
    data[:, : rows.shape[1]] = rows
    return m.ts.types[IMAGE](
        header=m.header(stamp_ns, "camera"),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=big,
        step=step,
        data=data.reshape(-1),
    )


def _compressed(m: _Msgs, stamp_ns: int, pixels: np.ndarray, fmt: str) -> Any:
    ok, buf = cv2.imencode("." + ("jpg" if fmt == "jpeg" else fmt), pixels)
    assert ok
    return m.ts.types[COMPRESSED](
        header=m.header(stamp_ns, "camera"), format=fmt, data=np.asarray(buf).reshape(-1)
    )


def _image(m: _Msgs, stamp_ns: int, bgr: np.ndarray) -> tuple[str, Any]:
    kind = m.spec.image
    if kind == "bgr8":
        return IMAGE, _raw_image(m, stamp_ns, bgr, "bgr8")
    if kind == "rgb8":
        return IMAGE, _raw_image(m, stamp_ns, bgr[:, :, ::-1].copy(), "rgb8", pad=8)
    return COMPRESSED, _compressed(m, stamp_ns, bgr, kind)


def _mask(m: _Msgs, stamp_ns: int, mask: np.ndarray) -> tuple[str, Any]:
    kind = m.spec.mask
    if kind == "mono8":
        return IMAGE, _raw_image(m, stamp_ns, mask.astype(np.uint8) * 255, "mono8")
    if kind == "mono16":
        return IMAGE, _raw_image(m, stamp_ns, mask.astype(np.uint16) * MASK_ID, "mono16")
    return COMPRESSED, _compressed(m, stamp_ns, mask.astype(np.uint8) * 255, "png")


def _camera_info(m: _Msgs, dataset: Dataset, stamp_ns: int) -> Any:
    cam = dataset.camera
    K = np.zeros(9) if m.spec.zero_k else cam.K.reshape(-1).astype(float)
    model = cam.distortion_model if cam.distortion_model != "none" else "plumb_bob"
    D = np.array(cam.D if cam.distortion_model != "none" else [0.0] * 5, dtype=float)
    P = np.zeros(12)
    P.reshape(3, 4)[:, :3] = K.reshape(3, 3)
    fields = {"d": D, "k": K, "r": np.eye(3).reshape(-1), "p": P}
    if m.ros1:
        fields = {k.upper(): v for k, v in fields.items()}
    roi = m.ts.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return m.ts.types[INFO](
        header=m.header(stamp_ns, "camera"),
        height=cam.height,
        width=cam.width,
        distortion_model=model,
        **fields,
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _messages(m: _Msgs, dataset: Dataset) -> list[tuple[int, str, str, Any]]:
    """(bag time, topic, type, message) of every message, in bag-time order."""
    spec, out = m.spec, []
    for k, f in enumerate(dataset.frames):
        assert f.image is not None, "the dataset needs images (simulate with images=True)"
        t = lidar_stamp_ns(k)
        out.append((t, LIDAR_TOPIC, PC2, _point_cloud2(m, f, t)))
        if spec.extra_lidar_topic:
            out.append((t, spec.extra_lidar_topic, PC2, _point_cloud2(m, f, t)))
        if spec.camera_info:
            out.append((t, INFO_TOPIC, INFO, _camera_info(m, dataset, t)))
        t_img = t + spec.image_offset_ns[k % len(spec.image_offset_ns)]
        for stamp, bgr, mask in (
            (t_img, f.image, next(iter(f.masks.values()))),
            (t_img + DISTRACTOR_NS, np.zeros_like(f.image), None),
        ):
            out.append((stamp, image_topic(spec), *_image(m, stamp, bgr)))
            if spec.extra_image_topic:
                out.append((stamp, spec.extra_image_topic, *_image(m, stamp, bgr)))
            if spec.mask is not None:
                empty = np.zeros(f.image.shape[:2], dtype=bool)
                out.append((stamp, MASK_TOPIC, *_mask(m, stamp, empty if mask is None else mask)))
    return sorted(((t + LATENCY_NS, *rest) for t, *rest in out), key=lambda x: x[0])


def _writer(path: Path, kind: str) -> Any:
    if kind == "ros1":
        return Writer1(path)
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    kwargs: dict[str, Any] = {"storage_plugin": plugin}
    if "version" in inspect.signature(Writer2).parameters:  # required from rosbags 0.11
        kwargs["version"] = Writer2.VERSION_LATEST
    return Writer2(path, **kwargs)


def write_bag(root: Path, dataset: Dataset, spec: BagSpec) -> Path:
    """Write the dataset as a bag under ``root``; returns the bag path (file or folder)."""
    m = _Msgs(spec)
    root.mkdir(parents=True, exist_ok=True)
    path = bag_path(root, spec)
    with _writer(path, spec.kind) as w:
        conns: dict[str, Any] = {}
        for bag_ns, topic, msgtype, msg in _messages(m, dataset):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=m.ts)
            w.write(conns[topic], bag_ns, m.serialize(msg, msgtype))
    return path
