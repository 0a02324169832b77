"""The regression corpus of issue #15: every hostile input the mutation campaign broke icpnp with,
run through ``icpnp calibrate`` in a forked child under limits (tests/hostile.py), each checked
against the bad-input contract: exit 2, one stderr line ``icpnp: error: <file>: <problem>``, no
traceback, peak RSS under 1 GB, nothing written or overwritten. A few cases check the layer
below directly (YAML bounds, bag structure)."""

from __future__ import annotations

import bz2
import pickle
import random
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

import hostile
from icpnp.dataset.files import read_yaml
from icpnp.dataset.readers.bagcheck import check_bag
from icpnp.errors import DatasetError


def _run(server, case: hostile.Case, tmp_path: Path, code: int = 2, match: str = "") -> object:
    r = hostile.run_case(server, case, tmp_path / "case")
    assert not r.problems, (r.problems, r.outcome.stderr)
    assert r.outcome.code == code, r.outcome.stderr
    assert re.search(match, r.outcome.stderr), r.outcome.stderr
    return r


def _pcd(header: str, body: bytes = b"") -> bytes:
    return ("VERSION 0.7\n" + header.strip() + "\n").encode() + body


def _png(width: int, height: int, rows: bytes | None = None) -> bytes:
    """A grey 8-bit PNG of ``width`` x ``height`` (IDAT from ``rows``, or a tiny stream)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = rows if rows is not None else zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _zero_rows(width: int, height: int) -> bytes:
    """zlib stream of ``height`` filter-0 rows of ``width`` zero pixels, made row by row."""
    z = zlib.compressobj(6)
    block = b"\0" * (width + 1) * 1000
    chunks = [z.compress(block) for _ in range(height // 1000)]
    chunks.append(z.compress(b"\0" * (width + 1) * (height % 1000)))
    return b"".join(chunks) + z.flush()


# --- 1. tracebacks ----------------------------------------------------------------------------


def test_ascii_pcd_count_of_a_billion(cli_server, hostile_seeds, tmp_path):
    header = "FIELDS x y z w\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1000000000\nWIDTH 1\n"
    header += "HEIGHT 1\nPOINTS 1\nDATA ascii"
    case = hostile.Case(hostile_seeds["folder-pcd-ascii"], "scan", _pcd(header, b"1 2 3 4\n"))
    _run(cli_server, case, tmp_path, match=r"000000\.pcd: PCD COUNT 1000000000 is outside")


@pytest.mark.parametrize(("points", "tokens"), [(357_913_941, 50_000), (2_000_000, 1000)])
def test_lzf_binary_compressed_bomb(cli_server, hostile_seeds, tmp_path, points, tokens):
    """A stream declaring POINTS 357913941 (1 GiB), and one claiming more than LZF's 88x."""
    need = points * 3
    stream = bytes([0, 0]) + bytes([0xE0, 255, 0]) * tokens
    header = f"FIELDS x\nSIZE 1\nTYPE U\nCOUNT 3\nWIDTH {points}\nHEIGHT 1\nPOINTS {points}\n"
    body = struct.pack("<II", len(stream), need) + stream
    case = hostile.Case(
        hostile_seeds["folder-pcd-compressed"],
        "scan",
        _pcd(header + "DATA binary_compressed", body),
    )
    r = _run(cli_server, case, tmp_path, match=r"000000\.pcd: PCD (WIDTH|binary_compressed)")
    assert r.outcome.wall_s < 20


def test_png_mask_header_of_100000_squared(cli_server, hostile_seeds, tmp_path):
    case = hostile.Case(hostile_seeds["folder-pcd-binary"], "mask", _png(100_000, 100_000))
    _run(cli_server, case, tmp_path, match=r"masks/000000\.png: mask is 100000x100000 but")


@pytest.mark.parametrize("target", ["camera", "init"])
@pytest.mark.parametrize("depth", [20_000, 100_000])
def test_yaml_nested_deep(cli_server, hostile_seeds, tmp_path, target, depth):
    text = f"a: {'[' * depth}{']' * depth}\n".encode()
    case = hostile.Case(hostile_seeds["folder-pcd-binary"], target, text)
    _run(cli_server, case, tmp_path, match=r"\.yaml: YAML nested deeper than 32 levels")


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (".inf", "invalid image_width: inf is not a whole number"),
        ("9" * 100_001, "an integer of 100001 digits"),
        ("true", "invalid image_width: True is not a whole number"),
        ("-640", "camera image size -640x"),
        ("1e12", "invalid image_width: '1e12' is not a whole number"),  # YAML 1.1: text
        ("1.0e+12", "camera image size 1000000000000x"),
    ],
)
def test_camera_image_width_values(cli_server, hostile_seeds, tmp_path, value, match):
    seed = hostile_seeds["folder-pcd-binary"]
    text = (seed.root / "data/camera.yaml").read_text()
    text = re.sub(r"^image_width: .*$", f"image_width: {value}", text, flags=re.M)
    _run(cli_server, hostile.Case(seed, "camera", text.encode()), tmp_path, match=match)


