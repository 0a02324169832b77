"""2D-to-3D labels: LDLS diffusion and the lookup baseline against known labels; the label CLI."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import SHARED_DATA, sim
from icpnp.camera import Camera
from icpnp.cli import app
from icpnp.dataset.clouds.pointcloud import read_point_cloud
from icpnp.dataset.readers.calibanything import read_calibanything
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import make_T, perturb_T_cam_lidar
from icpnp.label import (
    BACKGROUND_BGR,
    PALETTE_BGR,
    LabelConfig,
    Labelling,
    diffuse_labels,
    draw_labels,
    lookup_labels,
)
from icpnp.simulate.writer import write_simulation

CALIBANYTHING_1 = SHARED_DATA / "calibanything-ours" / "1"


def _object_scores(s, stem: str, lab: Labelling) -> tuple[float, float, float]:
    """(in-view accuracy object vs rest, object recall, object precision) of one frame."""
    truth = s.labels[stem] == s.object_ids["object"]
    got = lab.labels == 1
    v = lab.in_view
    tp = float((truth & got).sum())
    return float((got[v] == truth[v]).mean()), tp / truth.sum(), tp / max(got.sum(), 1)


def _mislabelled(s, T: np.ndarray, labeller=diffuse_labels) -> float:
    """(missed + false) / object points, pooled over the frames of a simulated scene."""
    n = missed = false = 0
    for f in s.dataset.frames:
        truth = s.labels[f.stem] == s.object_ids["object"]
        got = labeller(f.cloud.points, s.dataset.camera, T, f.masks).labels == 1
        n += truth.sum()
        missed += (truth & ~got).sum()
        false += (got & ~truth).sum()
    return float(missed + false) / n


# ----------------------------------------------------------------------------- simulated scenes


def test_diffusion_labels_the_object_with_the_true_extrinsic():
    s = sim("paper", 3)
    for f in s.dataset.frames:
        lab = diffuse_labels(f.cloud.points, s.dataset.camera, s.T_cam_lidar_true, f.masks)
        accuracy, recall, precision = _object_scores(s, f.stem, lab)
        assert accuracy >= 0.95 and recall >= 0.95 and precision >= 0.85, (
            f"{f.stem}: accuracy {accuracy:.3f} recall {recall:.3f} precision {precision:.3f}"
        )
        assert lab.converged and lab.iterations < LabelConfig().max_iterations
        assert np.allclose(lab.scores[lab.in_view].sum(axis=1), 1.0, atol=1e-4)
    # the lookup mislabels more: background seen past the object's edge falls inside the mask
    T = s.T_cam_lidar_true
    assert _mislabelled(s, T, lookup_labels) >= _mislabelled(s, T)


def test_diffusion_mends_noisy_mask_outlines_better_than_the_lookup():
    s = sim("paper", 1, mask_noise_px=3.0)
    right = {"ldls": 0, "lookup": 0}
    n = 0
    for f in s.dataset.frames:
        truth = (s.labels[f.stem] == 1).astype(np.int32)
        labs = {
            name: fn(f.cloud.points, s.dataset.camera, s.T_cam_lidar_true, f.masks)
            for name, fn in (("ldls", diffuse_labels), ("lookup", lookup_labels))
        }
        # boundary points: in view and projecting within 4 px of the mask's outline
        m = f.masks["object"].astype(np.uint8)
        d = np.maximum(
            cv2.distanceTransform(m, cv2.DIST_L2, 3), cv2.distanceTransform(1 - m, cv2.DIST_L2, 3)
        )
        idx = np.flatnonzero(labs["ldls"].in_view)
        px = np.rint(labs["ldls"].uv_px[idx]).astype(int)
        boundary = idx[d[px[:, 1], px[:, 0]] <= 4.0]
        n += len(boundary)
        for name, lab in labs.items():
            right[name] += int((lab.labels[boundary] == truth[boundary]).sum())
    assert n > 50
    assert right["ldls"] / n >= right["lookup"] / n + 0.1, (right, n)


def test_a_wrong_extrinsic_mislabels_clearly():
    s = sim("paper", 2)
    T = s.T_cam_lidar_true
    good = _mislabelled(s, T)
    bad = _mislabelled(s, perturb_T_cam_lidar(T, [0.0, 5.0, 5.0], [0.0, 0.0, 0.0]))
    assert good < 0.15 and bad > 0.5 and bad > good + 0.4, (good, bad)


def test_several_instances_get_their_own_labels():
    s = sim("multi", 0)
    f = s.dataset.frames[0]
    lab = diffuse_labels(f.cloud.points, s.dataset.camera, s.T_cam_lidar_true, f.masks)
    assert set(lab.names) == set(f.masks) and len(lab.names) == 2
    for k, name in enumerate(lab.names, start=1):
        truth = s.labels[f.stem] == s.object_ids[name]
        got = lab.labels == k
        assert (truth & got).sum() >= 0.85 * truth.sum()  # low points mix with the ground
        assert (got & ~truth).sum() <= 0.2 * truth.sum()
    assert lab.counts()["background"] == int((lab.labels == 0).sum())


def test_a_full_64_beam_scan_labels_well_under_a_second():
    rng = np.random.default_rng(0)
    # 120k points all around a lidar (x forward), as many as a 64-beam scan returns
    az = rng.uniform(-np.pi, np.pi, 120_000)
    r = rng.uniform(4.0, 40.0, len(az))
    pts = np.column_stack([r * np.cos(az), r * np.sin(az), rng.uniform(-1.7, 1.5, len(az))])
    camera = Camera(1242, 375, np.array([[721.5, 0, 620.5], [0, 721.5, 187.0], [0, 0, 1.0]]))
    T = np.linalg.inv(make_T(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [0.27, 0, -0.08]))
    mask = np.zeros((375, 1242), bool)
    mask[150:250, 500:750] = True
    c0 = time.process_time()
    lab = diffuse_labels(pts, camera, T, {"car": mask})
    cpu = time.process_time() - c0
    assert lab.in_view.sum() > 20_000 and (lab.labels == 1).sum() > 1000
    assert cpu < 1.0, f"{cpu:.2f} s of CPU for {len(pts)} points"


# ----------------------------------------------------------------------------- small exact scenes


def _toy() -> tuple[np.ndarray, Camera, np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """A box 4 m ahead of a wall at 10 m, seen by a 64x48 camera at the lidar's origin; the mask
    is the box's footprint grown by a pixel. Returns points, camera, T, masks, box flags."""
    camera = Camera(64, 48, np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]]))
    g = np.linspace(-0.5, 0.5, 21)
    bx, by = np.meshgrid(g, g)
    box = np.column_stack([bx.ravel(), by.ravel(), np.full(bx.size, 4.0)])
    w = np.linspace(-7.0, 7.0, 71)
    wx, wy = np.meshgrid(w, np.linspace(-5.0, 5.0, 51))
    wall = np.column_stack([wx.ravel(), wy.ravel(), np.full(wx.size, 10.0)])
    wall = wall[(np.abs(wall[:, 0]) > 1.6) | (np.abs(wall[:, 1]) > 1.6)]  # the box's shadow
    behind = np.array([[0.0, 0.0, -3.0], [0.1, 0.0, -0.5]])  # behind the camera
    far_side = np.array([[40.0, 0.0, 1.0]])  # in front, far outside the image
    points = np.vstack([box, wall, behind, far_side])
    is_box = np.r_[np.ones(len(box), bool), np.zeros(len(points) - len(box), bool)]
    uv, _ = camera.project(box)
    mask = np.zeros((48, 64), bool)
    c = np.rint(uv).astype(int)
    mask[c[:, 1].min() - 1 : c[:, 1].max() + 2, c[:, 0].min() - 1 : c[:, 0].max() + 2] = True
    return points, camera, np.eye(4), {"box": mask}, is_box


