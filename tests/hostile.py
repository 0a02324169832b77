"""Hostile-input harness: seed datasets of every input kind, structured mutations of their files,
and ``icpnp calibrate`` run under resource limits and checked against the bad-input contract.

The contract (README, "Reliability"): for any input, ``icpnp calibrate`` exits 0 (PASS/WARN),
1 (FAIL, never written over a PASS/WARN result) or 2 (bad input: exactly one stderr line
``icpnp: error: <file>: <problem>`` naming the broken file, nothing written or overwritten); never
a traceback, never a hang; bounded memory. Inputs are never modified.

Pieces:

- :class:`CliServer`: a fresh interpreter (``python tests/hostile.py --serve``) that imports
  icpnp once and forks one child per case, so a case costs its own run, not 1-2 s of imports.
  Each child runs ``icpnp.cli.main()`` exactly as the console script does, with its stdout and
  stderr (file descriptors, so C libraries' chatter is caught too) in files, an address-space
  limit as a safety net, and a wall-time limit; its peak RSS comes from ``wait4``.
- :func:`make_seeds`: small valid datasets (simulated, 3 frames) in every layout icpnp reads.
- :func:`mutate`: one structured mutation of one file of a seed, drawn through a
  :class:`Picker` (hypothesis in the tests, a seeded ``random.Random`` in the benchmark).
- :func:`run_case` / :func:`violations`: run one case and list how it broke the contract.

Used by tests/test_hostile.py (the regression corpus), tests/test_fuzz.py (hypothesis) and
benchmarks/fuzz.py (the long run).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
import random
import re
import shutil
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
for _p in (HERE, HERE / "dataset", HERE.parent / "src"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

RSS_LIMIT_MB = 1024
"""The contract's memory bound for inputs up to 50 MB."""
WALL_LIMIT_S = 60.0
"""The contract's time bound for one run (seeds calibrate in about 1 s)."""
AS_LIMIT_BYTES = 6 << 30
"""Address-space limit of a child: a safety net for the machine, far above RSS_LIMIT_MB."""
CASE_ARGS = ("--quiet", "--json", "--no-report", "--start", "given")
"""Every case prints its verdict as JSON; the report is not an input reader."""
FAST_CONFIG = "quality:\n  bootstrap_samples: 0\nsolver:\n  max_iterations: 15\n"
"""A seed's --config: the calibration of a valid case takes about a second."""


# --- the fork server ---------------------------------------------------------------------------


@dataclasses.dataclass
class Outcome:
    """What one CLI run did."""

    code: int
    stdout: str
    stderr: str
    rss_mb: float
    wall_s: float
    timed_out: bool