@pytest.mark.parametrize("ring", ["99999999", "-5"])
def test_ascii_pcd_ring_out_of_uint16(cli_server, hostile_seeds, tmp_path, ring):
    header = "FIELDS x y z ring\nSIZE 4 4 4 2\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\n"
    header += "POINTS 2\nDATA ascii"
    body = f"1 2 3 {ring}\n4 5 6 1\n".encode()
    case = hostile.Case(hostile_seeds["folder-pcd-ascii"], "scan", _pcd(header, body))
    _run(cli_server, case, tmp_path, match=rf"'{ring}' to uint16")


def test_ply_with_property_x_twice(cli_server, hostile_seeds, tmp_path):
    text = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float x\n"
    text += b"property float y\nproperty float z\nend_header\n1 1 2 3\n4 4 5 6\n"
    case = hostile.Case(hostile_seeds["folder-ply"], "scan", text)
    _run(cli_server, case, tmp_path, match=r"000000\.ply: PLY element 'vertex' has property 'x'")


@pytest.mark.parametrize("variant", ["existing-file", "camera-yaml", "init-file", "under-a-file"])
def test_out_at_a_file_is_refused_before_anything_is_read(
    cli_server, hostile_seeds, tmp_path, variant
):
    """The dataset's camera.yaml is broken too: the --out error must come first."""
    seed = hostile_seeds["folder-pcd-binary"]
    case = hostile.Case(seed, f"out:{variant}", None, hostile.OUT_VARIANTS[variant])
    case.files["data/images/000001.png"] = b"not read: --out is refused first"
    r = _run(cli_server, case, tmp_path, match=r"--out|cannot create the results folder")
    assert r.outcome.wall_s < 10


