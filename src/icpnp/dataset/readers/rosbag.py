"""ROS1 and ROS2 bags -> :class:`Dataset`, read with the pure-Python ``rosbags`` library (no ROS).

Accepted paths: a ROS1 ``.bag`` file, a ROS2 bag folder (``metadata.yaml`` with ``.db3`` or
``.mcap`` files) or a lone ``.db3`` / ``.mcap`` file. Needs the ``[ros]`` extra
(``pip install "icpnp[ros]"``); messages are decoded by :mod:`icpnp.dataset.readers.rosmsg`.

Topics: a sensor_msgs/PointCloud2 topic (``lidar_topic``), an Image or CompressedImage topic
(``image_topic``), a CameraInfo topic (``camera_info_topic``; not needed with ``camera``, which
replaces it) and optionally a topic of mask images (``mask_topic``: mono8/mono16 Image or a
lossless CompressedImage; nonzero = the object, or instance ids with ``mask_id``). Unnamed topics
are auto-detected when the bag holds exactly one of the type; otherwise the error lists them.

Pairing: each scan is paired with the image whose header stamp is nearest, if it is within
``max_offset_ms``; each frame's mask is the mask message nearest to its image, within the same
offset. When a header stamp on these topics is zero, bag (record) times are used instead and a
warning says so. A summary (scans paired, largest and median offset, scans dropped) is logged,
as a warning when scans were dropped; each frame's offset is logged at DEBUG level.

Frames: the stem is the scan's stamp in nanoseconds, zero-padded to 19 digits
(``f"{stamp_ns:019d}"``, e.g. ``1690000000123456789``), so stems sort in time order; name masks
``<stem>.png`` after it for ``masks``. ``Frame.timestamp_ns`` is that stamp; ``Frame.sources``
names the messages (``lidar``, ``image``, ``mask`` -> ``<bag>:<topic>@<stamp ns>``). Frames
whose scan has no valid point are dropped with a warning.

Memory: a first pass reads only header stamps; the second decodes the kept messages only (at
most ``max_frames`` of them, evenly spaced) and stops after the last one.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import sqlite3
import struct
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.dataset.camera_info import read_camera_info
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.files import read_yaml
from icpnp.dataset.masks.sources import check_ids_seen, check_mask_ids
from icpnp.dataset.readers.bagcheck import check_bag
from icpnp.dataset.readers.rosmsg import (
    camera_from_info,
    compressed_array,
    compressed_to_bgr,
    decode_point_cloud2,
    image_array,
    image_to_bgr,
    masks_from_pixels,
)
from icpnp.dataset.types import Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError

log = logging.getLogger(__name__)

POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ROS2_SUFFIXES = (".db3", ".mcap")


def looks_like_rosbag(path: Path) -> bool:
    """True for a ``.bag``, ``.db3`` or ``.mcap`` file or a folder with metadata.yaml and one."""
    if path.is_file():
        return path.suffix in (".bag", *ROS2_SUFFIXES)
    return (
        path.is_dir()
        and (path / "metadata.yaml").is_file()
        and any(p.suffix in ROS2_SUFFIXES for p in path.iterdir())
    )


@dataclass(frozen=True)
class _Topics:
    lidar: str
    image: str
    info: str | None
    mask: str | None

    def names(self) -> list[str]:
        return [t for t in (self.lidar, self.image, self.info, self.mask) if t is not None]


@dataclass
class _Index:
    """Per topic, the header stamp and bag time (ns) of each message, in bag order."""

    header_ns: dict[str, list[int]]
    bag_ns: dict[str, list[int]]
    first_info: Any = None


@dataclass(frozen=True)
class _Pair:
    stamp_ns: int
    lidar: int
    image: int
    image_ns: int
    mask: int | None
    mask_ns: int | None


@dataclass
class _Decoded:
    clouds: dict[int, PointCloud] = field(default_factory=dict)
    images: dict[int, NDArray[np.uint8]] = field(default_factory=dict)
    masks: dict[int, dict[str, NDArray[np.bool_]]] = field(default_factory=dict)


def read_rosbag(path: str | os.PathLike[str], options: ReadOptions | None = None) -> Dataset:
    """Read a ROS1 or ROS2 bag into frames of paired scans, images and masks (module docstring).

    Args:
        path: a ``.bag``, ``.db3`` or ``.mcap`` file, or a ROS2 bag folder.
        options: topics, ``max_offset_ms``, ``camera`` (replaces CameraInfo), ``mask_topic``,
            ``mask_id``, ``max_frames``; ``masks`` and ``boxes`` are applied by
            :func:`icpnp.dataset.load_dataset`, not here.
    Returns:
        The camera and the frames in stamp order, each with its image; masks only from
        ``mask_topic`` (possibly empty).
    Raises:
        DatasetError: rosbags missing, an unreadable bag, missing or ambiguous topics, no scan
            with an image within the offset, an undecodable message (named in the message).
    """
    bag = Path(path)
    opts = options or ReadOptions()
    if opts.mask_id is not None:
        check_mask_ids(opts.mask_id)
    reader_cls, typestore, errors = _library(bag)
    if bag.is_dir() and (bag / "metadata.yaml").is_file():
        # rosbags parses it with a recursive YAML composer: bound it first
        read_yaml(bag / "metadata.yaml")
    check_bag(bag)  # record lengths and chunk sizes against the file, before rosbags trusts them
    try:
        with reader_cls([bag], default_typestore=typestore) as reader:
            topics = _choose_topics(reader, opts, bag)
            conns = [c for t in topics.names() for c in reader.topics[t].connections]
            index = _index(reader, conns, topics, bag)
            camera = _camera(index, topics, opts, bag)
            pairs = _pairs(index, topics, opts, bag)
            decoded = _decode(reader, conns, topics, pairs, camera, opts, bag)
    except errors as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DatasetError(f"{bag}: not a readable ROS bag ({first})") from err
    frames = _frames(pairs, decoded, topics, bag)
    if not frames:
        raise DatasetError(f"{bag}: no paired scan on {topics.lidar} has a valid point")
    if topics.mask is not None and opts.mask_id is not None:
        names = {n for f in frames for n in f.masks}
        check_ids_seen(Path(f"{bag}:{topics.mask}"), opts.mask_id, names)
    return Dataset(camera, frames, bag)


def rosbag_cameras(path: str | os.PathLike[str], options: ReadOptions | None = None) -> list[str]:
    """The bag's camera image topics (Image or CompressedImage, the mask topic left out): each
    one a camera of a rig (``ReadOptions.image_topic``).

    Raises:
        DatasetError: rosbags missing, or an unreadable bag.
    """
    bag = Path(path)
    opts = options or ReadOptions()
    reader_cls, typestore, errors = _library(bag)
    if bag.is_dir() and (bag / "metadata.yaml").is_file():
        read_yaml(bag / "metadata.yaml")
    check_bag(bag)
    try:
        with reader_cls([bag], default_typestore=typestore) as reader:
            types = {name: info.msgtype for name, info in reader.topics.items() if info.msgtype}
    except errors as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DatasetError(f"{bag}: not a readable ROS bag ({first})") from err
    return sorted(
        t for t, ty in types.items() if ty in (IMAGE, COMPRESSED_IMAGE) and t != opts.mask_topic
    )


def camera_info_of(image_topic: str, info_topics: list[str]) -> str | None:
    """The CameraInfo topic beside an image topic (``/cam/image_raw`` -> ``/cam/camera_info``):
    the only one in its namespace, or None."""
    space = image_topic.rstrip("/").rsplit("/", 1)[0]
    if image_topic.endswith("/compressed"):  # /cam/image_raw/compressed
        space = space.rsplit("/", 1)[0]
    near = [t for t in info_topics if t.rstrip("/").rsplit("/", 1)[0] == space]
    return near[0] if len(near) == 1 else None


def _library(bag: Path) -> tuple[Any, Any, tuple[type[BaseException], ...]]:
    """The AnyReader class, the default typestore for this bag and the errors reading raises."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.rosbag1 import ReaderError as Reader1Error
        from rosbags.rosbag2 import ReaderError as Reader2Error
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        if importlib.util.find_spec("rosbags") is None:  # not installed (not: installed, broken)
            raise DatasetError(
                f'{bag}: reading ROS bags needs the rosbags library: pip install "icpnp[ros]"'
            ) from err
        raise DatasetError(f"{bag}: the rosbags library does not import ({err})") from err
    # bags without embedded message definitions (ROS2 Humble sqlite3) use these
    store = Stores.ROS1_NOETIC if bag.suffix == ".bag" else Stores.ROS2_HUMBLE
    errors: tuple[type[BaseException], ...] = (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        OSError,
        sqlite3.Error,
        struct.error,
        UnicodeDecodeError,  # a corrupt topic or type name
        # rosbags trusts what a bag's metadata and summary say: wrong types there surface as
        # these, and an offset into garbage as a length no allocation can satisfy
        TypeError,
        ValueError,
        KeyError,
        IndexError,
        AttributeError,
        MemoryError,
    )
    try:  # rosbags >= 0.11 reads sqlite3 bags with apsw, whose errors are not sqlite3's
        import apsw

        errors += (apsw.Error,)
    except ImportError:
        pass
    return AnyReader, get_typestore(store), errors