def _child(args: list[str], cwd: str, out_path: str, err_path: str) -> None:
    """In the forked child: run the CLI as the console script would, then _exit."""
    import resource

    code = 1
    try:
        resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT_BYTES, AS_LIMIT_BYTES))
        os.chdir(cwd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, path in ((1, out_path), (2, err_path)):
            os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
        sys.stdout = open(1, "w", encoding="utf-8", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", encoding="utf-8", closefd=False)  # noqa: SIM115
        sys.argv = ["icpnp", *args]
        from icpnp.cli import main

        try:
            main()
            code = 0
        except SystemExit as err:
            code = err.code if isinstance(err.code, int) else (0 if err.code is None else 1)
    except BaseException:  # what the interpreter does with an uncaught exception
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _run_forked(request: dict[str, Any]) -> dict[str, Any]:
    out_path, err_path = request["stdout"], request["stderr"]
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        _child(request["args"], request["cwd"], out_path, err_path)
    timed_out = False
    while True:
        done, status, usage = os.wait4(pid, os.WNOHANG)
        if done:
            break
        if time.perf_counter() - t0 > request["timeout_s"]:
            os.kill(pid, 9)
            done, status, usage = os.wait4(pid, 0)
            timed_out = True
            break
        time.sleep(0.005)
    wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    return {
        "code": code,
        "rss_mb": usage.ru_maxrss / 1024.0,
        "wall_s": wall,
        "timed_out": timed_out,
    }


def serve() -> None:
    """The server loop: one JSON request a line on stdin, one JSON answer a line on stdout."""
    import cv2  # noqa: F401  (warm every import a case may need)
    import rosbags.highlevel  # noqa: F401

    import icpnp.calibrate
    import icpnp.cli
    import icpnp.dataset
    import icpnp.pipeline  # noqa: F401

    answer = sys.stdout
    sys.stdout = sys.stderr
    answer.write("ready\n")
    answer.flush()
    for line in sys.stdin:
        answer.write(json.dumps(_run_forked(json.loads(line))) + "\n")
        answer.flush()


class CliServer:
    """A fork server running ``icpnp`` cases (see the module docstring); a context manager."""

    def __init__(self, scratch: Path) -> None:
        self.scratch = Path(scratch)
        self.scratch.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent / "src"), env.get("PYTHONPATH", "")])
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--serve"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert self.proc.stdout is not None and self.proc.stdout.readline() == "ready\n"

    def run(self, args: Sequence[str], cwd: Path, timeout_s: float = WALL_LIMIT_S) -> Outcome:
        """Run ``icpnp ARGS`` in a forked child; its output, exit code, peak RSS and time."""
        out, err = self.scratch / "stdout.txt", self.scratch / "stderr.txt"
        request = {
            "args": [str(a) for a in args],
            "cwd": str(cwd),
            "timeout_s": timeout_s,
            "stdout": str(out),
            "stderr": str(err),
        }
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        got = json.loads(self.proc.stdout.readline())
        return Outcome(
            got["code"],
            out.read_text(errors="replace"),
            err.read_text(errors="replace"),
            got["rss_mb"],
            got["wall_s"],
            got["timed_out"],
        )

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)

    def __enter__(self) -> CliServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- seeds: one small valid dataset per input kind ---------------------------------------------


@dataclasses.dataclass
class Seed:
    """A valid dataset and how to calibrate it.

    ``args`` are relative to ``root`` (cases run with their copy as the working folder);
    ``targets`` maps a label to a file (or folder) a mutation may break, with its format.
    """

    name: str
    root: Path
    args: list[str]
    targets: dict[str, tuple[str, str]]  # label -> (relative path, format)


def _simulation() -> Any:
    from icpnp.simulate import named_scenario, simulate

    return simulate(named_scenario("spread", n_frames=3, images=True), seed=3)


def _write_common(root: Path, sim: Any) -> None:
    from icpnp.dataset.extrinsic import write_extrinsic

    write_extrinsic(root / "init.yaml", sim.T_cam_lidar_init, {"note": "initial guess"})
    (root / "fast.yaml").write_text(FAST_CONFIG)


def _folder_seed(base: Path, sim: Any, name: str, suffix: str, pcd_data: str = "binary") -> Seed:
    from icpnp.dataset.clouds.pointcloud import PointCloud, write_point_cloud
    from icpnp.dataset.readers.folder import write_folder

    root = base / name
    write_folder(sim.dataset, root / "data")
    _write_common(root, sim)
    lidar = root / "data" / "lidar"
    for f in sim.dataset.frames:
        (lidar / f"{f.stem}.pcd").unlink()
        cloud = (
            f.cloud
            if suffix != ".bin"
            else PointCloud(f.cloud.points, {"intensity": f.cloud.fields["intensity"]})
        )
        write_point_cloud(lidar / f"{f.stem}{suffix}", cloud, pcd_data=pcd_data)
    stem = sim.dataset.frames[0].stem
    cloud_format = f"pcd-{pcd_data}" if suffix == ".pcd" else suffix[1:]
    return Seed(
        name,
        root,
        ["data", "--init", "init.yaml", "--config", "fast.yaml"],
        {
            "scan": (f"data/lidar/{stem}{suffix}", cloud_format),
            "camera": ("data/camera.yaml", "yaml"),
            "init": ("init.yaml", "yaml"),
            "mask": (f"data/masks/{stem}.png", "png"),
            "image": (f"data/images/{stem}.png", "png"),
        },
    )


