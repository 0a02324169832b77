"""Shared test helpers: cached simulated scenes, their true observations, result checks."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from icpnp.config import CalibrationConfig
from icpnp.geometry import pose_error
from icpnp.observations import Observation, make_observation
from icpnp.silhouette import ScanGeometry
from icpnp.simulate import Simulation, named_scenario, simulate

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@functools.lru_cache(maxsize=64)
def _sim(name: str, seed: int, items: tuple[tuple[str, object], ...]) -> Simulation:
    return simulate(named_scenario(name, **dict(items)), seed=seed)


def sim(name: str, seed: int = 0, **overrides: object) -> Simulation:
    """A simulated scene, cached for the session (do not mutate it)."""
    overrides.setdefault("images", False)
    return _sim(name, seed, tuple(sorted(overrides.items())))


def truth_observations(s: Simulation, config: CalibrationConfig | None = None) -> list[Observation]:
    """Observations built from the simulator's own object labels (no extraction involved)."""
    cfg = config or CalibrationConfig()
    out = []
    for f in s.dataset.frames:
        geometry = ScanGeometry.from_cloud(f.cloud)
        for name, mask in f.masks.items():
            c = f.cloud.select(s.labels[f.stem] == s.object_ids[name])
            out.append(
                make_observation(
                    f.stem,
                    name,
                    c.points,
                    mask,
                    s.dataset.camera,
                    geometry,
                    ring=c.field("ring"),
                    bottom_edges=cfg.solver.bottom_edges,
                )
            )
    return out


def verify_result(
    T_est: np.ndarray, T_true: np.ndarray, max_rot_deg: float, max_trans_m: float
) -> None:
    """Assert an estimate is within bounds of the truth, with the errors in the message."""
    e = pose_error(T_est, T_true)
    assert e.rotation_deg <= max_rot_deg and e.translation_m <= max_trans_m, (
        f"rotation error {e.rotation_deg:.3f} deg (limit {max_rot_deg}), translation error "
        f"{100 * e.translation_m:.2f} cm (limit {100 * max_trans_m:.1f})"
    )


@pytest.fixture
def shared_data() -> Path:
    """The real samples folder, or skip."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA
