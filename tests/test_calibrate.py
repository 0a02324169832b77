"""The ICPnP core: convergence of every method, the depth drift, weak geometry, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import sim, truth_observations, verify_result
from icpnp.calibrate import calibrate, solve
from icpnp.errors import CalibrationError, ConfigError
from icpnp.geometry import make_T, perturb_T_cam_lidar, pose_error
from icpnp.observations import make_observation
from icpnp.silhouette import ScanGeometry


def _perturbed(s, rpy=(2.0, -2.0, 2.0), t=(0.05, -0.05, 0.05)):
    return perturb_T_cam_lidar(s.T_cam_lidar_true, rpy, t)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_converges_from_the_papers_initial_error(seed):
    s = sim("spread", seed, n_frames=4)
    res = solve(truth_observations(s), s.dataset.camera, s.T_cam_lidar_init)
    e0 = pose_error(s.T_cam_lidar_init, s.T_cam_lidar_true)
    assert e0.rotation_deg > 60  # 45 deg on each axis
    assert res.converged and res.quality_ok, res.quality_reasons
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 0.6, 0.03)


def test_default_converges_without_any_guess():
    s = sim("spread", 3, n_frames=4)
    res = solve(truth_observations(s), s.dataset.camera, None)  # nominal mounting, no offset
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 0.6, 0.03)


def test_mounting_search_finds_a_camera_looking_sideways():
    # the camera looks along lidar +y (left); the nominal forward mounting is 90 deg off
    s = sim("spread", 4, n_frames=4, camera_rpy_deg=(0.0, 0.0, 90.0), person_behind=False)
    res = solve(truth_observations(s), s.dataset.camera, None, mounting="all")
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 0.6, 0.03)


@pytest.mark.parametrize("method", ["closest", "closest-affine", "default"])
def test_each_method_converges_from_a_moderate_error(method):
    s = sim("spread", 5, n_frames=6)
    T0 = _perturbed(s)
    res = solve(truth_observations(s), s.dataset.camera, T0, method, start="given")
    e0 = pose_error(T0, s.T_cam_lidar_true)
    e = pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
    assert e.rotation_deg < 0.5 * e0.rotation_deg
    assert res.history, "no iteration recorded"


def test_closest_drifts_along_the_optical_axis_and_default_does_not():
    """The paper's flaw: points inside a filled mask cost nothing, so the object may recede."""
    drift = {"closest": [], "default": []}
    for seed in range(4):
        s = sim("spread", seed, n_frames=4)
        obs = truth_observations(s)
        for method in drift:
            res = solve(obs, s.dataset.camera, _perturbed(s), method, start="given")
            e = pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
            drift[method].append(e.translation_cam_m[2])
    closest, default = np.abs(drift["closest"]), np.abs(drift["default"])
    assert np.median(closest) > 0.05, f"closest did not drift: {closest}"
    assert np.all(np.asarray(drift["closest"]) > 0), "the drift is away from the camera"
    assert np.median(default) < 0.015 and default.max() < 0.03, f"default drifted: {default}"


def test_several_objects_in_one_frame_count_as_observations():
    s = sim("multi", 0, n_frames=1, n_objects=3)
    obs = truth_observations(s)
    assert len(obs) == 3 and len({o.frame for o in obs}) == 1
    res = solve(obs, s.dataset.camera, s.T_cam_lidar_init)
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 1.5, 0.08)


def test_weak_geometry_is_reported():
    same_depth = sim("spread", 1, n_frames=2, depth_range_m=(3.5, 3.5))
    res = solve(
        truth_observations(same_depth),
        same_depth.dataset.camera,
        same_depth.T_cam_lidar_true,
        start="given",
    )
    assert any("weak geometry" in w for w in res.warnings), res.warnings
    good = sim("spread", 1, n_frames=8)
    res = solve(truth_observations(good), good.dataset.camera, good.T_cam_lidar_true, start="given")
    assert not any("weak geometry" in w for w in res.warnings), res.warnings


def test_single_observation_is_flagged():
    s = sim("spread", 2, n_frames=1)
    res = solve(truth_observations(s), s.dataset.camera, s.T_cam_lidar_true, start="given")
    assert any("only one observation" in w for w in res.warnings)


