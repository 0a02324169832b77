"""Reader options that :func:`icpnp.dataset.load_dataset` applies to every reader's dataset:
``max_frames`` (the readers of long recordings apply it before decoding, the others did not at
all) and ``camera`` (which replaces any input's intrinsics, as the README says, CalibAnything's
calib.txt included).
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from icpnp.camera import Camera
from icpnp.dataset import ReadOptions, load_dataset, write_folder
from icpnp.dataset.camera_info import write_camera_info
from icpnp.dataset.clouds.pointcloud import PointCloud, write_point_cloud
from icpnp.errors import DatasetError
from icpnp.simulate import named_scenario, simulate


def test_max_frames_applies_to_the_folder_layout(tmp_path: Path) -> None:
    sim = simulate(named_scenario("paper"), seed=0)
    data = write_folder(sim.dataset, tmp_path / "data")
    stems = [f.stem for f in sim.dataset.frames]
    assert len(stems) >= 2
    ds = load_dataset(data, options=ReadOptions(max_frames=1))
    assert [f.stem for f in ds.frames] == stems[:1]
    assert len(load_dataset(data, options=ReadOptions(max_frames=len(stems))).frames) == len(stems)


def _calibanything_frame(root: Path) -> Path:
    """A 64x48 CalibAnything frame: calib.txt (K, D, T), calib.pcd, calib.png, one mask."""
    root.mkdir(parents=True)
    (root / "calib.txt").write_text(
        "K: 60 0 31.5 0 61 23.5 0 0 1\n"
        "D: -0.1 0.05 0.001 -0.002\n"
        "T: 0 -1 0 0.1 0 0 -1 -0.2 1 0 0 0.3\n"
    )
    rng = np.random.default_rng(0)
    cloud = PointCloud(rng.uniform([2, -2, -1], [10, 2, 1], (200, 3)), {})
    write_point_cloud(root / "calib.pcd", cloud)
    assert cv2.imwrite(str(root / "calib.png"), np.full((48, 64, 3), 100, np.uint8))
    (root / "masks").mkdir()
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 20:40] = 255
    assert cv2.imwrite(str(root / "masks" / "000.png"), mask)
    return root


def test_camera_replaces_calibanything_intrinsics(tmp_path: Path) -> None:
    frame = _calibanything_frame(tmp_path / "1")
    assert load_dataset(frame).camera.D[0] == -0.1
    K = np.array([[70.0, 0.0, 32.0], [0.0, 71.0, 24.0], [0.0, 0.0, 1.0]])
    yaml_path = tmp_path / "camera.yaml"
    write_camera_info(yaml_path, Camera(64, 48, K, "none", ()))
    ds = load_dataset(frame, options=ReadOptions(camera=yaml_path))
    np.testing.assert_array_equal(ds.camera.K, K)
    assert not any(ds.camera.D)
    wrong = tmp_path / "wrong.yaml"
    write_camera_info(wrong, Camera(640, 480, K, "none", ()))
    with pytest.raises(DatasetError, match=re.escape(str(frame / "calib.png")) + ".*64x48"):
        load_dataset(frame, options=ReadOptions(camera=wrong))
