"""Tests of icpnp.dataset.clouds.pointcloud (PCD/PLY/BIN/NPY) and icpnp.dataset.clouds.lzf."""

from __future__ import annotations

import logging
import os
import re
import struct
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import pytest

from icpnp.dataset.clouds import lzf
from icpnp.dataset.clouds.pointcloud import (
    SUPPORTED_SUFFIXES,
    PointCloud,
    _encode_ply,
    read_point_cloud,
    write_point_cloud,
)
from icpnp.errors import DatasetError

PCD_KINDS = ("ascii", "binary", "binary_compressed")


def _data_root() -> Path | None:
    """The shared real-data folder (../shared/data/calibanything-ours) if it is present."""
    root = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "calibanything-ours"
    return root if root.is_dir() else None


def _cloud(n: int = 500, seed: int = 0) -> PointCloud:
    """Random scan with the field dtypes a real lidar driver writes."""
    rng = np.random.default_rng(seed)
    return PointCloud(
        rng.uniform(-80.0, 80.0, (n, 3)),
        {
            "intensity": rng.uniform(0.0, 255.0, n).astype(np.float32),
            "ring": rng.integers(0, 128, n).astype(np.uint16),
            "timestamp": 1.678e9 + rng.uniform(0.0, 0.1, n),
        },
    )


def _assert_same(read: PointCloud, cloud: PointCloud, *, xyz_float32: bool = True) -> None:
    expected = cloud.points.astype(np.float32) if xyz_float32 else cloud.points
    assert read.points.dtype == np.float64 and read.points.shape == cloud.points.shape
    np.testing.assert_array_equal(read.points, expected)
    assert list(read.fields) == list(cloud.fields)
    for name, values in cloud.fields.items():
        assert read.fields[name].dtype == values.dtype, name
        np.testing.assert_array_equal(read.fields[name], values)


def _raises_naming(
    path: Path, problem: str = ""
) -> AbstractContextManager[pytest.ExceptionInfo[DatasetError]]:
    """Expect a DatasetError whose message names the file, then matches ``problem`` (a regex)."""
    return pytest.raises(DatasetError, match=re.escape(str(path)) + ".*" + problem)


# --- PointCloud -----------------------------------------------------------------------------


def test_point_cloud_validates_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        PointCloud(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="ring"):
        PointCloud(np.zeros((4, 3)), {"ring": np.zeros(3)})
    with pytest.raises(ValueError, match="field name"):
        PointCloud(np.zeros((4, 3)), {"x": np.zeros(4)})
    assert len(PointCloud(np.zeros((0, 3)))) == 0


def test_point_cloud_select_and_field() -> None:
    cloud = _cloud(10)
    mask = cloud.points[:, 0] > 0
    part = cloud.select(mask)
    assert len(part) == mask.sum()
    np.testing.assert_array_equal(part.fields["ring"], cloud.fields["ring"][mask])
    picked = cloud.select(np.array([3, 1], dtype=np.intp))
    np.testing.assert_array_equal(picked.points, cloud.points[[3, 1]])
    ring = picked.field("ring")
    assert ring is not None and ring.dtype == np.uint16
    assert cloud.field("rgb") is None


# --- round trips ----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", PCD_KINDS)
def test_pcd_round_trip(tmp_path: Path, kind: str) -> None:
    cloud = _cloud()
    path = tmp_path / "scan.pcd"
    write_point_cloud(path, cloud, pcd_data=kind)
    assert f"DATA {kind}\n".encode() in path.read_bytes()[:400]
    _assert_same(read_point_cloud(path), cloud)
    assert [p.name for p in tmp_path.iterdir()] == ["scan.pcd"]  # no temporary file left


