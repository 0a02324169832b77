"""Tests of the icpnp folder layout (icpnp.dataset.readers.folder) and of ``icpnp simulate``.

Datasets are written with the library's own writer (by hand and from the simulator), read back
with :func:`icpnp.dataset.load_dataset` and compared; then broken one file at a time.
"""

from __future__ import annotations

import logging
import re
from contextlib import AbstractContextManager
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from icpnp.camera import Camera
from icpnp.cli import app
from icpnp.dataset import SINGLE_OBJECT, Dataset, Frame, load_dataset, write_folder
from icpnp.dataset.clouds.pointcloud import PointCloud, write_point_cloud
from icpnp.dataset.extrinsic import read_extrinsic
from icpnp.dataset.readers.folder import looks_like_folder_layout, read_folder
from icpnp.errors import DatasetError
from icpnp.simulate import named_scenario, simulate

W, H = 80, 60


def _raises_naming(
    path: Path, problem: str = ""
) -> AbstractContextManager[pytest.ExceptionInfo[DatasetError]]:
    """Expect a DatasetError whose message names the file, then matches ``problem`` (a regex)."""
    return pytest.raises(DatasetError, match=re.escape(str(path)) + ".*" + problem)


def _camera() -> Camera:
    K = np.array([[70.0, 0.0, 39.5], [0.0, 71.0, 29.5], [0.0, 0.0, 1.0]])
    return Camera(W, H, K, "plumb_bob", (-0.2, 0.05, 0.001, -0.002, 0.01), name="cam")


def _cloud(n: int, seed: int) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        rng.uniform([1.0, -5.0, -1.0], [20.0, 5.0, 2.0], (n, 3)),
        {
            "intensity": rng.uniform(0, 255, n).astype(np.float32),
            "ring": rng.integers(0, 32, n).astype(np.uint16),
            "timestamp": 1.7e9 + rng.uniform(0.0, 0.1, n),
        },
    )


def _box_mask(u0: int, v0: int, u1: int, v1: int) -> np.ndarray:
    mask = np.zeros((H, W), bool)
    mask[v0:v1, u0:u1] = True
    return mask


def _hand_dataset() -> Dataset:
    """Frame 'a': one object with image and object cloud; 'b': two named objects, no image."""
    rng = np.random.default_rng(1)
    cloud_a = _cloud(200, 1)
    frame_a = Frame(
        "a",
        cloud_a,
        {SINGLE_OBJECT: _box_mask(10, 5, 30, 25)},
        rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        {SINGLE_OBJECT: cloud_a.select(np.arange(20))},
    )
    cloud_b = _cloud(150, 2)
    frame_b = Frame(
        "b",
        cloud_b,
        {"car": _box_mask(5, 5, 20, 20), "bike": _box_mask(40, 30, 70, 55)},
        None,
        {"bike": cloud_b.select(np.arange(10, 30))},
    )
    return Dataset(_camera(), [frame_a, frame_b])


def _assert_same_camera(read: Camera, written: Camera) -> None:
    assert read.size == written.size
    np.testing.assert_array_equal(read.K, written.K)
    if written.distortion_model == "none":
        # camera.yaml has no 'none': ROS writes plumb_bob with zero coefficients (same projection)
        assert read.distortion_model in ("none", "plumb_bob") and not any(read.D)
    else:
        assert read.distortion_model == written.distortion_model
        assert read.D == written.D
    rng = np.random.default_rng(0)
    p = rng.uniform([-2, -2, 2], [2, 2, 10], (100, 3))
    np.testing.assert_allclose(read.project(p)[0], written.project(p)[0], atol=1e-9)


def _assert_same_cloud(read: PointCloud, written: PointCloud) -> None:
    # binary PCD stores x y z as float32 (lidar precision), other fields with their own dtype
    np.testing.assert_array_equal(read.points, written.points.astype(np.float32))
    assert list(read.fields) == list(written.fields)
    for name, values in written.fields.items():
        assert read.fields[name].dtype == values.dtype, name
        np.testing.assert_array_equal(read.fields[name], values)