def _topic(
    types: dict[str, str],
    wanted: tuple[str, ...],
    given: str | None,
    flag: str,
    bag: Path,
    exclude: tuple[str | None, ...] = (),
) -> str | None:
    """The topic ``given`` (checked) or the only topic of the ``wanted`` types; None if none."""
    kind = " or ".join(w.rsplit("/", 1)[-1] for w in wanted)
    if given is not None:
        if given not in types:
            have = ", ".join(sorted(t for t, ty in types.items() if ty in wanted)) or "none"
            raise DatasetError(f"{bag}: no topic {given!r} ({kind} topics: {have})")
        if types[given] not in wanted:
            raise DatasetError(f"{bag}: topic {given} holds {types[given]}, not {kind}")
        return given
    candidates = sorted(t for t, ty in types.items() if ty in wanted and t not in exclude)
    if len(candidates) > 1:
        raise DatasetError(
            f"{bag}: {len(candidates)} {kind} topics ({', '.join(candidates)}); choose one "
            f"with --{flag}"
        )
    return candidates[0] if candidates else None


def _choose_topics(reader: Any, opts: ReadOptions, bag: Path) -> _Topics:
    types = {name: info.msgtype for name, info in reader.topics.items() if info.msgtype}
    images = (IMAGE, COMPRESSED_IMAGE)
    mask = _topic(types, images, opts.mask_topic, "mask-topic", bag) if opts.mask_topic else None
    lidar = _topic(types, (POINT_CLOUD2,), opts.lidar_topic, "lidar-topic", bag)
    image = _topic(types, images, opts.image_topic, "image-topic", bag, exclude=(mask,))
    info = None
    if opts.camera is None:
        infos = sorted(t for t, ty in types.items() if ty == CAMERA_INFO)
        beside = camera_info_of(image, infos) if image and not opts.camera_info_topic else None
        info = beside or _topic(
            types, (CAMERA_INFO,), opts.camera_info_topic, "camera-info-topic", bag
        )
        if info is None:
            raise DatasetError(
                f"{bag}: no CameraInfo topic; give the intrinsics as a camera_info YAML (--camera)"
            )
    if lidar is None or image is None:
        missing = "PointCloud2" if lidar is None else "Image or CompressedImage"
        listing = ", ".join(f"{t} ({ty.rsplit('/', 1)[-1]})" for t, ty in sorted(types.items()))
        raise DatasetError(f"{bag}: no {missing} topic (topics: {listing or 'none'})")
    if image == mask:
        raise DatasetError(f"{bag}: {image} is given as both the image and the mask topic")
    return _Topics(lidar, image, info, mask)