@pytest.mark.parametrize("encoding", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_ply_round_trip(tmp_path: Path, encoding: str) -> None:
    cloud = _cloud()
    path = tmp_path / "scan.PLY"  # suffixes are case-insensitive
    if encoding == "binary_little_endian":
        write_point_cloud(path, cloud)
    else:
        path.write_bytes(_encode_ply(cloud, encoding, str(path)))
    _assert_same(read_point_cloud(path), cloud)


def test_npy_round_trip_is_lossless(tmp_path: Path) -> None:
    cloud = _cloud()
    path = tmp_path / "scan.npy"
    write_point_cloud(path, cloud)
    _assert_same(read_point_cloud(path), cloud, xyz_float32=False)


def test_npy_plain_array(tmp_path: Path) -> None:
    table = np.arange(25, dtype=np.float32).reshape(5, 5)
    path = tmp_path / "plain.npy"
    np.save(path, table)
    read = read_point_cloud(path)
    np.testing.assert_array_equal(read.points, table[:, :3])
    assert list(read.fields) == ["intensity", "field4"]
    assert read.fields["intensity"].dtype == np.float32


def test_bin_round_trip_keeps_intensity(tmp_path: Path) -> None:
    cloud = _cloud()
    path = tmp_path / "000000.bin"
    write_point_cloud(path, cloud)
    assert path.stat().st_size == 16 * len(cloud)
    read = read_point_cloud(path)
    only_intensity = PointCloud(cloud.points, {"intensity": cloud.fields["intensity"]})
    _assert_same(read, only_intensity)
    write_point_cloud(path, PointCloud(cloud.points))  # no intensity: zeros
    np.testing.assert_array_equal(read_point_cloud(path).fields["intensity"], 0.0)


@pytest.mark.parametrize(
    ("suffix", "kind"), [(".pcd", k) for k in PCD_KINDS] + [(s, "") for s in SUPPORTED_SUFFIXES[1:]]
)
def test_empty_cloud_round_trip(tmp_path: Path, suffix: str, kind: str) -> None:
    path = tmp_path / f"empty{suffix}"
    empty = PointCloud(np.zeros((0, 3)), {"intensity": np.zeros(0, np.float32)})
    write_point_cloud(path, empty, pcd_data=kind or "binary")
    _assert_same(read_point_cloud(path), empty)


def test_write_replaces_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "scan.pcd"
    write_point_cloud(path, _cloud(5))
    before = path.read_bytes()

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with _raises_naming(path):
        write_point_cloud(path, _cloud(50, seed=1))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["scan.pcd"]


def test_ply_rejects_64_bit_integers(tmp_path: Path) -> None:
    cloud = PointCloud(np.zeros((2, 3)), {"stamp_ns": np.zeros(2, dtype=np.int64)})
    with pytest.raises(DatasetError, match="stamp_ns"):
        write_point_cloud(tmp_path / "a.ply", cloud)
    write_point_cloud(tmp_path / "a.pcd", cloud)  # PCD has I8
    assert read_point_cloud(tmp_path / "a.pcd").fields["stamp_ns"].dtype == np.int64


# --- hand-written PCD -----------------------------------------------------------------------


def test_pcd_ascii_unusual_layout(tmp_path: Path) -> None:
    path = tmp_path / "odd.pcd"
    path.write_text(
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        "FIELDS intensity x _ y z fpfh ring\n"
        "SIZE 4 4 1 8 4 4 1\n"
        "TYPE F F U F F F U\n"
        "COUNT 1 1 1 1 1 3 1\n"
        "WIDTH 2\n"
        "HEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\n"
        "POINTS 2\n"
        "DATA ascii\n"
        "10.5 1 0 2 3 0.1 0.2 0.3 7\n"
        "20 -1.5 0 -2.25 -3 0.4 0.5 0.6 8\n"
    )
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, [[1, 2, 3], [-1.5, -2.25, -3]])
    assert list(cloud.fields) == ["intensity", "ring"]  # padding and COUNT>1 field dropped
    np.testing.assert_array_equal(cloud.fields["intensity"], np.array([10.5, 20], np.float32))
    assert cloud.fields["ring"].dtype == np.uint8


def test_pcd_v06_without_count_and_organised(tmp_path: Path) -> None:
    path = tmp_path / "old.pcd"
    path.write_text(
        "# .PCD v.6 - Point Cloud Data file format\n"
        "VERSION .6\n"
        "FIELDS x y z rgb\n"
        "SIZE 4 4 4 4\n"
        "TYPE F F F F\n"
        "WIDTH 2\n"
        "HEIGHT 2\n"
        "POINTS 4\n"
        "DATA ascii\n"
        "0 0 0 4.2108e+06\n1 0 0 4.2108e+06\n0 1 0 4.2108e+06\nnan nan nan 4.2108e+06\n"
    )
    cloud = read_point_cloud(path)
    assert cloud.points.shape == (3, 3)
    assert cloud.fields["rgb"].dtype == np.float32