def _assert_same_dataset(read: Dataset, written: Dataset) -> None:
    _assert_same_camera(read.camera, written.camera)
    assert [f.stem for f in read.frames] == sorted(f.stem for f in written.frames)
    by_stem = {f.stem: f for f in written.frames}
    for fr in read.frames:
        fw = by_stem[fr.stem]
        _assert_same_cloud(fr.cloud, fw.cloud)
        assert sorted(fr.masks) == sorted(fw.masks)
        for name, mask in fw.masks.items():
            assert fr.masks[name].dtype == bool
            np.testing.assert_array_equal(fr.masks[name], mask)
        if fw.image is None:
            assert fr.image is None
        else:
            assert fr.image is not None and fr.image.dtype == np.uint8
            np.testing.assert_array_equal(fr.image, fw.image)
        assert sorted(fr.object_clouds) == sorted(fw.object_clouds)
        for name, cloud in fw.object_clouds.items():
            _assert_same_cloud(fr.object_clouds[name], cloud)


# --- round trips --------------------------------------------------------------------------------


def test_hand_made_dataset_round_trip(tmp_path: Path) -> None:
    written = _hand_dataset()
    root = write_folder(written, tmp_path / "data")
    assert looks_like_folder_layout(root)
    assert (root / "masks" / "a.png").is_file() and (root / "objects" / "a.pcd").is_file()
    assert (root / "masks" / "b" / "car.png").is_file()
    assert (root / "objects" / "b" / "bike.pcd").is_file()
    assert not (root / "images" / "b.png").exists()
    read = load_dataset(root)
    assert read.root == root and read.T_cam_lidar_reference is None
    _assert_same_dataset(read, written)
    assert read.object_names() == ["bike", "car", SINGLE_OBJECT]
    assert read.n_observations() == 3
    a = read.frames[0]
    assert a.sources["lidar"] == root / "lidar" / "a.pcd"
    assert a.sources["image"] == root / "images" / "a.png"
    assert a.sources[f"mask:{SINGLE_OBJECT}"] == root / "masks" / "a.png"
    assert read.frames[1].sources["mask:bike"] == root / "masks" / "b" / "bike.png"
    assert load_dataset(root, format="folder").camera.is_close(written.camera)


