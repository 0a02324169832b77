"""Tests of the ROS bag reader (icpnp.dataset.readers.rosbag) and the message decoders (rosmsg).

A simulated scene is written as a ROS1 bag, a ROS2 sqlite3 bag and a ROS2 mcap bag with rosbags'
own writers (tests/rosbag_writer.py), in different PointCloud2 layouts, image and mask encodings,
read back and compared array by array; then calibrated, against the same scene in the folder
layout. Broken bags, ambiguous topics and unpaired frames must fail with one clear line.
"""

from __future__ import annotations

import contextlib
import logging
import re
import shutil
import sqlite3
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from conftest import sim
from icpnp.calibrate import calibrate
from icpnp.camera import Camera
from icpnp.dataset import READERS, ReadOptions, load_dataset, write_folder
from icpnp.dataset.camera_info import write_camera_info
from icpnp.dataset.images import to_uint8
from icpnp.dataset.readers.rosbag import is_rectified_topic, looks_like_rosbag, read_rosbag
from icpnp.dataset.readers.rosmsg import (
    IMAGE_ENCODINGS,
    camera_from_info,
    compressed_to_bgr,
    decode_point_cloud2,
    image_array,
    image_to_bgr,
    masks_from_pixels,
)
from icpnp.errors import DatasetError
from rosbag_writer import (
    DISTRACTOR_NS,
    FRAME_PERIOD_NS,
    INFO_TOPIC,
    LATENCY_NS,
    LIDAR_TOPIC,
    MASK_ID,
    MASK_TOPIC,
    BagSpec,
    image_topic,
    lidar_stamp_ns,
    organised_t,
    write_bag,
)

SPECS = {
    "ros1": BagSpec("ros1", cloud="packed", image="bgr8", mask="mono8"),
    "sqlite3": BagSpec("sqlite3", cloud="organised", image="png", mask="mono16"),
    "mcap": BagSpec("mcap", cloud="organised-be", image="rgb8", mask="png"),
}


@pytest.fixture(scope="module")
def scene():
    return sim("paper", 0, images=True)


