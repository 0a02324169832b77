"""The ICPnP loop: initial guess, iterations, convergence -> :class:`CalibrationResult` (no I/O).

Methods:

- ``default``: icpnp's two-sided silhouette alignment (see :mod:`icpnp.objective`), started from
  object-bearing hypotheses, a coarse robust stage from each, and a fine stage from the best.
- ``closest`` / ``closest-affine``: the paper's Algorithm 1 with its Closest operators
  (see :mod:`icpnp.paper`), started from the given initial guess as in the paper.
- ``keypoints``: the paper's Sec. 3.2, keypoint matches between the projected footprint and the
  mask, lifted to 3D, PnP (see :mod:`icpnp.keypoints`), started from the given initial guess.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.checks import FAIL, WARN, Check, data_checks, result_checks
from icpnp.config import CalibrationConfig, SolverConfig
from icpnp.dataset.types import Dataset
from icpnp.errors import CalibrationError, ConfigError
from icpnp.geometry import invert_T, is_rigid, make_T, rotation_angle_deg
from icpnp.initialization import (
    DEFAULT_MOUNTING,
    bearing_hypotheses,
    mounting_names,
    mounting_rotation,
)
from icpnp.keypoints import solve_keypoints
from icpnp.matching import MaskField
from icpnp.objective import LMResult, SilhouetteObjective, levenberg_marquardt
from icpnp.observations import Observation, make_observation
from icpnp.paper import closest_cost, solve_closest
from icpnp.quality import (
    Uncertainty,
    bootstrap_spread,
    error_lidar_axes,
    observation_report,
    uncertainty,
)
from icpnp.result import CalibrationResult
from icpnp.silhouette import ScanGeometry

if TYPE_CHECKING:
    from icpnp.objects import Extraction

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

METHODS = ("default", "closest", "closest-affine", "keypoints")
STARTS = ("auto", "given")


def calibrate(
    dataset: Dataset,
    T_init: FloatArray | None = None,
    method: str = "default",
    *,
    start: str | None = None,
    mounting: str | None = None,
    config: CalibrationConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> CalibrationResult:
    """Calibrate T_cam_lidar from a dataset (object masks + lidar scans or object clouds).

    Args:
        dataset: from :func:`icpnp.load_dataset` (or any reader).
        T_init: (4, 4) initial guess of T_cam_lidar; None = the mounting (default ``+x-z``:
            camera looking along lidar +x, no offset).
        method: ``default``, ``closest``, ``closest-affine`` or ``keypoints``.
        start: ``auto`` (object-bearing hypotheses, the default for ``default``) or ``given``
            (start exactly from T_init, the paper's way and the default of its methods).
        mounting: mounting code (e.g. ``+x-z``, ``left``) used when T_init is None, or ``all``
            to try the 24 axis-aligned mountings.
        config: thresholds and iteration limits.
        progress: called with a short description as each stage starts (a progress display).
    Raises:
        CalibrationError: the data cannot give a calibration (named frame and reason).
    """
    cfg = config or CalibrationConfig()
    say = progress or (lambda stage: None)
    t0 = time.perf_counter()
    if any(set(f.masks) - set(f.object_clouds) for f in dataset.frames):
        say(f"finding the objects in {len(dataset.frames)} scans")
    extraction = _extract_if_needed(dataset, T_init, mounting, cfg)
    fields: dict[tuple[str, str], MaskField] = {}
    observations = dataset_observations(dataset, cfg, extraction, fields)
    t_obs = time.perf_counter() - t0
    say(f"solving ({method}, {len(observations)} observations)")
    result = solve(
        observations, dataset.camera, T_init, method, start=start, mounting=mounting, config=cfg
    )
    timings = {"observations": t_obs, **result.timings_s}
    if extraction is not None and cfg.extraction.refine:
        t0 = time.perf_counter()
        say("refining the object points with the calibration")
        result = _refine(dataset, extraction, result, method, cfg, fields)
        timings["refine"] = time.perf_counter() - t0
    if cfg.quality.bootstrap_samples > 0 and len(observations) >= max(
        cfg.quality.bootstrap_min_observations, 2
    ):
        t0 = time.perf_counter()
        say(f"checking the uncertainty ({cfg.quality.bootstrap_samples} bootstrap resamples)")
        final = dataset_observations(dataset, cfg, extraction, fields)
        _check_with_bootstrap(result, final, dataset.camera, cfg)
        timings["bootstrap"] = time.perf_counter() - t0
    result.timings_s = timings
    if extraction is not None:
        result.extraction = extraction.summary()
        result.object_indices = dict(extraction.indices)
        result.warnings = list(extraction.warnings) + result.warnings
    return result


def _check_with_bootstrap(
    result: CalibrationResult, obs: list[Observation], camera: Camera, cfg: CalibrationConfig
) -> None:
    """Bootstrap the final problem over observations; warn when it disagrees with the sigmas."""
    boot = bootstrap_spread(
        obs,
        camera,
        result.T_cam_lidar,
        cfg.solver,
        result.uncertainty,
        cfg.quality.bootstrap_samples,
    )
    result.uncertainty.bootstrap = boot
    worst = int(np.argmax(boot["ratio"]))
    if (
        boot["ratio"][worst] > cfg.quality.bootstrap_disagreement
        and len(obs) >= cfg.quality.bootstrap_warn_min_observations
    ):
        axis = ("roll", "pitch", "yaw", "x", "y", "z")[worst]
        msg = (
            f"the observations disagree more than their noise explains: resampling them moves "
            f"{axis} {boot['ratio'][worst]:.1f}x its sigma. Some frame's mask or points are off "
            "(see the per-observation residuals); the sigmas may be optimistic"
        )
        result.checks.append(Check("bootstrap-disagrees", WARN, msg).as_dict())
        result.warnings.append(msg)


def _edge_ratio(result: CalibrationResult) -> float:
    r = np.nanmedian([o.edge_rms_ratio for o in result.observations])
    return float(r) if np.isfinite(r) else np.inf


def _refine(
    dataset: Dataset,
    extraction: Extraction,
    result: CalibrationResult,
    method: str,
    cfg: CalibrationConfig,
    fields: dict[tuple[str, str], MaskField],
) -> CalibrationResult:
    """Alternate like ICP: with a calibration in hand, the masks tell which points belong to each
    object (a cluster that merged two cars is cut to the masked one); solve again from there.
    A first round keeps a wide margin when the first result is poor, a second a tight one.
    A round is kept only when it fits the masks better."""
    from icpnp.objects import refine_with_extrinsic

    rms_px = np.nanmedian([o.edge_rms_px for o in result.observations])
    margins = [cfg.extraction.refine_margin_px]
    if not result.quality_ok and np.isfinite(rms_px):
        margins.insert(0, float(np.clip(3.0 * rms_px, 6.0, 40.0)))
    base = extraction.snapshot()  # every round re-selects from the original clusters
    for margin in margins:
        kept = extraction.snapshot()
        extraction.restore(base)
        changed = refine_with_extrinsic(
            extraction, dataset, result.T_cam_lidar, cfg.extraction, margin_px=margin
        )
        refined = None
        if changed:
            try:
                refined = solve(
                    dataset_observations(dataset, cfg, extraction, fields),
                    dataset.camera,
                    result.T_cam_lidar,
                    method,
                    start="given",
                    config=cfg,
                )
            except CalibrationError:
                refined = None
        better = refined is not None and (
            (refined.quality_ok, -_edge_ratio(refined)) >= (result.quality_ok, -_edge_ratio(result))
        )
        if better and refined is not None:
            refined.T_init, refined.start = result.T_init, result.start
            result = refined
        else:
            extraction.restore(kept)
    return result


def _extract_if_needed(
    dataset: Dataset, T_init: FloatArray | None, mounting: str | None, cfg: CalibrationConfig
) -> Extraction | None:
    if not any(set(f.masks) - set(f.object_clouds) for f in dataset.frames):
        return None
    from icpnp.objects import extract_objects

    extraction = extract_objects(dataset, T_init, mounting, cfg)
    for w in extraction.warnings:
        log.warning("%s", w)
    return extraction


def dataset_observations(
    dataset: Dataset,
    cfg: CalibrationConfig,
    extraction: Extraction | None = None,
    fields: dict[tuple[str, str], MaskField] | None = None,
) -> list[Observation]:
    """One observation per (frame, object mask), with the object's lidar points.

    Uses ``frame.object_clouds`` when the dataset supplies them, else the extraction's points;
    observations without points are skipped (the extraction says why). ``fields`` caches the
    masks' look-up tables between calls (the masks do not change when the points are refined).
    """
    obs: list[Observation] = []
    fields = {} if fields is None else fields
    for f in dataset.frames:
        seg = extraction.segmentation.get(f.stem) if extraction is not None else None
        geometry = seg.geometry if seg is not None else ScanGeometry.from_cloud(f.cloud)
        for name, mask in f.masks.items():
            cloud = f.object_clouds.get(name)
            if cloud is None and extraction is not None:
                cloud = extraction.clouds.get((f.stem, name))
            if cloud is None:
                continue
            key = (f.stem, name)
            if key not in fields and mask.any():
                fields[key] = MaskField.from_mask(mask)
            obs.append(
                make_observation(
                    f.stem,
                    name,
                    cloud.points,
                    mask,
                    dataset.camera,
                    geometry,
                    ring=cloud.field("ring"),
                    bottom_edges=cfg.solver.bottom_edges,
                    min_points=cfg.quality.min_points,
                    mask_field=fields.get(key),
                )
            )
    if not obs:
        raise CalibrationError("no observation has object points: nothing to calibrate")
    return obs


def _base_rotations(T_init: FloatArray | None, mounting: str | None) -> list[FloatArray]:
    if T_init is not None and mounting is not None:
        raise ConfigError("give either an initial guess or a mounting, not both")
    if T_init is not None:
        return [np.asarray(T_init)[:3, :3]]
    if mounting == "all":
        return [mounting_rotation(m) for m in mounting_names()]
    return [mounting_rotation(mounting or DEFAULT_MOUNTING)]


def solve(
    observations: Sequence[Observation],
    camera: Camera,
    T_init: FloatArray | None = None,
    method: str = "default",
    *,
    start: str | None = None,
    mounting: str | None = None,
    config: CalibrationConfig | None = None,
) -> CalibrationResult:
    """Calibrate from observations (see :func:`calibrate` for the arguments)."""
    cfg = config or CalibrationConfig()
    obs = list(observations)
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    start = start or ("auto" if method == "default" else "given")
    if start not in STARTS:
        raise ConfigError(f"unknown start {start!r}; choose auto or given")
    if T_init is not None and not is_rigid(T_init, 1e-6):
        raise ConfigError("T_init is not a rigid 4x4 transform")
    if not obs:
        raise CalibrationError("no observations")
    if sum(len(o.points_lidar) for o in obs) < 6:
        raise CalibrationError("fewer than 6 object points over all observations")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    base = _base_rotations(T_init, mounting)
    T0 = np.asarray(T_init, dtype=float) if T_init is not None else make_T(base[0], np.zeros(3))
    if start == "auto":
        centers = [np.zeros(3)] + ([invert_T(T0)[:3, 3]] if T_init is not None else [])
        hypotheses = bearing_hypotheses(obs, camera, base, centers, cfg.solver.roll_hypotheses)
    else:
        hypotheses = [T0]
    timings["hypotheses"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if method == "default":
        T, converged, iterations, history = _solve_default(obs, camera, hypotheses, cfg.solver)
    elif method == "keypoints":
        T_start = min(hypotheses, key=lambda T: closest_cost(obs, camera, T))
        T, trace = solve_keypoints(obs, camera, T_start, cfg.solver)
        converged, iterations, history = trace.converged, trace.iterations, trace.history
    else:
        T_start = min(hypotheses, key=lambda T: closest_cost(obs, camera, T))
        T, trace = solve_closest(
            obs, camera, T_start, cfg.solver, affine=method == "closest-affine"
        )
        converged, iterations, history = trace.converged, trace.iterations, trace.history
    timings["solve"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = _assess(
        obs,
        camera,
        T,
        T0,
        method,
        converged,
        iterations,
        history,
        cfg,
        check_deviation=mounting != "all",
    )
    result.start = {"mode": start, "hypotheses": len(hypotheses)}
    timings["quality"] = time.perf_counter() - t0
    result.timings_s = timings
    return result


def _lm(
    obj: SilhouetteObjective, T: FloatArray, iters: int, cfg: SolverConfig, loss: str
) -> LMResult:
    return levenberg_marquardt(
        obj, T, iters, cfg.huber_k, np.radians(cfg.tol_rotation_deg), cfg.tol_translation_m, loss
    )


def _solve_default(
    obs: list[Observation], camera: Camera, hypotheses: list[FloatArray], cfg: SolverConfig
) -> tuple[FloatArray, bool, int, list[dict[str, float]]]:
    """Coarse stage from every hypothesis, fine stage from the best few, best selection score."""
    coarse = SilhouetteObjective(obs, camera, cfg, coverage=True)
    runs = []
    for T in hypotheses:
        coarse.set_edge_sigmas(T)
        runs.append(_lm(coarse, T, cfg.coarse_iterations, cfg, "huber"))
    runs.sort(key=lambda r: r.cost)
    picked: list[LMResult] = []
    for r in runs:
        if all(
            rotation_angle_deg(r.T_cam_lidar[:3, :3], p.T_cam_lidar[:3, :3]) > 1.0
            or np.linalg.norm(r.T_cam_lidar[:3, 3] - p.T_cam_lidar[:3, 3]) > 0.05
            for p in picked
        ):
            picked.append(r)
        if len(picked) >= cfg.refine_top_k:
            break
    fine = SilhouetteObjective(obs, camera, cfg, coverage=False)
    best: tuple[float, FloatArray, LMResult, LMResult] | None = None
    for r in picked:
        fine.set_edge_sigmas(r.T_cam_lidar)
        f1 = _lm(fine, r.T_cam_lidar, cfg.max_iterations, cfg, "huber")
        fine.set_edge_sigmas(f1.T_cam_lidar)
        f2 = _lm(fine, f1.T_cam_lidar, cfg.max_iterations, cfg, cfg.fine_loss)
        coarse.set_edge_sigmas(f2.T_cam_lidar)
        score = _lm(coarse, f2.T_cam_lidar, 0, cfg, "huber").cost
        if best is None or score < best[0]:
            best = (score, f2.T_cam_lidar, r, f2)
    assert best is not None
    _, T, r_coarse, r_fine = best
    history = [
        {"stage": 0.0, "iteration": float(k), "cost": c} for k, c in enumerate(r_coarse.history)
    ]
    history += [
        {"stage": 1.0, "iteration": float(k), "cost": c} for k, c in enumerate(r_fine.history)
    ]
    return T, r_fine.converged, r_coarse.iterations + r_fine.iterations, history


def _assess(
    obs: list[Observation],
    camera: Camera,
    T: FloatArray,
    T0: FloatArray,
    method: str,
    converged: bool,
    iterations: int,
    history: list[dict[str, float]],
    cfg: CalibrationConfig,
    check_deviation: bool = True,
) -> CalibrationResult:
    reports = [observation_report(o, camera, T, cfg.solver.mask_sigma_px) for o in obs]
    fine = SilhouetteObjective(obs, camera, cfg.solver, coverage=False)
    unc = uncertainty(
        obs,
        camera,
        T,
        fine,
        cfg.solver.huber_k,
        cfg.solver.fine_loss,
        cfg.quality.covariance_inflation,
    )
    checks = result_checks(reports, unc, T, T0, converged, cfg.quality, check_deviation)
    if method != "default":
        checks += _minimum_check(fine, T, unc, method, cfg)
    checks += data_checks(obs, reports, camera, cfg.quality)
    reasons = [c.message for c in checks if c.level == FAIL]
    warnings = [c.message for c in checks if c.level == WARN]
    return CalibrationResult(
        T_cam_lidar=T,
        method=method,
        converged=converged,
        iterations=iterations,
        history=history,
        observations=reports,
        uncertainty=unc,
        T_init=T0,
        start={},
        warnings=warnings,
        quality_ok=not reasons,
        quality_reasons=reasons,
        checks=[c.as_dict() for c in checks],
    )


def _minimum_check(
    fine: SilhouetteObjective,
    T: FloatArray,
    unc: Uncertainty,
    method: str,
    cfg: CalibrationConfig,
) -> list[Check]:
    """The paper's methods stop where their own pairing is satisfied, which need not be where the
    silhouettes fit (the closest drift, a keypoint valley): refine from T with the default
    objective; a move of more than a few sigmas warns, and fails when it is also larger than
    the weak-geometry limits (0.3 deg, 2 cm by default)."""
    fine.set_edge_sigmas(T)
    r = _lm(fine, T, 15, cfg.solver, cfg.solver.fine_loss)
    e = error_lidar_axes(r.T_cam_lidar, T)
    sd = np.r_[np.radians(unc.sigma_rpy_deg), unc.sigma_xyz_m]
    z = np.abs(e) / np.maximum(sd, 1e-12)
    k = int(np.argmax(z))
    if z[k] <= cfg.quality.max_minimum_shift_sigma:
        return []
    axis = ("roll", "pitch", "yaw", "x", "y", "z")[k]
    shift = np.degrees(e[k]) if k < 3 else 100 * e[k]
    unit = "deg" if k < 3 else "cm"
    # a shift within what the weak-geometry warning tolerates is a warning, beyond it a failure
    big = (
        np.degrees(np.abs(e[:3])).max() > cfg.quality.max_sigma_rotation_deg
        or np.abs(e[3:]).max() > cfg.quality.max_sigma_translation_m
    )
    return [
        Check(
            "not-at-minimum",
            FAIL if big else WARN,
            f"{method} stopped away from where the silhouettes fit best: refining its result "
            f"moves {axis} by {shift:+.2f} {unit} ({z[k]:.0f} sigma). Use --method default",
        )
    ]


def with_solver(config: CalibrationConfig | None, **changes: object) -> CalibrationConfig:
    """A copy of ``config`` with solver fields changed (convenience for scripts and tests)."""
    cfg = config or CalibrationConfig()
    return replace(cfg, solver=replace(cfg.solver, **changes))  # type: ignore[arg-type]
