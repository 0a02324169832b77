"""The verdict and its checks: each warning fires on a simulated case built to trigger it and stays
silent on a good case; a wrong result is FAIL, never PASS; the reported sigmas are honest."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig, QualityConfig
from icpnp.geometry import invert_T
from icpnp.matching import MaskField
from icpnp.observations import Observation
from icpnp.quality import ObservationReport, Uncertainty
from icpnp.quality.checks import FAIL, INFO, WARN, data_checks, result_checks, verdict_of
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import truth_observations


def _solve(sim, obs, **kw):
    return solve(obs, sim.dataset.camera, sim.T_cam_lidar_true, start="given", **kw)


def _codes(result, level=None):
    return {c.code for c in result.checks if level is None or c.level == level}


def _shift_mask(o: Observation, dx: int, dy: int = 0) -> Observation:
    mask = np.roll(np.roll(o.mask, dx, axis=1), dy, axis=0)
    return replace(o, field=MaskField.from_mask(mask))


@pytest.fixture(scope="module")
def good():
    sim = simulate(named_scenario("spread", images=False), seed=0)
    obs = truth_observations(sim)
    return sim, obs, _solve(sim, obs)


def test_a_good_case_passes_silently(good):
    _, _, r = good
    assert r.verdict == "PASS", r.checks
    assert not _codes(r, WARN) and not _codes(r, FAIL)
    assert verdict_of([]) == "PASS"


def test_one_observation_warns_and_names_it(good):
    sim, obs, _ = good
    r = _solve(sim, obs[:1])
    assert "few-observations" in _codes(r)
    assert obs[0].label in " ".join(r.warnings + r.quality_reasons)


def test_far_small_object_warns():
    sim = simulate(named_scenario("paper", images=False, depth_range_m=(14.0, 15.0)), seed=1)
    r = _solve(sim, truth_observations(sim))
    assert {"small-object", "far-object"} <= _codes(r, WARN)
    assert r.verdict in ("WARN", "FAIL")


def test_far_frame_among_near_ones_is_only_noted(good):
    sim, obs, _ = good
    far = [
        o for o in obs if np.median(np.linalg.norm(o.points_lidar, axis=1)) > 5.0
    ]  # the spread scene has frames out to 6 m
    cfg = CalibrationConfig(quality=QualityConfig(min_object_rings=5))
    r = _solve(sim, obs, config=cfg)
    if far:
        assert "far-object" in _codes(r, INFO) and "far-object" not in _codes(r, WARN)


def test_all_at_one_depth_warns():
    sim = simulate(
        named_scenario("spread", images=False, n_frames=3, depth_range_m=(3.5, 3.5)), seed=0
    )
    r = _solve(sim, truth_observations(sim))
    assert "one-depth" in _codes(r, WARN)


def test_all_in_one_image_region_warns(good):
    sim, obs, _ = good
    # the same view three times over (one region, one depth, no motion)
    copies = [replace(obs[0], frame=f"copy{k}") for k in range(3)]
    checks = {
        c.code: c
        for c in data_checks(copies, _reports(sim, copies), sim.dataset.camera, QualityConfig())
    }
    assert {"one-region", "one-depth", "little-motion"} <= set(checks)
    assert checks["little-motion"].level == WARN
    assert "copy1 vs copy0" in checks["little-motion"].message


def test_a_repeated_frame_among_moving_ones_is_noted(good):
    sim, obs, _ = good
    checks = data_checks(
        [*obs, replace(obs[2], frame="zz-repeat")],
        _reports(sim, [*obs, obs[2]]),
        sim.dataset.camera,
        QualityConfig(),
    )
    motion = [c for c in checks if c.code == "little-motion"]
    assert motion and motion[0].level == INFO and "zz-repeat" in motion[0].message


def _reports(sim, obs):
    from icpnp.quality import observation_report

    return [observation_report(o, sim.dataset.camera, sim.T_cam_lidar_true, 1.0) for o in obs]


def test_a_mask_that_disagrees_with_the_lidar_shape_is_named(good):
    sim, obs, _ = good
    o = obs[3]
    blob = o.mask.copy()
    rows, cols = np.nonzero(o.mask)
    h = rows.max() - rows.min()
    blob[max(rows.min() - 2 * h, 0) : rows.min(), cols.min() : cols.max()] = True  # doubled up
    bad = [*obs[:3], replace(o, field=MaskField.from_mask(blob)), *obs[4:]]
    r = _solve(sim, bad)
    assert "mask-shape" in _codes(r, WARN)
    msg = next(c.message for c in r.checks if c.code == "mask-shape")
    assert o.label in msg and not any(p.label in msg for p in obs if p is not o)


def test_an_outlier_frame_is_named(good):
    sim, obs, r_good = good
    bad = list(obs)
    bad[5] = _shift_mask(obs[5], 9, 4)
    r = _solve(sim, bad)
    assert "outlier" in _codes(r, WARN)
    msg = next(c.message for c in r.checks if c.code == "outlier")
    assert obs[5].label in msg
    assert "outlier" not in _codes(r_good)


def test_a_wrong_local_minimum_is_fail_not_pass():
    # the paper's closest from its 45 deg start stops in a wrong minimum (0% converge, Table 2)
    sim = simulate(named_scenario("paper", images=False), seed=0)
    obs = truth_observations(sim)
    r = solve(obs, sim.dataset.camera, sim.T_cam_lidar_init, "closest")
    err = Rotation.from_matrix((invert_T(sim.T_cam_lidar_true) @ r.T_cam_lidar)[:3, :3]).magnitude()
    assert np.degrees(err) > 10
    assert r.verdict == "FAIL" and not r.quality_ok
    assert _codes(r, FAIL) & {"low-iou", "edge-residual", "not-converged", "out-of-image"}


def test_undetermined_extrinsic_fails():
    sim = simulate(named_scenario("paper", images=False, depth_range_m=(9.0, 9.5)), seed=2)
    obs = truth_observations(sim)[:1]
    r = _solve(sim, obs)
    assert "undetermined" in _codes(r, FAIL) and r.verdict == "FAIL"


def test_sigmas_match_the_spread_over_repeated_noise():
    """Errors over repeated simulated noise divided by the reported sigmas: RMS within 1.5x of 1
    (benchmarks/uncertainty.py runs more cases and seeds)."""
    ratios = []
    for seed in range(8):
        sim = simulate(named_scenario("spread", images=False, n_frames=4), seed=100 + seed)
        r = _solve(sim, truth_observations(sim))
        E = invert_T(sim.T_cam_lidar_true) @ r.T_cam_lidar
        err = np.r_[Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]]
        ratios.append(err / np.sqrt(np.diag(np.array(r.uncertainty.covariance))))
    rms = float(np.sqrt(np.mean(np.square(ratios))))
    assert 1 / 1.5 < rms < 1.5, rms


def test_bootstrap_agrees_on_good_data_and_not_on_inconsistent_masks(good):
    from icpnp.quality import bootstrap_spread

    sim, obs, r = good
    cam, cfg = sim.dataset.camera, CalibrationConfig()
    b = bootstrap_spread(obs, cam, r.T_cam_lidar, cfg.objective, cfg.solver, r.uncertainty, 20)
    assert b["samples"] == 20 and b["observations"] == len(obs)
    assert max(b["ratio"]) < 2.5, b["ratio"]
    shifts = {1: (-8, 6), 4: (8, 6), 6: (-8, 6)}
    bad = [_shift_mask(o, *shifts[i]) if i in shifts else o for i, o in enumerate(obs)]
    rb = _solve(sim, bad)
    bb = bootstrap_spread(bad, cam, rb.T_cam_lidar, cfg.objective, cfg.solver, rb.uncertainty, 20)
    assert max(bb["ratio"]) > 3.0 and max(bb["ratio"]) > 1.5 * max(b["ratio"]), bb["ratio"]


def _report(iou: float = 0.8, ratio: float = 1.0) -> ObservationReport:
    return ObservationReport("f0", "object", 100, 30, iou, 2.0, ratio, 0.98, 0.3, 1.0)


def _unc(sigma_rpy_deg, sigma_cam_xyz_m) -> Uncertainty:
    return Uncertainty(
        tuple(sigma_rpy_deg),
        tuple(sigma_cam_xyz_m),
        tuple(sigma_cam_xyz_m),
        {"between": ["yaw", "y"], "coefficient": 0.1},
        1.0,
        np.eye(6).tolist(),
    )


@pytest.mark.parametrize(
    ("rpy", "xyz"),
    [
        ((np.nan, 0.1, 0.1), (0.01, 0.01, 0.01)),
        ((0.1, 0.1, 0.1), (0.01, np.nan, 0.01)),
        ((0.1, np.nan, 0.1), (0.01, 0.01, 0.01)),  # max() and ">" let NaN through
    ],
)
def test_a_nan_sigma_is_undetermined_not_pass(rpy, xyz):
    T = np.eye(4)
    ok = result_checks([_report()], _unc((0.1,) * 3, (0.01,) * 3), T, T, True, QualityConfig())
    assert verdict_of(ok) == "PASS", ok
    checks = result_checks([_report()], _unc(rpy, xyz), T, T, True, QualityConfig())
    assert "undetermined" in {c.code for c in checks} and verdict_of(checks) == "FAIL"


def test_a_camera_metres_from_the_guess_fails_and_a_real_rig_offset_does_not():
    """SUSTech's front camera from its nominal axes once ended 5.5 m off with a WARN; the
    camera centre (-R^T t) moved from the guess's is what the check measures, not t itself."""
    from icpnp.geometry import make_T

    T0, unc, cfg = np.eye(4), _unc((0.1,) * 3, (0.01,) * 3), QualityConfig()
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    near = make_T(R, -R @ np.array([0.9, 0.3, -0.2]))  # KITTI-360's 0.98 m: fine
    far = make_T(R, -R @ np.array([-3.2, -1.1, 4.1]))
    turned_only = make_T(R, np.zeros(3))
    for T in (near, turned_only):
        assert "init-offset" not in {
            c.code for c in result_checks([_report()], unc, T, T0, True, cfg)
        }
    checks = result_checks([_report()], unc, far, T0, True, cfg)
    (c,) = [c for c in checks if c.code == "init-offset"]
    assert c.level == FAIL and "5.3 m" in c.message and verdict_of(checks) == "FAIL"