@pytest.fixture(scope="module")
def bags(scene, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    return {kind: write_bag(root, scene.dataset, spec) for kind, spec in SPECS.items()}


def _bag(tmp_path: Path, scene, **changes) -> Path:
    return write_bag(tmp_path, scene.dataset, BagSpec(**changes))


def _options(kind: str, **changes) -> ReadOptions:
    mask_id = (MASK_ID,) if SPECS[kind].mask == "mono16" else None
    return ReadOptions(mask_topic=MASK_TOPIC, mask_id=mask_id, **changes)


def _raises_naming(path: Path, problem: str = ""):
    return pytest.raises(DatasetError, match=re.escape(str(path)) + ".*" + problem)


# --- reading back ------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", list(SPECS))
def test_each_bag_kind_reads_back_the_same_arrays(bags, scene, kind):
    path = bags[kind]
    assert READERS["rosbag"].detect(path)
    ds = load_dataset(path, options=_options(kind))
    truth = scene.dataset
    assert ds.root == path and len(ds.frames) == len(truth.frames)
    cam = ds.camera
    assert (cam.width, cam.height) == (truth.camera.width, truth.camera.height)
    assert np.array_equal(cam.K, truth.camera.K) and cam.D == (0.0,) * 5
    for k, (f, t) in enumerate(zip(ds.frames, truth.frames, strict=True)):
        assert f.stem == f"{lidar_stamp_ns(k):019d}" and f.timestamp_ns == lidar_stamp_ns(k)
        assert np.array_equal(f.cloud.points, t.cloud.points.astype(np.float32).astype(float))
        assert np.array_equal(f.cloud.fields["intensity"], t.cloud.fields["intensity"])
        if SPECS[kind].cloud != "packed":
            assert f.cloud.fields["ring"].dtype == np.uint16
            assert np.array_equal(f.cloud.fields["ring"], t.cloud.fields["ring"])
            assert np.array_equal(f.cloud.fields["t"], organised_t(len(t.cloud)))
        else:
            assert set(f.cloud.fields) == {"intensity"}
        assert f.image is not None and np.array_equal(f.image, t.image)
        name = f"id{MASK_ID}" if SPECS[kind].mask == "mono16" else "object"
        assert list(f.masks) == [name] and np.array_equal(f.masks[name], t.masks["object"])
        assert str(f.sources["lidar"]).endswith(f"{LIDAR_TOPIC}@{lidar_stamp_ns(k)}")
        assert image_topic(SPECS[kind]) in str(f.sources["image"])


def test_lone_db3_and_mcap_files_read_like_their_folders(bags):
    for kind in ("sqlite3", "mcap"):
        (file,) = [p for p in bags[kind].iterdir() if p.suffix in (".db3", ".mcap")]
        assert looks_like_rosbag(file)
        a = load_dataset(file, options=_options(kind))
        b = load_dataset(bags[kind], options=_options(kind))
        assert [f.stem for f in a.frames] == [f.stem for f in b.frames]
        assert all(
            np.array_equal(x.cloud.points, y.cloud.points)
            for x, y in zip(a.frames, b.frames, strict=True)
        )


def test_sqlite3_bag_without_message_definitions_uses_the_humble_types(bags, tmp_path):
    # ROS2 Humble's recorder stores no message definitions: the reader falls back on Humble's
    folder = tmp_path / "humble"
    shutil.copytree(bags["sqlite3"], folder)
    (db3,) = folder.glob("*.db3")
    with contextlib.closing(sqlite3.connect(db3)) as db:
        db.execute("DELETE FROM message_definitions")
        db.commit()
    ds = load_dataset(folder, options=_options("sqlite3"))
    ref = load_dataset(bags["sqlite3"], options=_options("sqlite3"))
    assert [f.stem for f in ds.frames] == [f.stem for f in ref.frames]
    assert all(
        np.array_equal(a.cloud.fields["ring"], b.cloud.fields["ring"])
        for a, b in zip(ds.frames, ref.frames, strict=True)
    )


def test_detection(bags, tmp_path):
    assert looks_like_rosbag(bags["ros1"]) and looks_like_rosbag(bags["sqlite3"])
    (tmp_path / "metadata.yaml").write_text("x: 1\n")
    assert not looks_like_rosbag(tmp_path)  # no storage file beside it
    (tmp_path / "scan.pcd").write_bytes(b"")
    assert not looks_like_rosbag(tmp_path / "scan.pcd")


def test_without_a_mask_topic_frames_have_images_and_no_masks(bags, scene):
    ds = read_rosbag(bags["ros1"], ReadOptions(image_topic=image_topic(SPECS["ros1"])))
    assert len(ds.frames) == 2 and all(f.masks == {} and f.image is not None for f in ds.frames)


def test_calibrating_from_the_bag_equals_the_folder_layout(bags, scene, tmp_path):
    from_bag = calibrate(
        load_dataset(bags["mcap"], options=_options("mcap")), scene.T_cam_lidar_init
    )
    folder = write_folder(scene.dataset, tmp_path / "data")
    from_folder = calibrate(load_dataset(folder), scene.T_cam_lidar_init)
    assert from_bag.converged and from_bag.quality_ok
    assert np.allclose(from_bag.T_cam_lidar, from_folder.T_cam_lidar, atol=1e-6, rtol=0)


# --- pairing -----------------------------------------------------------------------------------


def test_pairing_reports_offsets_and_drops_scans_without_an_image(bags, caplog):
    with caplog.at_level(logging.INFO, logger="icpnp.dataset.readers.rosbag"):
        ds = read_rosbag(bags["ros1"], _options("ros1"))
    assert "2 of 2 scans" in caplog.text and "offset max 2.000 ms, median 1.750 ms" in caplog.text
    assert len(ds.frames) == 2
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="icpnp.dataset.readers.rosbag"):
        ds = read_rosbag(bags["ros1"], _options("ros1", max_offset_ms=1.8))  # frame 1 is 2 ms off
    assert [f.stem for f in ds.frames] == [f"{lidar_stamp_ns(0):019d}"]
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert warned and "1 of 2 scans" in warned[0].getMessage() and "1 dropped" in caplog.text


def test_no_image_within_the_offset_names_the_smallest(bags):
    with _raises_naming(bags["ros1"], r"within 1 ms \(smallest offset 1\.500 ms\)"):
        read_rosbag(bags["ros1"], _options("ros1", max_offset_ms=1.0))