def test_pcd_binary_with_padding_and_histogram(tmp_path: Path) -> None:
    n = 4
    record = np.dtype([("z", "<f4"), ("_", "u1", (3,)), ("fpfh", "<f4", (33,))])
    record = np.dtype([*record.descr, ("x", "<f8"), ("y", "<f4"), ("ring", "<u2")])
    table = np.zeros(n, record)
    table["x"], table["y"], table["z"] = np.arange(n), 10 + np.arange(n), 20 + np.arange(n)
    table["fpfh"] = 99.0
    table["ring"] = [5, 6, 7, 8]
    header = (
        "VERSION 0.7\nFIELDS z _ fpfh x y ring\nSIZE 4 1 4 8 4 2\nTYPE F U F F F U\n"
        f"COUNT 1 3 33 1 1 1\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA binary\n"
    )
    path = tmp_path / "hist.pcd"
    path.write_bytes(header.encode() + table.tobytes())
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points[:, 0], np.arange(n))
    np.testing.assert_array_equal(cloud.points[:, 2], 20 + np.arange(n))
    assert list(cloud.fields) == ["ring"]
    np.testing.assert_array_equal(cloud.fields["ring"], [5, 6, 7, 8])


def test_pcd_binary_compressed_is_column_major(tmp_path: Path) -> None:
    cloud = PointCloud(np.arange(12.0).reshape(4, 3), {"ring": np.arange(4, dtype=np.uint16)})
    path = tmp_path / "c.pcd"
    write_point_cloud(path, cloud, pcd_data="binary_compressed")
    blob = path.read_bytes()
    start = blob.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    compressed_size, raw_size = struct.unpack_from("<II", blob, start)
    assert raw_size == 4 * (3 * 4 + 2)
    raw = lzf.decompress(blob[start + 8 : start + 8 + compressed_size], raw_size)
    np.testing.assert_array_equal(np.frombuffer(raw, "<f4", 4), [0, 3, 6, 9])  # all x first
    np.testing.assert_array_equal(np.frombuffer(raw, "<u2", 4, 48), [0, 1, 2, 3])
    _assert_same(read_point_cloud(path), cloud)


# --- LZF ------------------------------------------------------------------------------------


def test_lzf_overlapping_back_reference() -> None:
    # literal "ab"; ref len 7 offset 2 -> "ababa.."; ref len 7+10+2 offset 1 -> repeat last byte
    stream = bytes([1]) + b"ab" + bytes([(7 - 2) << 5, 1]) + bytes([7 << 5, 10, 0])
    assert lzf.decompress(stream, 28) == b"ababababa" + b"a" * 19
    far = bytes([31]) + bytes(range(32)) + bytes([1 << 5, 31])  # 3 bytes from 32 back
    assert lzf.decompress(far, 35) == bytes(range(32)) + bytes([0, 1, 2])


@pytest.mark.parametrize(
    ("stream", "size"),
    [
        (bytes([5]) + b"abc", 6),  # literal runs past the input
        (bytes([0]) + b"a" + bytes([1 << 5, 5]), 4),  # reference before the output start
        (bytes([0]) + b"a" + bytes([7 << 5]), 20),  # reference cut off
        (bytes([1]) + b"ab", 3),  # wrong final size
        (bytes([0]) + b"a" + bytes([7 << 5, 200, 0]), 10),  # longer than expected
    ],
)
def test_lzf_corrupt_stream(stream: bytes, size: int) -> None:
    with pytest.raises(ValueError):
        lzf.decompress(stream, size)


def test_lzf_round_trip() -> None:
    rng = np.random.default_rng(1)
    random_bytes = rng.integers(0, 256, 50_000, dtype=np.uint8).tobytes()
    block = rng.integers(0, 256, 8192, dtype=np.uint8).tobytes()
    repetitive = b"0123456789" * 20_000
    floats = np.repeat(np.float32(rng.normal(size=2000)), 4).tobytes()
    for data in [b"", b"a", b"ab", b"abc", b"aaaa", random_bytes, block * 2, repetitive, floats]:
        assert lzf.decompress(lzf.compress(data), len(data)) == data
    assert len(lzf.compress(repetitive)) < len(repetitive) / 50  # long references are used
    assert len(lzf.compress(block * 2)) < 8192 * 1.1  # a reference 8192 bytes back is used
    assert len(lzf.compress(random_bytes)) <= len(random_bytes) * 33 / 32 + 1