def _mmdet3d_seed(base: Path, sim: Any) -> Seed:
    import cv2
    import numpy as np

    root = base / "mmdet3d"
    data = root / "data"
    data.mkdir(parents=True)
    _write_common(root, sim)
    samples = []
    cam = sim.dataset.camera
    for f in sim.dataset.frames:
        table = np.column_stack([f.cloud.points, f.cloud.fields["intensity"]]).astype("<f4")
        (data / f"{f.stem}.bin").write_bytes(table.tobytes())
        cv2.imwrite(str(data / f"{f.stem}.png"), f.image)
        mask_dir = root / "masks"
        mask_dir.mkdir(exist_ok=True)
        cv2.imwrite(
            str(mask_dir / f"{f.stem}.png"), next(iter(f.masks.values())).astype("u1") * 255
        )
        samples.append({
            "images": {"CAM2": {
                "img_path": f"{f.stem}.png",
                "cam2img": cam.K.tolist(),
                "lidar2cam": sim.T_cam_lidar_true.tolist(),
            }},
            "lidar_points": {"lidar_path": f"{f.stem}.bin", "num_pts_feats": 4},
            "timestamp": 1532402927.5 + 0.1 * len(samples),
        })  # fmt: skip
    (data / "infos.pkl").write_bytes(pickle.dumps({"data_list": samples, "metainfo": {}}))
    stem = sim.dataset.frames[0].stem
    return Seed(
        "mmdet3d",
        root,
        ["data", "--masks", "masks", "--init", "init.yaml", "--config", "fast.yaml"],
        {
            "info": ("data/infos.pkl", "pkl"),
            "scan": (f"data/{stem}.bin", "bin"),
            "image": (f"data/{stem}.png", "png"),
            "mask": (f"masks/{stem}.png", "png"),
        },
    )