def test_zero_header_stamps_pair_by_bag_time(scene, tmp_path, caplog):
    path = _bag(tmp_path, scene, zero_stamps=True)
    with caplog.at_level(logging.WARNING):
        ds = read_rosbag(path, ReadOptions(mask_topic=MASK_TOPIC))
    assert "pairing by bag (record) time" in caplog.text
    assert [f.stem for f in ds.frames] == [
        f"{lidar_stamp_ns(k) + LATENCY_NS:019d}" for k in range(2)
    ]
    assert all(
        np.array_equal(f.masks["object"], t.masks["object"])
        for f, t in zip(ds.frames, scene.dataset.frames, strict=True)
    )


def test_max_frames_keeps_evenly_spaced_frames(bags):
    ds = read_rosbag(bags["sqlite3"], _options("sqlite3", max_frames=1))
    assert [f.stem for f in ds.frames] == [f"{lidar_stamp_ns(0):019d}"]
    assert ReadOptions(max_frames=3).keep(10) == [0, 4, 9]
    assert ReadOptions(max_frames=3).keep(3) == [0, 1, 2]


def test_nearest_image_is_taken_not_the_distractor(bags, scene):
    # the distractor images (black) are 50 ms later: an offset limit above that still pairs right
    ds = read_rosbag(bags["ros1"], _options("ros1", max_offset_ms=DISTRACTOR_NS / 1e6 + 10))
    assert all(
        np.array_equal(f.image, t.image)
        for f, t in zip(ds.frames, scene.dataset.frames, strict=True)
    )
    assert FRAME_PERIOD_NS > DISTRACTOR_NS


# --- topics and camera ---------------------------------------------------------------------------


def test_ambiguous_topics_are_listed(scene, tmp_path, bags):
    path = _bag(tmp_path, scene, extra_lidar_topic="/velodyne_points")
    with _raises_naming(
        path, f"2 PointCloud2 topics \\({LIDAR_TOPIC}, /velodyne_points\\).*--lidar-topic"
    ):
        read_rosbag(path)
    assert len(read_rosbag(path, _options("ros1", lidar_topic="/velodyne_points")).frames) == 2
    # without --mask-topic the mask topic is one more image topic
    with _raises_naming(bags["sqlite3"], f"/camera/color/image_raw/compressed, {MASK_TOPIC}"):
        read_rosbag(bags["sqlite3"])


def test_bad_topic_names_and_types(bags):
    with _raises_naming(bags["ros1"], "no topic '/nope'"):
        read_rosbag(bags["ros1"], ReadOptions(lidar_topic="/nope"))
    with _raises_naming(bags["ros1"], "holds sensor_msgs/msg/PointCloud2, not Image or Compressed"):
        read_rosbag(bags["ros1"], ReadOptions(image_topic=LIDAR_TOPIC))
    with _raises_naming(bags["ros1"], "as both the image and the mask topic"):
        read_rosbag(bags["ros1"], ReadOptions(image_topic=MASK_TOPIC, mask_topic=MASK_TOPIC))


def test_camera_info_missing_or_uncalibrated_needs_a_yaml(scene, tmp_path):
    yaml_path = tmp_path / "camera.yaml"
    cam = Camera(
        640,
        480,
        np.array([[600.0, 0, 320], [0, 601.0, 240], [0, 0, 1]]),
        "plumb_bob",
        (0.1, -0.2, 0.001, 0.002, 0.03),
    )
    write_camera_info(yaml_path, cam)
    for i, change in enumerate(({"camera_info": False}, {"zero_k": True})):
        path = _bag(tmp_path / str(i), scene, **change)
        problem = "no CameraInfo topic" if i == 0 else f"{INFO_TOPIC}: CameraInfo K is all zero"
        with _raises_naming(path, problem + ".*--camera"):
            read_rosbag(path, _options("ros1"))
        ds = read_rosbag(path, _options("ros1", camera=yaml_path))
        assert np.array_equal(ds.camera.K, cam.K) and ds.camera.D == cam.D


# --- broken input ------------------------------------------------------------------------------


def _truncate(src: Path, dst: Path) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: len(data) // 2])
    return dst


def test_corrupt_bags_name_the_file(bags, tmp_path):
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"not a bag at all" * 10)
    cut_bag = _truncate(bags["ros1"], tmp_path / "cut.bag")
    (mcap,) = bags["mcap"].glob("*.mcap")
    cut_mcap = _truncate(mcap, tmp_path / "cut.mcap")
    folder = tmp_path / "broken_sqlite3"
    folder.mkdir()
    (folder / "metadata.yaml").write_bytes((bags["sqlite3"] / "metadata.yaml").read_bytes())
    (db3,) = bags["sqlite3"].glob("*.db3")
    (folder / db3.name).write_bytes(b"x" * 4096)
    for path in (garbage, cut_bag, cut_mcap, folder):
        with _raises_naming(path, "not a readable ROS bag"):
            load_dataset(path)


