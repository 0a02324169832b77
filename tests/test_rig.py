"""Rigs: links, the joint solve, the rig files and the readers' camera lists."""

from __future__ import annotations

import dataclasses
import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from icpnp.cli import app
from icpnp.config import CalibrationConfig
from icpnp.dataset import list_cameras
from icpnp.dataset.links import CameraLink, links_from_references, read_links
from icpnp.dataset.readers.rosbag import camera_info_of
from icpnp.dataset.rigs import camera_folder_name, load_rig
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import invert_T, make_T, perturb_T_cam_lidar, pose_error, random_T
from icpnp.methods.lm import left_step
from icpnp.rig import (
    calibrate_rig,
    fuse_covariances,
    link_groups,
    link_jacobian,
    propagate,
)
from icpnp.simulate import simulate
from icpnp.simulate.scenario import ScenarioConfig

sys.path.insert(0, str(Path(__file__).resolve().parent / "dataset"))
from kitti_writer import BASELINE_M, kitti_stem, write_kitti_raw

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
T_RIGHT_LEFT = make_T(np.eye(3), [-0.54, 0.0, 0.0])
SCENE = ScenarioConfig(
    object="car",
    n_frames=5,
    path="spread",
    depth_range_m=(5.0, 9.0),
    lidar="os1-32",
    camera="kitti",
    images=False,
    object_clouds=True,
    n_trees=2,
)


# ------------------------------------------------------------------------------- links
def test_link_residual_is_zero_when_consistent_and_its_jacobian_predicts_steps() -> None:
    rng = np.random.default_rng(3)
    T_a = random_T(rng)
    link = CameraLink("b", "a", random_T(rng))
    T_b = link.T_to_from @ T_a
    assert np.abs(link.residual(T_b, T_a)).max() < 1e-6
    J = link_jacobian(link, T_b, T_a)
    d = rng.normal(0, 1e-4, 12)
    moved = link.residual(left_step(T_b, d[:6]), left_step(T_a, d[6:]))
    assert np.allclose(moved, J @ d, atol=1e-3 * np.abs(J @ d).max())
    # a known error: the "to" camera turned 0.1 deg about its z and moved 1 cm along x
    off = perturb_T_cam_lidar(T_b, [0.0, 0.0, 0.1], [0.01, 0.0, 0.0])
    e = link.error(off, T_a)
    assert np.degrees(np.linalg.norm(e[:3])) == pytest.approx(0.1, rel=1e-3)


def test_links_validate_and_round_trip(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="itself"):
        CameraLink("a", "a", np.eye(4))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ConfigError, match="not a rigid"):
        CameraLink("b", "a", bad)
    link = CameraLink("right", "left", T_RIGHT_LEFT, 0.1, 0.005)
    path = tmp_path / "links.yaml"
    path.write_text(yaml.safe_dump({"links": [link.as_dict()]}))
    (back,) = read_links(path, 0.05, 0.002)
    assert (back.to, back.from_, back.sigma_rotation_deg) == ("right", "left", 0.1)
    assert np.allclose(back.T_to_from, T_RIGHT_LEFT)
    # quaternion form, default sigmas
    path.write_text(
        "links:\n- {from: a, to: b, quaternion_xyzw: [0, 0, 0, 1], translation: [0.1, 0, 0]}\n"
    )
    (q,) = read_links(path, 0.05, 0.002)
    assert q.sigma_translation_m == 0.002 and np.allclose(q.T_to_from[:3, 3], [0.1, 0, 0])
    for text, why in (
        ("links: 3\n", "no 'links' list"),
        ("links:\n- {to: b, T_to_from: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}\n", "from"),
        ("links:\n- {from: a, to: b}\n", "needs T_to_from"),
        ("links:\n- {from: a, to: b, quaternion_xyzw: [0,0,0,1], translation: [0,0,0], "
         "sigma_rotation_deg: -1}\n", "positive"),
    ):  # fmt: skip
        path.write_text(text)
        with pytest.raises(DatasetError, match=why) as err:
            read_links(path, 0.05, 0.002)
        assert str(path) in str(err.value)


def test_groups_propagation_and_links_from_references() -> None:
    rng = np.random.default_rng(5)
    T_ab, T_cb = random_T(rng), random_T(rng)
    links = [CameraLink("a", "b", T_ab), CameraLink("c", "b", T_cb)]
    assert link_groups(["a", "b", "c", "d"], links) == [["a", "b", "c"], ["d"]]
    T_a = random_T(rng)
    out = propagate("a", T_a, ["a", "b", "c"], links)
    T_b = invert_T(T_ab) @ T_a
    assert np.allclose(out["b"], T_b) and np.allclose(out["c"], T_cb @ T_b)
    refs = {"x": T_a, "y": T_ab @ T_a, "z": None}
    (link,) = links_from_references(refs, 0.05, 0.002, "here")
    assert (link.to, link.from_) == ("y", "x") and np.allclose(link.T_to_from, T_ab)