def _bag_seed(base: Path, sim: Any, kind: str) -> Seed:
    from rosbag_writer import MASK_TOPIC, BagSpec, image_topic, write_bag

    root = base / f"bag-{kind}"
    _write_common(root, sim)
    spec = BagSpec(kind=kind, image="png")
    bag = write_bag(root / "bag", sim.dataset, spec)
    topics = ["--image-topic", image_topic(spec), "--mask-topic", MASK_TOPIC]
    rel = bag.relative_to(root)
    targets = {"bag": (str(rel), "bytes")}
    if bag.is_dir():
        files = sorted(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
        targets = {"bag": (str(files[0].relative_to(root)), "bytes")}
        targets["metadata"] = (str((bag / "metadata.yaml").relative_to(root)), "yaml")
    args = [str(rel), *topics, "--init", "init.yaml", "--config", "fast.yaml"]
    return Seed(f"bag-{kind}", root, args, targets)


def _kitti_seeds(base: Path, sim: Any) -> list[Seed]:
    from kitti_writer import write_kitti_object, write_kitti_raw

    raw_root = base / "kitti-raw"
    drive = write_kitti_raw(sim.dataset, sim.T_cam_lidar_true, raw_root / "2011_09_26")
    _write_common(raw_root, sim)
    masks = raw_root / "masks"
    masks.mkdir()
    import cv2

    for k, f in enumerate(sim.dataset.frames):
        mask = next(iter(f.masks.values())).astype("u1") * 255
        cv2.imwrite(str(masks / f"{k:010d}.png"), mask)
    d = str(drive.relative_to(raw_root))
    raw = Seed(
        "kitti-raw",
        raw_root,
        [d, "--masks", "masks", "--init", "init.yaml", "--config", "fast.yaml"],
        {
            "scan": (f"{d}/velodyne_points/data/{0:010d}.bin", "bin"),
            "calib": ("2011_09_26/calib_cam_to_cam.txt", "text"),
            "velo": ("2011_09_26/calib_velo_to_cam.txt", "text"),
            "stamps": (f"{d}/image_02/timestamps.txt", "text"),
            "image": (f"{d}/image_02/data/{0:010d}.png", "png"),
            "mask": (f"masks/{0:010d}.png", "png"),
        },
    )
    obj_root = base / "kitti-object"
    write_kitti_object(sim.dataset, sim.T_cam_lidar_true, obj_root / "training")
    _write_common(obj_root, sim)
    obj = Seed(
        "kitti-object",
        obj_root,
        ["training", "--init", "init.yaml", "--config", "fast.yaml"],
        {
            "scan": ("training/velodyne/000000.bin", "bin"),
            "calib": ("training/calib/000000.txt", "text"),
            "label": ("training/label_2/000000.txt", "text"),
            "image": ("training/image_2/000000.png", "png"),
        },
    )
    return [raw, obj]


def make_seeds(base: Path) -> dict[str, Seed]:
    """Write every seed dataset under ``base`` (about 10 MB in all) and return them by name."""
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    sim = _simulation()
    seeds = [
        _folder_seed(base, sim, "folder-pcd-binary", ".pcd", "binary"),
        _folder_seed(base, sim, "folder-pcd-ascii", ".pcd", "ascii"),
        _folder_seed(base, sim, "folder-pcd-compressed", ".pcd", "binary_compressed"),
        _folder_seed(base, sim, "folder-ply", ".ply"),
        _folder_seed(base, sim, "folder-bin", ".bin"),
        _folder_seed(base, sim, "folder-npy", ".npy"),
        _mmdet3d_seed(base, sim),
        _bag_seed(base, sim, "ros1"),
        _bag_seed(base, sim, "sqlite3"),
        _bag_seed(base, sim, "mcap"),
        *_kitti_seeds(base, sim),
    ]
    return {s.name: s for s in seeds}


def write_good_result(out: Path, verdict: str = "WARN") -> None:
    """A previous run's results folder holding a good (``verdict``) extrinsic."""
    import numpy as np

    from icpnp.dataset.extrinsic import write_extrinsic

    out.mkdir(parents=True, exist_ok=True)
    write_extrinsic(out / "extrinsic.yaml", np.eye(4), {"icpnp": {"verdict": verdict}})
    (out / "report.json").write_text(json.dumps({"verdict": verdict}) + "\n")
    (out / "config.yaml").write_text("previous: run\n")


# --- mutations ---------------------------------------------------------------------------------


class Picker:
    """Where a mutation's choices come from: a seeded random generator, or hypothesis."""

    def __init__(self, draw_int: Callable[[int, int], int]) -> None:
        self._int = draw_int

    @classmethod
    def from_random(cls, rng: random.Random) -> Picker:
        return cls(rng.randint)

    @classmethod
    def from_hypothesis(cls, data: Any) -> Picker:
        from hypothesis import strategies as st

        return cls(lambda lo, hi: data.draw(st.integers(lo, hi)))

    def int(self, lo: int, hi: int) -> int:
        """An integer in [lo, hi]."""
        return self._int(lo, hi)

    def choice(self, items: Sequence[Any]) -> Any:
        return items[self._int(0, len(items) - 1)]

    def blob(self, n_max: int) -> bytes:
        n = self._int(0, n_max)
        seed = self._int(0, 2**32 - 1)
        return random.Random(seed).randbytes(n)


HOSTILE_NUMBERS = [
    "0", "-1", "1", "2", "3", "65535", "65536", "-5", "99999999", "2147483648", "4294967296",
    "18446744073709551616", "1000000000", "357913941", "1e9", "1e309", "-1e309", "nan", "inf",
    ".inf", "-.inf", "true", "false", "null", "~", "abc", "0x10", "1_000", "1.5", "-0", "+7",
    "9" * 5000, "9" * 100_001, "\x00", "1e-320", "0o17", "1:30",
]  # fmt: skip
"""Tokens that replace a number: limits, overflows, non-numbers, YAML's odd spellings."""


def _yaml_values(p: Picker) -> Any:
    return p.choice([
        True, False, None, float("inf"), float("nan"), -1, 0, 10**100, 2**64, "wide", [], {},
        [1.0] * p.int(0, 20), [[1.0, 2.0]], {"data": [True] * 9}, "1e400", 10**4000,
    ])  # fmt: skip


def _laughs(depth: int) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, depth):
        lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def _mutate_yaml(data: bytes, p: Picker) -> bytes:
    import yaml

    op = p.int(0, 4)
    text = data.decode("utf-8", "replace")
    if op == 0:  # a billion laughs, its root under an existing key
        key = p.choice(re.findall(r"^(\w+):", text, re.M) or ["x"])
        return (_laughs(p.int(3, 10)) + f"{key}: *a{p.int(2, 3)}\n" + text).encode()
    if op == 1:  # deep nesting under a key
        return (text + f"deep: {'[' * p.int(30, 100_000)}{']' * p.int(0, 100_000)}\n").encode()
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        doc = None
    if not isinstance(doc, dict) or op == 4:
        return _mutate_text(data, p)
    path: list[Any] = []
    node: Any = doc
    while isinstance(node, dict | list) and node and p.int(0, 2):
        key = p.choice(list(node)) if isinstance(node, dict) else p.int(0, len(node) - 1)
        path.append(key)
        node = node[key]
    parent: Any = doc
    for key in path[:-1]:
        parent = parent[key]
    if not path:
        parent[p.choice(list(doc))] = _yaml_values(p)
    elif op == 2:
        parent[path[-1]] = _yaml_values(p)
    elif isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent.pop(path[-1])
    return yaml.safe_dump(doc, default_flow_style=None, width=10_000_000).encode()