@pytest.mark.parametrize("labeller", [diffuse_labels, lookup_labels])
def test_toy_scene_points_behind_or_outside_are_unlabelled(labeller):
    points, camera, T, masks, is_box = _toy()
    lab = labeller(points, camera, T, masks)
    assert lab.names == ("box",)
    assert np.array_equal(lab.labels == 1, is_box)
    assert not lab.in_view[-3:].any() and (lab.labels[-3:] == 0).all()
    assert (lab.scores[-3:] == 0).all() and np.isnan(lab.uv_px[-3]).all()
    assert lab.counts() == {"background": int((~is_box).sum()), "box": int(is_box.sum())}


def test_toy_scene_nan_points_and_no_or_empty_masks():
    points, camera, T, masks, is_box = _toy()
    with_nan = np.vstack([points, [[np.nan, 0.0, 5.0]]])
    lab = diffuse_labels(with_nan, camera, T, masks)
    assert lab.labels[-1] == 0 and not lab.in_view[-1]
    none = diffuse_labels(points, camera, T, {})
    assert none.names == () and (none.labels == 0).all() and none.scores.shape == (len(points), 1)
    assert (lookup_labels(points, camera, T, {}).labels == 0).all()
    empty = {"box": masks["box"], "ghost": np.zeros((48, 64), bool)}
    lab = diffuse_labels(points, camera, T, empty)
    assert np.array_equal(lab.labels == 1, is_box) and not (lab.labels == 2).any()
    nothing = diffuse_labels(np.zeros((0, 3)), camera, T, masks)
    assert nothing.labels.shape == (0,) and nothing.scores.shape == (0, 2)