def test_missing_rosbags_says_which_extra(bags, monkeypatch):
    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(DatasetError, match=re.escape('pip install "icpnp[ros]"')):
        read_rosbag(bags["ros1"])


# --- message decoders --------------------------------------------------------------------------

TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def _cloud_msg(fields, records: np.ndarray, height: int, row_pad: int, big: bool):
    width = len(records) // height
    rows = records.view(np.uint8).reshape(height, -1)
    data = np.concatenate([rows, np.full((height, row_pad), 0xEE, np.uint8)], axis=1)
    return SimpleNamespace(
        height=height,
        width=width,
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields],
        is_bigendian=big,
        point_step=records.dtype.itemsize,
        row_step=data.shape[1],
        data=data.reshape(-1),
        is_dense=False,
    )


@pytest.mark.parametrize("big", [False, True])
def test_point_cloud2_any_layout(big):
    order = ">" if big else "<"
    rng = np.random.default_rng(3)
    names = ["x", "y", "z"] + [f"f{d}" for d in TYPES]
    offsets, fields, off = [], [], 2  # a leading pad byte pair
    for name, d in zip(names, [8, 7, 7, *TYPES], strict=True):
        offsets.append(off)
        fields.append((name, off, d, 1))
        off += int(TYPES[d][1]) + 1  # one pad byte after each field
    fields.append(("desc", off, 7, 3))  # an array field: skipped
    dtype = np.dtype(
        {
            "names": names,
            "formats": [order + TYPES[d] for d in [8, 7, 7, *TYPES]],
            "offsets": offsets,
            "itemsize": off + 12 + 5,
        }
    )
    n = 24
    rec = np.zeros(n, dtype)
    for name in names:
        info = np.iinfo(dtype[name]) if dtype[name].kind in "iu" else None
        rec[name] = (
            rng.integers(info.min, info.max, n, endpoint=True) if info else rng.normal(size=n)
        )
    rec["x"][[3, 7]] = np.nan
    rec["x"][11] = rec["y"][11] = rec["z"][11] = 0.0  # a no-return
    cloud = decode_point_cloud2(_cloud_msg(fields, rec, 4, 7, big), "m")
    keep = np.ones(n, bool)
    keep[[3, 7, 11]] = False
    assert np.array_equal(
        cloud.points, np.column_stack([rec[a][keep].astype(float) for a in "xyz"])
    )
    assert set(cloud.fields) == set(names[3:])
    for name in names[3:]:
        assert cloud.fields[name].dtype == np.dtype(TYPES[int(name[1:])])
        assert np.array_equal(cloud.fields[name], rec[name][keep])