def test_result_turned_away_from_the_mounting_fails_its_quality_check():
    # the object really is behind the lidar, but the user says the camera looks forward
    s = sim("spread", 6, n_frames=4, camera_rpy_deg=(0.0, 0.0, 180.0), person_behind=False)
    res = solve(truth_observations(s), s.dataset.camera, None, mounting="front")
    assert not res.quality_ok
    assert any("turned" in r for r in res.quality_reasons)


def test_calibrate_from_a_dataset_with_object_clouds():
    s = sim("spread", 7, n_frames=4, object_clouds=True)
    res = calibrate(s.dataset, s.T_cam_lidar_init)
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 0.6, 0.03)
    assert set(res.timings_s) >= {"observations", "hypotheses", "solve", "quality"}


# ---------------------------------------------------------------- bad input
def _one_obs(**kw):
    s = sim("paper", 0)
    f = s.dataset.frames[0]
    pts = s.object_points(f.stem, "object")
    args = dict(
        frame=f.stem,
        name="object",
        points_lidar=pts,
        mask=f.masks["object"],
        camera=s.dataset.camera,
        geometry=ScanGeometry.from_cloud(f.cloud),
    )
    args.update(kw)
    return make_observation(**args)


def test_empty_mask_is_a_clear_error():
    s = sim("paper", 0)
    with pytest.raises(CalibrationError, match="mask is empty"):
        _one_obs(mask=np.zeros_like(s.dataset.frames[0].masks["object"]))


def test_too_few_points_is_a_clear_error():
    s = sim("paper", 0)
    with pytest.raises(CalibrationError, match="only 5 object points"):
        _one_obs(points_lidar=s.object_points("000000", "object")[:5])


def test_nan_points_and_wrong_mask_size_are_clear_errors():
    s = sim("paper", 0)
    pts = s.object_points("000000", "object").copy()
    pts[0, 0] = np.nan
    with pytest.raises(CalibrationError, match="NaN"):
        _one_obs(points_lidar=pts)
    with pytest.raises(CalibrationError, match="mask is 10x10"):
        _one_obs(mask=np.ones((10, 10), bool))


def test_object_outside_the_image_fails_the_quality_check():
    # points of a wall far to the left, 90 degrees away from the mask's direction
    s = sim("paper", 0)
    o = _one_obs()
    wall = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, 20), [8.0], np.linspace(-0.5, 0.5, 10)), -1)
    o2 = _one_obs(points_lidar=wall.reshape(-1, 3), frame="000001")
    res = solve([o, o2], s.dataset.camera, s.T_cam_lidar_true, start="given")
    assert not res.quality_ok


def test_bad_options_are_config_errors():
    s = sim("paper", 0)
    obs = truth_observations(s)
    with pytest.raises(ConfigError, match="unknown method"):
        solve(obs, s.dataset.camera, None, "magic")
    with pytest.raises(ConfigError, match="rigid"):
        solve(obs, s.dataset.camera, make_T(np.eye(3) * 2, np.zeros(3)))
    with pytest.raises(ConfigError, match="mounting"):
        solve(obs, s.dataset.camera, None, mounting="sideways")
    with pytest.raises(CalibrationError):
        solve([], s.dataset.camera)


@pytest.mark.parametrize("pnp", ["iterative", "sqpnp", "ransac"])
def test_the_papers_closest_with_each_pnp_solver(pnp):
    from icpnp.config import CalibrationConfig, override

    s = sim("spread", 9, n_frames=6)
    T0 = _perturbed(s, rpy=(1.0, -1.0, 1.0), t=(0.03, -0.03, 0.03))
    res = solve(
        truth_observations(s),
        s.dataset.camera,
        T0,
        "closest",
        start="given",
        config=override(CalibrationConfig(), {"closest.pnp": pnp, "solver.max_iterations": 15}),
    )
    e0, e = pose_error(T0, s.T_cam_lidar_true), pose_error(res.T_cam_lidar, s.T_cam_lidar_true)
    assert e.rotation_deg < e0.rotation_deg
    assert len(res.history) >= 2 and all("cost_px" in h for h in res.history)