def test_overlapping_masks_lookup_takes_the_first():
    points, camera, T, masks, is_box = _toy()
    both = {"a": masks["box"], "b": masks["box"]}
    assert (lookup_labels(points, camera, T, both).labels[is_box] == 1).all()
    lab = diffuse_labels(points, camera, T, both)
    assert (lab.labels[is_box] > 0).all()
    assert np.allclose(lab.scores[is_box, 1], lab.scores[is_box, 2], atol=1e-5)


def test_bad_inputs_raise_typed_errors():
    points, camera, T, masks, _ = _toy()
    with pytest.raises(DatasetError, match=r"mask 'box' is 32x48 but the camera image is 64x48"):
        diffuse_labels(points, camera, T, {"box": masks["box"][:, :32]})
    with pytest.raises(DatasetError, match="mask 'box'"):
        lookup_labels(points, camera, T, {"box": np.zeros((48, 64, 3))})
    with pytest.raises(DatasetError, match=r"\(N, 3\)"):
        diffuse_labels(points[:, :2], camera, T, masks)
    bent = np.eye(4)
    bent[0, 0] = 2.0
    with pytest.raises(ConfigError, match="rigid"):
        lookup_labels(points, camera, bent, masks)
    with pytest.raises(ConfigError, match="unknown option"):
        LabelConfig.from_dict({"neighbours": 3})
    with pytest.raises(ConfigError, match="expected an integer"):
        LabelConfig.from_dict({"n_neighbors": "ten"})
    with pytest.raises(ConfigError, match="odd"):
        LabelConfig(pixel_kernel_px=4)
    assert LabelConfig.from_dict({"distance_scale_m": 1, "outlier_removal": False}) == (
        LabelConfig(distance_scale_m=1.0, outlier_removal=False)
    )


def test_infinite_weights_and_huge_kernels_are_config_errors():
    """An infinite weight once made the graph NaN: every point background, exit 0."""
    for key in ("pixel_weight", "self_weight", "distance_scale_m", "tolerance"):
        with pytest.raises(ConfigError, match="finite"):
            LabelConfig(**{key: float("inf")})
        with pytest.raises(ConfigError, match="finite"):
            LabelConfig.from_dict({key: float("nan")})
    with pytest.raises(ConfigError, match="must be <= 101"):
        LabelConfig(pixel_kernel_px=100001)  # once a 75 GiB allocation and a traceback


def test_set_values_in_exponent_notation_are_floats():
    # YAML 1.1 (PyYAML) reads "1e-3" as text; --set pixel_weight=1e-3 was "must be float"
    assert LabelConfig.from_dict({"pixel_weight": "1e-3", "tolerance": "2"}) == LabelConfig(
        pixel_weight=0.001, tolerance=2.0
    )
    with pytest.raises(ConfigError, match="expected a number"):
        LabelConfig.from_dict({"pixel_weight": "small"})
    assert LabelConfig.from_dict({"n_neighbors": "1e1"}).n_neighbors == 10
    with pytest.raises(ConfigError, match="expected an integer"):
        LabelConfig.from_dict({"n_neighbors": "1e-1"})


