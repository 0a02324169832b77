"""The scene stage (issue #13): depth edges, image-edge tables, the scene term, and the stage's
refinement and refusals on simulated scenes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import numeric_jacobian, sim, truth_observations
from icpnp.calibrate import calibrate, solve
from icpnp.config import CalibrationConfig, override
from icpnp.config.calibration import SceneConfig
from icpnp.config.loader import load_section
from icpnp.errors import CalibrationError, ConfigError
from icpnp.geometry import perturb_T_cam_lidar, pose_error
from icpnp.residuals.scene import JointProblem, SceneEdgeTerm
from icpnp.scene import refine_scene
from icpnp.scene.edges import depth_edges
from icpnp.scene.image import (
    MAX_DISTANCE_PX,
    N_ORIENTATIONS,
    image_edges,
    orientation_bin,
    pyramid_scale,
    stack_lines,
    stack_tables,
)
from icpnp.silhouette import ScanGeometry
from icpnp.simulate.truth import texture_only
from icpnp.verdict import INFO, WARN

STEP_RAD = np.radians(0.2)
ELEV_DEG = np.arange(-10.0, 10.5, 1.0)


def box_scan() -> tuple[np.ndarray, np.ndarray, ScanGeometry, np.ndarray]:
    """A wall at 20 m (azimuth +-30 deg) with a box at 10 m in front of it (azimuth +-5 deg,
    elevation up to 3 deg), on a grid of 21 beams 1 deg apart and columns 0.2 deg apart. Returns
    the points, the ring field, the geometry and which points are the box."""
    cols = np.arange(-150, 151)
    az = cols * STEP_RAD
    el = np.radians(ELEV_DEG)
    A, E = np.meshgrid(az, el)
    B = np.broadcast_to(np.arange(len(el))[:, None], A.shape)
    box = (np.abs(A) <= np.radians(5.0) + 1e-9) & (np.radians(3.0) + 1e-9 >= E)
    r = np.where(box, 10.0, 20.0)
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
    pts = (d * r[..., None]).reshape(-1, 3)
    geo = ScanGeometry(el, STEP_RAD, np.zeros(len(el)), None, np.arange(len(el)))
    return pts, B.ravel().astype(np.int64), geo, box.ravel()


def test_depth_edges_outline_the_near_box_on_its_own_side():
    pts, ring, geo, box = box_scan()
    e = depth_edges(pts, geo, np.ones(len(pts), bool), ring, foreground=box)
    assert len(e) > 0
    assert np.allclose(e.range_m, 10.0)  # the near side only: the wall's shadow edge is no edge
    az = np.degrees(np.arctan2(e.points_lidar[:, 1], e.points_lidar[:, 0]))
    el = np.degrees(np.arcsin(e.points_lidar[:, 2] / np.linalg.norm(e.points_lidar, axis=1)))
    side = ~e.vertical
    # left and right: half-way between the box's last column (5.0 deg) and the wall's first
    assert np.allclose(np.abs(az[side]), 5.1, atol=1e-6)
    assert side.sum() == 2 * 14  # 14 beams cross the box (-10..3 deg), both sides
    # the top: half-way between the 3 and 4 deg beams, one per column of the box
    assert np.allclose(el[e.vertical], 3.5, atol=1e-6)
    assert e.vertical.sum() == 51
    assert not e.miss.any()
    el_side = np.radians(el[side])
    assert np.allclose(np.degrees(e.gap_rad[side]), 0.2 * np.cos(el_side), rtol=1e-3)
    assert np.allclose(np.degrees(e.gap_rad[e.vertical]), 1.0)
    # the far side's direction: outwards from the box
    out = e.toward_lidar - e.points_lidar
    assert np.all(np.sign(out[side, 1]) == np.sign(az[side]))
    assert np.all(out[e.vertical, 2] > 0)


def test_depth_edges_end_a_surface_at_misses_and_need_a_real_jump():
    pts, ring, geo, box = box_scan()
    keep = box  # the box alone in the scan: every side of it is a miss (sky, empty columns)
    e = depth_edges(pts[keep], geo, np.ones(keep.sum(), bool), ring[keep])
    assert len(e) and e.miss.all()
    assert np.allclose(
        np.abs(
            np.degrees(np.arctan2(e.points_lidar[~e.vertical, 1], e.points_lidar[~e.vertical, 0]))
        ),
        5.1,
    )
    # a step of 10 m at 10 m is an edge, not under a 12 m minimum jump
    e = depth_edges(pts, geo, np.ones(len(pts), bool), ring, min_jump_m=12.0, foreground=box)
    assert len(e) == 0


def test_orientation_bins_are_modulo_half_a_turn():
    n = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    b = orientation_bin(n)
    assert b[0] == b[1] == 0
    assert b[2] == b[3] == N_ORIENTATIONS // 2


def _step_image(u0: int = 100, h: int = 120, w: int = 200) -> np.ndarray:
    img = np.full((h, w), 40, np.uint8)
    img[:, u0:] = 200
    return img


def test_image_edges_and_oriented_tables_of_a_vertical_step():
    e = image_edges(_step_image(), blur_px=1.0)
    cols = np.nonzero(e.edges.any(axis=0))[0]
    assert cols.min() >= 98 and cols.max() <= 101
    assert set(np.unique(e.bins[e.edges])) == {0}  # the normal runs along u
    tables = e.tables()
    assert len(tables) == N_ORIENTATIONS
    assert abs(tables[0][60, 130] - 30.0) < 1.5
    assert np.all(tables[N_ORIENTATIONS // 2] == MAX_DISTANCE_PX)  # no edge runs along u
    # a coarse level finds the same edge, in its own (quarter-size) pixels
    assert [pyramid_scale(b) for b in (1.0, 2.0, 4.0, 8.0, 16.0)] == [1, 2, 4, 8, 8]
    c = image_edges(_step_image(), blur_px=4.0, scale=4)
    assert c.edges.shape == (30, 50) and c.scale == 4
    assert abs(np.nonzero(c.edges.any(axis=0))[0].mean() - 24.5) < 1.0


def test_edges_are_placed_between_pixels_and_measured_to_their_line():
    """A sharp step between pixels 99 and 100 lies at 99.5; Canny keeps pixel 99. The scene
    term measures to the edge's line through the sub-pixel place, signed."""
    img = _step_image()
    e = image_edges(img, blur_px=1.0)
    assert np.allclose(e.points_uv[:, 0], 99.5, atol=0.05)
    assert np.allclose(np.abs(e.normals_uv[:, 0]), 1.0, atol=1e-6)
    tables, lines = stack_lines([e], [{0}])
    from icpnp.camera import Camera

    cam = Camera(200, 120, np.array([[100.0, 0, 100.0], [0, 100.0, 60.0], [0, 0, 1]]))
    term = SceneEdgeTerm(
        np.zeros((1, 3)), np.zeros(1, np.int64), tables, cam, 1.0, 3.0, 1.0, 0, lines=lines
    )
    uv = np.array([[101.5, 40.0], [97.0, 60.3], [99.5, 20.0], [130.0, 50.0]])
    d, g = term.lookup(uv, np.zeros(4, np.int64))
    assert np.allclose(d[:3], [2.0, -2.5, 0.0], atol=1e-5)
    assert np.allclose(g[:3, 0], 1.0) and np.allclose(g[:3, 1], 0.0)
    assert abs(d[3] - 31.0) < 0.1  # beyond reach: the table's distance to the pixel (99)


