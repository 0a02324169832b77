"""Configuration: frozen, validated sections per component, and the one loader they share.

``CalibrationConfig.from_dict(yaml_doc)`` and :func:`load_config` read a configuration file;
:func:`override` changes values (``{"objective.fine_loss": "huber"}``) with the same checks.
``config.to_dict()`` is what a run writes next to its result. Rules: :mod:`icpnp.config.loader`.
"""

from __future__ import annotations

import os
from pathlib import Path

from icpnp.config.calibration import (
    CalibrationConfig,
    ClosestConfig,
    DefaultMethodConfig,
    ExtractionConfig,
    KeypointConfig,
    MonitorConfig,
    ObjectiveConfig,
    QualityConfig,
    RigConfig,
    SceneConfig,
    SolverConfig,
    StartConfig,
)
from icpnp.config.loader import (
    OneOf,
    Range,
    Section,
    load_file_section,
    load_section,
    override,
)


def load_config(path: str | os.PathLike[str] | None) -> CalibrationConfig:
    """A calibration configuration YAML (any subset of the sections); None: the defaults.

    Raises:
        ConfigError: unknown key, wrong type, value out of range, misspelt choice (one line
            naming the file and the key). DatasetError: the file cannot be read.
    """
    if path is None:
        return CalibrationConfig()
    from icpnp.dataset.files import read_yaml

    p = Path(path)
    return load_file_section(CalibrationConfig, read_yaml(p) or {}, str(p))


__all__ = [
    "CalibrationConfig",
    "ClosestConfig",
    "DefaultMethodConfig",
    "ExtractionConfig",
    "KeypointConfig",
    "MonitorConfig",
    "ObjectiveConfig",
    "OneOf",
    "QualityConfig",
    "Range",
    "RigConfig",
    "SceneConfig",
    "Section",
    "SolverConfig",
    "StartConfig",
    "load_config",
    "load_file_section",
    "load_section",
    "override",
]