def test_other_cloud_and_image_formats_are_read(tmp_path: Path) -> None:
    root = write_folder(_hand_dataset(), tmp_path / "data")
    cloud = _cloud(50, 5)
    (root / "lidar" / "a.pcd").unlink()
    write_point_cloud(root / "lidar" / "a.npy", cloud)
    image = cv2.imread(str(root / "images" / "a.png"))
    (root / "images" / "a.png").unlink()
    cv2.imwrite(str(root / "images" / "a.bmp"), image)
    mask = cv2.imread(str(root / "masks" / "a.png"), cv2.IMREAD_UNCHANGED)
    (root / "masks" / "a.png").unlink()
    cv2.imwrite(str(root / "masks" / "a.PNG"), np.dstack([mask // 255] * 3))  # any nonzero
    frame = load_dataset(root).frames[0]
    np.testing.assert_array_equal(frame.cloud.points, cloud.points)  # .npy is lossless
    assert frame.image is not None
    np.testing.assert_array_equal(frame.image, image)
    np.testing.assert_array_equal(frame.masks[SINGLE_OBJECT], mask > 0)


@pytest.mark.parametrize(("scenario", "n_objects"), [("paper", 1), ("multi", 2)])
def test_simulated_dataset_round_trip(tmp_path: Path, scenario: str, n_objects: int) -> None:
    sim = simulate(named_scenario(scenario, n_frames=2, object_clouds=True), seed=3)
    root = write_folder(sim.dataset, tmp_path / "data")
    read = load_dataset(root)
    _assert_same_dataset(read, sim.dataset)
    for f in read.frames:
        assert len(f.masks) == n_objects and f.image is not None
    names = read.object_names()
    if n_objects == 1:
        assert names == [SINGLE_OBJECT] and (root / "masks" / "000000.png").is_file()
    else:
        assert names == ["jackal_1", "jackal_2"]
        assert (root / "masks" / "000001" / "jackal_2.png").is_file()
        assert (root / "objects" / "000001" / "jackal_2.pcd").is_file()
    # the object clouds are the true object points
    for f in read.frames:
        for name, cloud in f.object_clouds.items():
            np.testing.assert_array_equal(
                cloud.points, sim.object_points(f.stem, name).astype(np.float32)
            )


# --- bad input ----------------------------------------------------------------------------------


@pytest.fixture
def data(tmp_path: Path) -> Path:
    return write_folder(_hand_dataset(), tmp_path / "data")


def test_missing_camera_yaml(data: Path) -> None:
    (data / "camera.yaml").unlink()
    with _raises_naming(data / "camera.yaml", "no such file"):
        read_folder(data)
    with _raises_naming(data / "camera.yaml", "no such file"):
        load_dataset(data, format="folder")
    with _raises_naming(data / "camera.yaml", "no such file"):
        load_dataset(data)  # an incomplete layout: the reader names what is missing


def test_bad_camera_yaml(data: Path) -> None:
    (data / "camera.yaml").write_text("image_width: [unclosed\n")
    with _raises_naming(data / "camera.yaml", "not valid YAML"):
        load_dataset(data)


def test_missing_lidar_folder(data: Path) -> None:
    for p in (data / "lidar").iterdir():
        p.unlink()
    (data / "lidar").rmdir()
    with _raises_naming(data / "lidar", "missing folder of lidar scans"):
        read_folder(data)
    with _raises_naming(data / "lidar", "missing folder of lidar scans"):
        load_dataset(data)


def test_corrupt_pcd(data: Path) -> None:
    path = data / "lidar" / "b.pcd"
    path.write_bytes(path.read_bytes()[:300])  # truncated data
    with _raises_naming(path):
        load_dataset(data)
    path.write_bytes(b"not a point cloud at all\n")
    with _raises_naming(path):
        load_dataset(data)


def test_mask_that_is_not_an_image(data: Path) -> None:
    path = data / "masks" / "b" / "car.png"
    path.write_bytes(b"\x89PNG but not really")
    with _raises_naming(path, "cannot read the mask image"):
        load_dataset(data)


def test_empty_mask(data: Path) -> None:
    path = data / "masks" / "a.png"
    cv2.imwrite(str(path), np.zeros((H, W), np.uint8))
    with _raises_naming(path, "mask is empty"):
        load_dataset(data)


def test_mask_of_the_wrong_size(data: Path) -> None:
    path = data / "masks" / "b" / "bike.png"
    cv2.imwrite(str(path), np.full((H, W + 1), 255, np.uint8))
    with _raises_naming(path, f"mask is {W + 1}x{H} but .*camera.yaml says {W}x{H}"):
        load_dataset(data)


def test_image_of_the_wrong_size(data: Path) -> None:
    path = data / "images" / "a.png"
    cv2.imwrite(str(path), np.zeros((H // 2, W // 2, 3), np.uint8))
    with _raises_naming(path, f"image is {W // 2}x{H // 2} but .*camera.yaml says {W}x{H}"):
        load_dataset(data)
    path.write_bytes(b"garbage")
    with _raises_naming(path, "cannot read the image"):
        load_dataset(data)


def test_two_scans_with_the_same_stem(data: Path) -> None:
    write_point_cloud(data / "lidar" / "a.npy", _cloud(10, 0))
    with _raises_naming(data / "lidar", "two files for frame 'a' .a.npy, a.pcd."):
        load_dataset(data)


def test_single_mask_and_mask_folder_for_one_frame(data: Path) -> None:
    cv2.imwrite(str(data / "masks" / "b.png"), np.full((H, W), 255, np.uint8))
    with _raises_naming(data / "masks" / "b", "both b.png and a folder of masks for frame 'b'"):
        load_dataset(data)


def test_no_frame_pairs(data: Path, caplog: pytest.LogCaptureFixture) -> None:
    (data / "lidar" / "a.pcd").rename(data / "lidar" / "x.pcd")
    (data / "lidar" / "b.pcd").rename(data / "lidar" / "y.pcd")
    with caplog.at_level(logging.WARNING), _raises_naming(data, "no frame has both lidar"):
        load_dataset(data)
    assert "frame 'x' skipped" in caplog.text and "frame 'a' skipped" in caplog.text


def test_object_cloud_without_a_mask(data: Path) -> None:
    path = data / "objects" / "b" / "truck.pcd"
    write_point_cloud(path, _cloud(10, 0))
    with _raises_naming(path, "object cloud 'truck' has no mask in frame 'b'"):
        load_dataset(data)
    path.unlink()
    path = data / "objects" / "b.pcd"  # the single-object name in a frame of named objects
    write_point_cloud(path, _cloud(10, 0))
    with _raises_naming(path, f"object cloud '{SINGLE_OBJECT}' has no mask in frame 'b'"):
        load_dataset(data)


def test_scan_without_masks_is_skipped_with_a_warning(
    data: Path, caplog: pytest.LogCaptureFixture
) -> None:
    write_point_cloud(data / "lidar" / "c.pcd", _cloud(10, 0))
    (data / "masks" / "d").mkdir()
    cv2.imwrite(str(data / "masks" / "d" / "x.png"), np.full((H, W), 255, np.uint8))
    with caplog.at_level(logging.WARNING, logger="icpnp.dataset.readers.folder"):
        read = load_dataset(data)
    assert [f.stem for f in read.frames] == ["a", "b"]
    messages = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(data / "lidar" / "c.pcd") in m and "no mask" in m for m in messages)
    assert any("masks without a lidar scan; frame 'd' skipped" in m for m in messages)


def test_empty_mask_folder_is_skipped_with_a_warning(
    data: Path, caplog: pytest.LogCaptureFixture
) -> None:
    write_point_cloud(data / "lidar" / "c.pcd", _cloud(10, 0))
    (data / "masks" / "c").mkdir()
    with caplog.at_level(logging.WARNING, logger="icpnp.dataset.readers.folder"):
        read = load_dataset(data)
    assert [f.stem for f in read.frames] == ["a", "b"]
    assert "empty mask folder; frame 'c' skipped" in caplog.text


# --- icpnp simulate -----------------------------------------------------------------------------


def test_cli_simulate_writes_data_truth_and_init(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    result = CliRunner().invoke(
        app, ["simulate", "paper", str(out), "--seed", "2", "--frames", "2", "--init-rot", "10"]
    )
    assert result.exit_code == 0, result.output
    assert "wrote 2 frames" in result.stdout
    data = load_dataset(out / "data")
    assert len(data.frames) == 2 and all(f.image is not None for f in data.frames)
    T_true = read_extrinsic(out / "truth.yaml")
    T_init = read_extrinsic(out / "init.yaml")
    expected = simulate(named_scenario("paper", n_frames=2, init_rot_deg=10.0), seed=2)
    np.testing.assert_allclose(T_true, expected.T_cam_lidar_true, atol=1e-9)
    np.testing.assert_allclose(T_init, expected.T_cam_lidar_init, atol=1e-9)
    for f in data.frames:
        labels = np.load(out / "truth" / "labels" / f"{f.stem}.npy")
        assert labels.shape == (len(f.cloud),)
        np.testing.assert_array_equal(labels, expected.labels[f.stem])


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["simulate", "nope"], "unknown scenario 'nope'"),
        (["simulate", "paper", "--lidar", "vlp-8"], "scenario.lidar: 'vlp-8' is not one of"),
        (["simulate", "paper", "--set", "bogus=1"], "scenario.bogus: unknown option"),
    ],
)
def test_cli_simulate_bad_input_exits_2(tmp_path: Path, args: list[str], problem: str) -> None:
    out = tmp_path / "sim"
    result = CliRunner().invoke(app, [*args[:2], str(out), *args[2:]])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("icpnp: error: ") and problem in lines[0]
    assert "Traceback" not in result.output and result.stdout == ""
    assert not out.exists()
