"""Runs with files: read a dataset, calibrate, write a results folder.

The results folder (``OUTDIR``) holds:

- ``extrinsic.yaml``: the extrinsic (schema of :mod:`icpnp.dataset.extrinsic`) and a status block;
- ``report.json``: per-iteration cost, per-observation residuals, footprint-vs-mask IoU,
  uncertainty, warnings, quality verdict, runtime per stage;
- ``config.yaml``: the resolved configuration of the run;
- ``report.html`` and ``pictures/``: the verdict, numbers and overlays (:mod:`icpnp.report`);
- ``recording.rrd`` with ``rerun=True`` (the ``[viz]`` extra).

Input errors are raised before anything is written, so a bad invocation never replaces a good
result; an ``OUTDIR`` that cannot be written, or whose results would replace an input, is refused
before anything is read. A FAIL result never replaces a PASS or WARN result: it is written to
``OUTDIR/failed/`` instead (unless ``force``), so both are kept.

The report is written after the calibration files; a report that fails is logged as an error
and does not fail the run: the calibration, its verdict and the exit code stay what they
are (nothing of a picture can make an extrinsic worse), and ``extrinsic.yaml``/``report.json``
are already in place.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from icpnp import __version__
from icpnp.calibrate import calibrate
from icpnp.config import CalibrationConfig, load_config, override
from icpnp.dataset import ReadOptions, load_dataset
from icpnp.dataset.extrinsic import read_extrinsic, write_extrinsic
from icpnp.dataset.files import atomic_write_text, check_output_folder, read_yaml
from icpnp.dataset.types import Dataset
from icpnp.errors import ConfigError, DatasetError
from icpnp.result import CalibrationResult

log = logging.getLogger(__name__)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


RESULT_NAMES = ("extrinsic.yaml", "report.json", "config.yaml", "report.html", "pictures")
"""What a run writes in its results folder (and in ``failed/``; ``recording.rrd`` with rerun)."""
FAILED_FOLDER = "failed"
"""Subfolder of OUTDIR that takes a FAIL result when OUTDIR holds a PASS or WARN one."""


def results_folder(out_dir: str | os.PathLike[str], verdict: str, force: bool = False) -> Path:
    """Where a result of ``verdict`` goes: ``out_dir``, or ``out_dir/failed`` for a FAIL when
    ``out_dir/extrinsic.yaml`` holds a PASS or WARN result (and not ``force``)."""
    out = Path(out_dir)
    previous = out / "extrinsic.yaml"
    if verdict != "FAIL" or force or not previous.is_file():
        return out
    try:
        doc = read_yaml(previous)
    except DatasetError:
        return out  # an unreadable earlier file is no result to keep
    status = doc.get("icpnp") if isinstance(doc, dict) else None
    earlier = status.get("verdict") if isinstance(status, dict) else None
    return out / FAILED_FOLDER if earlier in ("PASS", "WARN") else out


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


def run_config(
    config_path: str | os.PathLike[str] | None, config_changes: dict[str, Any] | None
) -> CalibrationConfig:
    """A run's configuration: the file (None: the defaults), then the ``--set`` changes.

    Raises:
        ConfigError: a bad file or change (named: ``--set objective.fine_loss: ...``).
    """
    config = load_config(config_path)
    if config_changes:
        try:
            config = override(config, config_changes)
        except ConfigError as err:
            raise ConfigError(f"--set {str(err).removeprefix('config.')}") from None
    return config


def run_calibration(
    data: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    init: str | os.PathLike[str] | None = None,
    method: str = "default",
    mounting: str | None = None,
    start: str | None = None,
    config_path: str | os.PathLike[str] | None = None,
    config_changes: dict[str, Any] | None = None,
    dataset_format: str | None = None,
    read_options: ReadOptions | None = None,
    report: bool = True,
    rerun: bool = False,
    progress: Callable[[str], None] | None = None,
    force: bool = False,
) -> CalibrationResult:
    """Read, calibrate and write (the ``icpnp calibrate`` command).

    ``out_dir`` is checked before anything is read (:func:`check_output_folder`); a FAIL result
    goes to ``out_dir/failed`` when ``out_dir`` holds a PASS or WARN result, unless ``force``
    (:func:`results_folder`).

    ``progress`` is called with a short text as each stage starts (see :func:`calibrate`).
    ``config_changes``: values changed after reading ``config_path``, by dotted key
    (``{"objective.fine_loss": "huber"}``), checked like the file.

    ``report``: also write ``report.html`` and ``pictures/``; ``rerun``: also write
    ``recording.rrd`` (needs ``pip install "icpnp[viz]"``, checked before anything is read).
    """
    opts = read_options or ReadOptions()
    given = (data, init, config_path, opts.camera, opts.masks, opts.boxes)
    check_output_folder(out_dir, (*RESULT_NAMES, FAILED_FOLDER, "recording.rrd"), given)
    if rerun:
        from icpnp.report import require_rerun

        require_rerun()
    t0 = time.perf_counter()
    config = run_config(config_path, config_changes)
    T_init = read_extrinsic(init) if init is not None else None
    say = progress or (lambda stage: None)
    say(f"reading {data}")
    dataset = load_dataset(data, dataset_format, read_options)
    t_read = time.perf_counter() - t0
    result = calibrate(
        dataset, T_init, method, start=start, mounting=mounting, config=config, progress=progress
    )
    result.timings_s = {"read": t_read, **result.timings_s}
    inputs = {
        "data": str(data),
        "init": str(init) if init else None,
        "method": method,
        "mounting": mounting,
        "start": start,
        "frames": [f.stem for f in dataset.frames],
    }
    target = results_folder(out_dir, result.verdict, force)
    if target != Path(out_dir):
        log.warning(
            "%s holds a good result of an earlier run; this FAIL result went to %s (--force "
            "writes it over the good one)",
            Path(out_dir) / "extrinsic.yaml",
            target,
        )
    write_results(target, result, config, inputs)
    if report or rerun:
        say("drawing the report")
    write_report_files(target, dataset, result, config, inputs, report=report, rerun=rerun)
    return result


def write_report_files(
    out_dir: str | os.PathLike[str],
    dataset: Dataset,
    result: CalibrationResult,
    config: CalibrationConfig,
    inputs: dict[str, Any],
    *,
    report: bool = True,
    rerun: bool = False,
) -> dict[str, Path]:
    """Write the report and/or the rerun recording; a failure is logged, never raised (the
    calibration files are written already). A report or recording of an earlier run is removed
    when no new one is written, so that it never sits next to another extrinsic.

    Returns:
        name -> written path (see :func:`icpnp.report.write_report`; ``rerun`` for the recording).
    """
    from icpnp.report import RERUN_FILE, remove_report, write_report, write_rerun

    written: dict[str, Path] = {}
    out = Path(out_dir)
    if report:
        try:
            written.update(write_report(out, dataset, result, inputs=inputs, config=config))
        except Exception as err:  # any failure: the written calibration must stand
            log.error(
                "report.html was not written (%s: %s); the calibration in %s stands",
                type(err).__name__,
                err,
                out / "extrinsic.yaml",
            )
            log.debug("report failure", exc_info=True)
    if "report" not in written:
        remove_report(out)
    if rerun:
        try:
            written["rerun"] = write_rerun(out / RERUN_FILE, dataset, result)
        except Exception as err:  # same: the recording is an extra
            log.error("%s was not written (%s: %s)", RERUN_FILE, type(err).__name__, err)
            log.debug("rerun failure", exc_info=True)
    if "rerun" not in written:
        (out / RERUN_FILE).unlink(missing_ok=True)
    return written