def _deserialize(reader: Any, raw: bytes, con: Any, bag: Path) -> Any:
    try:
        return reader.deserialize(raw, con.msgtype)
    except Exception as err:  # rosbags raises assorted errors on a corrupt message
        raise DatasetError(
            f"{bag}:{con.topic}: cannot deserialize a {con.msgtype} message ({err})"
        ) from err


def _stamp_ns(msg: Any, con: Any, bag: Path) -> int:
    try:
        return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    except (AttributeError, TypeError, ValueError) as err:  # a corrupt message definition
        raise DatasetError(
            f"{bag}:{con.topic}: a {con.msgtype} message has no header stamp ({err})"
        ) from err


def _index(reader: Any, conns: list[Any], topics: _Topics, bag: Path) -> _Index:
    """First pass: the stamps of every message (messages are deserialized, not decoded)."""
    index = _Index({t: [] for t in topics.names()}, {t: [] for t in topics.names()})
    for con, bag_ns, raw in reader.messages(connections=conns):
        msg = _deserialize(reader, raw, con, bag)
        index.header_ns[con.topic].append(_stamp_ns(msg, con, bag))
        index.bag_ns[con.topic].append(int(bag_ns))
        if con.topic == topics.info and index.first_info is None:
            index.first_info = msg
    for t in (topics.lidar, topics.image):
        if not index.bag_ns[t]:
            raise DatasetError(f"{bag}: topic {t} has no message")
    return index


