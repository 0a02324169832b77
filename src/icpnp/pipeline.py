"""Runs with files: read a dataset, calibrate, write a results folder.

The results folder (``OUTDIR``) holds:

- ``extrinsic.yaml``: the extrinsic (schema of :mod:`icpnp.dataset.extrinsic`) and a status block;
- ``report.json``: per-iteration cost, per-observation residuals, footprint-vs-mask IoU,
  uncertainty, warnings, quality verdict, runtime per stage;
- ``config.yaml``: the resolved configuration of the run.

Input errors are raised before anything is written, so a bad invocation never replaces a good
result.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icpnp import __version__
from icpnp.calibrate import calibrate
from icpnp.config import CalibrationConfig
from icpnp.dataset import ReadOptions, load_dataset
from icpnp.dataset.extrinsic import read_extrinsic, write_extrinsic
from icpnp.dataset.files import atomic_write_text, read_yaml
from icpnp.errors import ConfigError
from icpnp.result import CalibrationResult


def load_config(path: str | os.PathLike[str] | None) -> CalibrationConfig:
    """A configuration YAML (sections solver, quality); unknown keys are errors."""
    if path is None:
        return CalibrationConfig()
    p = Path(path)
    doc = read_yaml(p) or {}
    try:
        return CalibrationConfig.from_dict(doc)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from err


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_results(
    out_dir: str | os.PathLike[str],
    result: CalibrationResult,
    config: CalibrationConfig,
    inputs: dict[str, Any],
) -> Path:
    """Write extrinsic.yaml, report.json and config.yaml into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_extrinsic(out / "extrinsic.yaml", result.T_cam_lidar, {"icpnp": result.summary()})
    report = {"icpnp_version": __version__, "inputs": inputs, **result.to_dict()}
    atomic_write_text(out / "report.json", json.dumps(report, indent=2, default=_json_default))
    atomic_write_text(out / "config.yaml", yaml.safe_dump(config.to_dict(), sort_keys=False))
    return out


def run_calibration(
    data: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    init: str | os.PathLike[str] | None = None,
    method: str = "default",
    mounting: str | None = None,
    start: str | None = None,
    config_path: str | os.PathLike[str] | None = None,
    dataset_format: str | None = None,
    read_options: ReadOptions | None = None,
) -> CalibrationResult:
    """Read, calibrate and write (the ``icpnp calibrate`` command)."""
    t0 = time.perf_counter()
    config = load_config(config_path)
    T_init = read_extrinsic(init) if init is not None else None
    dataset = load_dataset(data, dataset_format, read_options)
    t_read = time.perf_counter() - t0
    result = calibrate(dataset, T_init, method, start=start, mounting=mounting, config=config)
    result.timings_s = {"read": t_read, **result.timings_s}
    inputs = {
        "data": str(data),
        "init": str(init) if init else None,
        "method": method,
        "mounting": mounting,
        "start": start,
        "frames": [f.stem for f in dataset.frames],
    }
    write_results(out_dir, result, config, inputs)
    return result