def test_fused_covariance_is_the_better_camera_carried_through_a_tight_link() -> None:
    rng = np.random.default_rng(7)
    T_a = random_T(rng)
    link = CameraLink("b", "a", T_RIGHT_LEFT, 1e-4, 1e-6)
    T_b = link.T_to_from @ T_a
    A = rng.normal(size=(6, 6))
    strong = 1e-6 * (A @ A.T + np.eye(6))
    weak = 1e2 * strong
    fused = fuse_covariances(["a", "b"], {"a": strong, "b": weak}, {"a": T_a, "b": T_b}, [link])
    assert np.trace(fused["b"]) < 0.05 * np.trace(weak)
    assert np.trace(fused["a"]) <= np.trace(strong) * 1.0001
    # without a link nothing is shared
    alone = fuse_covariances(["a", "b"], {"a": strong, "b": weak}, {"a": T_a, "b": T_b}, [])
    assert np.allclose(alone["b"], weak, rtol=1e-6)


# ------------------------------------------------------------------------------- the rig solve
@pytest.fixture(scope="module")
def stereo() -> tuple:
    """A simulated stereo pair (the right camera weak: one frame), its truth and inits."""
    sim = simulate(SCENE, seed=2, rig={"right": T_RIGHT_LEFT})
    right = sim.views["right"]
    datasets = {
        "left": sim.dataset,
        "right": dataclasses.replace(right.dataset, frames=right.dataset.frames[:1]),
    }
    truth = {"left": sim.T_cam_lidar_true, "right": right.T_cam_lidar_true}
    inits = {"left": sim.T_cam_lidar_init, "right": right.T_cam_lidar_init}
    return sim, datasets, truth, inits


def test_simulated_rig_cameras_see_the_same_scans(stereo: tuple) -> None:
    sim, _, _, _ = stereo
    right = sim.views["right"]
    assert np.allclose(right.T_cam_lidar_true, T_RIGHT_LEFT @ sim.T_cam_lidar_true)
    r0 = right.dataset.frames[0]
    f0 = next(f for f in sim.dataset.frames if f.stem == r0.stem)
    assert r0.cloud is f0.cloud
    # the stereo partner sees the car shifted (0.54 m baseline at 5-9 m: 70-140 px)
    cols = [np.nonzero(f.masks["object"].any(axis=0))[0].mean() for f in (f0, r0)]
    assert 40 < cols[0] - cols[1] < 160
    f_first = sim.dataset.frames[0]
    # the scenario's camera is the same with or without the rig
    alone = simulate(SCENE, seed=2)
    assert np.array_equal(alone.dataset.frames[0].masks["object"], f_first.masks["object"])


def test_joint_solve_beats_camera_by_camera_on_the_weak_camera(stereo: tuple) -> None:
    _, datasets, truth, inits = stereo
    rig = calibrate_rig(datasets, [CameraLink("right", "left", T_RIGHT_LEFT)], inits)
    e_own = pose_error(rig.own["right"].T_cam_lidar, truth["right"])
    e_rig = pose_error(rig.cameras["right"].T_cam_lidar, truth["right"])
    e_left = pose_error(rig.cameras["left"].T_cam_lidar, truth["left"])
    assert e_rig.rotation_deg < 0.3 and e_rig.translation_m < 0.03, e_rig
    assert e_left.rotation_deg < 0.3 and e_left.translation_m < 0.03, e_left
    assert e_rig.rotation_deg + 100 * e_rig.translation_m < e_own.rotation_deg + 100 * (
        e_own.translation_m
    )
    r = rig.cameras["right"]
    assert r.verdict != "FAIL", r.verdict_reasons
    assert any(c.code == "rig-link" for c in r.checks)
    # the rig's sigmas are the camera's own information plus the link's: smaller than its own
    own_s = max(rig.own["right"].uncertainty.sigma_rpy_deg)
    assert max(r.uncertainty.sigma_rpy_deg) < own_s
    (dep,) = rig.link_errors()
    assert dep["sigmas"] < CalibrationConfig().rig.max_link_strain