def test_draw_labels_colours_points_and_keeps_the_image_size():
    points, camera, T, masks, is_box = _toy()
    lab = lookup_labels(points, camera, T, masks)
    img = draw_labels(lab, camera, np.full((48, 64, 3), 200, np.uint8), masks)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    px = np.rint(np.nan_to_num(lab.uv_px, nan=-1.0)).astype(int)
    wall_px = [tuple(p) for p in px[~is_box & lab.in_view]]
    box_px = {tuple(p) for p in px[is_box]}
    corner = next(p for p in wall_px if p not in box_px and p[1] > 30 and p[0] > 45)
    assert tuple(img[corner[1], corner[0]]) == BACKGROUND_BGR
    centre = px[is_box][len(px[is_box]) // 2]
    assert tuple(img[centre[1], centre[0]]) == PALETTE_BGR[0]
    assert draw_labels(lab, camera).shape == (48, 64, 3)


# ----------------------------------------------------------------------------- CLI


def _run(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("labelsim")
    s = sim("paper", 4, images=True)
    write_simulation(s, out)
    return out, s


def test_cli_label_writes_clouds_labels_pngs_and_summary(simulated, tmp_path):
    root, s = simulated
    out = tmp_path / "labels"
    r = _run("label", root / "data", "--extrinsic", root / "truth.yaml", "--out", out)
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "labels.json").read_text())
    assert summary["labels"] == {"0": "background", "1": "object"} and summary["method"] == "ldls"
    for f, fs in zip(s.dataset.frames, summary["frames"], strict=True):
        labels = np.load(out / f"{f.stem}.labels.npy")
        cloud = read_point_cloud(out / f"{f.stem}.pcd")
        assert np.array_equal(cloud.field("label"), labels) and len(labels) == len(f.cloud)
        assert np.allclose(cloud.points, f.cloud.points, atol=1e-5)
        assert set(f.cloud.fields) <= set(cloud.fields)
        png = cv2.imread(str(out / f"{f.stem}.png"))
        assert png.shape == (s.dataset.camera.height, s.dataset.camera.width, 3)
        assert fs["points_per_label"]["object"] == int((labels == 1).sum())
        truth = s.labels[f.stem] == 1
        assert ((labels == 1) & truth).sum() >= 0.95 * truth.sum()


def test_cli_label_set_takes_exponent_notation(simulated, tmp_path):
    root, _ = simulated
    out = tmp_path / "labels"
    r = _run(
        "label", root / "data", "-e", root / "truth.yaml", "-o", out, "--set", "tolerance=1e-4"
    )
    assert r.exit_code == 0, r.output
    assert json.loads((out / "labels.json").read_text())["config"]["tolerance"] == 1e-4


def test_cli_label_reads_a_results_folder_lookup_and_ply(simulated, tmp_path):
    root, _ = simulated
    results = tmp_path / "res"
    results.mkdir()
    shutil.copy(root / "truth.yaml", results / "extrinsic.yaml")
    out = tmp_path / "o"
    r = _run(
        "label", root / "data", "-e", results, "-o", out, "--method", "lookup",
        "--cloud-format", "ply", "-q",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert r.output == ""
    stem = json.loads((out / "labels.json").read_text())["frames"][0]["files"]
    assert read_point_cloud(out / f"{stem}.ply").field("label") is not None


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--objects", "nope"], "no mask named nope"),
        (["--method", "magic"], "unknown --method"),
        (["--cloud-format", "las"], "unknown --cloud-format"),
        (["--set", "sigma=2"], "--set label.sigma: unknown option"),
        (["--set", "self_weight=.inf"], "must be finite"),
        (["--set", "pixel_kernel_px=100001"], "pixel_kernel_px: must be <= 101"),
    ],
)
def test_cli_label_bad_options_exit_2_with_one_line(simulated, tmp_path, extra, needle):
    root, _ = simulated
    out = tmp_path / "keep"
    out.mkdir()
    (out / "labels.json").write_text("good\n")
    r = _run("label", root / "data", "-e", root / "truth.yaml", "-o", out, *extra)
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.output
    assert (out / "labels.json").read_text() == "good\n"  # nothing overwritten


def test_cli_label_bad_extrinsic_exits_2(simulated, tmp_path):
    root, _ = simulated
    for ext, needle in (
        (tmp_path / "missing.yaml", "no such file"),
        (tmp_path, "without extrinsic.yaml"),
    ):
        r = _run("label", root / "data", "-e", ext, "-o", tmp_path / "o")
        assert r.exit_code == 2 and needle in r.output and len(r.output.strip().splitlines()) == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("T_cam_lidar: [[1, 2], [3]]\n")
    r = _run("label", root / "data", "-e", bad, "-o", tmp_path / "o")
    assert r.exit_code == 2 and str(bad) in r.output


