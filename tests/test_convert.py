"""``icpnp convert`` and ``icpnp calibrate`` on ROS bags, through the command line (CliRunner).

The bags are written with rosbags' own writers from a simulated scene (tests/rosbag_writer.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import sim, verify_result
from icpnp.cli import app
from icpnp.dataset import ReadOptions, load_dataset
from icpnp.dataset.extrinsic import read_extrinsic, write_extrinsic
from icpnp.errors import DatasetError
from rosbag_writer import MASK_TOPIC, BagSpec, image_topic, lidar_stamp_ns, write_bag

SQLITE3 = BagSpec("sqlite3", cloud="organised", image="png", mask=None)


@pytest.fixture(scope="module")
def scene():
    return sim("paper", 0, images=True)


@pytest.fixture(scope="module")
def bags(scene, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    write_extrinsic(root / "init.yaml", scene.T_cam_lidar_init)
    return {
        "ros1": write_bag(root, scene.dataset, BagSpec("ros1")),
        "sqlite3": write_bag(root, scene.dataset, SQLITE3),
        "init": root / "init.yaml",
    }


def _run(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_error_line(result, *needles: str) -> None:
    assert result.exit_code == 2, result.output
    err = result.stderr if hasattr(result, "stderr") else result.output
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("icpnp: error: ") and all(n in lines[0] for n in needles), lines


def test_convert_a_bag_with_masks_writes_the_folder_layout(bags, tmp_path):
    out = tmp_path / "data"
    r = _run("convert", bags["ros1"], "--out", out, "--mask-topic", MASK_TOPIC)
    assert r.exit_code == 0, r.output
    assert "wrote 2 frames" in r.output and "masks/ (2 frames)" in r.output
    stems = [f"{lidar_stamp_ns(k):019d}" for k in range(2)]
    assert sorted(p.stem for p in (out / "lidar").iterdir()) == stems
    assert sorted(p.stem for p in (out / "images").iterdir()) == stems
    assert sorted(p.stem for p in (out / "masks").iterdir()) == stems
    folder = load_dataset(out)
    bag = load_dataset(bags["ros1"], options=ReadOptions(mask_topic=MASK_TOPIC))
    assert np.array_equal(folder.camera.K, bag.camera.K) and folder.camera.D == bag.camera.D
    for f, b in zip(folder.frames, bag.frames, strict=True):
        assert f.stem == b.stem and np.array_equal(f.cloud.points, b.cloud.points)
        assert np.array_equal(f.cloud.fields["intensity"], b.cloud.fields["intensity"])
        assert np.array_equal(f.image, b.image)
        assert np.array_equal(f.masks["object"], b.masks["object"])


def test_convert_without_masks_then_segment_then_read(bags, scene, tmp_path):
    out = tmp_path / "data"
    r = _run("convert", bags["sqlite3"], "-o", out, "--image-topic", image_topic(SQLITE3))
    assert r.exit_code == 0, r.output
    assert "masks/ (0 frames)" in r.output and "next: segment" in r.output
    assert len(list((out / "lidar").iterdir())) == 2 and len(list((out / "images").iterdir())) == 2
    assert not (out / "masks").exists()
    with pytest.raises(DatasetError, match="no frame has both"):
        load_dataset(out)
    # the user's segmenter writes masks/<stem>.png next to images/<stem>.png
    (out / "masks").mkdir()
    for k, f in enumerate(scene.dataset.frames):
        cv2.imwrite(str(out / "masks" / f"{lidar_stamp_ns(k):019d}.png"), f.masks["object"] * 255)
    ds = load_dataset(out)
    assert [len(f.cloud) for f in ds.frames] == [len(f.cloud) for f in scene.dataset.frames]
    assert all(f.cloud.fields["ring"].dtype == np.uint16 for f in ds.frames)


def test_convert_max_frames_and_refusals(bags, tmp_path):
    out = tmp_path / "one"
    r = _run("convert", bags["ros1"], "-o", out, "--mask-topic", MASK_TOPIC, "--max-frames", "1")
    assert r.exit_code == 0, r.output
    assert [p.stem for p in (out / "lidar").iterdir()] == [f"{lidar_stamp_ns(0):019d}"]
    r = _run("convert", bags["ros1"], "-o", out, "--mask-topic", MASK_TOPIC)
    _one_error_line(r, str(out), "not an empty folder")
    r = _run("convert", bags["ros1"], "-o", tmp_path / "two")  # the mask topic is an image too
    _one_error_line(r, str(bags["ros1"]), "2 Image or CompressedImage topics", "--image-topic")
    assert not (tmp_path / "two").exists()


def test_corrupt_bag_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    for command in ("convert", "calibrate"):
        r = _run(command, bad, "--out", tmp_path / command)
        _one_error_line(r, str(bad), "not a readable ROS bag")


def test_calibrate_a_bag_from_the_command_line(bags, scene, tmp_path):
    out = tmp_path / "res"
    r = _run(
        "calibrate", bags["ros1"], "--out", out, "--mask-topic", MASK_TOPIC, "--init", bags["init"]
    )
    assert r.exit_code == 0, r.output
    # two frames of the paper's scene pin the extrinsic to a few degrees (from 45 deg off); the
    # bag-equals-folder check to 1e-6 is in tests/dataset/test_rosbag.py
    verify_result(read_extrinsic(out / "extrinsic.yaml"), scene.T_cam_lidar_true, 5.0, 0.3)
    report = json.loads((out / "report.json").read_text())
    assert sorted(o["frame"] for o in report["observations"]) == [
        f"{lidar_stamp_ns(k):019d}" for k in range(2)
    ]
    r = _run("calibrate", bags["ros1"], "-o", out, "--mask-topic", MASK_TOPIC, "--max-offset-ms", 1)
    _one_error_line(r, str(bags["ros1"]), "smallest offset 1.500 ms")