def test_a_wrong_link_is_reported_and_a_camera_without_observations_takes_the_link(
    stereo: tuple,
) -> None:
    sim, datasets, _, inits = stereo
    right = sim.views["right"]
    full = {"left": datasets["left"], "right": right.dataset}
    wrong = CameraLink("right", "left", make_T(np.eye(3), [-0.74, 0.0, 0.0]), 0.05, 0.002)
    rig = calibrate_rig(full, [wrong], inits)
    for cam in ("left", "right"):  # both cameras of a contradicted link are told, and fail
        r = rig.cameras[cam]
        assert "link-strained" in {c.code for c in r.checks} and r.verdict == "FAIL", cam
    # no observation of its own: the rig carries the left camera's result through the link
    empty = {"left": datasets["left"], "right": dataclasses.replace(right.dataset, frames=[])}
    rig = calibrate_rig(empty, [CameraLink("right", "left", T_RIGHT_LEFT)], inits)
    r = rig.cameras["right"]
    assert "rig-only" in {c.code for c in r.checks} and not rig.errors
    assert np.allclose(r.T_cam_lidar, T_RIGHT_LEFT @ rig.cameras["left"].T_cam_lidar, atol=1e-9)
    with pytest.raises(ConfigError, match="no camera 'middle'"):
        calibrate_rig(empty, [CameraLink("middle", "left", T_RIGHT_LEFT)])


# ------------------------------------------------------------------------------- files and CLI
def _kitti_rig(tmp_path: Path) -> tuple[Path, Path, dict]:
    """A KITTI raw drive of a simulated stereo rig (image_02 the scenario's camera, image_03
    its partner) and a rig masks folder masks/image_02, masks/image_03."""
    T_3_2 = make_T(np.eye(3), BASELINE_M[3] - BASELINE_M[2])
    scene = dataclasses.replace(SCENE, images=True, object_clouds=False, n_frames=4)
    sim = simulate(scene, seed=4, rig={"image_03": T_3_2})
    drive = write_kitti_raw(sim.dataset, sim.T_cam_lidar_true, tmp_path / "2011_09_26")
    import cv2

    masks = tmp_path / "masks"
    stems = {f.stem: kitti_stem(k) for k, f in enumerate(sim.dataset.frames)}
    for cam, ds in (("image_02", sim.dataset), ("image_03", sim.views["image_03"].dataset)):
        for f in ds.frames:
            (masks / cam).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(
                str(masks / cam / f"{stems[f.stem]}.png"), f.masks["object"] * np.uint8(255)
            )
    truth = {"image_02": sim.T_cam_lidar_true, "image_03": T_3_2 @ sim.T_cam_lidar_true}
    return drive, masks, truth


