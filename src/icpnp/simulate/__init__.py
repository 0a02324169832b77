"""Ray-cast lidar+camera scenes with exact ground truth (the test and benchmark workhorse)."""

from __future__ import annotations

from icpnp.simulate.scenario import (
    SCENARIOS,
    ScenarioConfig,
    Simulation,
    named_scenario,
    scenario_config,
    simulate,
)

__all__ = [
    "SCENARIOS",
    "ScenarioConfig",
    "Simulation",
    "named_scenario",
    "scenario_config",
    "simulate",
]
