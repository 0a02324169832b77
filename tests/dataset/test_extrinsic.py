"""Tests of icpnp.dataset.extrinsic: the extrinsic YAML schema (read, write, validation)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from icpnp.dataset import extrinsic as extrinsic_module
from icpnp.dataset.extrinsic import (
    dump_extrinsic,
    extrinsic_from_dict,
    extrinsic_to_dict,
    read_extrinsic,
    write_extrinsic,
)
from icpnp.errors import DatasetError
from icpnp.geometry import (
    R_from_rpy_deg,
    T_from_quat_xyzw,
    invert_T,
    make_T,
    quat_xyzw_from_T,
    random_T,
)

# Camera looking forward along lidar x, mounted 12 cm left of and 20 cm below the lidar, tilted.
T_MOUNT = make_T(
    np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]) @ R_from_rpy_deg([1, -4, 2]),
    [0.0512345678901234, -0.1234567890123456, 12.345678901234567],
)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(42)


def _yaml(tmp_path: Path, doc: Any, name: str = "extrinsic.yaml") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return path


def _raises_naming(path: Path, match: str) -> None:
    with pytest.raises(DatasetError, match=match) as info:
        read_extrinsic(path)
    assert str(path) in str(info.value)


# ----------------------------------------------------------------------------------- round trip
def test_write_then_read_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    transforms = [T_MOUNT, np.eye(4)] + [random_T(rng, 180.0, 50.0) for _ in range(40)]
    for i, T in enumerate(transforms):
        path = tmp_path / f"e{i}.yaml"
        write_extrinsic(path, T)
        back = read_extrinsic(path)
        assert back.shape == (4, 4) and back.dtype == np.float64
        np.testing.assert_allclose(back, T, rtol=0, atol=1e-12)
    # str paths, and a folder that does not exist yet
    nested = tmp_path / "out" / "run1" / "extrinsic.yaml"
    write_extrinsic(str(nested), T_MOUNT)
    np.testing.assert_allclose(read_extrinsic(str(nested)), T_MOUNT, rtol=0, atol=1e-12)


def test_written_file_fills_every_field(tmp_path: Path) -> None:
    path = tmp_path / "extrinsic.yaml"
    write_extrinsic(path, T_MOUNT, {"icpnp": {"method": "icpnp", "converged": True}})
    text = path.read_text()
    # the convention is spelled out for whoever opens the file
    assert text.startswith("# icpnp extrinsic: p_cam = T_cam_lidar * p_lidar\n")
    assert "# camera optical frame: x right, y down, z forward" in text
    assert "lidar frame: x forward, y left, z up" in text
    assert "inverse" in text and "metres" in text
    doc = yaml.safe_load(text)
    assert list(doc) == [
        "T_cam_lidar",
        "translation",
        "quaternion_xyzw",
        "T_lidar_cam",
        "camera_in_lidar",
        "camera_link_in_lidar",
        "icpnp",
    ]
    assert doc["icpnp"] == {"method": "icpnp", "converged": True}
    T = np.array(doc["T_cam_lidar"])
    np.testing.assert_allclose(T, T_MOUNT, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.array(doc["T_lidar_cam"]), invert_T(T_MOUNT), atol=1e-15)
    np.testing.assert_allclose(np.array(doc["T_lidar_cam"]) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(doc["translation"], T_MOUNT[:3, 3], atol=1e-15)
    np.testing.assert_allclose(
        T_from_quat_xyzw(doc["quaternion_xyzw"], doc["translation"]), T_MOUNT, atol=1e-12
    )
    assert doc["quaternion_xyzw"][3] >= 0
    # camera_in_lidar: where the optical centre sits in lidar axes (left of and below the lidar)
    pose = doc["camera_in_lidar"]
    np.testing.assert_allclose(pose["position_m"], invert_T(T_MOUNT)[:3, 3], atol=1e-15)
    np.testing.assert_allclose(
        T_from_quat_xyzw(pose["quaternion_xyzw"], pose["position_m"]), invert_T(T_MOUNT), atol=1e-12
    )


def test_dump_and_dict_agree_with_the_file(tmp_path: Path) -> None:
    path = tmp_path / "e.yaml"
    write_extrinsic(path, T_MOUNT, {"note": "x"})
    assert path.read_text() == dump_extrinsic(T_MOUNT, {"note": "x"})
    assert yaml.safe_load(dump_extrinsic(T_MOUNT)) == extrinsic_to_dict(T_MOUNT)
    with pytest.raises(ValueError, match="T_cam_lidar"):
        extrinsic_to_dict(T_MOUNT, {"T_cam_lidar": np.eye(4).tolist()})


# ----------------------------------------------------------------------- the readable variants
def test_read_T_cam_lidar_alone(tmp_path: Path) -> None:
    path = _yaml(tmp_path, {"T_cam_lidar": T_MOUNT.tolist()})
    np.testing.assert_allclose(read_extrinsic(path), T_MOUNT, atol=1e-12)


def test_read_translation_and_quaternion_alone(tmp_path: Path) -> None:
    doc = {
        "translation": T_MOUNT[:3, 3].tolist(),
        "quaternion_xyzw": quat_xyzw_from_T(T_MOUNT).tolist(),
    }
    np.testing.assert_allclose(read_extrinsic(_yaml(tmp_path, doc)), T_MOUNT, atol=1e-12)
    # -q is the same rotation, and a quaternion rounded by hand is normalised
    doc["quaternion_xyzw"] = [-round(v, 4) for v in doc["quaternion_xyzw"]]
    back = read_extrinsic(_yaml(tmp_path, doc, "rounded.yaml"))
    np.testing.assert_allclose(back, T_MOUNT, atol=1e-3)
    np.testing.assert_allclose(back[:3, :3] @ back[:3, :3].T, np.eye(3), atol=1e-12)


def test_read_T_lidar_cam_alone_is_inverted(tmp_path: Path) -> None:
    path = _yaml(tmp_path, {"T_lidar_cam": invert_T(T_MOUNT).tolist()})
    np.testing.assert_allclose(read_extrinsic(path), T_MOUNT, atol=1e-12)


def test_read_camera_in_lidar_alone(tmp_path: Path) -> None:
    T_lidar_cam = invert_T(T_MOUNT)
    doc = {
        "camera_in_lidar": {
            "position_m": T_lidar_cam[:3, 3].tolist(),
            "quaternion_xyzw": quat_xyzw_from_T(T_lidar_cam).tolist(),
        }
    }
    np.testing.assert_allclose(read_extrinsic(_yaml(tmp_path, doc)), T_MOUNT, atol=1e-12)


def test_read_a_3x4_matrix(tmp_path: Path) -> None:
    path = _yaml(tmp_path, {"T_cam_lidar": T_MOUNT[:3].tolist()})
    np.testing.assert_allclose(read_extrinsic(path), T_MOUNT, atol=1e-12)
    path = _yaml(tmp_path, {"T_lidar_cam": invert_T(T_MOUNT)[:3].tolist()}, "inv.yaml")
    np.testing.assert_allclose(read_extrinsic(path), T_MOUNT, atol=1e-12)


def test_read_a_hand_typed_matrix(tmp_path: Path) -> None:
    """Six decimals, as people copy them from a datasheet: read and made exactly rigid."""
    text = (
        "# from the mounting drawing\n"
        "T_cam_lidar:\n"
        "  - [0.0, -1.0, 0.0, 0.0]\n"
        "  - [0.0, 0.0, -1.0, -0.08]\n"
        "  - [1.0, 0.0, 0.0, -0.12]\n"
        "  - [0, 0, 0, 1]\n"
    )
    T = read_extrinsic(_yaml(tmp_path, text))
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.08, -0.12])
    rounded = np.round(T_MOUNT, 6)
    T2 = read_extrinsic(_yaml(tmp_path, {"T_cam_lidar": rounded.tolist()}, "r.yaml"))
    np.testing.assert_allclose(T2, T_MOUNT, atol=2e-6)
    np.testing.assert_allclose(T2[:3, :3] @ T2[:3, :3].T, np.eye(3), atol=1e-12)


def test_consistent_redundant_fields_are_accepted(tmp_path: Path) -> None:
    doc = extrinsic_to_dict(T_MOUNT)
    doc["T_lidar_cam"] = np.round(np.array(doc["T_lidar_cam"]), 6).tolist()  # rounded is fine
    np.testing.assert_allclose(read_extrinsic(_yaml(tmp_path, doc)), T_MOUNT, atol=1e-12)


def test_extrinsic_from_dict_in_memory() -> None:
    T = extrinsic_from_dict(extrinsic_to_dict(T_MOUNT), Path("memory.yaml"))
    np.testing.assert_allclose(T, T_MOUNT, atol=1e-12)


# -------------------------------------------------------------------------------------- errors
def _with(**changes: Any) -> dict[str, Any]:
    doc = extrinsic_to_dict(T_MOUNT)
    for key, value in changes.items():
        if value is None:
            del doc[key]
        else:
            doc[key] = value
    return doc


NON_RIGID = T_MOUNT.copy()
NON_RIGID[:3, :3] *= 1.05
REFLECTION = T_MOUNT.copy()
REFLECTION[:3, 0] *= -1
BAD_BOTTOM = T_MOUNT.copy()
BAD_BOTTOM[3] = [0.0, 0.0, 0.1, 1.0]
WITH_NAN = T_MOUNT.copy()
WITH_NAN[1, 3] = np.nan
OTHER = make_T(R_from_rpy_deg([0, 0, 5]), [0, 0, 0]) @ T_MOUNT


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"T_cam_lidar": NON_RIGID.tolist()}, "rigid"),
        ({"T_cam_lidar": REFLECTION.tolist()}, "rigid"),
        ({"T_cam_lidar": BAD_BOTTOM.tolist()}, "rigid"),
        ({"T_lidar_cam": NON_RIGID.tolist()}, "T_lidar_cam.*rigid"),
        ({"T_cam_lidar": WITH_NAN.tolist()}, "finite"),
        ({"T_cam_lidar": np.eye(3).tolist()}, "4x4"),
        ({"T_cam_lidar": [[1, 0, 0, 0], [0, 1, 0]]}, "numeric matrix"),
        ({"T_cam_lidar": "identity"}, "numeric matrix"),
        ({"T_cam_lidar": None}, "4x4"),
        # the matrix and the quaternion / inverse / mounting pose of the same file disagree
        (_with(quaternion_xyzw=quat_xyzw_from_T(OTHER).tolist()), "disagree"),
        (_with(translation=[0.0, 0.0, 0.0]), "disagree"),
        (_with(T_lidar_cam=invert_T(OTHER).tolist()), "T_lidar_cam disagree"),
        (_with(camera_in_lidar={"position_m": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}),
         "camera_in_lidar disagree"),
        ({"T_cam_lidar": T_MOUNT.tolist(), "translation": [1.0, 2.0, 3.0]}, "disagree"),
        # translation + quaternion problems
        ({"translation": [0.0, np.nan, 0.0], "quaternion_xyzw": [0, 0, 0, 1]}, "finite"),
        ({"translation": [0.0, 0.0, 0.0], "quaternion_xyzw": [0, np.nan, 0, 1]}, "quaternion"),
        ({"translation": [0.0, 0.0, 0.0], "quaternion_xyzw": [0, 0, 0, 0]}, "quaternion"),
        ({"translation": [0.0, 0.0], "quaternion_xyzw": [0, 0, 0, 1]}, "3 numbers"),
        ({"translation": [0.0, 0.0, 0.0], "quaternion_xyzw": [0, 0, 1]}, "quaternion_xyzw of 4"),
        ({"translation": [0.0, 0.0, 0.0], "quaternion_xyzw": "up"}, "quaternion_xyzw of 4"),
        # missing keys
        ({"translation": [0.0, 0.0, 0.0]}, "no T_cam_lidar"),
        ({"quaternion_xyzw": [0, 0, 0, 1]}, "no T_cam_lidar"),
        ({"camera_in_lidar": {"position_m": [0, 0, 0]}}, "no T_cam_lidar"),
        ({"T_camera_lidar": T_MOUNT.tolist()}, "no T_cam_lidar"),
        ({}, "no T_cam_lidar"),
        # not a mapping at all
        ([T_MOUNT.tolist()], "mapping"),
        ("just text\n", "mapping"),
        ("", "mapping"),
    ],
)  # fmt: skip
def test_bad_files_raise_dataset_error_naming_the_file(
    tmp_path: Path, doc: Any, match: str
) -> None:
    _raises_naming(_yaml(tmp_path, doc, "bad_extrinsic.yaml"), match)


@pytest.mark.parametrize(
    "text",
    [
        "T_cam_lidar: [[1, 0, 0, 0]\n  - oops: [\n",
        "T_cam_lidar:\n\t- [1, 0, 0, 0]\n",
        "a: b\n- c\n",
    ],
)
def test_non_yaml_raises_dataset_error(tmp_path: Path, text: str) -> None:
    _raises_naming(_yaml(tmp_path, text), "not valid YAML")


def test_binary_file_raises_dataset_error(tmp_path: Path) -> None:
    path = tmp_path / "extrinsic.yaml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(DatasetError) as info:
        read_extrinsic(path)
    assert str(path) in str(info.value)


def test_missing_file_raises_dataset_error(tmp_path: Path) -> None:
    _raises_naming(tmp_path / "absent.yaml", "no such file")
    _raises_naming(tmp_path, "no such file")  # a folder is not a file


def test_unreadable_file_raises_dataset_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "extrinsic.yaml"
    write_extrinsic(path, T_MOUNT)

    def refuse(self: Path, *args: object, **kwargs: object) -> str:
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", refuse)
    _raises_naming(path, "cannot read")


@pytest.mark.parametrize("T", [NON_RIGID, WITH_NAN, np.eye(3)])
def test_write_refuses_what_could_not_be_read_back(tmp_path: Path, T: np.ndarray) -> None:
    path = tmp_path / "extrinsic.yaml"
    with pytest.raises(DatasetError, match="refusing") as info:
        write_extrinsic(path, T)
    assert str(path) in str(info.value)
    assert not path.exists()


# ------------------------------------------------------------------------------- atomic writes
def test_failed_write_leaves_the_previous_file_untouched(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "extrinsic.yaml"
    write_extrinsic(path, T_MOUNT, {"note": "the good one"})
    before = path.read_bytes()

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="No space left"):
        write_extrinsic(path, np.eye(4), {"note": "the new one"})
    monkeypatch.undo()
    assert path.read_bytes() == before
    np.testing.assert_allclose(read_extrinsic(path), T_MOUNT, atol=1e-12)
    assert os.listdir(tmp_path) == ["extrinsic.yaml"]  # no temporary file left behind


def test_interrupted_serialisation_leaves_the_previous_file_untouched(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "extrinsic.yaml"
    write_extrinsic(path, T_MOUNT)
    before = path.read_bytes()

    def interrupted(*args: object, **kwargs: object) -> str:
        raise KeyboardInterrupt

    monkeypatch.setattr(extrinsic_module, "dump_extrinsic", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_extrinsic(path, np.eye(4))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["extrinsic.yaml"]
