"""Rig runs with files: read every camera, calibrate the rig, write one results folder.

The results folder (``OUTDIR``) of ``icpnp calibrate-rig`` holds:

- ``rig.yaml``: every camera's T_cam_lidar (and its pose in the lidar frame), verdict and
  sigmas, the links used with how far the result is from each; readable back as ``--links``
  (its ``links``) and as ``--init`` (its cameras' extrinsics);
- ``report.html`` and ``rig.png``: every camera on one page and a top view of the rig
  (:mod:`icpnp.report.rig`);
- ``<camera>/``: each camera's own results folder, as ``icpnp calibrate`` writes it
  (``extrinsic.yaml``, ``report.json``, ``config.yaml``, ``report.html``, ``pictures/``).

As for one camera, input errors are raised before anything is written, and a FAIL rig never
replaces a PASS or WARN one: it goes to ``OUTDIR/failed/`` (unless ``force``).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from icpnp import __version__
from icpnp.config import CalibrationConfig
from icpnp.dataset import reader_of
from icpnp.dataset.extrinsic import extrinsic_from_dict, extrinsic_to_dict
from icpnp.dataset.files import atomic_write_text, check_output_folder, read_yaml
from icpnp.dataset.links import CameraLink, read_links
from icpnp.dataset.rigs import RigData, camera_folder_name, load_rig
from icpnp.dataset.types import ReadOptions
from icpnp.errors import ConfigError, DatasetError
from icpnp.pipeline import (
    FAILED_FOLDER,
    RESULT_NAMES,
    run_config,
    write_report_files,
    write_results,
)
from icpnp.rig import RigResult, calibrate_rig

log = logging.getLogger(__name__)

RIG_FILE = "rig.yaml"
RIG_HEADER = (
    "# icpnp rig: one lidar, several cameras; per camera p_cam = T_cam_lidar * p_lidar\n"
    "# camera optical frames: x right, y down, z forward; lidar frame: x forward, y left, z up\n"
    "# links: known camera-to-camera extrinsics, p_to = T_to_from * p_from (metres)\n"
)
DATASET_LINKS = "dataset"
"""``--links`` value: use the source's own camera-to-camera calibration (KITTI)."""


def _earlier_verdict(path: Path) -> object:
    """The ``icpnp.verdict`` of an earlier rig.yaml or extrinsic.yaml (None: none readable)."""
    if not path.is_file():
        return None
    try:
        doc = read_yaml(path)
    except DatasetError:
        return None
    status = doc.get("icpnp") if isinstance(doc, dict) else None
    return status.get("verdict") if isinstance(status, dict) else None


def rig_results_folder(
    out_dir: str | os.PathLike[str], verdict: str, force: bool, folders: Sequence[str] = ()
) -> Path:
    """``out_dir``, or ``out_dir/failed`` for a FAIL rig when ``out_dir`` holds a good result
    (and not ``force``): a PASS or WARN ``rig.yaml``, or a PASS or WARN
    ``<camera>/extrinsic.yaml`` of one of the rig's camera ``folders`` (an earlier rig, or an
    earlier ``icpnp calibrate --out OUT/<camera>``)."""
    out = Path(out_dir)
    if verdict != "FAIL" or force:
        return out
    earlier = [_earlier_verdict(out / RIG_FILE)]
    earlier += [_earlier_verdict(out / f / "extrinsic.yaml") for f in folders]
    return out / FAILED_FOLDER if any(v in ("PASS", "WARN") for v in earlier) else out


def camera_folders(cameras: Sequence[str]) -> dict[str, str]:
    """camera name -> its results subfolder.

    Raises:
        ConfigError: two cameras would share a folder, or one would be ``failed/``.
    """
    folders = {n: camera_folder_name(n) for n in cameras}
    seen: dict[str, str] = {}
    for name, f in folders.items():
        if f == FAILED_FOLDER or f in seen:
            other = f"camera {seen[f]!r}" if f in seen else "the folder of FAIL results"
            raise ConfigError(f"cameras: {name!r} would be written to {f}/, as {other}")
        seen[f] = name
    return folders


def read_rig_init(path: str | os.PathLike[str]) -> dict[str, Any]:
    """camera name -> T_cam_lidar (4, 4) of a rig file's cameras (an earlier run's rig.yaml).

    Raises:
        DatasetError: no ``cameras`` mapping, or a camera without a readable extrinsic.
    """
    p = Path(path)
    doc = read_yaml(p)
    cams = doc.get("cameras") if isinstance(doc, dict) else None
    if not isinstance(cams, dict) or not cams:
        raise DatasetError(f"{p}: no 'cameras' mapping (name -> extrinsic), as rig.yaml writes")
    return {str(n): extrinsic_from_dict(v, Path(f"{p}: cameras.{n}")) for n, v in cams.items()}


def rig_document(rig: RigResult, folders: dict[str, str]) -> dict[str, Any]:
    """The content of rig.yaml."""
    cameras = {}
    for name, r in rig.cameras.items():
        entry = extrinsic_to_dict(r.T_cam_lidar)
        entry["extrinsic"] = f"{folders[name]}/extrinsic.yaml"
        entry["verdict"] = r.verdict
        entry["sigma_rpy_deg"] = [round(v, 4) for v in r.uncertainty.sigma_rpy_deg]
        entry["sigma_xyz_m"] = [round(v, 5) for v in r.uncertainty.sigma_xyz_m]
        cameras[name] = entry
    departures = {e["link"]: e for e in rig.link_errors()}
    links = []
    for link in rig.links:
        d = link.as_dict()
        e = departures.get(link.label)
        if e is not None:
            d["result_departs"] = {
                "rotation_deg": round(e["rotation_deg"], 5),
                "translation_m": round(e["translation_m"], 6),
                "sigmas": round(e["sigmas"], 3),
            }
        links.append(d)
    return {
        "icpnp": {"version": __version__, **rig.summary()},
        "cameras": cameras,
        "links": links,
    }