def test_out_that_would_replace_the_init_file(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["folder-pcd-binary"]
    args = ["data", "--init", "out/extrinsic.yaml", "--config", "fast.yaml"]
    init = (seed.root / "init.yaml").read_bytes()
    case = hostile.Case(seed, "out:init", None, "out", {"out/extrinsic.yaml": init}, args)
    case.names = "out/extrinsic.yaml"
    _run(cli_server, case, tmp_path, match=r"--out would replace the input")


# --- 2. memory ----------------------------------------------------------------------------------


def test_a_valid_30000_squared_png_mask_is_not_decoded(cli_server, hostile_seeds, tmp_path):
    png = _png(30_000, 30_000, _zero_rows(30_000, 30_000))
    case = hostile.Case(hostile_seeds["folder-pcd-binary"], "mask", png)
    r = _run(
        cli_server, case, tmp_path, match=r"mask is 30000x30000 but .*camera\.yaml says 640x480"
    )
    assert r.outcome.rss_mb < 400


@pytest.mark.parametrize("target", ["camera", "init"])
def test_billion_laughs(cli_server, hostile_seeds, tmp_path, target):
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    key = "T_cam_lidar" if target == "init" else "camera_matrix"
    text = ("\n".join(lines) + f"\n{key}: *a9\n").encode()
    case = hostile.Case(hostile_seeds["folder-pcd-binary"], target, text)
    r = _run(cli_server, case, tmp_path, match=r"YAML expands to more than 100,000 nodes")
    assert r.outcome.wall_s < 10 and r.outcome.rss_mb < 400


def test_mmdet3d_ten_million_values_a_point_and_an_empty_scan(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["mmdet3d"]
    info = pickle.loads((seed.root / "data/infos.pkl").read_bytes())
    info["data_list"][0]["lidar_points"]["num_pts_feats"] = 10**7
    case = hostile.Case(seed, "info", pickle.dumps(info), files={"data/000000.bin": b""})
    _run(cli_server, case, tmp_path, match=r"infos\.pkl: invalid num_pts_feats: 10000000")


# --- 3. exit codes and messages -----------------------------------------------------------------


def test_libpng_chatter_is_not_a_second_line(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["folder-pcd-binary"]
    png = bytearray((seed.root / "data/masks/000000.png").read_bytes())
    png[29] ^= 0xFF  # the IHDR CRC: libpng prints "libpng error: IHDR: CRC error"
    _run(cli_server, hostile.Case(seed, "mask", bytes(png)), tmp_path, match="cannot read the mask")


def test_points_0_with_trailing_bytes_and_a_warning_before_the_error(
    cli_server, hostile_seeds, tmp_path
):
    """'ignoring bytes after the data' and 'a scan without mask, skipped' are logged before the
    error: the error stays the only line."""
    header = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 0\nHEIGHT 1\nPOINTS 0\nDATA binary"
    seed = hostile_seeds["folder-pcd-binary"]
    extra = {"data/lidar/000009.pcd": (seed.root / "data/lidar/000001.pcd").read_bytes()}
    case = hostile.Case(seed, "scan", _pcd(header, bytes(40)), files=extra)
    _run(cli_server, case, tmp_path, match=r"000000\.pcd: the scan has no valid point")


def test_no_runtime_warning_from_huge_ring_values(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["mmdet3d"]
    info = pickle.loads((seed.root / "data/infos.pkl").read_bytes())
    for sample in info["data_list"]:
        sample["lidar_points"]["num_pts_feats"] = 5
    files = {}
    for stem in ("000000", "000001", "000002"):
        table = np.frombuffer((seed.root / f"data/{stem}.bin").read_bytes(), "<f4").reshape(-1, 4)
        ring = np.full((len(table), 1), 1e10, "<f4")  # integral, but no uint16
        files[f"data/{stem}.bin"] = np.hstack([table, ring]).astype("<f4").tobytes()
    case = hostile.Case(seed, "info", pickle.dumps(info), files=files)
    r = hostile.run_case(cli_server, case, tmp_path / "case")
    assert not r.problems and "Warning" not in r.outcome.stderr, r.outcome.stderr


def test_a_fail_never_replaces_a_pass_or_warn_result(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["folder-pcd-binary"]
    work = tmp_path / "case"
    r = hostile.run_case(cli_server, hostile.Case(seed, "scan", None), work)
    assert r.outcome.code == 0, r.outcome.stderr  # the seed calibrates: a good result in out/
    good = (work / "out/extrinsic.yaml").read_bytes()
    args = ["calibrate", "data", "--mounting", "back", "--config", "fast.yaml", "--out", "out"]
    args += ["--quiet", "--json", "--no-report"]
    failed = cli_server.run(args, work)
    assert failed.code == 1, failed.stderr
    assert (work / "out/extrinsic.yaml").read_bytes() == good
    assert "verdict: FAIL" in (work / "out/failed/extrinsic.yaml").read_text()
    assert '"out": "out/failed"' in failed.stdout
    forced = cli_server.run([*args, "--force"], work)
    assert forced.code == 1
    assert "verdict: FAIL" in (work / "out/extrinsic.yaml").read_text()


def test_random_bytes_as_kitti_scans(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["folder-bin"]
    rng = np.random.default_rng(0)
    files = {
        f"data/lidar/{s}.bin": rng.random(2000 * 4, dtype=np.float32).tobytes()
        for s in ("000000", "000001", "000002")
    }
    r = hostile.run_case(cli_server, hostile.Case(seed, "scan", None, files=files), tmp_path / "c")
    assert not r.problems, (r.problems, r.outcome.stderr)


@pytest.mark.parametrize(
    ("yaml_text", "match"),
    [
        ("image_width: 640\nimage_height: 480\ncamera_matrix: [1, 0, 0, 0, 1, 0, 0, 0, 0]\n", "K"),
        ("image_width: 641\nimage_height: 480\ncamera_matrix: [615, 0, 320, 0, 615, 240, 0, 0, 1]"
         "\n", "641x480"),
    ],
)  # fmt: skip
def test_camera_option_errors_name_that_file(cli_server, hostile_seeds, tmp_path, yaml_text, match):
    seed = hostile_seeds["folder-pcd-binary"]
    args = [*seed.args, "--camera", "big.yaml"]
    case = hostile.Case(seed, "camera", None, files={"big.yaml": yaml_text.encode()}, args=args)
    case.names = "big.yaml"
    r = _run(cli_server, case, tmp_path, match=match)
    assert "big.yaml" in r.outcome.stderr and "data/camera.yaml" not in r.outcome.stderr


@pytest.mark.parametrize("path", ["/etc/passwd", "../../../../../etc/passwd", "a" * 5000])
def test_mmdet3d_paths_stay_in_the_dataset_folder(cli_server, hostile_seeds, tmp_path, path):
    seed = hostile_seeds["mmdet3d"]
    info = pickle.loads((seed.root / "data/infos.pkl").read_bytes())
    info["data_list"][0]["images"]["CAM2"]["img_path"] = path
    case = hostile.Case(seed, "info", pickle.dumps(info))
    _run(cli_server, case, tmp_path, match=r"infos\.pkl: CAM2 img_path .* is not beside")


@pytest.mark.parametrize(
    ("model", "data", "match"),
    [
        ("plumb_bob", "[0.1, 0.01, 0.001]", "plumb_bob takes 4 or 5 distortion .* got 3"),
        ("equidistant", "[0.1, 0.01, 0.001, 0.0001, 0.0]", "equidistant takes 4 .* got 5"),
    ],
)  # fmt: skip
def test_distortion_coefficient_counts(cli_server, hostile_seeds, tmp_path, model, data, match):
    seed = hostile_seeds["folder-pcd-binary"]
    text = (seed.root / "data/camera.yaml").read_text()
    text = text.replace("plumb_bob", model)
    pattern = r"(distortion_coefficients:.*?data: )\[[^\]]*\]"
    text = re.sub(pattern, rf"\g<1>{data}", text, count=1, flags=re.S)
    _run(cli_server, hostile.Case(seed, "camera", text.encode()), tmp_path, match=match)


# --- found by the fuzz suite ---------------------------------------------------------------------


def test_mcap_record_longer_than_the_file(cli_server, hostile_seeds, tmp_path):
    seed = hostile_seeds["bag-mcap"]
    blob = bytearray((seed.root / seed.targets["bag"][0]).read_bytes())
    blob[9:17] = struct.pack("<Q", 2**62)  # the first record's length
    case = hostile.Case(seed, "bag", bytes(blob))
    match = r"\.mcap: not a readable ROS bag \(record at byte 8 declares"
    _run(cli_server, case, tmp_path, match=match)


def test_ros1_chunk_that_expands_past_its_declared_size(tmp_path):
    def field(name: str, value: bytes) -> bytes:
        body = name.encode() + b"=" + value
        return struct.pack("<I", len(body)) + body

    data = bz2.compress(b"\0" * 10_000_000)
    header = (
        field("op", b"\x05") + field("compression", b"bz2") + field("size", struct.pack("<I", 100))
    )
    record = struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data
    bag = tmp_path / "bomb.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n" + record)
    match = r"bomb\.bag: not a readable ROS bag \(chunk at byte \d+ holds 101\+ bytes"
    with pytest.raises(DatasetError, match=match):
        check_bag(bag)


def test_pgm_with_a_huge_header_is_refused_not_decoded(cli_server, hostile_seeds, tmp_path):
    case = hostile.Case(
        hostile_seeds["folder-pcd-binary"], "mask", b"P5\n30000 30000\n255\n" + bytes(9)
    )
    _run(cli_server, case, tmp_path, match=r"not a PNG, JPEG, BMP or TIFF")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("a: &x [1, 2]\nb: *x\n", None),
        ("d: 2001-02-30\n", "day is out of range"),
        ("a: [1, 2\n", "expected ',' or ']'"),
    ],
)
def test_yaml_bounds_keep_ordinary_files_readable(tmp_path, text, match):
    path = tmp_path / "f.yaml"
    path.write_text(text)
    if match is None:
        assert read_yaml(path) == {"a": [1, 2], "b": [1, 2]}  # a small alias is fine
    else:
        with pytest.raises(DatasetError, match=match):
            read_yaml(path)


FUZZ_FINDINGS = [54, 112, 275, 290, 639, 1475, 2218, 2675, 3128, 3190, 3336, 3647, 4279, 4361]
"""Cases of ``benchmarks/fuzz.py --seed 0`` that broke the contract once: MCAP summaries and
ROS2 metadata of the wrong types (rosbags tracebacks), a pickle BYTES8 longer than the file
(MemoryError and an unraisable SystemError line), a KITTI image whose size puts the label boxes
outside it (the error named the label file only)."""


@pytest.mark.parametrize("k", FUZZ_FINDINGS)
def test_fuzz_findings_stay_fixed(cli_server, hostile_seeds, tmp_path, k):
    case = hostile.draw_case(hostile_seeds, hostile.Picker.from_random(random.Random(f"0:{k}")))
    r = hostile.run_case(cli_server, case, tmp_path / "case")
    assert not r.problems, (case.seed.name, case.label, r.problems, r.outcome.stderr[-600:])