def _camera(index: _Index, topics: _Topics, opts: ReadOptions, bag: Path) -> Camera:
    if opts.camera is not None:
        return read_camera_info(opts.camera)
    if index.first_info is None:
        raise DatasetError(
            f"{bag}: topic {topics.info} has no message; give the intrinsics as a camera_info "
            "YAML (--camera)"
        )
    rectified = is_rectified_topic(topics.image)
    if rectified:
        log.info(
            "%s: rectified images: intrinsics from CameraInfo's P, no distortion", topics.image
        )
    return camera_from_info(index.first_info, f"{bag}:{topics.info}", rectified=rectified)


def is_rectified_topic(topic: str) -> bool:
    """An image_proc output (``image_rect``, ``image_rect_color``, ...): already undistorted and
    rectified, so CameraInfo's P (not K and D) describes it."""
    return any(p == "image_rect" or p.startswith("image_rect_") for p in topic.split("/"))


def _times(index: _Index, topics: _Topics, bag: Path) -> dict[str, NDArray[np.int64]]:
    """Header stamps of the paired topics, or bag times when some header stamp is zero."""
    paired = [t for t in (topics.lidar, topics.image, topics.mask) if t is not None]
    zero = [t for t in paired if 0 in index.header_ns[t]]
    source = index.header_ns
    if zero:
        log.warning(
            "%s: zero header stamps on %s; pairing by bag (record) time instead",
            bag,
            ", ".join(zero),
        )
        source = index.bag_ns
    return {t: np.asarray(source[t], dtype=np.int64) for t in paired}


def _nearest(
    targets: NDArray[np.int64], times: NDArray[np.int64]
) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
    """For each target time, the index of the nearest of ``times`` and its offset (ns)."""
    order = np.argsort(times, kind="stable")
    ordered = times[order]
    pos = np.searchsorted(ordered, targets)
    lo = np.clip(pos - 1, 0, len(ordered) - 1)
    hi = np.clip(pos, 0, len(ordered) - 1)
    pick = np.where(np.abs(ordered[hi] - targets) < np.abs(ordered[lo] - targets), hi, lo)
    return order[pick], ordered[pick] - targets


def _pairs(index: _Index, topics: _Topics, opts: ReadOptions, bag: Path) -> list[_Pair]:
    """Scans paired with their nearest image (and mask) within the offset, in stamp order."""
    times = _times(index, topics, bag)
    lidar_ns, image_ns = times[topics.lidar], times[topics.image]
    image, offset = _nearest(lidar_ns, image_ns)
    max_ns = opts.max_offset_ms * 1e6
    ok = np.abs(offset) <= max_ns
    if not ok.any():
        raise DatasetError(
            f"{bag}: no scan on {topics.lidar} has an image on {topics.image} within "
            f"{opts.max_offset_ms:g} ms (smallest offset {np.abs(offset).min() / 1e6:.3f} ms); "
            "raise --max-offset-ms or check the topics' clocks"
        )
    kept = np.flatnonzero(ok)
    _, first = np.unique(lidar_ns[kept], return_index=True)  # sorted by stamp, one per stamp
    if len(first) < len(kept):
        log.warning("%s: %d scans repeat a stamp; kept the first", bag, len(kept) - len(first))
    kept = kept[first]
    _log_pairing(offset[kept], len(lidar_ns), topics, opts, bag)
    selected = kept[opts.keep(len(kept))]
    if len(selected) < len(kept):
        log.info("%s: kept %d of %d paired frames (max_frames)", bag, len(selected), len(kept))
    masks: list[int | None] = [None] * len(selected)
    if topics.mask is not None:
        masks = _pair_masks(image_ns[image[selected]], times[topics.mask], max_ns, topics, bag)
    mask_ns = times.get(topics.mask or "", np.zeros(0, np.int64))
    return [
        _Pair(
            int(lidar_ns[i]),
            int(i),
            int(image[i]),
            int(image_ns[image[i]]),
            m,
            None if m is None else int(mask_ns[m]),
        )
        for i, m in zip(selected, masks, strict=True)
    ]


def _pair_masks(
    image_ns: NDArray[np.int64], mask_ns: NDArray[np.int64], max_ns: float, t: _Topics, bag: Path
) -> list[int | None]:
    if len(mask_ns) == 0:
        log.warning("%s: mask topic %s has no message", bag, t.mask)
        return [None] * len(image_ns)
    mask, offset = _nearest(image_ns, mask_ns)
    ok = np.abs(offset) <= max_ns
    log.log(
        logging.INFO if ok.all() else logging.WARNING,
        "%s: %d of %d frames have a mask on %s",
        bag,
        int(ok.sum()),
        len(ok),
        t.mask,
    )
    return [int(m) if good else None for m, good in zip(mask, ok, strict=True)]


