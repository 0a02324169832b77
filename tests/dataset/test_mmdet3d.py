"""Tests of the mmdetection3d info-file reader (icpnp.dataset.readers.mmdet3d) on info files
written here in mmdetection3d's v1.1 layout (KITTI-like: 4x4 P2 and R0_rect folded into
lidar2cam; nuScenes-like: 3x3 K, five values a point), and of its restricted unpickler.
"""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from icpnp.dataset import ReadOptions, load_dataset
from icpnp.dataset.readers.mmdet3d import load_info, read_mmdet3d
from icpnp.errors import DatasetError
from icpnp.geometry import R_from_rpy_deg, make_T

W, H = 64, 48
K = np.array([[60.0, 0.0, 31.5], [0.0, 61.0, 23.5], [0.0, 0.0, 1.0]])
T_TRUE = make_T(R_from_rpy_deg([-90.0, 0.5, -90.0]), [0.02, -0.08, -0.27])  # lidar x forward
OFFSET_M = np.array([0.06, -0.0003, 0.0027])  # image_2 in rectified camera 0


def _points(n: int, values: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    table = rng.uniform([2.0, -4.0, -1.0], [20.0, 4.0, 1.0], (n, 3))
    extra = [rng.uniform(0, 1, (n, 1))] + [rng.integers(0, 32, (n, 1))] * (values - 4)
    return np.hstack([table, *extra]).astype("<f4")


def _kitti_info(folder: Path) -> Path:
    """A KITTI-style info file: cam2img = P2 (4x4), lidar2cam to rectified camera 0."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "000008.bin").write_bytes(_points(500, 4).tobytes())
    cv2.imwrite(str(folder / "000008.png"), np.full((H, W, 3), 90, np.uint8))
    P2 = np.eye(4)
    P2[:3, :3] = K
    P2[:3, 3] = K @ OFFSET_M
    lidar2cam = make_T(np.eye(3), -OFFSET_M) @ T_TRUE
    sample = {
        "images": {
            "CAM0": {"cam2img": np.eye(4).tolist()},  # no lidar2cam: not a choice
            "CAM2": {
                "img_path": "000008.png",
                "cam2img": P2.tolist(),
                "lidar2cam": lidar2cam.tolist(),
                "height": np.int32(H),
                "width": np.int32(W),
            },
        },
        "lidar_points": {"lidar_path": "000008.bin", "num_pts_feats": 4},
        "instances": [{"bbox": [1.0, 2.0, 30.0, 40.0], "bbox_3d": np.zeros(7)}],
        "sample_id": 8,
    }
    pkl = folder / "000008.pkl"
    pkl.write_bytes(pickle.dumps({"data_list": [sample], "metainfo": {"DATASET": "KITTI"}}))
    return pkl


def _nuscenes_info(folder: Path, images: dict[str, str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "LIDAR_TOP__1532402927647951.pcd.bin").write_bytes(_points(400, 5).tobytes())
    cams: dict[str, Any] = {}
    for cam, stem in images.items():
        cv2.imwrite(str(folder / f"{stem}.jpg"), np.full((H, W, 3), 120, np.uint8))
        cams[cam] = {
            "img_path": f"samples/{cam}/{stem}.jpg",  # as in mmdetection3d; found by name
            "cam2img": K.tolist(),
            "lidar2cam": (T_TRUE if cam == "CAM_FRONT" else make_T(np.eye(3), [1, 0, 0]) @ T_TRUE),
            "timestamp": 1532402927.612460,
        }
    sample = {
        "images": cams,
        "lidar_points": {
            "lidar_path": "LIDAR_TOP__1532402927647951.pcd.bin",
            "num_pts_feats": 5,
        },
        "timestamp": np.float64(1532402927.647951),
    }
    pkl = folder / "sample.pkl"
    pkl.write_bytes(pickle.dumps({"data_list": [sample], "metainfo": {"dataset": "nuscenes"}}))
    return pkl


def test_kitti_style_info(tmp_path: Path) -> None:
    pkl = _kitti_info(tmp_path / "kitti")
    ds = load_dataset(tmp_path / "kitti")  # a folder with one .pkl: detected as mmdet3d
    assert [f.stem for f in ds.frames] == ["000008"]
    np.testing.assert_allclose(ds.camera.K, K)
    assert ds.T_cam_lidar_reference is not None
    np.testing.assert_allclose(ds.T_cam_lidar_reference, T_TRUE, atol=1e-12)
    table = _points(500, 4)
    np.testing.assert_array_equal(ds.frames[0].cloud.points, table[:, :3])
    np.testing.assert_array_equal(ds.frames[0].cloud.fields["intensity"], table[:, 3])
    assert ds.frames[0].image is not None and ds.frames[0].image.shape == (H, W, 3)
    assert ds.frames[0].sources["calib"] == pkl
    with pytest.raises(DatasetError, match=re.escape(str(pkl)) + ".*no camera 'CAM3'.*CAM2"):
        read_mmdet3d(pkl, ReadOptions(kitti_camera="image_03"))


def test_nuscenes_style_info(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    stems = {"CAM_FRONT": "n015__CAM_FRONT__1532402927612460", "CAM_BACK": "n015__CAM_BACK__1"}
    pkl = _nuscenes_info(tmp_path / "nus", stems)
    ds = load_dataset(pkl)
    assert [f.stem for f in ds.frames] == [stems["CAM_FRONT"]]
    assert ds.T_cam_lidar_reference is not None
    np.testing.assert_allclose(ds.T_cam_lidar_reference, T_TRUE, atol=1e-12)
    cloud = ds.frames[0].cloud
    assert cloud.fields["ring"].dtype == np.uint16 and len(cloud) == 400
    assert ds.frames[0].timestamp_ns == 1532402927647951000  # the float's decimal digits
    assert "35.5 ms before the lidar sweep" in caplog.text
    back = read_mmdet3d(pkl, ReadOptions(kitti_camera="CAM_BACK"))
    assert back.frames[0].stem == stems["CAM_BACK"]


def test_broken_info_files(tmp_path: Path) -> None:
    pkl = _nuscenes_info(tmp_path / "nus", {"CAM_FRONT": "front"})
    scan = tmp_path / "nus" / "LIDAR_TOP__1532402927647951.pcd.bin"
    blob = scan.read_bytes()
    scan.write_bytes(blob[:-4])
    with pytest.raises(DatasetError, match=re.escape(str(scan)) + ".*5 float32 values"):
        load_dataset(pkl)
    scan.write_bytes(blob)
    (tmp_path / "nus" / "front.jpg").unlink()
    with pytest.raises(DatasetError, match=r"img_path samples/CAM_FRONT/front\.jpg is not beside"):
        load_dataset(pkl)
    pkl.write_bytes(pickle.dumps({"metainfo": {}}))
    with pytest.raises(DatasetError, match="no 'data_list' list"):
        load_dataset(pkl)
    pkl.write_bytes(b"\x80\x04 truncated")
    with pytest.raises(DatasetError, match="not a readable mmdetection3d info file"):
        load_dataset(pkl)


class _Exploit:
    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return (os.system, ("echo pwned > /dev/null",))


def test_the_unpickler_builds_no_other_objects(tmp_path: Path) -> None:
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"data_list": [_Exploit()]}))
    with pytest.raises(DatasetError, match=r"refusing to load (posix|os|nt)\.system"):
        load_info(evil)
    ok = tmp_path / "ok.pkl"
    ok.write_bytes(pickle.dumps({"data_list": [{"a": np.float32(1.5), "b": np.arange(3)}]}))
    info = load_info(ok)
    np.testing.assert_array_equal(info["data_list"][0]["b"], [0, 1, 2])


def _two_samples(folder: Path) -> tuple[Path, Path]:
    """A KITTI-style info file of samples 000008 and 000009 (one rig); returns the .pkl and
    sample 000009's scan."""
    pkl = _kitti_info(folder)
    info = pickle.loads(pkl.read_bytes())
    second = pickle.loads(pickle.dumps(info["data_list"][0]))
    second["images"]["CAM2"]["img_path"] = "000009.png"
    second["lidar_points"]["lidar_path"] = "000009.bin"
    info["data_list"].append(second)
    pkl.write_bytes(pickle.dumps(info))
    (folder / "000009.png").write_bytes((folder / "000008.png").read_bytes())
    scan = folder / "000009.bin"
    scan.write_bytes(_points(300, 4, seed=1).tobytes())
    return pkl, scan


def test_only_the_samples_kept_are_read(tmp_path: Path) -> None:
    pkl, scan = _two_samples(tmp_path / "kitti")
    assert [f.stem for f in read_mmdet3d(pkl).frames] == ["000008", "000009"]
    scan.write_bytes(scan.read_bytes()[:-4])  # sample 000009's scan is now unreadable
    with pytest.raises(DatasetError, match=re.escape(str(scan))):
        read_mmdet3d(pkl)
    # it used to read (and fail on) every sample's scan whatever max_frames or --masks said
    assert [f.stem for f in read_mmdet3d(pkl, ReadOptions(max_frames=1)).frames] == ["000008"]
    masks = tmp_path / "masks"
    masks.mkdir()
    mask = np.zeros((H, W), np.uint8)
    mask[5:20, 5:30] = 255
    cv2.imwrite(str(masks / "000008.png"), mask)
    ds = load_dataset(pkl, options=ReadOptions(masks=masks))
    assert [f.stem for f in ds.frames] == ["000008"] and list(ds.frames[0].masks) == ["object"]


@pytest.mark.parametrize("stamp", ["yesterday", float("nan"), [1.0]])
def test_a_bad_timestamp_names_the_info_file(tmp_path: Path, stamp: object) -> None:
    pkl = _nuscenes_info(tmp_path / "nus", {"CAM_FRONT": "front"})
    info = pickle.loads(pkl.read_bytes())
    info["data_list"][0]["timestamp"] = stamp
    pkl.write_bytes(pickle.dumps(info))
    with pytest.raises(DatasetError, match=re.escape(str(pkl)) + ".*timestamp is not"):
        load_dataset(pkl)
    info["data_list"][0]["timestamp"] = 1532402927.647951
    info["data_list"][0]["images"]["CAM_FRONT"]["timestamp"] = stamp
    pkl.write_bytes(pickle.dumps(info))
    with pytest.raises(DatasetError, match=re.escape(str(pkl)) + ".*CAM_FRONT timestamp is not"):
        load_dataset(pkl)


@pytest.mark.parametrize(
    "blob",
    [
        b"\x80\x04}(K\x01e.",  # APPENDS on a dict: AttributeError
        b"\x80\x04c_codecs\nencode\n\x8c\x01x\x8c\x05bogus\x86R.",  # LookupError
        b"\x80\x04\x8e\xff\xff\xff\xff\xff\xff\xff\x7f.",  # BINBYTES8 too long: OverflowError
    ],
)
def test_a_corrupt_info_file_is_one_dataset_error(tmp_path: Path, blob: bytes) -> None:
    pkl = tmp_path / "corrupt.pkl"
    pkl.write_bytes(blob)
    with pytest.raises(DatasetError, match=re.escape(str(pkl)) + ": not a readable mmdetection3d"):
        load_info(pkl)