def _tokens(text: str, limit: int) -> list[tuple[int, int]]:
    return [m.span() for m in re.finditer(r"[^\s:\[\],]+", text[:limit])]


def _mutate_text(data: bytes, p: Picker, header_only: int = 4000) -> bytes:
    """Replace a token (in the first ``header_only`` bytes) by a hostile one, or break lines."""
    text = data[: max(header_only, 0)].decode("latin-1")
    rest = data[len(text.encode("latin-1")) :]
    op = p.int(0, 3)
    spans = _tokens(text, len(text))
    if op <= 1 and spans:
        a, b = p.choice(spans)
        token = p.choice(HOSTILE_NUMBERS) if op == 0 else text[a:b] * p.int(2, 5)
        text = text[:a] + token + text[b:]
    elif op == 2:
        lines = text.split("\n")
        k = p.int(0, max(len(lines) - 1, 0))
        lines.insert(k, lines[k]) if p.int(0, 1) else lines.pop(k)
        text = "\n".join(lines)
    else:
        lines = text.split("\n")
        k = p.int(0, max(len(lines) - 1, 0))
        lines[k] = " ".join(lines[k].split()[: p.int(0, 4)])
        text = "\n".join(lines)
    return text.encode("latin-1", "replace") + rest


def _mutate_bytes(data: bytes, p: Picker) -> bytes:
    """Generic byte mutations: bit flips, truncation, insertion, deletion, overwrite."""
    n = len(data)
    op = p.int(0, 6)
    pos = p.int(0, n)
    if op == 0:
        out = bytearray(data)
        for _ in range(p.int(1, 64)):
            if n:
                i = p.int(0, n - 1)
                out[i] ^= 1 << p.int(0, 7)
        return bytes(out)
    if op == 1:
        return data[:pos]
    if op == 2:
        return data[:pos] + p.blob(512) + data[pos:]
    if op == 3:
        return data[:pos] + data[pos + p.int(1, 4096) :]
    if op == 4:
        junk = p.blob(256)
        return data[:pos] + junk + data[pos + len(junk) :]
    if op == 5:
        return p.blob(4096)
    return data[:pos] + data[pos : pos + p.int(1, 4096)] * p.int(2, 50) + data[pos:]


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _mutate_png(data: bytes, p: Picker) -> bytes:
    """Header sizes (with a valid CRC), bit depths, other formats, or byte damage."""
    import cv2
    import numpy as np

    op = p.int(0, 4)
    if op == 0 and data[12:16] == b"IHDR":
        w, h = (
            int(
                p.choice(
                    ["0", "1", "63", "64", "65", "30000", "100000", "2147483647", "4294967295"]
                )
            )
            for _ in "wh"
        )
        depth, color = p.choice([1, 2, 4, 8, 16, 3, 0]), p.choice([0, 2, 3, 4, 6, 7])
        ihdr = struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, p.int(0, 1))
        return data[:8] + _png_chunk(b"IHDR", ihdr) + data[33:]
    if op == 1:  # another size or format, made by OpenCV
        shape = p.choice([(48, 64), (480, 640), (479, 640), (1, 1), (480, 640, 3), (480, 640, 4)])
        img = np.full(shape, p.choice([0, 1, 255]), np.uint8)
        ext = p.choice([".png", ".bmp", ".tiff", ".jpg", "pgm-bomb", "gif"])
        if ext == "pgm-bomb":  # a format without a header we read: must be refused, not decoded
            return b"P5\n30000 30000\n255\n" + bytes(64)
        if ext == "gif":
            return b"GIF89a" + struct.pack("<HH", 30000, 30000) + bytes(64)
        ok, buf = cv2.imencode(ext, img)
        return bytes(buf.tobytes()) if ok else b""
    if op == 2:  # a bad CRC in a chunk, or an IDAT cut
        out = bytearray(data)
        if len(out) > 40:
            out[p.int(33, len(out) - 1)] ^= 0xFF
        return bytes(out)
    return _mutate_bytes(data, p)


