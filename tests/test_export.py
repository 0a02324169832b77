"""The exporters: every format parsed back independently, the tf child-in-parent convention, the
camera body frame, the extended extrinsic schema, and ``icpnp export`` end to end."""

from __future__ import annotations

import dataclasses
import json
import shlex
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from conftest import sim, truth_observations
from icpnp.calibrate import solve
from icpnp.cli import app
from icpnp.dataset.extrinsic import read_extrinsic, write_extrinsic
from icpnp.errors import ConfigError, DatasetError
from icpnp.export import FORMATS, Frames, export_text, static_transforms, write_all
from icpnp.geometry import (
    T_BODY_OPTICAL,
    invert_T,
    make_T,
    perturb_T_cam_lidar,
    random_T,
    rpy_deg_from_R,
    transform_points,
)

TOL = 1e-9


# ----------------------------------------------------------------- independent parsers, helpers
def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF / tf2 setRPY: fixed axes, roll about x, then pitch about y, then yaw about z."""
    return _rz(yaw) @ _ry(pitch) @ _rx(roll)


def _from_quat(xyz: list[float], quat_xyzw: list[float]) -> np.ndarray:
    return make_T(Rotation.from_quat(quat_xyzw), xyz)


def _stp_args(line: str) -> list[str]:
    """The arguments after ``static_transform_publisher`` of a (possibly commented) line."""
    words = shlex.split(line.lstrip("# "))
    if words[-1] == "&":
        words = words[:-1]
    return words[words.index("static_transform_publisher") + 1 :]


def _stp_transform(args: list[str]) -> tuple[str, str, np.ndarray]:
    """(parent, child, T_parent_child) of static_transform_publisher arguments, any form."""
    if args[0].startswith("--"):
        o = dict(zip(args[::2], args[1::2], strict=True))
        xyz = [float(o[f"--{k}"]) for k in "xyz"]
        if "--qw" in o:
            T = _from_quat(xyz, [float(o[f"--q{k}"]) for k in "xyzw"])
        else:
            T = make_T(_from_rpy(*(float(o[f"--{k}"]) for k in ("roll", "pitch", "yaw"))), xyz)
        return o["--frame-id"], o["--child-frame-id"], T
    v = [float(a) for a in args[:-2]]
    if len(v) == 7:  # x y z qx qy qz qw frame_id child_frame_id
        return args[-2], args[-1], _from_quat(v[:3], v[3:])
    assert len(v) == 6  # x y z yaw pitch roll frame_id child_frame_id
    return args[-2], args[-1], make_T(_from_rpy(v[5], v[4], v[3]), v[:3])


def _parse_ros(text: str) -> dict[str, list[tuple[str, str, np.ndarray]]]:
    """Every transform of a ros1/ros2 script: 'run' (the executed lines) and each alternative."""
    out: dict[str, list[tuple[str, str, np.ndarray]]] = {"run": [], "alternative": []}
    for line in text.splitlines():
        if "<node" in line:  # launch file: args="..."
            args = shlex.split(line.split('args="')[1].split('"')[0])
            out["alternative"].append(_stp_transform(args))
        elif "static_transform_publisher" in line:
            kind = "alternative" if line.startswith("#") else "run"
            out[kind].append(_stp_transform(_stp_args(line)))
    return out


def _parse_urdf(text: str) -> list[tuple[str, str, np.ndarray]]:
    root = ET.fromstring(text)
    edges = []
    for joint in root.iter("joint"):
        assert joint.get("type") == "fixed"
        origin = joint.find("origin")
        assert origin is not None
        xyz = [float(v) for v in origin.get("xyz", "").split()]
        roll, pitch, yaw = (float(v) for v in origin.get("rpy", "").split())
        parent, child = joint.find("parent"), joint.find("child")
        assert parent is not None and child is not None
        T = make_T(_from_rpy(roll, pitch, yaw), xyz)
        edges.append((parent.get("link", ""), child.get("link", ""), T))
    return edges


def _chain(edges: list[tuple[str, str, np.ndarray]], to: str, frm: str) -> np.ndarray:
    """T_to_from through a tree of (parent, child, T_parent_child) edges."""
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for parent, child, T in edges:
        graph.setdefault(parent, []).append((child, T))  # T maps child -> parent
        graph.setdefault(child, []).append((parent, invert_T(T)))
    todo, seen = [(to, np.eye(4))], {to}
    while todo:  # T_to_node, walking away from `to`
        node, T_to_node = todo.pop()
        if node == frm:
            return T_to_node
        for other, T_node_other in graph[node]:
            if other not in seen:
                seen.add(other)
                todo.append((other, T_to_node @ T_node_other))
    raise AssertionError(f"no path {frm} -> {to}")


def _kitti(text: str) -> dict[str, np.ndarray]:
    out = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key != "calib_time":
            out[key] = np.array([float(v) for v in rest.split()])
    return out


def _opencv_yaml(text: str) -> dict[str, np.ndarray]:
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    try:
        return {k: fs.getNode(k).mat() for k in ("rvec", "tvec", "R", "T")}
    finally:
        fs.release()


def _T_from_cv(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return make_T(cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0], tvec)


# ------------------------------------------------------------------------------- test transforms
def _hard_rotations(rng: np.random.Generator) -> list[np.ndarray]:
    """Rotations at and next to gimbal lock (pitch +-90 deg), with random roll and yaw."""
    out = []
    for pitch in (90.0, -90.0, 90.0 - 1e-7, -90.0 + 1e-9, 89.999, 0.0, 180.0):
        roll, yaw = rng.uniform(-180.0, 180.0, 2)
        out.append(_from_rpy(*np.radians([roll, pitch, yaw])))
    return out


def _cases() -> list[np.ndarray]:
    """T_cam_lidar whose exported edges (in every tree) hit the hard rotations, plus random ones."""
    rng = np.random.default_rng(7)
    Ts = [random_T(rng, 180.0, 3.0) for _ in range(25)]
    for R in _hard_rotations(rng):
        G = make_T(R, rng.uniform(-1, 1, 3))
        # G as T_cam_lidar, T_lidar_cam, T_lidar_body and T_body_lidar
        Ts += [G, invert_T(G), invert_T(G @ T_BODY_OPTICAL), invert_T(T_BODY_OPTICAL) @ G]
    return Ts


CASES = _cases()
TREES = {
    "lidar-optical": Frames(),
    "camera-optical": Frames(parent="camera"),
    "lidar-body": Frames(body="camera_link"),
    "camera-body": Frames(body="camera_link", parent="camera"),
}


def _camera_lidar_from_edges(edges: list[tuple[str, str, np.ndarray]], f: Frames) -> np.ndarray:
    return _chain(edges, f.camera, f.lidar)


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
@pytest.mark.parametrize("tree", list(TREES))
def test_static_transform_publisher_round_trips(fmt: str, tree: str) -> None:
    frames = TREES[tree]
    for T in CASES:
        parsed = _parse_ros(export_text(T, fmt, frames))
        n_edges = 2 if frames.body else 1
        assert len(parsed["run"]) == n_edges
        # yaw-pitch-roll, launch file (and for ROS 2: Euler flags, deprecated positional form)
        assert len(parsed["alternative"]) == n_edges * (2 if fmt == "ros1" else 3)
        T_back = _camera_lidar_from_edges(parsed["run"], frames)
        np.testing.assert_allclose(T_back, T, rtol=0, atol=TOL)
        for parent, child, T_pc in parsed["alternative"]:
            match = [E for p, c, E in parsed["run"] if (p, c) == (parent, child)]
            assert len(match) == 1, (parent, child)
            np.testing.assert_allclose(T_pc, match[0], rtol=0, atol=TOL)


@pytest.mark.parametrize("tree", list(TREES))
def test_urdf_round_trips(tree: str) -> None:
    frames = TREES[tree]
    for T in CASES:
        text = export_text(T, "urdf", frames)
        edges = _parse_urdf(text)
        np.testing.assert_allclose(_camera_lidar_from_edges(edges, frames), T, rtol=0, atol=TOL)
        links = [link.get("name") for link in ET.fromstring(text).iter("link")]
        assert sorted(links) == sorted({n for e in edges for n in e[:2]})
    assert "R = Rz(yaw) Ry(pitch) Rx(roll)" in text and "pose of the child link" in text


def test_kitti_round_trips() -> None:
    for T in CASES:
        kitti = _kitti(export_text(T, "kitti"))
        assert list(kitti) == ["Tr_velo_to_cam"] and kitti["Tr_velo_to_cam"].size == 12
        np.testing.assert_allclose(kitti["Tr_velo_to_cam"].reshape(3, 4), T[:3], rtol=0, atol=TOL)
        raw = _kitti(export_text(T, "kitti-raw"))
        assert list(raw) == ["R", "T"]
        np.testing.assert_allclose(make_T(raw["R"].reshape(3, 3), raw["T"]), T, rtol=0, atol=TOL)
    text = export_text(T, "kitti-raw")
    assert text.startswith("calib_time: ") and "p_cam = R p_velo + T" in text


def test_kitti_files_read_with_the_projects_kitti_reader(tmp_path: Path) -> None:
    kitti_calib = pytest.importorskip("icpnp.dataset.readers.kitti_calib")
    T = CASES[0]
    paths = write_all(tmp_path, T)
    by_name = {p.name: p for p in paths}
    c = kitti_calib.read_calib_file(by_name[FORMATS["kitti"].filename])
    np.testing.assert_allclose(c["Tr_velo_to_cam"].reshape(3, 4), T[:3], rtol=0, atol=TOL)
    c = kitti_calib.read_calib_file(by_name[FORMATS["kitti-raw"].filename])
    np.testing.assert_allclose(make_T(c["R"].reshape(3, 3), c["T"]), T, rtol=0, atol=TOL)


def test_opencv_yaml_and_json_round_trip() -> None:
    for T in CASES:
        m = _opencv_yaml(export_text(T, "opencv-yaml"))
        assert m["rvec"].shape == (3, 1) and m["tvec"].shape == (3, 1) and m["T"].shape == (4, 4)
        np.testing.assert_allclose(_T_from_cv(m["rvec"], m["tvec"]), T, rtol=0, atol=TOL)
        np.testing.assert_allclose(make_T(m["R"], m["tvec"]), T, rtol=0, atol=TOL)
        np.testing.assert_allclose(m["T"], T, rtol=0, atol=TOL)
        j = json.loads(export_text(T, "opencv-json"))
        np.testing.assert_allclose(_T_from_cv(j["rvec"], j["tvec"]), T, rtol=0, atol=TOL)
        np.testing.assert_allclose(np.array(j["T"]), T, rtol=0, atol=TOL)
        np.testing.assert_allclose(make_T(np.array(j["R"]), j["tvec"]), T, rtol=0, atol=TOL)
        np.testing.assert_allclose(_from_quat(j["tvec"], j["quat_xyzw"]), T, rtol=0, atol=TOL)
        assert "cv2.projectPoints" in j["convention"]


def test_opencv_rvec_tvec_project_lidar_points_like_the_extrinsic() -> None:
    rng = np.random.default_rng(3)
    K = np.array([[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])
    T = perturb_T_cam_lidar(_forward_camera([0.1, 0.2, -0.1]), [3, -2, 5], [0.1, 0, 0])
    points_lidar = rng.uniform([3, -2, -1], [10, 2, 1], size=(50, 3))
    m = _opencv_yaml(export_text(T, "opencv-yaml"))
    uv, _ = cv2.projectPoints(points_lidar, m["rvec"], m["tvec"], K, None)
    p_cam = transform_points(T, points_lidar)
    assert np.all(p_cam[:, 2] > 0)
    expected = (p_cam @ K.T)[:, :2] / p_cam[:, 2:]
    np.testing.assert_allclose(uv.reshape(-1, 2), expected, rtol=0, atol=1e-6)


def test_icpnp_yaml_round_trips_and_its_rpy_is_urdf_rpy(tmp_path: Path) -> None:
    for k, T in enumerate(CASES):
        text = export_text(T, "icpnp", extra={"icpnp": {"verdict": "PASS"}})
        doc = yaml.safe_load(text)
        path = tmp_path / f"e{k}.yaml"
        path.write_text(text)
        np.testing.assert_allclose(read_extrinsic(path), T, rtol=0, atol=TOL)
        assert doc["icpnp"] == {"verdict": "PASS"}
        T_lidar_cam = invert_T(T)
        for block, T_lidar_frame in (
            ("camera_in_lidar", T_lidar_cam),
            ("camera_link_in_lidar", T_lidar_cam @ invert_T(T_BODY_OPTICAL)),
        ):
            pose = doc[block]
            R = _from_rpy(*np.radians(pose["rpy_deg"]))
            np.testing.assert_allclose(make_T(R, pose["position_m"]), T_lidar_frame, atol=TOL)
            back = _from_quat(pose["position_m"], pose["quaternion_xyzw"])
            np.testing.assert_allclose(back, T_lidar_frame, rtol=0, atol=TOL)
    assert "R = Rz(yaw) Ry(pitch) Rx(roll)" in text and "p_cam = T_cam_lidar * p_lidar" in text


def test_rpy_recomposes_exactly_next_to_gimbal_lock() -> None:
    rng = np.random.default_rng(11)
    for R in [R for _ in range(20) for R in _hard_rotations(rng)]:
        roll, pitch, yaw = np.radians(rpy_deg_from_R(R))
        assert abs(pitch) <= np.pi / 2 + 1e-15
        np.testing.assert_allclose(_from_rpy(roll, pitch, yaw), R, rtol=0, atol=1e-14)


# ------------------------------------------------------------- what the transforms mean
def _forward_camera(position_lidar: list[float]) -> np.ndarray:
    """T_cam_lidar of an upright camera looking along lidar +x, built from its axes by hand."""
    # rows: the optical axes in lidar coordinates (x right = -y_lidar, y down = -z_lidar, z = x)
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    return make_T(R, -R @ np.asarray(position_lidar))


def _run_edges(T: np.ndarray, frames: Frames) -> dict[tuple[str, str], np.ndarray]:
    return {(p, c): E for p, c, E in _parse_ros(export_text(T, "ros2", frames))["run"]}


def test_lidar_parent_publishes_the_camera_pose_in_the_lidar_frame() -> None:
    T = _forward_camera([0.2, 0.1, -0.05])  # 20 cm ahead, 10 cm left, 5 cm below the lidar
    E = _run_edges(T, Frames())[("lidar", "camera_optical_frame")]
    np.testing.assert_allclose(E[:3, 3], [0.2, 0.1, -0.05], atol=1e-15)
    np.testing.assert_allclose(E[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-15)  # looks along x
    # a tilted, turned camera: the args' translation is the camera centre -R^T t, and the
    # quaternion turns the child's z axis onto the viewing direction, both in lidar axes
    for T in CASES:
        E = _run_edges(T, Frames())[("lidar", "camera_optical_frame")]
        R, t = T[:3, :3], T[:3, 3]
        np.testing.assert_allclose(E[:3, 3], -R.T @ t, atol=TOL)
        # two points on the optical axis (camera coordinates), taken to lidar coordinates
        near, far = transform_points(invert_T(T), [[0, 0, 1.0], [0, 0, 2.0]])
        np.testing.assert_allclose(E[:3, :3] @ [0, 0, 1], far - near, atol=TOL)
        np.testing.assert_allclose(transform_points(T, E[:3, 3]), [[0, 0, 0]], atol=TOL)


def test_camera_parent_publishes_the_lidar_pose_in_the_camera_frame() -> None:
    T = _forward_camera([0.2, 0.1, -0.05])
    E = _run_edges(T, Frames(parent="camera"))[("camera_optical_frame", "lidar")]
    np.testing.assert_allclose(E, T, atol=1e-15)
    # the lidar sits 20 cm behind the camera (optical -z), 10 cm right (+x), 5 cm up (-y)
    np.testing.assert_allclose(E[:3, 3], [0.1, -0.05, -0.2], atol=1e-15)
    np.testing.assert_allclose(E[:3, :3] @ [1, 0, 0], [0, 0, 1], atol=1e-15)  # lidar x = forward


def test_body_frame_is_x_forward_and_carries_the_optical_frame() -> None:
    T = _forward_camera([0.2, 0.1, -0.05])
    edges = _run_edges(T, Frames(body="camera_link"))
    body = edges[("lidar", "camera_link")]
    np.testing.assert_allclose(body, make_T(np.eye(3), [0.2, 0.1, -0.05]), atol=1e-15)
    optical = edges[("camera_link", "camera_optical_frame")]
    np.testing.assert_allclose(optical, T_BODY_OPTICAL, atol=1e-15)
    quat = Rotation.from_matrix(optical[:3, :3]).as_quat()
    np.testing.assert_allclose(quat * np.sign(quat[3]), [-0.5, 0.5, -0.5, 0.5], atol=1e-15)
    for T in CASES:
        edges = _run_edges(T, Frames(body="camera_link"))
        R_lidar_body = edges[("lidar", "camera_link")][:3, :3]
        optical_axis_lidar = invert_T(T)[:3, :3] @ [0, 0, 1]
        np.testing.assert_allclose(R_lidar_body @ [1, 0, 0], optical_axis_lidar, atol=TOL)
        centre = -T[:3, :3].T @ T[:3, 3]
        np.testing.assert_allclose(edges[("lidar", "camera_link")][:3, 3], centre, atol=TOL)


def test_camera_looking_straight_down_gives_urdf_pitch_of_90_deg() -> None:
    # body x (forward) = lidar -z: a pitch of +90 deg about y; exactly at gimbal lock
    T_lidar_body = make_T(_ry(np.pi / 2), [0.0, 0.0, -0.3])
    T = invert_T(T_lidar_body @ T_BODY_OPTICAL)
    (parent, child, E), _ = _parse_urdf(export_text(T, "urdf", Frames(body="camera_link")))
    assert (parent, child) == ("lidar", "camera_link")
    np.testing.assert_allclose(E, T_lidar_body, atol=1e-15)
    root = ET.fromstring(export_text(T, "urdf", Frames(body="camera_link")))
    rpy = [float(v) for v in root.find("joint/origin").get("rpy").split()]  # type: ignore[union-attr]
    np.testing.assert_allclose(rpy, [0.0, np.pi / 2, 0.0], atol=1e-15)


def test_frames_are_validated_and_named_in_the_output() -> None:
    f = Frames(lidar="os_sensor", camera="cam0/optical", body="cam0/base", parent="camera")
    text = export_text(np.eye(4), "ros1", f)
    parsed = _parse_ros(text)["run"]
    assert [(p, c) for p, c, _ in parsed] == [
        ("cam0/base", "os_sensor"),
        ("cam0/base", "cam0/optical"),
    ]
    ET.fromstring(
        export_text(np.eye(4), "urdf", Frames(camera="a--b"))
    )  # '--' kept out of comments
    for bad in ({"lidar": "my lidar"}, {"camera": ""}, {"camera": "lidar"}, {"parent": "base"}):
        with pytest.raises(ConfigError):
            Frames(**bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="rigid"):
        export_text(np.diag([1.0, 1.0, -1.0, 1.0]), "urdf")
    with pytest.raises(ConfigError, match="unknown export format"):
        export_text(np.eye(4), "matlab")
    edges = static_transforms(np.eye(4), Frames(body="b"))
    assert [e.child for e in edges] == ["b", "camera_optical_frame"]


# ---------------------------------------------------------------- the extended schema
def test_hand_written_mounting_in_body_frame_rpy_is_read(tmp_path: Path) -> None:
    path = tmp_path / "mount.yaml"
    expected = _forward_camera([0.2, 0.1, -0.05])
    for block, rpy in (("camera_link_in_lidar", "[0, 0, 0]"), ("camera_in_lidar", "[-90, 0, -90]")):
        path.write_text(f"{block}:\n  position_m: [0.2, 0.1, -0.05]\n  rpy_deg: {rpy}\n")
        np.testing.assert_allclose(read_extrinsic(path), expected, atol=1e-15)


@pytest.mark.parametrize(
    ("block", "field", "value", "match"),
    [
        ("camera_in_lidar", "rpy_deg", [-90.0, 0.0, -89.0], "camera_in_lidar.rpy_deg disagree"),
        ("camera_link_in_lidar", "rpy_deg", [0.0, 1.0, 0.0], "camera_link_in_lidar.rpy_deg"),
        ("camera_link_in_lidar", "quaternion_xyzw", [0, 0, 0.1, 1], "link_in_lidar disagree"),
        ("camera_link_in_lidar", "rpy_deg", [0.0, "x", 0.0], "rpy_deg of 3"),
        ("camera_link_in_lidar", "rpy_deg", [0.0, float("nan"), 0.0], "not finite"),
    ],
)  # fmt: skip
def test_a_mounting_edited_in_one_place_is_rejected(
    tmp_path: Path, block: str, field: str, value: object, match: str
) -> None:
    path = tmp_path / "extrinsic.yaml"
    write_extrinsic(path, _forward_camera([0.2, 0.1, -0.05]))
    doc = yaml.safe_load(path.read_text())
    doc[block][field] = value
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(DatasetError, match=match) as err:
        read_extrinsic(path)
    assert str(path) in str(err.value)


# ------------------------------------------------------------------------------------- the CLI
def _run(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_error_line(r, message: str) -> None:
    assert r.exit_code == 2, r.output
    err = r.stderr if hasattr(r, "stderr") else r.output
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("icpnp: error:"), err
    assert message in lines[0] and "Traceback" not in err


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """An OUTDIR as ``icpnp calibrate`` writes it, from a real solve of a simulated scene."""
    s = sim("paper", 0)
    T_start = perturb_T_cam_lidar(s.T_cam_lidar_true, [3.0, -3.0, 3.0], [0.05, -0.05, 0.05])
    res = solve(truth_observations(s), s.dataset.camera, T_start)
    out = tmp_path_factory.mktemp("res")
    write_extrinsic(out / "extrinsic.yaml", res.T_cam_lidar, {"icpnp": res.summary()})
    T = read_extrinsic(out / "extrinsic.yaml")  # what the CLI reads: orthonormalised, to ~1e-16
    np.testing.assert_allclose(T, res.T_cam_lidar, rtol=0, atol=1e-12)
    # the exported camera is where the simulator put it (to the solve's accuracy)
    centre, true_centre = invert_T(res.T_cam_lidar)[:3, 3], invert_T(s.T_cam_lidar_true)[:3, 3]
    assert np.linalg.norm(centre - true_centre) < 0.3
    return out, T


def test_cli_prints_every_format_from_a_calibration_outdir(calibrated) -> None:
    out, T = calibrated
    extra = {"icpnp": yaml.safe_load((out / "extrinsic.yaml").read_text())["icpnp"]}
    for fmt in FORMATS:
        for source in (out, out / "extrinsic.yaml"):
            r = _run("export", source, "--to", fmt)
            assert r.exit_code == 0, r.output
            assert r.stdout == export_text(T, fmt, Frames(), extra)
    r = _run("export", out, "--to", "ros2")
    edges = _parse_ros(r.stdout)["run"]
    np.testing.assert_allclose(_chain(edges, "camera_optical_frame", "lidar"), T, atol=TOL)


def test_cli_frame_options(calibrated, tmp_path: Path) -> None:
    out, T = calibrated
    dest = tmp_path / "tf.sh"
    names = [
        "--parent-frame",
        "cam_base",
        "--child-frame",
        "velodyne",
        "--optical-frame",
        "cam_opt",
    ]
    r = _run(
        "export", out, "--to", "ros1", "--out", dest, "--parent", "camera", "--body-frame", *names
    )
    assert r.exit_code == 0 and str(dest) in r.stdout, r.output
    edges = _parse_ros(dest.read_text())["run"]
    assert {(p, c) for p, c, _ in edges} == {("cam_base", "velodyne"), ("cam_base", "cam_opt")}
    np.testing.assert_allclose(_chain(edges, "cam_opt", "velodyne"), T, atol=TOL)
    r = _run("export", out, "--to", "urdf", "--body-frame")
    edges = _parse_urdf(r.stdout)
    assert [(p, c) for p, c, _ in edges] == [
        ("lidar", "camera_link"),
        ("camera_link", "camera_optical_frame"),
    ]
    np.testing.assert_allclose(_chain(edges, "camera_optical_frame", "lidar"), T, atol=TOL)


def test_cli_all_writes_every_format(calibrated, tmp_path: Path) -> None:
    out, T = calibrated
    dest = tmp_path / "export"
    r = _run("export", out, "--to", "all", "--out", dest)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in dest.iterdir()) == sorted(f.filename for f in FORMATS.values())
    status = {"icpnp": yaml.safe_load((out / "extrinsic.yaml").read_text())["icpnp"]}
    for f in FORMATS.values():
        assert (dest / f.filename).read_text() == export_text(T, f.name, extra=status)
    np.testing.assert_allclose(read_extrinsic(dest / "extrinsic.yaml"), T, rtol=0, atol=TOL)


def test_cli_warns_when_the_calibration_failed(tmp_path: Path) -> None:
    write_extrinsic(tmp_path / "extrinsic.yaml", CASES[1], {"icpnp": {"verdict": "FAIL"}})
    r = _run("export", tmp_path, "--to", "kitti")
    assert r.exit_code == 0 and "failed its checks" in r.stderr
    assert _kitti(r.stdout)["Tr_velo_to_cam"].size == 12


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "no such file"),
        ("empty folder", "no extrinsic.yaml"),
        ("camera_info", "no T_cam_lidar"),
        ("corrupt", "not valid YAML"),
        ("not rigid", "rigid"),
        ("unknown format", "unknown format 'matlab'"),
        ("all to stdout", "--to all"),
        ("bad frame", "frame name"),
        ("same frames", "must differ"),
        ("bad parent", "--parent"),
        ("optical without body", "--body-frame"),
        ("out is the input", "is the input"),
        ("out is a folder", "cannot write"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line_and_leaves_out_alone(
    tmp_path: Path, case: str, message: str
) -> None:
    good = tmp_path / "res" / "extrinsic.yaml"
    write_extrinsic(good, CASES[0])
    dest = tmp_path / "previous.urdf"
    dest.write_text("previous good export\n")
    source, to, extra = good, "urdf", []
    if case == "missing":
        source = tmp_path / "nope.yaml"
    elif case == "empty folder":
        source = tmp_path / "empty"
        source.mkdir()
    elif case in ("camera_info", "corrupt", "not rigid"):
        source = tmp_path / "bad.yaml"
        source.write_text({
            "camera_info": "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3}\n",
            "corrupt": "T_cam_lidar: [[1, 0\n  - : [\n",
            "not rigid": yaml.safe_dump({"T_cam_lidar": (2 * np.eye(4)).tolist()}),
        }[case])  # fmt: skip
    elif case == "unknown format":
        to = "matlab"
    elif case == "all to stdout":
        to = "all"
    extra = {
        "bad frame": ["--child-frame", "camera optical"],
        "same frames": ["--parent-frame", "x", "--child-frame", "x"],
        "bad parent": ["--parent", "base"],
        "optical without body": ["--optical-frame", "opt"],
    }.get(case, [])
    out = {"out is the input": good, "out is a folder": tmp_path}.get(case, dest)
    if case == "all to stdout":
        r = _run("export", source, "--to", to, *extra)
    else:
        r = _run("export", source, "--to", to, "--out", out, *extra)
    _one_error_line(r, message)
    assert dest.read_text() == "previous good export\n"
    np.testing.assert_allclose(read_extrinsic(good), CASES[0], rtol=0, atol=TOL)
    assert not [p for p in tmp_path.rglob("*.tmp")]


def test_cli_failing_write_keeps_the_previous_file(tmp_path: Path, monkeypatch) -> None:
    write_extrinsic(tmp_path / "extrinsic.yaml", CASES[2])
    dest = tmp_path / "out" / "tf.sh"
    dest.parent.mkdir()
    dest.write_text("previous\n")

    def full_disk(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("icpnp.dataset.files.os.replace", full_disk)
    _one_error_line(_run("export", tmp_path, "--to", "ros2", "--out", dest), "No space left")
    assert dest.read_text() == "previous\n" and sorted(dest.parent.iterdir()) == [dest]


def test_cli_all_renders_everything_before_writing(tmp_path: Path, monkeypatch) -> None:
    write_extrinsic(tmp_path / "extrinsic.yaml", CASES[3])
    broken = FORMATS["opencv-json"]

    def render(*args: object) -> str:
        raise ConfigError("opencv-json writer broke")

    monkeypatch.setitem(FORMATS, "opencv-json", dataclasses.replace(broken, render=render))
    _one_error_line(_run("export", tmp_path, "--to", "all", "--out", tmp_path / "all"), "broke")
    assert not (tmp_path / "all").exists()
