"""The paper's keypoint method (Sec. 3.2): footprint rendering, lifting, convergence, give-up."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from conftest import sim, truth_observations, verify_result
from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig, KeypointConfig, override
from icpnp.errors import ConfigError
from icpnp.footprint import footprint_mask, render_footprint
from icpnp.geometry import make_T, perturb_T_cam_lidar, pose_error, transform_points
from icpnp.matching import MaskField
from icpnp.methods.keypoints import (
    detect_in_roi,
    lift_keypoints,
    match_observation,
    observed_image,
    solve_keypoints,
)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _in_image(fp, shape):
    """The footprint canvas pasted into an image of the given shape."""
    out = np.zeros(shape, bool)
    vv, uu = np.nonzero(fp.image > 0)
    uu, vv = uu + fp.origin_uv[0], vv + fp.origin_uv[1]
    ok = (uu >= 0) & (uu < shape[1]) & (vv >= 0) & (vv < shape[0])
    out[vv[ok], uu[ok]] = True
    return out


def test_the_cell_footprint_covers_the_mask_at_the_truth():
    s = sim("spread", 0, n_frames=4)
    cam = s.dataset.camera
    ious = []
    for o in truth_observations(s):
        fp = _in_image(render_footprint(o, cam, s.T_cam_lidar_true), o.mask.shape)
        area = fp.sum() / o.mask.sum()
        assert 0.9 < area < 1.15, f"{o.label}: footprint/mask area {area:.2f}"
        ious.append(_iou(fp, o.mask))
        # the quality report's footprint is this rendering, cut to the image
        assert np.array_equal(footprint_mask(o, cam, s.T_cam_lidar_true), fp)
    # far objects are sampled coarsely: their outlines are a beam gap from the cells' edges
    assert min(ious) > 0.7 and np.mean(ious) > 0.8, ious


def test_a_ray_lifted_keypoint_projects_back_onto_itself():
    s = sim("spread", 1, n_frames=2)
    o, cam = truth_observations(s)[0], s.dataset.camera
    T = perturb_T_cam_lidar(s.T_cam_lidar_true, (2.0, -1.0, 3.0), (0.05, 0.0, -0.05))
    fp = render_footprint(o, cam, T)
    uv = fp.uv_px[:10] + np.array([1.7, -2.3])
    P, ok = lift_keypoints(uv, fp, o, cam, T, "ray", 20.0)
    assert ok.all()
    back, _ = cam.project(transform_points(T, P))
    np.testing.assert_allclose(back, uv, atol=1e-6)
    _, ok_far = lift_keypoints(uv + 500.0, fp, o, cam, T, "ray", 20.0)
    assert not ok_far.any(), "keypoints far from every return must not be lifted"


def test_matches_at_the_truth_are_where_the_points_project():
    s = sim("spread", 2, n_frames=4)
    cam, cfg = s.dataset.camera, KeypointConfig()
    errors = []
    for o in truth_observations(s):
        observed = detect_in_roi(observed_image(o), cfg, cfg.detector)
        m = match_observation(o, cam, s.T_cam_lidar_true, cfg, cfg.detector, observed)
        uv, _ = cam.project(transform_points(s.T_cam_lidar_true, m.points_lidar[m.inliers]))
        errors.append(np.linalg.norm(uv - m.uv_observed_px[m.inliers], axis=1))
    err = np.concatenate(errors)
    assert len(err) >= 20
    # the lidar samples the outline every beam gap (~15 px at 3 m): a few pixels per keypoint
    assert np.median(err) < 5.0, f"median keypoint error {np.median(err):.1f} px"


@pytest.mark.parametrize("seed", [0, 4])
def test_converges_from_a_moderate_error(seed):
    s = sim("spread", seed, n_frames=6)
    T0 = perturb_T_cam_lidar(s.T_cam_lidar_true, (3.0, -3.0, 3.0), (0.06, -0.06, 0.06))
    res = solve(truth_observations(s), s.dataset.camera, T0, "keypoints")
    e0, e = pose_error(T0, s.T_cam_lidar_true), pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
    assert res.method == "keypoints" and res.converged, res.history[-3:]
    assert res.start["mode"] == "given"
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 1.0, 0.04)
    assert e.rotation_deg < e0.rotation_deg / 5 and e.translation_m < e0.translation_m / 2.5
    assert res.history[-1]["step_px"] < KeypointConfig().tol_px


def test_converges_when_no_footprint_touches_its_mask():
    """Keypoints match wherever the footprint lands: no overlap is needed (unlike Closest)."""
    s = sim("spread", 0, n_frames=6)
    obs, cam = truth_observations(s), s.dataset.camera
    T0 = perturb_T_cam_lidar(s.T_cam_lidar_true, (0.0, 10.0, 15.0), (0.0, 0.1, 0.1))
    for o in obs:
        assert not (_in_image(render_footprint(o, cam, T0), o.mask.shape) & o.mask).any()
    trace = solve_keypoints(obs, cam, T0, KeypointConfig())
    assert trace.converged, trace.message
    verify_result(trace.T_cam_lidar, s.T_cam_lidar_true, 1.0, 0.04)


def test_masks_unlike_the_footprints_give_up_instead_of_a_wrong_result():
    s = sim("spread", 3, n_frames=4)
    obs, cam = truth_observations(s), s.dataset.camera
    discs = []
    for k, o in enumerate(obs):
        m = np.zeros((cam.height, cam.width), np.uint8)
        cv2.circle(m, (80 + 60 * k, 400), 25, 1, -1)
        discs.append(replace(o, field=MaskField.from_mask(m.astype(bool))))
    T0 = perturb_T_cam_lidar(s.T_cam_lidar_true, (2.0, -2.0, 2.0), (0.05, -0.05, 0.05))
    r = solve(discs, cam, T0, "keypoints")  # a FAIL with the reason, not a bad-input error
    assert r.verdict == "FAIL" and not r.converged
    assert any(c.code == "not-converged" and "keypoint matches" in c.message for c in r.checks)


def test_a_guess_that_loses_the_object_gives_up():
    s = sim("spread", 3, n_frames=2)
    R = s.T_cam_lidar_true[:3, :3]
    T_back = make_T(np.diag([-1.0, 1.0, -1.0]) @ R, s.T_cam_lidar_true[:3, 3])  # looks backwards
    r = solve(truth_observations(s), s.dataset.camera, T_back, "keypoints")
    assert r.verdict == "FAIL" and "keypoint matches" in " ".join(r.quality_reasons)


def test_keypoint_options_are_config_fields():
    cfg = CalibrationConfig.from_dict({"keypoints": {"detector": "orb", "affine_premap": False}})
    assert cfg.keypoints.detector == "orb"
    with pytest.raises(ConfigError, match=r"keypoints\.detectr: unknown option"):
        CalibrationConfig.from_dict({"keypoints": {"detectr": "orb"}})
    with pytest.raises(ConfigError, match=r"keypoints\.detector: .akaze. is not one of sift"):
        override(CalibrationConfig(), {"keypoints.detector": "akaze"})