def _pkl_values() -> dict[str, list[Any]]:
    import numpy as np

    return {
        "num_pts_feats": [10**7, 0, -1, 2, 3, 5, 65, 1.5, True, "4", float("inf"), 2**70],
        "img_path": ["/etc/passwd", "../../../../etc/passwd", "", "\x00", "a" * 5000, 7],
        "lidar_path": ["/etc/passwd", "../infos.pkl", "infos.pkl", None],
        "cam2img": [[[1.0]], np.full((3, 3), np.nan), np.zeros((3, 3)), "K", np.eye(5)],
        "lidar2cam": [np.eye(3), np.full((4, 4), np.inf), np.zeros((4, 4)), None],
        "timestamp": [float("nan"), 1e300, -1e30, "now", [1], 10**30],
        "data_list": [[], {}, None, [None], [1, 2]],
        "images": [{}, None, {"CAM2": None}, {"CAM2": {}}],
    }


def _mutate_pkl(data: bytes, p: Picker) -> bytes:
    """An info file with one hostile value (or byte damage to the pickle)."""
    if p.int(0, 3) == 0:
        return _mutate_bytes(data, p)
    info = pickle.loads(data)
    sample = info["data_list"][p.int(0, len(info["data_list"]) - 1)]
    key, values = p.choice(sorted(_pkl_values().items()))
    holder = {
        "num_pts_feats": sample["lidar_points"],
        "lidar_path": sample["lidar_points"],
        "img_path": sample["images"]["CAM2"],
        "cam2img": sample["images"]["CAM2"],
        "lidar2cam": sample["images"]["CAM2"],
        "data_list": info,
    }.get(key, sample)
    holder[key] = p.choice(values)
    return pickle.dumps(info, protocol=p.choice([2, 4, 5]))


def _mutate_cloud(data: bytes, fmt: str, p: Picker) -> bytes:
    """Cloud files: their text header (PCD, PLY) or records, then generic byte damage."""
    op = p.int(0, 3)
    if fmt.startswith("pcd") or fmt == "ply":
        end = data.find(b"DATA") if fmt.startswith("pcd") else data.find(b"end_header")
        header_end = data.find(b"\n", max(end, 0)) + 1
        if op <= 1:
            return _mutate_text(data, p, header_only=header_end)
        if op == 2 and fmt in ("pcd-ascii", "ply"):
            return _mutate_text(
                data[:header_end] + data[header_end : header_end + 20000], p, 20000 + header_end
            )
    if fmt == "npy" and op <= 1:
        end = data.find(b"\n") + 1
        return _mutate_text(data, p, header_only=end)
    return _mutate_bytes(data, p)