def _given_links(
    given: str | os.PathLike[str] | None,
    source: Path,
    dataset_format: str | None,
    cfg: CalibrationConfig,
) -> list[CameraLink] | None:
    """The links of a links file, or None for ``dataset`` (taken from the source once read),
    checked before any camera is read."""
    if given is None:
        return []
    if str(given) == DATASET_LINKS:
        reader = reader_of(source, dataset_format)
        if not reader.stereo_links:
            raise ConfigError(
                f"{source}: --links {DATASET_LINKS}: a {reader.name} source has no "
                "camera-to-camera calibration of its own (give a links file)"
            )
        return None
    return read_links(given, cfg.rig.link_sigma_rotation_deg, cfg.rig.link_sigma_translation_m)


def _rig_links(links: list[CameraLink] | None, data: RigData, source: Path) -> list[CameraLink]:
    if links is not None:
        return links
    if not data.stereo_links:
        raise DatasetError(
            f"{source}: --links {DATASET_LINKS}: fewer than two of the cameras read carry the "
            "calibration to take a camera-to-camera link from"
        )
    return data.stereo_links


def run_rig_calibration(
    data: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    cameras: Sequence[str] | None = None,
    links: str | os.PathLike[str] | None = None,
    init: str | os.PathLike[str] | None = None,
    method: str = "default",
    mounting: dict[str, str] | None = None,
    start: str | None = None,
    config_path: str | os.PathLike[str] | None = None,
    config_changes: dict[str, Any] | None = None,
    dataset_format: str | None = None,
    read_options: ReadOptions | None = None,
    masks: str | os.PathLike[str] | None = None,
    boxes: str | os.PathLike[str] | None = None,
    report: bool = True,
    progress: Callable[[str], None] | None = None,
    force: bool = False,
) -> tuple[RigResult, Path]:
    """Read, calibrate and write a rig (the ``icpnp calibrate-rig`` command).

    ``links``: a links file, or ``"dataset"`` for the source's own camera-to-camera
    calibration; None: no links (every camera on its own). ``init``: an earlier rig.yaml whose
    cameras' extrinsics are the initial guesses. ``masks`` / ``boxes``: the rig's mask and box
    sources (:mod:`icpnp.dataset.rigs`). Returns the rig and the folder it was written to.
    """
    opts = read_options or ReadOptions()
    given = (data, init, config_path, links, masks, boxes)
    check_output_folder(
        out_dir, (RIG_FILE, "report.html", "rig.png", FAILED_FOLDER), [g for g in given if g]
    )
    t0 = time.perf_counter()
    config = run_config(config_path, config_changes)
    T_init = read_rig_init(init) if init is not None else {}
    given_links = _given_links(links, Path(data), dataset_format, config)
    say = progress or (lambda stage: None)
    say(f"reading {data}")
    rig_data = load_rig(
        data,
        cameras,
        dataset_format,
        opts,
        masks=masks,
        boxes=boxes,
        link_sigma_rotation_deg=config.rig.link_sigma_rotation_deg,
        link_sigma_translation_m=config.rig.link_sigma_translation_m,
    )
    T_init = {n: T for n, T in T_init.items() if n in rig_data.datasets}
    chosen_links = _rig_links(given_links, rig_data, Path(data))
    folders = camera_folders(list(rig_data.datasets))
    for where in (Path(out_dir), Path(out_dir) / FAILED_FOLDER):  # before any calibration
        for f in folders.values():
            check_output_folder(where / f, RESULT_NAMES, [g for g in given if g])
    t_read = time.perf_counter() - t0
    rig = calibrate_rig(
        rig_data.datasets,
        chosen_links,
        T_init,
        method,
        start=start,
        mounting=mounting,
        config=config,
        progress=progress,
    )
    rig.timings_s = {"read": t_read, **rig.timings_s}
    target = rig_results_folder(out_dir, rig.verdict, force, list(folders.values()))
    if target != Path(out_dir):
        log.warning(
            "%s holds a good rig of an earlier run; this FAIL rig went to %s (--force writes it "
            "over the good one)",
            Path(out_dir) / RIG_FILE,
            target,
        )
    inputs = {"data": str(data), "links": str(links) if links else None, "method": method}
    for name, result in rig.cameras.items():
        ds = rig_data.datasets[name]
        cam_inputs = {**inputs, "camera": name, "frames": [f.stem for f in ds.frames]}
        sub = target / folders[name]
        write_results(sub, result, config, cam_inputs)
        if report:
            say(f"drawing the report of {name}")
        write_report_files(sub, ds, result, config, cam_inputs, report=report)
    doc = rig_document(rig, folders)
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)
    atomic_write_text(target / RIG_FILE, RIG_HEADER + text)
    written = False
    if report:
        from icpnp.report.rig import write_rig_report

        try:
            write_rig_report(target, rig, rig_data.datasets, inputs, folders)
            written = True
        except Exception as err:  # the calibration files are written: a picture cannot undo them
            log.error("the rig report was not written (%s: %s)", type(err).__name__, err)
    if not written:  # an earlier run's report must not sit next to this rig.yaml
        for name in ("report.html", "rig.png"):
            (target / name).unlink(missing_ok=True)
    return rig, target
