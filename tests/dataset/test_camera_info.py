"""Tests of icpnp.dataset.camera_info: ROS camera_info YAML <-> Camera."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from icpnp.camera import Camera
from icpnp.dataset.camera_info import (
    camera_from_dict,
    camera_to_dict,
    read_camera_info,
    write_camera_info,
)
from icpnp.errors import DatasetError

K = np.array([[912.2893, 0.0, 643.1285], [0.0, 911.0413, 359.3021], [0.0, 0.0, 1.0]])

CAMERAS = {
    "none": Camera(1280, 720, K, name="rectified"),
    "plumb_bob": Camera(1280, 720, K, "plumb_bob", (0.1226, -0.2487, 6e-4, -1.2e-3, 0.0871)),
    "plumb_bob_4": Camera(1280, 720, K, "plumb_bob", (-0.1, 0.02, 1e-3, 5e-4)),
    "rational_polynomial": Camera(
        2048,
        1536,
        np.array([[975.1, 0.0, 1022.3], [0.0, 974.9, 777.7], [0.0, 0.0, 1.0]]),
        "rational_polynomial",
        (0.47, -2.5, 3e-4, -1e-4, 1.4, 0.35, -2.35, 1.35),
        name="azure_kinect_rgb",
    ),
    "equidistant": Camera(
        848,
        800,
        np.array([[286.18, 0.0, 421.31], [0.0, 286.35, 399.78], [0.0, 0.0, 1.0]]),
        "equidistant",
        (-0.0035, 0.0378, -0.0366, 0.006),
        name="t265_fisheye1",
    ),
    "equidistant_skew": Camera(
        1280,
        1024,
        np.array([[560.0, 2.5, 641.0], [0.0, 562.0, 511.0], [0.0, 0.0, 1.0]]),
        "equidistant",
        (0.02, -0.01, 0.003, -5e-4),
    ),
}

# What ROS camera_calibration (cameracalibrator.py) writes to ost.yaml / camera_info_url.
ROS_CALIBRATION_YAML = """\
image_width: 1280
image_height: 720
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [912.2893, 0.0, 643.1285, 0.0, 911.0413, 359.3021, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1226, -0.2487, 0.0006, -0.0012, 0.0871]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.9999, 0.0047, -0.0112, -0.0047, 1.0, 0.0008, 0.0112, -0.0007, 0.9999]
projection_matrix:
  rows: 3
  cols: 4
  data: [897.0, 0.0, 650.1, -53.2, 0.0, 897.0, 361.4, 0.0, 0.0, 0.0, 1.0, 0.0]
"""

# A sensor_msgs/CameraInfo message as `rostopic echo -n 1 /camera/color/camera_info` prints it.
ROS1_ECHO_YAML = """\
header:
  seq: 1234
  stamp:
    secs: 1700000000
    nsecs: 123456789
  frame_id: "camera_color_optical_frame"