def mutate(data: bytes, fmt: str, p: Picker) -> bytes:
    """One mutation of a file's bytes, chosen by its format (see the module docstring)."""
    if p.int(0, 9) == 0:
        return _mutate_bytes(data, p)
    if fmt == "yaml":
        return _mutate_yaml(data, p)
    if fmt == "png":
        return _mutate_png(data, p)
    if fmt == "pkl":
        return _mutate_pkl(data, p)
    if fmt == "text":
        return _mutate_text(data, p)
    if fmt.startswith("pcd") or fmt in ("ply", "npy", "bin"):
        return _mutate_cloud(data, fmt, p)
    return _mutate_bytes(data, p)


# --- cases -------------------------------------------------------------------------------------


@dataclasses.dataclass
class Case:
    """One run: a copy of a seed with one file replaced (or an --out variant)."""

    seed: Seed
    label: str  # the target label, or "out:<variant>"
    content: bytes | None  # the mutated file's bytes (None: the seed unchanged)
    out: str = "out"  # --out, relative to the case folder
    files: dict[str, bytes] = dataclasses.field(default_factory=dict)  # more files to write
    args: list[str] | None = None  # instead of the seed's (before --out and CASE_ARGS)
    names: str | None = None  # what the error line must name (default: the target)

    @property
    def target(self) -> str:
        if self.names is not None:
            return self.names
        return self.seed.targets[self.label][0] if self.label in self.seed.targets else ""


OUT_VARIANTS = {
    "existing-file": "afile.txt",
    "camera-yaml": "data/camera.yaml",
    "init-file": "init.yaml",
    "under-a-file": "afile.txt/sub",
    "input-folder": "data",
    "fresh": "new/deeper/out",
}
"""--out variants: what a user may point it at by mistake."""


def draw_case(seeds: dict[str, Seed], p: Picker, seed_name: str | None = None) -> Case:
    """A random case: a seed, one of its files, one mutation; sometimes an --out variant."""
    seed = seeds[seed_name] if seed_name else seeds[p.choice(sorted(seeds))]
    if p.int(0, 19) == 0:
        variant = p.choice(sorted(OUT_VARIANTS))
        if variant in ("camera-yaml", "input-folder") and "camera" not in seed.targets:
            variant = "existing-file"
        return Case(seed, f"out:{variant}", None, OUT_VARIANTS[variant])
    label = p.choice(sorted(seed.targets))
    rel, fmt = seed.targets[label]
    data = (seed.root / rel).read_bytes()
    return Case(seed, label, mutate(data, fmt, p))


def _digest(folder: Path) -> dict[str, str]:
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            out[str(path.relative_to(folder))] = hashlib.sha1(path.read_bytes()).hexdigest()
    return out


@dataclasses.dataclass
class Result:
    """A case's outcome and its contract violations (empty: the contract held)."""

    case: Case
    outcome: Outcome
    problems: list[str]
    input_bytes: int


def run_case(server: CliServer, case: Case, work: Path) -> Result:
    """Materialise ``case`` in ``work`` (emptied first), run it, check the contract."""
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(case.seed.root, work, symlinks=True)
    if case.content is not None:
        (work / case.seed.targets[case.label][0]).write_bytes(case.content)
    for rel, blob in case.files.items():
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        (work / rel).write_bytes(blob)
    (work / "afile.txt").write_text("not a folder\n")
    out = work / case.out
    if case.label.startswith("out:"):
        good = work / "good"
    else:
        good = out
        write_good_result(out)
    before_out = _digest(good) if good.exists() else {}
    before_in = {k: v for k, v in _digest(work).items() if not k.startswith(case.out + "/")}
    args = ["calibrate", *(case.args or case.seed.args), "--out", case.out, *CASE_ARGS]
    outcome = server.run(args, work)
    problems = violations(case, outcome, work, before_in, before_out, good)
    size = sum(p.stat().st_size for p in work.rglob("*") if p.is_file())
    return Result(case, outcome, problems, size)