# --- bad input ------------------------------------------------------------------------------


def test_truncated_binary_pcd(tmp_path: Path) -> None:
    path = tmp_path / "cut.pcd"
    write_point_cloud(path, _cloud(100), pcd_data="binary")
    path.write_bytes(path.read_bytes()[:-7])
    with _raises_naming(path, "truncated"):
        read_point_cloud(path)


def _compressed_file(tmp_path: Path) -> tuple[Path, bytes, int]:
    path = tmp_path / "comp.pcd"
    write_point_cloud(path, _cloud(100), pcd_data="binary_compressed")
    blob = path.read_bytes()
    return path, blob, blob.index(b"binary_compressed\n") + len(b"binary_compressed\n")


def test_compressed_size_larger_than_file(tmp_path: Path) -> None:
    path, blob, start = _compressed_file(tmp_path)
    compressed_size, raw_size = struct.unpack_from("<II", blob, start)
    path.write_bytes(blob[:start] + struct.pack("<II", compressed_size + 1000, raw_size))
    with _raises_naming(path, "compressed size"):
        read_point_cloud(path)


def test_compressed_wrong_sizes_or_stream(tmp_path: Path) -> None:
    path, blob, start = _compressed_file(tmp_path)
    compressed_size, raw_size = struct.unpack_from("<II", blob, start)
    head, stream = blob[:start], blob[start + 8 :]
    path.write_bytes(head + struct.pack("<II", compressed_size, raw_size - 2) + stream)
    with _raises_naming(path, "uncompressed size"):
        read_point_cloud(path)
    path.write_bytes(head + struct.pack("<II", compressed_size - 10, raw_size) + stream)
    with _raises_naming(path, "LZF"):
        read_point_cloud(path)
    path.write_bytes(head + blob[start : start + 8] + bytes([0xE0, 5, 9]) + stream[3:])
    with _raises_naming(path, "LZF"):
        read_point_cloud(path)


@pytest.mark.parametrize(
    "content",
    [
        b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe",
        b"hello world\nthis is not a point cloud\n",
        b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n",  # no DATA line
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nPOINTS 1\nDATA ascii\n1 2 3\n",
        b"FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n",  # no z
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n",
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\nDATA ascii\n1 2 3\n4 5\n",
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 abc\n",
    ],
)
def test_bad_pcd(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    with _raises_naming(path):
        read_point_cloud(path)


def test_bin_size_not_multiple_of_16(tmp_path: Path) -> None:
    path = tmp_path / "000001.bin"
    path.write_bytes(bytes(40))
    with _raises_naming(path, "40"):
        read_point_cloud(path)


def test_unknown_suffix_missing_file_and_directory(tmp_path: Path) -> None:
    path = tmp_path / "scan.xyz"
    path.write_text("1 2 3\n")
    with _raises_naming(path, r"\.pcd, \.ply, \.bin, \.npy"):
        read_point_cloud(path)
    with _raises_naming(path):
        write_point_cloud(path, _cloud(3))
    missing = tmp_path / "missing.pcd"
    with _raises_naming(missing, "no such file"):
        read_point_cloud(missing)
    folder = tmp_path / "folder.pcd"
    folder.mkdir()
    with _raises_naming(folder):
        read_point_cloud(folder)
    with pytest.raises(DatasetError, match="does not exist"):
        write_point_cloud(tmp_path / "nope" / "a.pcd", _cloud(3))
    with pytest.raises(ValueError, match="pcd_data"):
        write_point_cloud(tmp_path / "a.pcd", _cloud(3), pcd_data="binary_lzf")


def test_bad_npy(tmp_path: Path) -> None:
    path = tmp_path / "bad.npy"
    path.write_bytes(b"not numpy")
    with _raises_naming(path):
        read_point_cloud(path)
    np.save(path, np.zeros((4, 2)))
    with _raises_naming(path):
        read_point_cloud(path)


# --- non-finite points ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("suffix", "kind"),
    [(".pcd", k) for k in PCD_KINDS] + [(".ply", "binary"), (".bin", ""), (".npy", "")],
)
def test_non_finite_points_dropped(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, suffix: str, kind: str
) -> None:
    cloud = _cloud(20)
    if suffix == ".bin":
        cloud = PointCloud(cloud.points, {"intensity": cloud.fields["intensity"]})
    cloud.points[[2, 5, 11], [0, 1, 2]] = [np.nan, np.inf, -np.inf]
    path = tmp_path / f"scan{suffix}"
    write_point_cloud(path, cloud, pcd_data=kind or "binary")
    with caplog.at_level(logging.INFO, logger="icpnp.dataset.clouds.pointcloud"):
        read = read_point_cloud(path)
    assert len(read) == 17
    keep = np.ones(20, bool)
    keep[[2, 5, 11]] = False
    _assert_same(read, cloud.select(keep), xyz_float32=suffix != ".npy")
    assert f"{path}: dropped 3 of 20 points with non-finite coordinates" in caplog.messages


