"""One loader for every configuration: unknown keys, values out of range and misspelt choices are
one-line errors naming the key and what it accepts (library and CLI)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from icpnp.cli import app
from icpnp.config import (
    CalibrationConfig,
    ObjectiveConfig,
    QualityConfig,
    load_config,
    load_section,
    override,
)
from icpnp.errors import ConfigError
from icpnp.label import LabelConfig
from icpnp.simulate import named_scenario, scenario_config
from icpnp.simulate.scenario import ScenarioConfig


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        (
            {"objective": {"fine_loss": "cauhcy"}},
            "objective.fine_loss: 'cauhcy' is not one of huber, cauchy",
        ),
        ({"objective": {"mask_sigma_px": 0}}, "objective.mask_sigma_px: must be > 0, got 0.0"),
        ({"objective": {"mask_sigma_px": -1}}, "objective.mask_sigma_px: must be > 0"),
        ({"solver": {"max_iterations": 0}}, "solver.max_iterations: must be >= 1"),
        ({"solver": {"max_iterations": 2.5}}, "solver.max_iterations: expected an integer"),
        ({"solver": {"tol_rotation_deg": ".inf"}}, "solver.tol_rotation_deg: must be finite"),
        ({"quality": {"min_iou": 1.5}}, "quality.min_iou: must be <= 1"),
        ({"quality": {"covariance_inflation": 0.5}}, "quality.covariance_inflation: must be >= 1"),
        (
            {"closest": {"pnp": "epnp"}},
            "closest.pnp: 'epnp' is not one of iterative, sqpnp, ransac",
        ),
        ({"keypoints": {"detector": "akaze"}}, "keypoints.detector: 'akaze' is not one of sift"),
        ({"extraction": {"refine": "yes"}}, "extraction.refine: expected true or false"),
        ({"extraction": {"max_range_m": 0.1}}, "extraction.max_range_m: must be > min_range_m"),
        ({"objectiv": {}}, "objectiv: unknown option; CalibrationConfig has solver, start"),
        ({"objective": {"mask_sigma": 1}}, "objective.mask_sigma: unknown option; ObjectiveConfig"),
        ({"objective": 3}, "objective: expected a mapping of options"),
        ({"quality": {"fail_sigma_rotation_deg": 0.1}}, "must be >= max_sigma_rotation_deg"),
    ],
)
def test_a_bad_config_file_is_one_line_naming_the_file_and_key(tmp_path: Path, doc, needle) -> None:
    import yaml

    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(doc).replace("'.inf'", ".inf"))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and needle in msg and "\n" not in msg, msg


def test_sections_check_themselves_when_built_in_code() -> None:
    with pytest.raises(ConfigError, match=r"ObjectiveConfig\.mask_sigma_px: must be > 0"):
        ObjectiveConfig(mask_sigma_px=0.0)
    with pytest.raises(ConfigError, match=r"ObjectiveConfig\.fine_loss"):
        ObjectiveConfig(fine_loss="cauhcy")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="finite"):
        QualityConfig(min_iou=float("nan"))


def test_defaults_round_trip_through_the_written_config() -> None:
    cfg = CalibrationConfig()
    assert load_section(CalibrationConfig, cfg.to_dict(), "config") == cfg
    changed = override(cfg, {"objective.fine_loss": "huber", "solver": {"max_iterations": 7}})
    assert changed.objective.fine_loss == "huber" and changed.solver.max_iterations == 7
    assert changed.quality == cfg.quality
    # YAML 1.1 reads 1e-5 (no dot) as text: numbers in text are numbers
    assert override(cfg, {"solver.tol_translation_m": "1e-5"}).solver.tol_translation_m == 1e-5
    with pytest.raises(ConfigError, match=r"config\.objective\.huber_k: must be > 0"):
        override(cfg, {"objective.huber_k": 0})
    with pytest.raises(ConfigError, match=r"config\.objectiv: unknown option"):
        override(cfg, {"objectiv.huber_k": 1})


def test_label_and_scenario_configs_use_the_same_loader() -> None:
    with pytest.raises(ConfigError, match=r"n_neighbours: unknown option; LabelConfig has"):
        LabelConfig.from_dict({"n_neighbours": 3})
    with pytest.raises(ConfigError, match=r"pixel_kernel_px: must be odd"):
        LabelConfig.from_dict({"pixel_kernel_px": 4})
    with pytest.raises(ConfigError, match=r"scenario\.lidar: 'os1-33' is not one of os1-16"):
        named_scenario("paper", lidar="os1-33")
    with pytest.raises(ConfigError, match=r"scenario\.dropout: must be < 1"):
        scenario_config({"dropout": 1.0})
    with pytest.raises(ConfigError, match=r"scenario\.depth_range_m: expected a list of 2"):
        scenario_config({"depth_range_m": [1.0]})
    assert scenario_config({"depth_range_m": [2, 5]}).depth_range_m == (2.0, 5.0)
    assert isinstance(named_scenario("car"), ScenarioConfig)


def _cli(*args: object) -> tuple[int, list[str]]:
    r = CliRunner().invoke(app, [str(a) for a in args])
    return r.exit_code, r.output.strip().splitlines()


def test_cli_config_errors_exit_2_with_one_line_before_reading_data(tmp_path: Path) -> None:
    bad = tmp_path / "cfg.yaml"
    bad.write_text("objective:\n  fine_loss: cauhcy\n")
    out = tmp_path / "out"
    code, lines = _cli("calibrate", tmp_path / "no-such-data", "--out", out, "--config", bad)
    assert code == 2 and len(lines) == 1 and "objective.fine_loss" in lines[0], lines
    assert "huber, cauchy" in lines[0]
    code, lines = _cli(
        "calibrate", tmp_path / "none", "--out", out, "--set", "objective.mask_sigma_px=0"
    )
    assert code == 2 and len(lines) == 1 and "objective.mask_sigma_px: must be > 0" in lines[0]
    assert not out.exists()
