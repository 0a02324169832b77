"""A guard on the work a calibration does (no timing: counts that a slowdown would double).

The counts are those measured when the guard was written; each test fails when one doubles:
the residual evaluations (each one projection of every point of a problem) of the solve and of
the bootstrap, the LM iterations of the solve, the points one evaluation carries, and the
cluster-to-mask overlaps the extraction's association computes (212 and 681 since the polish
judges a turn frame by frame and each frame's overlaps under an extrinsic are computed once;
274 and 978 before).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from conftest import sim, truth_observations
from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig
from icpnp.methods import default as default_method
from icpnp.quality import bootstrap_spread
from icpnp.residuals import Problem, SilhouetteModel

MEASURED = {
    # scenario: (solve evaluations, solve LM iterations, bootstrap evaluations, points carried)
    "paper": (565, 479, 21, 658),
    "spread": (140, 109, 81, 3261),
}


def _count(monkeypatch: pytest.MonkeyPatch) -> tuple[list[Problem], list[int]]:
    """Record every problem built from a SilhouetteModel and the iterations of every LM run of
    the default method."""
    problems: list[Problem] = []
    iterations: list[int] = []
    build = SilhouetteModel.problem

    def problem(self: SilhouetteModel, *a: Any, **kw: Any) -> Problem:
        p = build(self, *a, **kw)
        problems.append(p)
        return p

    lm = default_method.levenberg_marquardt

    def counted(*a: Any, **kw: Any) -> Any:
        r = lm(*a, **kw)
        iterations.append(r.iterations)
        return r

    monkeypatch.setattr(SilhouetteModel, "problem", problem)
    monkeypatch.setattr(default_method, "levenberg_marquardt", counted)
    return problems, iterations


@pytest.mark.parametrize("scenario", sorted(MEASURED))
def test_the_work_of_a_calibration_does_not_double(
    scenario: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = sim(scenario, 0)
    obs = truth_observations(s)
    cfg = CalibrationConfig()
    problems, iterations = _count(monkeypatch)
    r = solve(obs, s.dataset.camera, s.T_cam_lidar_init, config=cfg)
    solve_evals = sum(p.evaluations for p in problems)
    solve_iterations = sum(iterations)
    carried = max(p.n_points for p in problems)
    n_solve = len(problems)
    bootstrap_spread(
        obs,
        s.dataset.camera,
        r.T_cam_lidar,
        cfg.objective,
        cfg.solver,
        r.uncertainty,
        cfg.quality.bootstrap_samples,
        mask_dilation_px=r.mask_dilation_px or 0.0,
    )
    boot_evals = sum(p.evaluations for p in problems[n_solve:])
    carried = max([carried] + [p.n_points for p in problems[n_solve:]])
    got = np.array([solve_evals, solve_iterations, boot_evals, carried])
    names = ("solve evaluations", "solve LM iterations", "bootstrap evaluations", "points carried")
    measured = MEASURED[scenario]
    over = [
        f"{n} {g} (was {m})" for n, g, m in zip(names, got, measured, strict=True) if g >= 2 * m
    ]
    assert not over, "the work doubled: " + ", ".join(over)


EXTRACTION_MEASURED = {
    # scenario: cluster-to-mask overlaps the association computes (extraction from raw scans)
    "paper": 212,
    "spread": 681,
}


@pytest.mark.parametrize("scenario", sorted(EXTRACTION_MEASURED))
def test_the_work_of_the_association_does_not_double(
    scenario: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from icpnp.objects import choose, extract_objects

    s = sim(scenario, 0)
    calls = [0]
    overlap = choose.overlap

    def counted(*a: Any, **kw: Any) -> Any:
        calls[0] += 1
        return overlap(*a, **kw)

    monkeypatch.setattr(choose, "overlap", counted)
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    assert ext.indices, "nothing extracted: the count would mean nothing"
    measured = EXTRACTION_MEASURED[scenario]
    assert calls[0] < 2 * measured, f"the work doubled: {calls[0]} overlaps (was {measured})"