# --- hand-written PLY -----------------------------------------------------------------------


def test_ply_big_endian_with_face_after_vertex(tmp_path: Path) -> None:
    header = (
        "ply\nformat binary_big_endian 1.0\ncomment hand made\n"
        "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar intensity\nproperty double t\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    vertices = b"".join(struct.pack(">fffBd", i, 2 * i, -i, 10 + i, 0.5 * i) for i in range(3))
    faces = struct.pack(">Biii", 3, 0, 1, 2)
    path = tmp_path / "mesh.ply"
    path.write_bytes(header.encode() + vertices + faces)
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, [[0, 0, 0], [1, 2, -1], [2, 4, -2]])
    assert cloud.fields["intensity"].dtype == np.uint8
    np.testing.assert_array_equal(cloud.fields["intensity"], [10, 11, 12])
    assert cloud.fields["t"].dtype == np.float64 and cloud.fields["t"].dtype.isnative
    path.write_bytes(header.encode() + vertices[:-3])
    with _raises_naming(path, "truncated"):
        read_point_cloud(path)


def test_ply_ascii_faces_before_and_after(tmp_path: Path) -> None:
    path = tmp_path / "mesh.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
        "element vertex 2\nproperty int32 ring\nproperty float64 x\nproperty float64 y\n"
        "property float64 z\nelement edge 1\nproperty int vertex1\nproperty int vertex2\n"
        "end_header\n3 0 1 1\n4 1.5 2.5 3.5\n5 -1 -2 -3\n0 1\n"
    )
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, [[1.5, 2.5, 3.5], [-1, -2, -3]])
    np.testing.assert_array_equal(cloud.fields["ring"], np.array([4, 5], np.int32))


def test_ply_binary_list_before_vertex_unsupported(tmp_path: Path) -> None:
    path = tmp_path / "mesh.ply"
    path.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement face 1\n"
        b"property list uchar int vertex_indices\nelement vertex 1\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n" + bytes(25)
    )
    with _raises_naming(path, "unsupported"):
        read_point_cloud(path)


# --- the real sample ------------------------------------------------------------------------


def test_real_calibanything_scan(caplog: pytest.LogCaptureFixture) -> None:
    root = _data_root()
    if root is None or not (root / "1" / "calib.pcd").is_file():
        pytest.skip("shared/data/calibanything-ours is not present")
    path = root / "1" / "calib.pcd"
    with caplog.at_level(logging.INFO, logger="icpnp.dataset.clouds.pointcloud"):
        cloud = read_point_cloud(path)
    dropped = [int(m.split()[2]) for m in caplog.messages if "non-finite" in m]
    assert len(cloud) + sum(dropped) == 101_340
    assert list(cloud.fields) == ["intensity", "ring", "timestamp"]
    assert cloud.fields["intensity"].dtype == np.float32
    assert cloud.fields["ring"].dtype == np.uint16
    assert cloud.fields["timestamp"].dtype == np.float64
    assert cloud.fields["ring"].max() <= 127
    assert np.all(np.linalg.norm(cloud.points, axis=1) < 200.0)
    # Our LZF coder round-trips real point data (a slice keeps the suite fast).
    part = cloud.select(np.arange(20_000))
    columns = [part.points[:, i].astype(np.float32) for i in range(3)] + list(part.fields.values())
    raw = b"".join(column.tobytes() for column in columns)
    assert lzf.decompress(lzf.compress(raw), len(raw)) == raw