height: 480
width: 640
distortion_model: "plumb_bob"
D: [0.0, 0.0, 0.0, 0.0, 0.0]
K: [615.3, 0.0, 324.1, 0.0, 615.5, 238.2, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [615.3, 0.0, 324.1, 0.0, 0.0, 615.5, 238.2, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: False
"""

# The same message from `ros2 topic echo --once` (lower-case field names).
ROS2_ECHO_YAML = """\
header:
  stamp:
    sec: 1700000000
    nanosec: 123456789
  frame_id: camera_color_optical_frame
height: 800
width: 848
distortion_model: equidistant
d:
- -0.0035
- 0.0378
- -0.0366
- 0.006
k:
- 286.18
- 0.0
- 421.31
- 0.0
- 286.35
- 399.78
- 0.0
- 0.0
- 1.0
r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
p: [286.18, 0.0, 421.31, 0.0, 0.0, 286.35, 399.78, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
binning_y: 0
"""


def _write(tmp_path: Path, text: str, name: str = "camera.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _projects_like(a: Camera, b: Camera) -> bool:
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.8, 0.8, (200, 2)), np.ones(200)])
    uv_a, ok_a = a.project(p)
    uv_b, ok_b = b.project(p)
    return bool(np.array_equal(ok_a, ok_b) and np.allclose(uv_a, uv_b, atol=1e-12, equal_nan=True))


# ----------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", list(CAMERAS))
def test_write_then_read_round_trip(tmp_path: Path, name: str) -> None:
    cam = CAMERAS[name]
    path = tmp_path / "sub" / "camera.yaml"
    path.parent.mkdir()
    write_camera_info(path, cam)
    back = read_camera_info(path)
    assert back.size == cam.size
    assert back.name == cam.name
    np.testing.assert_array_equal(back.K, cam.K)  # exact: YAML floats keep every digit
    np.testing.assert_array_equal(back.D, cam.D if name != "none" else (0.0,) * 5)
    if name == "none":
        # ROS has no "none" model: a distortion-free camera comes back as a zero plumb_bob
        assert back.distortion_model == "plumb_bob"
    else:
        assert back.distortion_model == cam.distortion_model
        assert back.is_close(cam, tol=0.0)
    assert _projects_like(back, cam)
    # the file is what ROS expects: every section, with matching rows x cols
    doc = yaml.safe_load(path.read_text())
    for key, (rows, cols) in {
        "camera_matrix": (3, 3),
        "distortion_coefficients": (1, len(back.D)),
        "rectification_matrix": (3, 3),
        "projection_matrix": (3, 4),
    }.items():
        assert doc[key]["rows"] == rows and doc[key]["cols"] == cols
        assert len(doc[key]["data"]) == rows * cols
    P = np.reshape(doc["projection_matrix"]["data"], (3, 4))
    np.testing.assert_array_equal(P[:, :3], cam.K)  # P = K [I | 0]
    np.testing.assert_array_equal(P[:, 3], 0.0)
    assert doc["image_width"] == cam.width and doc["camera_name"] == cam.name


def test_write_accepts_str_paths_and_leaves_no_temporary_files(tmp_path: Path) -> None:
    path = tmp_path / "camera.yaml"
    write_camera_info(str(path), CAMERAS["plumb_bob"])
    write_camera_info(str(path), CAMERAS["equidistant"])  # overwrite
    assert read_camera_info(str(path)).distortion_model == "equidistant"
    assert os.listdir(tmp_path) == ["camera.yaml"]


def test_dict_round_trip_for_every_model() -> None:
    for name, cam in CAMERAS.items():
        back = camera_from_dict(camera_to_dict(cam), Path("mem.yaml"))
        assert _projects_like(back, cam), name
        assert back.name == cam.name


# ----------------------------------------------------------------------------- realistic files
def test_reads_ros_camera_calibration_output(tmp_path: Path) -> None:
    cam = read_camera_info(_write(tmp_path, ROS_CALIBRATION_YAML, "ost.yaml"))
    assert cam.size == (1280, 720)
    assert cam.name == "narrow_stereo/left"
    assert cam.distortion_model == "plumb_bob"
    np.testing.assert_array_equal(cam.K, K)
    assert cam.D == (0.1226, -0.2487, 0.0006, -0.0012, 0.0871)
    # the raw model is used; the stereo rectification and projection are ignored
    uv, valid = cam.project([[0.0, 0.0, 2.0]])
    assert valid[0]
    np.testing.assert_allclose(uv, [[643.1285, 359.3021]])


def test_reads_the_flat_ros1_message(tmp_path: Path) -> None:
    cam = read_camera_info(_write(tmp_path, ROS1_ECHO_YAML))
    assert cam.size == (640, 480)
    assert cam.distortion_model == "plumb_bob" and cam.D == (0.0,) * 5
    np.testing.assert_array_equal(cam.K, [[615.3, 0, 324.1], [0, 615.5, 238.2], [0, 0, 1]])
    assert cam.name == "camera"


def test_reads_the_flat_ros2_message(tmp_path: Path) -> None:
    cam = read_camera_info(_write(tmp_path, ROS2_ECHO_YAML))
    assert cam.size == (848, 800)
    assert cam.is_close(CAMERAS["equidistant"], tol=0.0)


@pytest.mark.parametrize(
    ("text", "model", "D"),
    [
        # no distortion at all: a pinhole camera
        ("image_width: 64\nimage_height: 48\ncamera_matrix: [50, 0, 32, 0, 50, 24, 0, 0, 1]\n",
         "none", ()),
        # coefficients without a model name are plumb_bob; a bare list is fine
        ("image_width: 64\nimage_height: 48\ncamera_matrix: {data: [50, 0, 32, 0, 50, 24, 0, 0, 1]}"
         "\ndistortion_coefficients: [-0.1, 0.01, 0, 0]\n", "plumb_bob", (-0.1, 0.01, 0, 0, 0)),
        # K as a nested 3x3 list, aliases for the model
        ("width: 64\nheight: 48\nK: [[50, 0, 32], [0, 50, 24], [0, 0, 1]]\n"
         "distortion_model: fisheye\nD: [0.1, 0, 0, 0]\n", "equidistant", (0.1, 0, 0, 0)),
    ],
)  # fmt: skip
def test_reads_minimal_variants(tmp_path: Path, text: str, model: str, D: tuple[float]) -> None:
    cam = read_camera_info(_write(tmp_path, text))
    assert cam.size == (64, 48)
    assert cam.distortion_model == model
    np.testing.assert_array_equal(cam.D, D)
    assert cam.fx == 50.0 and cam.cy == 24.0


# -------------------------------------------------------------------------------------- errors
def _mutated(**changes: object) -> str:
    doc = yaml.safe_load(ROS_CALIBRATION_YAML)
    for key, value in changes.items():
        if value is None:
            del doc[key]
        else:
            doc[key] = value
    return yaml.safe_dump(doc)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (_mutated(image_width=None), "image_width"),
        (_mutated(image_height=None), "image_height"),
        (_mutated(camera_matrix=None), "camera_matrix"),
        (_mutated(camera_matrix={"rows": 3, "cols": 3, "data": [1.0] * 8}), "camera_matrix"),
        (_mutated(camera_matrix={"rows": 3, "cols": 4, "data": [1.0] * 12}), "camera_matrix"),
        (_mutated(camera_matrix={"rows": 3, "cols": 3}), "camera_matrix"),
        (_mutated(camera_matrix={"data": ["fx", 0, 1, 0, 1, 1, 0, 0, 1]}), "camera_matrix"),
        (_mutated(camera_matrix={"data": [0, 0, 320, 0, 500, 240, 0, 0, 1]}), "intrinsic"),
        (_mutated(distortion_model="kannala_brandt"), "distortion_model"),
        (_mutated(distortion_coefficients={"data": [0.1] * 7}), "coefficients"),
        (_mutated(distortion_coefficients={"data": [0.1, ".nan", 0, 0, 0]}), "invalid"),
        (_mutated(distortion_coefficients={"data": [0.1, float("nan"), 0, 0, 0]}), "finite"),
        (_mutated(distortion_coefficients=5), "invalid"),
        (_mutated(image_width="wide"), "invalid"),
        (_mutated(image_width=0), "size"),
        ("width: 640\nK: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n", "invalid"),  # flat without height
        ("width: 640\nheight: 480\nK: [1, 0, 0, 0, 1, 0]\n", "'K'"),
        ("image_width: 640\nimage_height: 480\n", "camera_matrix"),
        ("- 1\n- 2\n", "mapping"),
        ("just some text\n", "mapping"),
        ("", "mapping"),
        ("camera_matrix: {data: [1, 2\nimage_width: [\n", "YAML"),
        ("key: value\n\tbad: indentation\n", "YAML"),
    ],
)
def test_bad_files_raise_dataset_error_naming_the_file(
    tmp_path: Path, text: str, match: str
) -> None:
    path = _write(tmp_path, text, "bad_camera.yaml")
    with pytest.raises(DatasetError, match=match) as info:
        read_camera_info(path)
    assert str(path) in str(info.value)


def test_binary_file_raises_dataset_error(tmp_path: Path) -> None:
    path = tmp_path / "camera.yaml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(DatasetError) as info:
        read_camera_info(path)
    assert str(path) in str(info.value)


def test_missing_file_raises_dataset_error(tmp_path: Path) -> None:
    for path in (tmp_path / "nope.yaml", tmp_path):  # absent, and a folder
        with pytest.raises(DatasetError, match="no such file") as info:
            read_camera_info(path)
        assert str(path) in str(info.value)


def test_unreadable_file_raises_dataset_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _write(tmp_path, ROS_CALIBRATION_YAML)

    def refuse(self: Path, *args: object, **kwargs: object) -> bytes:
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", refuse)
    with pytest.raises(DatasetError, match="cannot read") as info:
        read_camera_info(path)
    assert str(path) in str(info.value)