def _log_pairing(
    offset_ns: NDArray[np.int64], n_scans: int, t: _Topics, opts: ReadOptions, bag: Path
) -> None:
    off_ms = np.abs(offset_ns) / 1e6
    dropped = n_scans - len(offset_ns)
    log.log(
        logging.WARNING if dropped else logging.INFO,
        "%s: %d of %d scans on %s paired with an image on %s (offset max %.3f ms, median "
        "%.3f ms); %d dropped (no image within %g ms)",
        bag,
        len(offset_ns),
        n_scans,
        t.lidar,
        t.image,
        float(off_ms.max()),
        float(np.median(off_ms)),
        dropped,
        opts.max_offset_ms,
    )


def _wanted(pairs: list[_Pair], topics: _Topics) -> dict[str, dict[int, list[int]]]:
    """topic -> message index -> the frames (indices into ``pairs``) that use the message."""
    wanted: dict[str, dict[int, list[int]]] = defaultdict(lambda: defaultdict(list))
    for k, p in enumerate(pairs):
        wanted[topics.lidar][p.lidar].append(k)
        wanted[topics.image][p.image].append(k)
        if topics.mask is not None and p.mask is not None:
            wanted[topics.mask][p.mask].append(k)
    return wanted


def _decode(
    reader: Any,
    conns: list[Any],
    topics: _Topics,
    pairs: list[_Pair],
    camera: Camera,
    opts: ReadOptions,
    bag: Path,
) -> _Decoded:
    """Second pass: decode the messages the frames use, and stop after the last one."""
    wanted = _wanted(pairs, topics)
    remaining = sum(len(v) for v in wanted.values())
    seen: Counter[str] = Counter()
    out = _Decoded()
    for con, _, raw in reader.messages(connections=conns):
        i = seen[con.topic]
        seen[con.topic] += 1
        slots = wanted[con.topic].get(i) if con.topic in wanted else None
        if not slots:
            continue
        msg = _deserialize(reader, raw, con, bag)
        where = f"{bag}:{con.topic}@{_stamp_ns(msg, con, bag)}"
        if con.topic == topics.lidar:
            out.clouds.update(dict.fromkeys(slots, decode_point_cloud2(msg, where)))
        elif con.topic == topics.image:
            image = (
                compressed_to_bgr(msg, where, camera.size)
                if _compressed(con)
                else image_to_bgr(msg, where)
            )
            _check_size(image.shape, camera, where, "image")
            out.images.update(dict.fromkeys(slots, image))
        else:
            pixels = (
                compressed_array(msg, where, camera.size)
                if _compressed(con)
                else image_array(msg, where)
            )
            _check_size(pixels.shape, camera, where, "mask")
            lossy = _compressed(con) and "png" not in str(msg.format).lower()
            masks = masks_from_pixels(pixels, opts.mask_id, where, lossy)
            out.masks.update(dict.fromkeys(slots, masks))
        remaining -= 1
        if remaining == 0:
            break
    return out


def _compressed(con: Any) -> bool:
    return bool(con.msgtype == COMPRESSED_IMAGE)


def _check_size(shape: tuple[int, ...], camera: Camera, where: str, what: str) -> None:
    if tuple(shape[:2]) != (camera.height, camera.width):
        raise DatasetError(
            f"{where}: {what} is {shape[1]}x{shape[0]} but the camera is "
            f"{camera.width}x{camera.height}"
        )


def _frames(pairs: list[_Pair], decoded: _Decoded, topics: _Topics, bag: Path) -> list[Frame]:
    frames = []
    for k, p in enumerate(pairs):
        stem = f"{p.stamp_ns:019d}"
        cloud = decoded.clouds[k]
        if len(cloud) == 0:
            log.warning("%s:%s@%s: the scan has no valid point; skipped", bag, topics.lidar, stem)
            continue
        sources = {
            "lidar": Path(f"{bag}:{topics.lidar}@{p.stamp_ns}"),
            "image": Path(f"{bag}:{topics.image}@{p.image_ns}"),
        }
        masks = decoded.masks.get(k, {})
        for name in masks:
            sources[f"mask:{name}"] = Path(f"{bag}:{topics.mask}@{p.mask_ns}")
        log.debug("%s: frame %s: image offset %+.3f ms", bag, stem, (p.image_ns - p.stamp_ns) / 1e6)
        frames.append(Frame(stem, cloud, masks, decoded.images[k], {}, p.stamp_ns, sources))
    return frames