def test_no_or_nan_iou_and_no_edges_fail_with_a_readable_reason():
    T, unc, cfg = np.eye(4), _unc((0.1,) * 3, (0.01,) * 3), QualityConfig()
    for reports in ([], [_report(iou=float("nan"))]):
        checks = result_checks(reports, unc, T, T, True, cfg)
        assert "low-iou" in {c.code for c in checks} and verdict_of(checks) == "FAIL"
    (edge,) = [c for c in result_checks([_report(ratio=np.nan)], unc, T, T, True, cfg)]
    assert edge.code == "edge-residual" and "nan" not in edge.message


def test_a_direction_the_data_do_not_constrain_is_undetermined_not_exact():
    """A rank-deficient problem must not look perfectly determined (pinv gives zero variance)."""
    from icpnp.methods.lm import Huber
    from icpnp.quality import uncertainty
    from icpnp.residuals import Problem, Rows

    class Unconstrained:
        kind, in_covariance = 0, True

        def linearize(self, T, jacobian=True):
            rng = np.random.default_rng(0)
            J = rng.normal(size=(50, 6))
            J[:, 2] = 0.0  # nothing constrains the third direction
            return Rows(rng.normal(size=50), J)

    u = uncertainty(Problem([Unconstrained()]), np.eye(4), Huber(2.0))
    assert max(u.sigma_rpy_deg) > 1e3 and np.isfinite(u.sigma_rpy_deg).all()


def test_a_paper_method_stuck_in_a_valley_is_not_at_a_minimum_and_fails():
    """Two frames at one distance: closest-affine stops 10+ deg off where its masks still look
    fitted; refining its result with the default objective moves it far: FAIL, named."""
    sim = simulate(named_scenario("paper", images=False), seed=1000)
    r = solve(truth_observations(sim), sim.dataset.camera, sim.T_cam_lidar_init, "closest-affine")
    err = Rotation.from_matrix((invert_T(sim.T_cam_lidar_true) @ r.T_cam_lidar)[:3, :3]).magnitude()
    assert np.degrees(err) > 5
    assert "not-at-minimum" in _codes(r, FAIL) and r.verdict == "FAIL"


def test_the_default_result_is_at_its_own_minimum(good):
    _, _, r = good
    assert "not-at-minimum" not in _codes(r)