def violations(
    case: Case,
    o: Outcome,
    work: Path,
    before_in: dict[str, str],
    before_out: dict[str, str],
    good: Path,
) -> list[str]:
    """How a run broke the contract (see the module docstring)."""
    problems = []
    if o.timed_out:
        problems.append(f"hang: killed after {o.wall_s:.0f} s")
    if "Traceback" in o.stderr:
        problems.append("traceback: " + o.stderr.strip().splitlines()[-1][:300])
    if o.code not in (0, 1, 2) and not o.timed_out:
        problems.append(f"exit code {o.code}")
    if o.rss_mb > RSS_LIMIT_MB:
        problems.append(f"memory: peak RSS {o.rss_mb:.0f} MB")
    if o.wall_s > WALL_LIMIT_S:
        problems.append(f"time: {o.wall_s:.0f} s")
    after_in = {k: v for k, v in _digest(work).items() if not k.startswith(case.out + "/")}
    changed = sorted(k for k in before_in if after_in.get(k) != before_in[k])
    if changed and case.out != "data":
        problems.append(f"input modified: {changed[:3]}")
    lines = o.stderr.strip().splitlines()
    if o.code == 2:
        if len(lines) != 1 or not lines[0].startswith("icpnp: error: "):
            problems.append(f"exit 2 with {len(lines)} stderr lines: {o.stderr[:300]!r}")
        elif not _names_the_file(lines[0], case, work):
            problems.append(f"error does not name {case.target or case.out}: {lines[0][:300]}")
        if _digest(good) != before_out:
            problems.append("exit 2 but the results folder changed")
    if o.code in (0, 1) and "Traceback" not in o.stderr:
        verdict = _verdict(o.stdout)
        if verdict is None:
            problems.append(f"exit {o.code} without a JSON verdict on stdout: {o.stdout[:200]!r}")
        elif (verdict == "FAIL") != (o.code == 1):
            problems.append(f"exit {o.code} with verdict {verdict}")
        after_out = _digest(good)
        if verdict == "FAIL" and any(after_out.get(k) != v for k, v in before_out.items()):
            problems.append("a FAIL result replaced the earlier good result")
    return problems


def _verdict(stdout: str) -> str | None:
    for line in reversed(stdout.strip().splitlines()):
        try:
            doc = json.loads(line)
        except ValueError:
            continue
        if isinstance(doc, dict) and "verdict" in doc:
            return str(doc["verdict"])
    return None


def _names_the_file(line: str, case: Case, work: Path) -> bool:
    """The line names the mutated file (or, for a whole-file problem found downstream, the
    folder it is in, its frame, or another input checked against it)."""
    if case.label.startswith("out:"):
        return case.out in line or str(work / case.out) in line
    target = case.target
    names = {target, Path(target).name, str(work / target)}
    dataset = (case.args or case.seed.args)[0]
    if target.startswith(dataset + "/") and case.label in ("scan", "mask", "image", "info"):
        names.add(f"icpnp: error: {dataset}: ")  # the calibration found nothing in the data
    stem = Path(target).name.split(".")[0]
    if stem.isdigit() or case.label in ("scan", "mask", "image"):
        names.add(f"'{stem}'")  # a frame named in a calibration error
        names.add(f"{stem}/")
    if case.label in ("bag", "metadata"):
        names.add(str(Path(target).parent))
    if case.label in ("calib", "velo", "stamps", "label", "info"):
        names.add(str(Path(target).parent))  # the folder a reader names with the file
    return any(n and n in line for n in names)


if __name__ == "__main__" and sys.argv[1:] == ["--serve"]:
    serve()