# ----------------------------------------------------------------------------- real sample


@pytest.fixture(scope="module")
def calibanything_1():
    if not CALIBANYTHING_1.is_dir():
        pytest.skip("../shared/data/calibanything-ours/1 is not present")
    return read_calibanything(CALIBANYTHING_1, ["003", "004"])


def _extent(points: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(points, [2, 98], axis=0)
    return hi - lo


def test_real_frame_truck_and_car_are_compact_clusters(calibanything_1):
    ds = calibanything_1
    f, T = ds.frames[0], ds.T_cam_lidar_reference
    lab = diffuse_labels(f.cloud.points, ds.camera, T, f.masks)
    base = lookup_labels(f.cloud.points, ds.camera, T, f.masks)
    counts = lab.counts()
    assert counts["004"] >= 400 and counts["003"] >= 200, counts  # truck, car
    truck = f.cloud.points[lab.labels == 2]
    car = f.cloud.points[lab.labels == 1]
    # lidar x forward: the truck is ~30 m ahead on the left, the car ~22 m ahead on the right
    assert 25 < np.median(truck[:, 0]) < 40 and np.median(truck[:, 1]) > 2
    assert 18 < np.median(car[:, 0]) < 28 and np.median(car[:, 1]) < -1
    assert (_extent(truck) < [10.0, 3.5, 4.0]).all() and (_extent(truck) > 1.5).all()
    assert (_extent(car) < [5.5, 2.5, 2.2]).all() and (_extent(car) > 1.0).all()
    # the lookup also takes background seen past the vehicles' edges: deeper, looser clusters
    for k in (1, 2):
        depth_ldls = np.ptp(f.cloud.points[lab.labels == k, 0])
        depth_lookup = np.ptp(f.cloud.points[base.labels == k, 0])
        assert depth_lookup > depth_ldls + 5.0, (k, depth_ldls, depth_lookup)


def test_real_frame_cli_with_objects(tmp_path):
    if not CALIBANYTHING_1.is_dir():
        pytest.skip("../shared/data/calibanything-ours/1 is not present")
    from icpnp.dataset.extrinsic import write_extrinsic
    from icpnp.dataset.readers.calibanything import read_calib_txt

    write_extrinsic(tmp_path / "ref.yaml", read_calib_txt(CALIBANYTHING_1 / "calib.txt")[2])
    out = tmp_path / "out"
    r = _run(
        "label", CALIBANYTHING_1, "-e", tmp_path / "ref.yaml", "-o", out,
        "--objects", "003,004", "-q",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "labels.json").read_text())
    assert summary["labels"] == {"0": "background", "1": "003", "2": "004"}
    assert summary["points_per_label"]["004"] >= 400
    assert cv2.imread(str(out / "1.png")).shape == (1200, 1920, 3)


def test_cli_label_with_the_datasets_reference_extrinsic(simulated, tmp_path):
    root, _ = simulated
    # the simulated folder layout carries no reference: a clear error, not a default
    r = _run("label", root / "data", "-e", "reference", "-o", tmp_path / "o")
    assert r.exit_code == 2 and "no reference extrinsic" in r.output
    if not CALIBANYTHING_1.is_dir():
        pytest.skip("../shared/data/calibanything-ours/1 is not present")
    out = tmp_path / "ref"
    r = _run("label", CALIBANYTHING_1, "-e", "reference", "-o", out, "--objects", "003,004", "-q")
    assert r.exit_code == 0, r.output
    counts = json.loads((out / "labels.json").read_text())["points_per_label"]
    assert counts["004"] >= 400 and counts["003"] >= 200


def test_cli_label_refuses_an_object_named_background(tmp_path):
    import shutil

    s = sim("paper", 2, images=False)
    root = tmp_path / "d"
    write_simulation(s, root)
    data = root / "data"
    for f in sorted((data / "masks").glob("*.png")):
        (data / "masks" / f.stem).mkdir()
        shutil.move(f, data / "masks" / f.stem / "background.png")
    r = _run("label", data, "-e", root / "truth.yaml", "-o", tmp_path / "o")
    assert r.exit_code == 2 and "named 'background'" in r.output
