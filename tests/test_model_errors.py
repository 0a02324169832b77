"""Model errors the solve does not estimate: their Jacobians, the shared mask dilation the default
method estimates, the sigmas that allow for them, and the check that sees a dilation."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import sim
from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig, ObjectiveConfig, override
from icpnp.geometry import perturb_T_cam_lidar
from icpnp.matching import MaskField
from icpnp.quality import error_lidar_axes
from icpnp.residuals import SilhouetteModel
from icpnp.residuals.base import sample_fields
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.truth import truth_observations


def _edge_rows(obs, camera, T):
    """Edge residuals (M,) and their model-error Jacobian (M, n) of observations at T."""
    problem = SilhouetteModel(obs, camera, ObjectiveConfig()).problem(T)
    edge = problem.terms[0]
    return edge.linearize(T, False).r, edge.nuisances(T), edge


def _with_mask(o, mask):
    from dataclasses import replace

    return replace(o, field=MaskField.from_mask(mask))


def test_nuisance_jacobians_match_finite_changes_of_the_data():
    s = sim("spread", 3, n_frames=3)
    cam = s.dataset.camera
    obs = truth_observations(s)
    T = perturb_T_cam_lidar(s.T_cam_lidar_true, [0.2, -0.1, 0.1], [0.005, 0.0, -0.005])
    r0, Jn, edge = _edge_rows(obs, cam, T)
    usable = (np.abs(Jn).sum(axis=1) > 0) & (np.abs(r0) < 5)
    n_g = 4
    # one observation's mask shifted right by 2 px (its du column and the global one)
    shifted = [
        _with_mask(o, np.roll(o.mask, 2, axis=1)) if k == 1 else o for k, o in enumerate(obs)
    ]
    r1 = _edge_rows(shifted, cam, T)[0]
    rows = usable & (edge.geometry.obs_index == 1) & (np.abs(Jn[:, n_g + 3]) > 0.05)
    predicted = Jn[rows, n_g + 3] * 2.0
    assert np.median(np.abs(r1[rows] - r0[rows] - predicted)) < 0.35 * np.median(np.abs(predicted))
    # every mask dilated by 1 px (the signed distance field thresholded one pixel out)
    dilated = [_with_mask(o, o.field.sdf_px < 1.0) for o in obs]
    r2 = _edge_rows(dilated, cam, T)[0]
    predicted = Jn[usable, 2] * 1.0
    assert np.median(np.abs(r2[usable] - r0[usable] - predicted)) < 0.25 * np.median(
        np.abs(predicted)
    )
    # every range 3 cm longer: each point moves along its lidar ray
    pts, idx = edge.geometry.points_lidar, edge.geometry.obs_index
    base = sample_fields(obs, cam, pts, idx, T, False, True)
    far = pts * (1 + 0.03 / np.linalg.norm(pts, axis=1))[:, None]
    moved = sample_fields(obs, cam, far, idx, T, False)
    ok = base.valid & moved.valid & (np.abs(base.Jn[:, 3]) * 0.03 > 0.05)
    assert ok.sum() > 20
    change, predicted = moved.d[ok] - base.d[ok], base.Jn[ok, 3] * 0.03
    assert np.median(np.abs(change - predicted)) < 0.2 * np.median(np.abs(predicted))


@pytest.fixture(scope="module")
def dilated():
    return simulate(named_scenario("spread", images=False, mask_bias_px=2.0), seed=7001)


def test_a_shared_mask_dilation_is_estimated_and_reported(dilated):
    obs = truth_observations(dilated)
    cam, T = dilated.dataset.camera, dilated.T_cam_lidar_true
    with_e = solve(obs, cam, T, start="given")
    cfg = override(CalibrationConfig(), {"objective.estimate_mask_dilation": False})
    without = solve(obs, cam, T, start="given", config=cfg)
    assert with_e.mask_dilation_px is not None and 1.0 < with_e.mask_dilation_px < 2.6
    assert without.mask_dilation_px is None
    err = [np.abs(error_lidar_axes(r.T_cam_lidar, T)) for r in (with_e, without)]
    assert err[0][3:].max() < err[1][3:].max(), err  # the translation bias is (mostly) removed
    codes = {c.code for c in with_e.checks}
    assert "mask-bias" in codes, with_e.checks
    msg = next(c.message for c in with_e.checks if c.code == "mask-bias")
    assert "wider" in msg


def test_a_clean_scene_estimates_no_dilation_and_raises_no_model_error():
    s = simulate(named_scenario("spread", images=False), seed=7001)
    r = solve(truth_observations(s), s.dataset.camera, s.T_cam_lidar_true, start="given")
    assert abs(r.mask_dilation_px) < 0.6
    assert not {"mask-bias", "mask-offset", "range-bias"} & {c.code for c in r.checks}
    model = r.uncertainty.model_errors
    assert model is not None and set(model["observations"]) == {
        o.label for o in truth_observations(s)
    }
    assert all(0.0 <= v <= 1.0 for v in model["share_of_variance"])


def test_sigmas_cover_model_errors():
    """Masks dilated or eroded, one frame shifted: error / sigma stays honest (RMS <= 1.5 on
    this handful of scenes; benchmarks/model_errors.py measures 12 seeds per case)."""
    cases = [
        {"mask_bias_px": 1.5},
        {"mask_bias_px": -1.5},
        {"frame_mask_shift_px": (2.0, 0.0), "perturbed_frame": 2},
        {"frame_mask_bias_px": 2.0, "perturbed_frame": 1},
        {"time_offset_s": 0.01, "object_speed_mps": 1.0},
        {},
    ]
    z = []
    for k, case in enumerate(cases):
        s = simulate(named_scenario("spread", images=False, n_frames=5, **case), seed=300 + k)
        r = solve(truth_observations(s), s.dataset.camera, s.T_cam_lidar_true, start="given")
        e = error_lidar_axes(r.T_cam_lidar, s.T_cam_lidar_true)
        z.append(e / np.sqrt(np.diag(np.array(r.uncertainty.covariance))))
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert rms < 1.5, rms