def test_coarse_maps_are_whole_blocks_of_the_image():
    """A size the scale does not divide (KITTI's 375 rows): map pixel i is image pixels
    [k i, k i + k), so a step's place maps back to the image exactly, at every border."""
    for k in (2, 4, 8):
        img = _step_image(u0=1000, h=375, w=1242).T.copy()  # a horizontal step at row 1000
        img = np.ascontiguousarray(img[:1242, :375])
        c = image_edges(img, blur_px=float(k), scale=k)
        assert c.edges.shape == (1242 // k, 375 // k)
        rows = np.nonzero(c.edges.any(axis=1))[0]
        # the edge between image rows 999 and 1000, in map pixels: 1000 / k - 0.5
        assert abs(c.points_uv[:, 1].mean() - (1000 / k - 0.5)) < 0.3, (k, rows)


def test_tables_written_in_place_are_the_tables():
    s = sim("street", 0, images=True, n_frames=2)
    per = [image_edges(f.image, 1.0) for f in s.dataset.frames]
    bins = [{0, 3}, {1}]
    stack, lines = stack_lines(per, bins)
    for i, e in enumerate(per):
        for k, (t, near) in enumerate(e.tables_with_nearest(bins[i])):
            j = N_ORIENTATIONS * i + k
            a, n = int(stack.offset[j]), int(stack.width[j] * stack.height[j])
            assert t.shape == (int(stack.height[j]), int(stack.width[j]))
            assert np.array_equal(stack.sdf[a : a + n], t.ravel())
            assert np.array_equal(lines.nearest[a : a + n], near.ravel())
            assert lines.base[j] == sum(len(p.points_uv) for p in per[:i])
            if k not in bins[i]:
                assert t.shape == (2, 2) and np.all(t == MAX_DISTANCE_PX)
    # the nearest edge pixel of a table is one of that table's orientations, near the pixel
    t0, near0 = per[0].tables_with_nearest({0})[0]
    v, u = np.nonzero(t0 <= 3)
    idx = near0[v, u]
    assert np.all(np.isin(per[0].bins[per[0].edges][idx], [5, 0, 1]))
    gap = np.hypot(*(per[0].points_uv[idx] - np.c_[u, v]).T)
    assert gap.max() < 3 + 1.0


def test_a_turned_edge_looks_up_its_old_bins_table():
    from icpnp.scene.refine import _table_bins

    b = np.array([0, 1, 5, 2, 3])
    assert np.array_equal(_table_bins(b, None), b)
    # tables made of bins {0, 3}: 1 and 5 are 0's neighbours, 2 is 3's
    assert np.array_equal(_table_bins(b, {0, 3}), [0, 0, 0, 3, 3])
    # no table within one bin: its own (a placeholder, no pull)
    assert np.array_equal(_table_bins(np.array([3]), {0}), [3])
    from icpnp.camera import Camera

    e = image_edges(_step_image(), blur_px=1.0)
    tables, lines = stack_lines([e], [{0}])
    cam = Camera(200, 120, np.array([[100.0, 0, 100.0], [0, 100.0, 60.0], [0, 0, 1]]))
    term = SceneEdgeTerm(
        np.zeros((2, 3)), np.array([0, 3]), tables, cam, 1.0, 3.0, 1.0, 0, lines=lines
    )
    d, g = term.lookup(np.array([[150.0, 60.0], [150.0, 60.0]]), np.array([0, 3]))
    assert abs(d[0] - 50.5) < 1.0 and abs(g[0, 0] - 1.0) < 1e-6  # its table's distance
    assert d[1] == MAX_DISTANCE_PX and not g[1].any()  # a placeholder: no pull


def test_a_flat_image_has_no_edges():
    e = image_edges(np.full((50, 60, 3), 128, np.uint8), blur_px=2.0)
    assert not e.edges.any()


def _term(points, table, uv_scale: int = 1):
    s = sim("street", 0, images=True, n_frames=2)
    cam = s.dataset.camera
    img = s.dataset.frames[0].image
    per = image_edges(img, 2.0 * uv_scale, scale=uv_scale)
    tables = stack_tables([per])
    return s, SceneEdgeTerm(points, table, tables, cam, 1.5, 5.0, 0.7, 10, table_scale=uv_scale)


@pytest.mark.parametrize("level", [1, 2])
def test_scene_term_jacobian_matches_finite_differences(level):
    s = sim("street", 0, images=True, n_frames=2)
    T = s.T_cam_lidar_true
    rng = np.random.default_rng(1)
    # points in view 4-30 m ahead
    cam = s.dataset.camera
    uv = np.c_[rng.uniform(20, cam.width - 20, 300), rng.uniform(20, cam.height - 20, 300)]
    rays = cam.unproject(uv)
    pc = rays * rng.uniform(4, 30, (300, 1)) / rays[:, 2:3]
    R, t = T[:3, :3], T[:3, 3]
    pl = (pc - t) @ R
    _, term = _term(pl, rng.integers(0, N_ORIENTATIONS, 300), level)
    rows = term.linearize(T)
    num = numeric_jacobian(lambda X: term.linearize(X, False).r, T, 2e-5)
    live = np.abs(rows.J).sum(1) > 1e-9
    assert live.mean() > 0.5
    err = np.abs(num[live] - rows.J[live]).max(axis=1)
    scale = np.abs(rows.J[live]).max(axis=1) + 1e-9
    assert np.median(err / scale) < 0.05
    assert np.mean(err / scale < 0.2) > 0.85
    # the rows are the robustified, weighted distances: monotone in the distance
    d, ok = term.distances(T)
    r = np.abs(rows.r[ok])
    order = np.argsort(d[ok])
    assert np.all(np.diff(r[order]) >= -1e-9)
    assert term.nuisances(T).shape == (300, 10) and not term.nuisances(T).any()


def test_joint_problem_stacks_the_object_and_scene_rows():
    s = sim("street", 0, images=True, n_frames=2)
    obs = truth_observations(s)
    from icpnp.residuals import SilhouetteModel

    cfg = CalibrationConfig()
    T = s.T_cam_lidar_true
    objects = SilhouetteModel(obs, s.dataset.camera, cfg.objective).problem(T)
    pts = np.concatenate([o.points_lidar for o in obs])[:50]
    _, term = _term(pts, np.zeros(50, np.int64))
    joint = JointProblem(objects, [term])
    lo, lj = objects.linearize(T), joint.linearize(T)
    assert len(lj.r) == len(lo.r) + 50
    assert np.array_equal(lj.r[: len(lo.r)], lo.r)
    assert joint.n_points == objects.n_points + 50
    assert joint.nuisances(T).shape[0] == objects.nuisances(T).shape[0] + 50


# -- the stage on simulated scenes ------------------------------------------------------------


def _objects_result(s, cfg):
    obs = truth_observations(s)
    res = solve(obs, s.dataset.camera, s.T_cam_lidar_init, config=cfg)
    return obs, res


def test_scene_stage_improves_a_structured_scene():
    """Paper setup in a street (trees, poles, buildings, parked cars, lane markings, shadows):
    the objects alone leave the turn/shift ambiguity; the scene's far and near edges pin it."""
    cfg = CalibrationConfig()
    s = sim("street", 4, images=True, texture="noise")
    obs, res = _objects_result(s, cfg)
    out = refine_scene(s.dataset, obs, res.T_cam_lidar, cfg, res.mask_dilation_px or 0.0)
    before = pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
    after = pose_error(out.T_cam_lidar, s.T_cam_lidar_true)
    assert out.status == "refined", out.message()
    assert before.rotation_deg > 1.5  # the objects' turn/shift ambiguity
    # 2.69 deg, 17 cm -> 0.62 deg, 3.5 cm when written
    assert after.rotation_deg < 0.4 * before.rotation_deg, (after, before)
    assert after.translation_m < 0.4 * before.translation_m, (after, before)
    assert out.support_after > out.support_before
    assert out.support_after - out.chance >= cfg.scene.min_support
    assert "refined with 2 frames" in out.message()


def test_the_gate_refuses_no_match_and_no_gain():
    from icpnp.scene.refine import SceneOutcome, gate

    cfg = CalibrationConfig()  # min_support 0.12, min_matched 40
    assert gate(0.50, 0.60, 0.30, 1000, cfg) == "refined"
    assert gate(0.50, 0.40, 0.30, 1000, cfg) == "no-match"  # 10 points over chance
    assert gate(0.50, 0.60, 0.30, 100, cfg) == "no-match"  # 30 edges over chance
    assert gate(0.62, 0.60, 0.30, 1000, cfg) == "no-gain"  # fewer than at the start
    assert gate(0.60, 0.60, 0.30, 1000, cfg) == "refined"
    out = SceneOutcome(
        "no-gain", np.eye(4), support_before=0.62, support_after=0.6, chance=0.3, n_judged=1000
    )
    assert "matches fewer sharp depth edges than the objects' result" in out.message()


def test_the_result_does_not_depend_on_the_threads():
    s = sim("street", 4, images=True, texture="noise")
    one = override(CalibrationConfig(), {"scene.threads": 1})
    two = override(CalibrationConfig(), {"scene.threads": 2})
    obs, res = _objects_result(s, one)
    a = refine_scene(s.dataset, obs, res.T_cam_lidar, one, res.mask_dilation_px or 0.0)
    b = refine_scene(s.dataset, obs, res.T_cam_lidar, two, res.mask_dilation_px or 0.0)
    assert a.status == b.status == "refined"
    # the same work on the same data; BLAS calls made beside other threads' may round
    # differently (1e-13 m here)
    assert np.allclose(a.T_cam_lidar, b.T_cam_lidar, rtol=0, atol=1e-9)
    assert a.levels == b.levels


def test_an_error_in_a_frames_tables_drops_the_queued_levels(monkeypatch):
    import time

    import icpnp.scene.refine as refine

    calls = []

    def broken(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("broken tables")
        time.sleep(0.2)
        raise RuntimeError("a later one")

    monkeypatch.setattr(refine, "frame_tables", broken)
    s = sim("street", 4, images=True, texture="noise")
    cfg = override(CalibrationConfig(), {"scene.threads": 2})
    obs, res = _objects_result(s, cfg)
    with pytest.raises(RuntimeError, match="broken tables"):
        refine_scene(s.dataset, obs, res.T_cam_lidar, cfg)
    assert len(calls) < 2 * len(cfg.scene.blur_px)  # 2 frames x 4 levels were queued


def test_scene_threads_follow_the_config_then_omp(monkeypatch):
    from icpnp.scene.refine import scene_threads

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert scene_threads(CalibrationConfig()) == 1
    assert scene_threads(override(CalibrationConfig(), {"scene.threads": 3})) == 3
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert 1 <= scene_threads(CalibrationConfig()) <= 4


def test_scene_stage_leaves_a_structureless_scene_alone():
    cfg = CalibrationConfig()
    s = sim("paper", 1, images=True, n_trees=0, person_behind=False, texture="noise")
    obs, res = _objects_result(s, cfg)
    out = refine_scene(s.dataset, obs, res.T_cam_lidar, cfg, res.mask_dilation_px or 0.0)
    assert out.status == "no-structure"
    assert np.array_equal(out.T_cam_lidar, res.T_cam_lidar)
    assert "nothing to work with" in out.message()


def test_texture_only_edges_do_not_move_the_result():
    """Images whose edges are texture only (stripes across the whole frame, plus the true
    objects' own outline): they match the scan's depth edges no better than chance."""
    cfg = CalibrationConfig()
    s = sim("street", 4, images=True, texture="noise")
    obs, res = _objects_result(s, cfg)
    ds = texture_only(s.dataset)
    out = refine_scene(ds, obs, res.T_cam_lidar, cfg, res.mask_dilation_px or 0.0)
    assert out.status == "no-match", out.message()
    assert np.array_equal(out.T_cam_lidar, res.T_cam_lidar)
    assert out.support_after - out.chance < cfg.scene.min_support
    assert "do not show the scan's depth edges" in out.message()


def test_another_scenes_images_do_not_move_the_result():
    cfg = CalibrationConfig()
    s = sim("street", 4, images=True, texture="noise")
    other = sim("street", 5, images=True, texture="noise")
    obs, res = _objects_result(s, cfg)
    frames = [
        dataclasses.replace(f, image=g.image)
        for f, g in zip(s.dataset.frames, other.dataset.frames, strict=True)
    ]
    ds = dataclasses.replace(s.dataset, frames=frames)
    out = refine_scene(ds, obs, res.T_cam_lidar, cfg, res.mask_dilation_px or 0.0)
    assert out.status == "no-match", out.message()
    assert np.array_equal(out.T_cam_lidar, res.T_cam_lidar)


def test_calibrate_runs_the_scene_stage_and_checks_its_agreement():
    s = sim("street", 3, images=True, texture="noise")
    res = calibrate(s.dataset, s.T_cam_lidar_init)
    assert res.scene["status"] == "refined"
    e = pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
    assert e.rotation_deg < 0.6 and e.translation_m < 0.03, e
    assert "objects_only" in res.scene and "scene" in res.timings_s
    names = {c.code for c in res.checks}
    assert {"scene", "scene-agreement"} <= names
    # the objects' one-distance ambiguity is what the scene resolves: no longer a warning
    (one,) = [c for c in res.checks if c.code == "one-depth"]
    assert one.level == INFO and "scene stage's edges resolve it" in one.message
    assert res.to_dict()["scene"]["status"] == "refined"
    # the joint covariance is tighter than the objects' alone on the ambiguous axes
    so = np.r_[res.scene["objects_only"]["sigma_rpy_deg"]]
    assert np.all(np.asarray(res.uncertainty.sigma_rpy_deg) <= so + 1e-12)
    # off: the objects' result, exactly
    off = calibrate(
        s.dataset,
        s.T_cam_lidar_init,
        config=override(CalibrationConfig(), {"scene": {"mode": "off"}}),
    )
    assert not off.scene
    assert np.allclose(off.T_cam_lidar, res.scene["objects_only"]["T_cam_lidar"])


def test_scene_mode_on_without_images_is_an_error():
    s = sim("paper", 0)  # no images
    cfg = override(CalibrationConfig(), {"scene": {"mode": "on"}})
    with pytest.raises(CalibrationError, match="no frame has an image"):
        calibrate(s.dataset, s.T_cam_lidar_init, config=cfg)


def test_scene_agreement_warns_and_names_both_results():
    from icpnp.scene.refine import agreement

    s = sim("street", 3, images=True, texture="noise")
    res = calibrate(s.dataset, s.T_cam_lidar_init)
    far = dataclasses.replace(
        res, T_cam_lidar=perturb_T_cam_lidar(res.T_cam_lidar, [2.0, 0, 0], [0, 0, 0])
    )
    (c,) = agreement(res, far, 3.0)
    assert c.level == WARN and "scene rpy" in c.message and "objects only rpy" in c.message
    (c,) = agreement(res, res, 3.0)
    assert c.level == INFO


def test_scene_config_reads_tuples_and_rejects_bad_values():
    cfg = load_section(SceneConfig, {"blur_px": [6, 3, 1.5]}, "scene")
    assert cfg.blur_px == (6.0, 3.0, 1.5)
    with pytest.raises(ConfigError, match="blur_px"):
        load_section(SceneConfig, {"blur_px": ["a"]}, "scene")
    with pytest.raises(ConfigError, match="mode"):
        load_section(SceneConfig, {"mode": "sometimes"}, "scene")


def test_subsampled_edges_keep_their_outlines_weight():
    """An outline counts the same whether a frame's edges were subsampled or not."""
    from icpnp.scene.refine import _weight, frame_edges

    cfg = CalibrationConfig()
    s = sim("street", 4, images=True, texture="noise")
    f = s.dataset.frames[0]
    full = frame_edges(f, s.dataset.camera, s.T_cam_lidar_true, cfg, [])
    assert full is not None and full.n_found == len(full.edges) > 100
    few = override(cfg, {"scene": {"max_edges_per_frame": len(full.edges) // 4}})
    part = frame_edges(f, s.dataset.camera, s.T_cam_lidar_true, few, [])
    assert part is not None and len(part.edges) == len(full.edges) // 4
    w_full = _weight(full, s.dataset.camera, cfg).sum()
    w_part = _weight(part, s.dataset.camera, cfg).sum()
    assert abs(w_part / w_full - 1.0) < 0.15