def test_point_cloud2_problems_name_the_message():
    rec = np.zeros(4, [("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    ok = [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)]
    with pytest.raises(DatasetError, match="m1: PointCloud2 has no z field"):
        decode_point_cloud2(_cloud_msg(ok[:2], rec, 1, 0, False), "m1")
    with pytest.raises(DatasetError, match="m2: field 'z' at offset 10 overruns point_step 12"):
        decode_point_cloud2(_cloud_msg([*ok[:2], ("z", 10, 7, 1)], rec, 1, 0, False), "m2")
    with pytest.raises(DatasetError, match="m3: field 'z' has unknown datatype 9"):
        decode_point_cloud2(_cloud_msg([*ok[:2], ("z", 8, 9, 1)], rec, 1, 0, False), "m3")
    msg = _cloud_msg(ok, rec, 2, 0, False)
    msg.data = msg.data[:-1]
    with pytest.raises(DatasetError, match="m4: cloud data is 47 B, expected 2 rows x 24 B"):
        decode_point_cloud2(msg, "m4")
    with pytest.raises(DatasetError, match="m5: field 'x' has a negative offset -4"):
        decode_point_cloud2(_cloud_msg([("x", -4, 7, 1), *ok[1:]], rec, 1, 0, False), "m5")


def _image_msg(pixels: np.ndarray, encoding: str, pad: int = 0, big: bool = False):
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1).view(np.uint8).reshape(h, -1)
    data = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1)
    return SimpleNamespace(
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=big,
        step=data.shape[1],
        data=data.reshape(-1),
    )


def test_image_encodings_with_row_padding():
    rng = np.random.default_rng(5)
    bgr = rng.integers(0, 256, (6, 10, 3), dtype=np.uint8)
    grey = bgr[:, :, 0]
    cases = {
        "bgr8": (bgr, bgr),
        "8UC3": (bgr, bgr),
        "rgb8": (bgr[:, :, ::-1].copy(), bgr),
        "bgra8": (np.dstack([bgr, grey]), bgr),
        "rgba8": (np.dstack([bgr[:, :, ::-1], grey]), bgr),
        "mono8": (grey, np.dstack([grey] * 3)),
        "8UC1": (grey, np.dstack([grey] * 3)),
    }
    for enc, (pixels, expected) in cases.items():
        assert np.array_equal(image_to_bgr(_image_msg(pixels, enc, pad=5), enc), expected), enc
    wide = rng.integers(0, 65536, (6, 10), dtype=np.uint16)
    for big in (False, True):
        msg = _image_msg(wide.astype(">u2" if big else "<u2"), "mono16", pad=4, big=big)
        assert np.array_equal(image_array(msg, "m"), wide)
        assert np.array_equal(image_to_bgr(msg, "m")[:, :, 1], to_uint8(wide))
    mosaic = np.zeros((8, 8), np.uint8)
    mosaic[0::2, 0::2] = 200  # red sites of an RGGB sensor: a red image
    assert image_to_bgr(_image_msg(mosaic, "bayer_rggb8"), "m")[3, 3].tolist() == [0, 0, 200]
    assert {"bayer_rggb8", "mono16", "rgba8"} <= set(IMAGE_ENCODINGS)


def test_image_problems_name_the_message():
    with pytest.raises(DatasetError, match="m1: unsupported image encoding 'yuv420'"):
        image_to_bgr(_image_msg(np.zeros((2, 2), np.uint8), "yuv420"), "m1")
    msg = _image_msg(np.zeros((2, 4, 3), np.uint8), "bgr8")
    msg.step = 8
    with pytest.raises(DatasetError, match="m2: image row step 8 B is shorter than a row"):
        image_to_bgr(msg, "m2")
    with pytest.raises(DatasetError, match="m3: cannot decode the compressed image"):
        compressed_to_bgr(SimpleNamespace(format="jpeg", data=np.arange(50, dtype=np.uint8)), "m3")
    odd = _image_msg(np.zeros((2, 3, 2), np.uint8), "uyvy")  # 4:2:2 needs an even width
    with pytest.raises(DatasetError, match="m4: cannot convert the 3x2 image"):
        image_to_bgr(odd, "m4")


def test_compressed_jpeg_decodes_like_opencv():
    rng = np.random.default_rng(2)
    bgr = rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    _, buf = cv2.imencode(".jpg", bgr)
    msg = SimpleNamespace(format="bgr8; jpeg compressed bgr8", data=buf.reshape(-1))
    assert np.array_equal(compressed_to_bgr(msg, "m"), cv2.imdecode(buf, cv2.IMREAD_COLOR))


@pytest.mark.parametrize(
    ("model", "D"),
    [
        ("plumb_bob", (-0.1, 0.02, 0.001, -0.002, 0.0003)),
        ("rational_polynomial", (0.1, -0.2, 0.001, 0.002, 0.01, 0.05, -0.02, 0.003)),
        ("equidistant", (0.01, -0.02, 0.003, -0.0004)),
    ],
)
@pytest.mark.parametrize("store", [Stores.ROS1_NOETIC, Stores.ROS2_HUMBLE])
def test_camera_info_models(model, D, store):
    ts = get_typestore(store)
    K = np.array([610.0, 0.0, 321.5, 0.0, 612.0, 238.25, 0.0, 0.0, 1.0])
    ros1 = store == Stores.ROS1_NOETIC
    T = ts.types
    header = T["std_msgs/msg/Header"](
        **({"seq": 1} if ros1 else {}),
        stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
        frame_id="cam_optical",
    )
    arrays = {"d": np.array(D), "k": K, "r": np.eye(3).reshape(-1), "p": np.zeros(12)}
    msg = T["sensor_msgs/msg/CameraInfo"](
        header=header,
        height=480,
        width=640,
        distortion_model=model,
        **{(k.upper() if ros1 else k): v for k, v in arrays.items()},
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
    cam = camera_from_info(msg, "m")
    assert (cam.width, cam.height, cam.distortion_model, cam.D) == (640, 480, model, D)
    assert np.array_equal(cam.K, K.reshape(3, 3)) and cam.name == "cam_optical"
    msg.distortion_model = "kannala"
    with pytest.raises(DatasetError, match="m: unknown distortion_model 'kannala'"):
        camera_from_info(msg, "m")


@pytest.mark.parametrize("store", [Stores.ROS1_NOETIC, Stores.ROS2_HUMBLE])
def test_rectified_image_topics_use_the_projection_matrix(store):
    """image_proc's image_rect is undistorted and rectified: its camera is P, not K and D."""
    ts = get_typestore(store)
    ros1 = store == Stores.ROS1_NOETIC
    T = ts.types
    K = np.array([610.0, 0.0, 321.5, 0.0, 612.0, 238.25, 0.0, 0.0, 1.0])
    P = np.array([580.0, 0.0, 318.0, 0.0, 0.0, 580.0, 240.5, 0.0, 0.0, 0.0, 1.0, 0.0])
    arrays = {"d": np.array([-0.3, 0.1, 0.0, 0.0, 0.0]), "k": K, "r": np.eye(3).reshape(-1)}
    msg = T["sensor_msgs/msg/CameraInfo"](
        header=T["std_msgs/msg/Header"](
            **({"seq": 1} if ros1 else {}),
            stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
            frame_id="cam",
        ),
        height=480,
        width=640,
        distortion_model="plumb_bob",
        **{(k.upper() if ros1 else k): v for k, v in (arrays | {"p": P}).items()},
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
    raw = camera_from_info(msg, "m")
    rect = camera_from_info(msg, "m", rectified=True)
    assert raw.distortion_model == "plumb_bob" and np.array_equal(raw.K, K.reshape(3, 3))
    assert rect.distortion_model == "none"
    assert np.array_equal(rect.K, P.reshape(3, 4)[:, :3])
    assert is_rectified_topic("/camera/color/image_rect_color")
    assert is_rectified_topic("/cam/image_rect/compressed")
    assert not is_rectified_topic("/camera/color/image_raw")
    assert not is_rectified_topic("/camera/image_rectangles")
    setattr(msg, "P" if ros1 else "p", np.zeros(12))
    with pytest.raises(DatasetError, match="CameraInfo P is all zero"):
        camera_from_info(msg, "m", rectified=True)


def test_masks_from_pixels():
    ids = np.array([[0, 3, 3], [5, 0, 3]], np.uint16)
    assert masks_from_pixels(ids, None, "m")["object"].tolist() == (ids != 0).tolist()
    got = masks_from_pixels(ids, (3, 5, 9), "m")
    assert set(got) == {"id3", "id5"} and got["id5"].sum() == 1
    assert masks_from_pixels(np.zeros((2, 2), np.uint8), None, "m") == {}
    with pytest.raises(DatasetError, match="single-channel"):
        masks_from_pixels(np.zeros((2, 2, 3), np.uint8), (1,), "m")


def test_corruption_inside_a_bag_names_the_file(bags, tmp_path):
    # the storage libraries raise their own errors on a bag that opens but is corrupt inside:
    # apsw's (not sqlite3's) for sqlite3 bags, UnicodeDecodeError for a mangled mcap name
    folder = tmp_path / "corrupt_sqlite3"
    shutil.copytree(bags["sqlite3"], folder)
    (db3,) = folder.glob("*.db3")
    blob = bytearray(db3.read_bytes())
    page = int.from_bytes(blob[16:18], "big")  # SQLite header: the page size
    middle = len(blob) // page // 2 * page  # a page of message data: the bag still opens
    blob[middle : middle + 16] = b"\xff" * 16  # its b-tree page header
    db3.write_bytes(bytes(blob))
    with _raises_naming(folder, "not a readable ROS bag"):
        read_rosbag(folder, _options("sqlite3"))
    (mcap,) = bags["mcap"].glob("*.mcap")
    renamed = tmp_path / "renamed.mcap"
    renamed.write_bytes(mcap.read_bytes().replace(MASK_TOPIC.encode(), b"\xff" + b"x" * 11))
    with _raises_naming(renamed, "not a readable ROS bag"):
        read_rosbag(renamed)
    headless = tmp_path / "headless.mcap"
    headless.write_bytes(mcap.read_bytes().replace(b"Header header", b"Header xeader"))
    with _raises_naming(headless, "PointCloud2 message has no header stamp"):
        read_rosbag(headless, _options("mcap"))