def test_calibrate_rig_cli_writes_every_camera_and_exports_them(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    drive, masks, truth = _kitti_rig(tmp_path)
    assert list_cameras(drive) == ["image_00", "image_01", "image_02", "image_03"]
    out = tmp_path / "out"
    args = ["calibrate-rig", str(drive), "--cameras", "image_02,image_03", "--links", "dataset"]
    res = CliRunner().invoke(app, [*args, "--masks", str(masks), "-o", str(out), "--json"])
    assert res.exit_code in (0, 1), res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert set(summary["cameras"]) == {"image_02", "image_03"}
    doc = yaml.safe_load((out / "rig.yaml").read_text())
    for cam in ("image_02", "image_03"):
        assert (out / cam / "extrinsic.yaml").is_file() and (out / cam / "report.json").is_file()
        e = pose_error(np.array(doc["cameras"][cam]["T_cam_lidar"]), truth[cam])
        assert e.rotation_deg < 0.5 and e.translation_m < 0.05, (cam, e)
    (link,) = doc["links"]
    assert link["from"] == "image_02" and link["to"] == "image_03"
    assert (out / "report.html").is_file() and (out / "rig.png").is_file()
    html = (out / "report.html").read_text()
    assert "image_03/report.html" in html and "Top view" in html
    # the rig file reads back as links and as initial guesses
    assert len(read_links(out / "rig.yaml", 0.05, 0.002)) == 1
    from icpnp.pipeline_rig import read_rig_init

    inits = read_rig_init(out / "rig.yaml")
    assert set(inits) == {"image_02", "image_03"}
    assert np.allclose(inits["image_03"], doc["cameras"]["image_03"]["T_cam_lidar"])
    # exports: one tf tree with both cameras; --to all a folder per camera
    res = CliRunner().invoke(app, ["export", str(out), "--to", "ros2"])
    assert res.exit_code == 0, res.output
    assert "image_02_optical_frame" in res.output and "image_03_optical_frame" in res.output
    res = CliRunner().invoke(app, ["export", str(out), "--to", "all", "-o", str(tmp_path / "x")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "x" / "rig_extrinsic.urdf").is_file()
    assert (tmp_path / "x" / "image_03" / "calib_velo_to_cam.txt").is_file()
    res = CliRunner().invoke(app, ["export", str(out), "--to", "kitti"])
    assert res.exit_code == 2 and "--to all" in res.output
    # each camera's icpnp export keeps its verdict; never written over the rig's own results
    exported = yaml.safe_load((tmp_path / "x" / "image_03" / "extrinsic.yaml").read_text())
    assert exported["icpnp"]["verdict"] == doc["cameras"]["image_03"]["verdict"]
    kept = (out / "image_02" / "extrinsic.yaml").read_text()
    res = CliRunner().invoke(app, ["export", str(out), "--to", "all", "-o", str(out)])
    assert res.exit_code == 2 and (out / "image_02" / "extrinsic.yaml").read_text() == kept
    res = CliRunner().invoke(app, ["calibrate-rig", str(drive), "--list"])
    assert res.exit_code == 0 and "image_03" in res.output
    bad_rig = tmp_path / "bad" / "rig.yaml"
    bad_rig.parent.mkdir()
    bad_rig.write_text(
        (out / "rig.yaml").read_text().replace("cameras:", "cameras: [1]\nother:", 1)
    )
    res = CliRunner().invoke(app, ["export", str(bad_rig), "--to", "urdf"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    # bad input: one line, exit 2, nothing written over the good rig
    before = (out / "rig.yaml").read_text()
    for bad, why in (
        (["--cameras", "image_09"], "no camera 'image_09'"),
        (["--links", str(tmp_path / "nope.yaml")], "nope.yaml"),
    ):
        res = CliRunner().invoke(app, ["calibrate-rig", str(drive), *bad, "-o", str(out)])
        assert res.exit_code == 2 and why in res.output and "Traceback" not in res.output
    assert (out / "rig.yaml").read_text() == before
    # a camera folder that cannot be written is found before any camera's results change
    spoilt = tmp_path / "spoilt"
    import shutil

    shutil.copytree(out, spoilt)
    shutil.rmtree(spoilt / "image_03")
    (spoilt / "image_03").write_text("not a folder")
    good = (spoilt / "image_02" / "extrinsic.yaml").read_text()
    res = CliRunner().invoke(
        app, [*args, "--masks", str(masks), "-o", str(spoilt), "--force", "--no-report"]
    )
    assert res.exit_code == 2 and "image_03" in res.output
    assert (spoilt / "image_02" / "extrinsic.yaml").read_text() == good
    # a run without its report removes the earlier one (it would describe another rig)
    res = CliRunner().invoke(app, [*args, "--masks", str(masks), "-o", str(out), "--no-report"])
    assert res.exit_code in (0, 1) and not (out / "report.html").exists()
    assert not (out / "rig.png").exists()


def test_a_fail_rig_never_replaces_good_camera_results(tmp_path: Path) -> None:
    from icpnp.pipeline_rig import camera_folders, rig_results_folder

    (tmp_path / "cam").mkdir()
    (tmp_path / "cam" / "extrinsic.yaml").write_text("icpnp: {verdict: WARN}\n")
    assert rig_results_folder(tmp_path, "FAIL", False, ["cam"]) == tmp_path / "failed"
    assert rig_results_folder(tmp_path, "FAIL", True, ["cam"]) == tmp_path
    assert rig_results_folder(tmp_path, "WARN", False, ["cam"]) == tmp_path
    assert rig_results_folder(tmp_path, "FAIL", False, ["other"]) == tmp_path
    with pytest.raises(ConfigError, match="failed"):
        camera_folders(["failed"])
    with pytest.raises(ConfigError, match="cam_a"):
        camera_folders(["/cam/a", "cam_a"])


def test_single_camera_sources_are_not_rigs(tmp_path: Path) -> None:
    from icpnp.simulate.writer import write_simulation

    folder = write_simulation(simulate(dataclasses.replace(SCENE, n_frames=2)), tmp_path / "s")
    with pytest.raises(DatasetError, match="one camera"):
        list_cameras(folder)


# ------------------------------------------------------------------------------- camera lists
def test_camera_lists_of_the_layouts(tmp_path: Path) -> None:
    (tmp_path / "sus" / "lidar").mkdir(parents=True)
    for cam in ("front", "left", "rear"):
        (tmp_path / "sus" / "camera" / cam).mkdir(parents=True)
    (tmp_path / "sus" / "calib" / "camera").mkdir(parents=True)
    for cam in ("front", "left"):  # rear has images but no calibration: not a camera
        (tmp_path / "sus" / "calib" / "camera" / f"{cam}.json").write_text("{}")
    assert list_cameras(tmp_path / "sus") == ["front", "left"]
    info = {
        "data_list": [
            {
                "images": {
                    "CAM_FRONT": {"img_path": "a.jpg", "lidar2cam": np.eye(4).tolist()},
                    "CAM_BACK": {"img_path": "b.jpg", "lidar2cam": np.eye(4).tolist()},
                    "CAM_SIDE": {"img_path": "c.jpg"},
                }
            }
        ]
    }
    (tmp_path / "n.pkl").write_bytes(pickle.dumps(info))
    assert list_cameras(tmp_path / "n.pkl") == ["CAM_FRONT", "CAM_BACK"]
    assert camera_folder_name("/cam/left/image_raw") == "cam_left_image_raw"
    infos = ["/cam/left/camera_info", "/cam/right/camera_info"]
    assert camera_info_of("/cam/left/image_raw", infos) == "/cam/left/camera_info"
    assert camera_info_of("/cam/right/image_raw/compressed", infos) == "/cam/right/camera_info"
    assert camera_info_of("/other/image", infos) is None


def test_rosbag_lists_its_image_topics(tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    from rosbag_writer import BagSpec, write_bag

    sim = simulate(dataclasses.replace(SCENE, n_frames=2, images=True))
    spec = BagSpec(mask="mono8", extra_image_topic="/camera2/image_raw")
    bag = write_bag(tmp_path, sim.dataset, spec)
    cams = list_cameras(bag)
    assert "/camera/color/image_raw" in cams and "/camera2/image_raw" in cams
    from icpnp.dataset.readers.rosbag import rosbag_cameras
    from icpnp.dataset.types import ReadOptions

    without_masks = rosbag_cameras(bag, ReadOptions(mask_topic="/camera/mask"))
    assert without_masks == ["/camera/color/image_raw", "/camera2/image_raw"]
    # each image topic is a camera of the rig, with the bag's one CameraInfo
    rig = load_rig(bag, without_masks, options=ReadOptions(mask_topic="/camera/mask"))
    assert list(rig.datasets) == without_masks
    assert all(len(d.frames) == 2 for d in rig.datasets.values())
    with pytest.raises(DatasetError, match="no camera '/nope'"):
        load_rig(bag, ["/nope"])


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not here")
@pytest.mark.parametrize(
    ("path", "cameras"),
    [
        (
            "mmdet3d-demo/nuscenes",
            ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
             "CAM_BACK_RIGHT"],
        ),
        ("sustech-3cam", ["front", "left", "right"]),
        ("kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync", ["image_00", "image_02"]),
        ("kitti-odometry-04/sequences/04", ["image_00", "image_02"]),
    ],
)  # fmt: skip
def test_real_sources_list_their_cameras(path: str, cameras: list[str]) -> None:
    assert list_cameras(DATA / path) == cameras


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not here")
def test_real_rigs_read_every_camera() -> None:
    rig = load_rig(DATA / "mmdet3d-demo" / "nuscenes")
    assert len(rig.datasets) == 6 and not rig.stereo_links
    fronts = {n: d.camera.width for n, d in rig.datasets.items()}
    assert set(fronts.values()) == {1600}
    kitti = load_rig(DATA / "kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync")
    (link,) = kitti.stereo_links
    # KITTI's rectified colour camera sits 6 cm to the left of the grey one (P_rect_02: the
    # grey camera's origin is at +6 cm in the colour camera's frame)
    assert link.to == "image_02" and link.T_to_from[0, 3] == pytest.approx(0.06, abs=0.01)
    assert np.allclose(link.T_to_from[:3, :3], np.eye(3), atol=1e-9)


def test_when_every_camera_fails_alone_their_objects_are_taken_before_their_own_refinement(
    stereo: tuple,
) -> None:
    from icpnp.calibrate import calibrate_observed
    from icpnp.rig.calibrate import _restart_from_links
    from icpnp.verdict import FAIL, Check

    _, datasets, _, inits = stereo
    own, observed = {}, {}
    for n, ds in datasets.items():
        result, obs = calibrate_observed(ds, inits[n])
        # as if it had failed alone (a wrong minimum of a weak camera)
        own[n] = dataclasses.replace(result, checks=[*result.checks, Check("x", FAIL, "x")])
        observed[n] = obs
    link = CameraLink("right", "left", T_RIGHT_LEFT)
    cfg = CalibrationConfig()
    used, notes = _restart_from_links(
        ["left", "right"], datasets, own, observed, {}, [link], cfg, "default", lambda s: None
    )
    for n in ("left", "right"):
        assert used[n][0] is not own[n]  # calibrated again, without its own refinement
        assert any("every camera failed alone" in c.message for c in notes[n])
