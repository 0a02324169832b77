"""Calibration, orchestrated: observations -> method -> refinement -> quality (no I/O).

:func:`calibrate` takes a dataset (object masks and whole scans or object clouds), finds the
objects' points when needed (:mod:`icpnp.objects`), builds one observation per (frame, object),
starts the chosen method (:data:`icpnp.methods.METHODS`) from hypotheses
(:mod:`icpnp.methods.initialization`), alternates with re-selecting the object points when they
came from whole scans, and judges the result (:mod:`icpnp.quality`): the verdict is the checks'.
:func:`solve` does the same from observations.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.masks.boxes import Box
from icpnp.dataset.types import Dataset
from icpnp.errors import CalibrationError, ConfigError
from icpnp.geometry import invert_T, is_rigid, make_T
from icpnp.matching import MaskField
from icpnp.methods import METHODS, MethodTrace
from icpnp.methods.initialization import (
    DEFAULT_MOUNTING,
    bearing_hypotheses,
    mounting_names,
    mounting_rotation,
)
from icpnp.methods.lm import fine_kernel, levenberg_marquardt
from icpnp.observations import BoxSides, Observation, make_observation
from icpnp.quality import (
    bootstrap_check,
    bootstrap_spread,
    data_checks,
    minimum_check,
    model_error_checks,
    model_error_prior,
    observation_report,
    result_checks,
    start_checks,
    uncertainty,
)
from icpnp.quality.checks import START_CHECKS
from icpnp.residuals import Problem, SilhouetteModel
from icpnp.residuals.scene import JointProblem, SceneEdgeTerm
from icpnp.result import CalibrationResult
from icpnp.silhouette import ScanGeometry
from icpnp.verdict import INFO, WARN, Check

if TYPE_CHECKING:
    from icpnp.objects import Extraction

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

STARTS = ("auto", "given")
MINIMUM_CHECK_ITERATIONS = 15
"""LM steps of the default objective that refine a paper method's result for its check."""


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
        method: a name of :data:`icpnp.methods.METHODS` (``default``, ``closest``,
            ``closest-affine``, ``keypoints``).
        start: ``auto`` (object-bearing hypotheses, the default for ``default``) or ``given``
            (start exactly from T_init, the paper's way and the default of its methods).
        mounting: mounting code (e.g. ``+x-z``, ``left``) used when T_init is None, or ``all``
            to try the 24 axis-aligned mountings.
        config: every section's thresholds and limits.
        progress: called with a short description as each stage starts (a progress display).
    Raises:
        CalibrationError: the data cannot give a calibration (named frame and reason).
        ConfigError: an unknown method, start or mounting, or a T_init that is not rigid.
    """
    result, _ = calibrate_observed(
        dataset, T_init, method, start=start, mounting=mounting, config=config, progress=progress
    )
    return result


def calibrate_observed(
    dataset: Dataset,
    T_init: FloatArray | None = None,
    method: str = "default",
    *,
    start: str | None = None,
    mounting: str | None = None,
    config: CalibrationConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[CalibrationResult, list[Observation]]:
    """:func:`calibrate`, also returning the observations of the result (the object points
    as the refinement left them): a rig solve (:mod:`icpnp.rig`) reuses them."""
    cfg = config or CalibrationConfig()
    _check_method(method, start)
    say = progress or (lambda stage: None)
    t0 = time.perf_counter()
    from icpnp.objects.segments import is_segmentation

    segmented = is_segmentation(dataset, cfg.extraction.segments)
    dataset, prepared = _prepare(dataset, cfg, segmented)
    if any(set(f.masks) - set(f.object_clouds) for f in dataset.frames):
        say(f"finding the objects in {len(dataset.frames)} scans")
    extraction = _extract_if_needed(dataset, T_init, mounting, cfg, segmented)
    t_extract = time.perf_counter() - t0
    fields: dict[tuple[str, str], MaskField] = {}
    built: dict[tuple[str, str], tuple[object, Observation]] = {}
    observations = dataset_observations(dataset, cfg, extraction, fields, built)
    t_obs = time.perf_counter() - t0 - t_extract
    say(f"solving ({method}, {len(observations)} observations)")
    result = solve(
        observations, dataset.camera, T_init, method, start=start, mounting=mounting, config=cfg
    )
    timings = {"extraction": t_extract, "observations": t_obs, **result.timings_s}
    if extraction is not None and cfg.extraction.refine:
        t0 = time.perf_counter()
        say("refining the object points with the calibration")
        result, observations = _refine(
            dataset, extraction, result, method, cfg, fields, observations, built, mounting != "all"
        )
        timings["refine"] = time.perf_counter() - t0
    if cfg.quality.bootstrap_samples > 0 and len(observations) >= max(
        cfg.quality.bootstrap_min_observations, 2
    ):
        t0 = time.perf_counter()
        say(f"checking the uncertainty ({cfg.quality.bootstrap_samples} bootstrap resamples)")
        boot = bootstrap_spread(
            observations,
            dataset.camera,
            result.T_cam_lidar,
            cfg.objective,
            cfg.solver,
            result.uncertainty,
            cfg.quality.bootstrap_samples,
            mask_dilation_px=result.mask_dilation_px or 0.0,
            method=cfg.quality.bootstrap_method,
        )
        result.uncertainty.bootstrap = boot
        result.checks += bootstrap_check(boot, len(observations), cfg.quality)
        timings["bootstrap"] = time.perf_counter() - t0
    if cfg.scene.mode != "off":
        t0 = time.perf_counter()
        say("refining with the whole scene's depth edges")
        geometries = (
            {s: (g.geometry, g.ground.mask) for s, g in extraction.segmentation.items()}
            if extraction is not None
            else None
        )
        result = scene_stage(dataset, observations, result, method, cfg, mounting, geometries)
        timings["scene"] = time.perf_counter() - t0
    result.timings_s = timings
    if extraction is not None:
        result.extraction = extraction.summary()
        result.object_indices = dict(extraction.indices)
        result.checks = list(extraction.notes) + result.checks
    result.checks = prepared + result.checks
    return result, observations


def scene_stage(
    dataset: Dataset,
    observations: list[Observation],
    result: CalibrationResult,
    method: str,
    cfg: CalibrationConfig,
    mounting: str | None = None,
    geometries: dict[str, tuple[ScanGeometry, NDArray[np.bool_]]] | None = None,
) -> CalibrationResult:
    """The scene stage (:mod:`icpnp.scene`) from the objects' result, as :func:`calibrate`
    runs it: the joint result, judged again (covariance of the joint problem, every check, and
    whether it agrees with the objects' result), or the objects' result with the reason the
    scene could not help (``result`` itself, its ``scene`` summary and checks updated).
    ``geometries``: per frame stem, the scan's geometry and ground mask when the extraction
    that found the observations' points computed them (None: the stage computes its own)."""
    from icpnp.scene import refine_scene
    from icpnp.scene.refine import agreement

    if cfg.scene.mode == "on" and not any(f.image is not None for f in dataset.frames):
        raise CalibrationError(
            "scene.mode is on but no frame has an image (give the images, or --scene off)"
        )
    outcome = refine_scene(
        dataset,
        observations,
        result.T_cam_lidar,
        cfg,
        result.mask_dilation_px or 0.0,
        geometries,
    )
    log.info("%s", outcome.message())
    summary = outcome.summary()
    summary["objects_only"] = {
        "T_cam_lidar": result.T_cam_lidar.tolist(),
        "sigma_rpy_deg": list(result.uncertainty.sigma_rpy_deg),
        "sigma_xyz_m": list(result.uncertainty.sigma_xyz_m),
        "verdict": result.verdict,
    }
    note = Check("scene", INFO, outcome.message())
    if not outcome.refined or outcome.problem is None:
        result.scene = summary
        result.checks = [*result.checks, note]
        return result
    trace = MethodTrace(
        outcome.T_cam_lidar,
        converged=outcome.converged,
        iterations=sum(int(lv["iterations"]) for lv in outcome.levels),
        history=result.history,
        mask_dilation_px=result.mask_dilation_px,
    )
    judged = assess(
        observations,
        dataset.camera,
        trace,
        result.T_init,
        method,
        cfg,
        check_deviation=mounting != "all",
        scene_terms=outcome.problem.scene,
    )
    judged.start = result.start
    kept = [c for c in result.checks if c.code.startswith("bootstrap")]
    judged.checks = [_resolved(c) for c in judged.checks] + [*kept, note]
    judged.checks += agreement(result, judged, cfg.scene.agreement_sigma)
    judged.scene = summary
    return judged


SCENE_RESOLVES = ("one-depth", "one-region")
"""Data checks about the objects' own ambiguity (one distance, one part of the image), which the
scene's edges at many distances and all over the image resolve: INFO once the scene stage has
refined (the joint covariance, the uncertainty checks and ``scene-agreement`` still judge it)."""


def _resolved(c: Check) -> Check:
    if c.code in SCENE_RESOLVES and c.level == WARN:
        return Check(c.code, INFO, f"{c.message} (the scene stage's edges resolve it)")
    return c


def _prepare(
    dataset: Dataset, cfg: CalibrationConfig, segmented: bool = False
) -> tuple[Dataset, list[Check]]:
    """The candidate segments of a full-image segmentation (``segmented``), the observations
    chosen (``extraction.max_observations``) and the scans deskewed (``extraction.deskew``)
    before extraction, with what was done as info checks."""
    notes: list[Check] = []
    ex = cfg.extraction
    if segmented:
        from icpnp.objects.segments import choose_segments

        dataset, segments = choose_segments(dataset, ex)
        notes += [Check("segments", INFO, line) for line in segments.summary()]
        notes += [
            Check("segment-left-out", INFO, f"{stem}/{name}: {why}")
            for stem, rejected in segments.rejected.items()
            for name, why in rejected.items()
        ]
        if not dataset.frames:
            raise CalibrationError(
                "no segment can be an object's silhouette: " + " | ".join(segments.summary())
            )
    if ex.max_observations > 0:
        from icpnp.selection import choose_observations, rect_of_mask

        rects = [rect_of_mask(f.stem, n, m) for f in dataset.frames for n, m in f.masks.items()]
        cam = dataset.camera
        chosen = choose_observations(rects, cam.width, cam.height, ex.max_observations)
        if not chosen.kept:
            raise CalibrationError(
                "no observation is usable: "
                + "; ".join(f"{s}/{n}: {r}" for (s, n), r in chosen.reasons.items())
            )
        keep = set(chosen.kept)
        frames = []
        for f in dataset.frames:
            masks = {n: m for n, m in f.masks.items() if (f.stem, n) in keep}
            if masks:
                frames.append(dataclasses.replace(f, masks=masks))
        dataset = dataclasses.replace(dataset, frames=frames)
        notes += [
            Check("observation-selection", INFO, f"{s}/{n}: {r}")
            for (s, n), r in sorted(chosen.reasons.items())
        ]
    if ex.deskew:
        from icpnp.objects.ego import deskew_dataset

        dataset, said = deskew_dataset(dataset, ex)
        notes += [Check("deskew", INFO, line) for line in said]
    return dataset, notes


def _check_method(method: str, start: str | None) -> None:
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if start is not None and start not in STARTS:
        raise ConfigError(f"unknown start {start!r}; choose auto or given")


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
    observations: list[Observation],
    built: dict[tuple[str, str], tuple[object, Observation]],
    check_deviation: bool = True,
) -> tuple[CalibrationResult, list[Observation]]:
    """Alternate like ICP: with a calibration in hand, the masks tell which points belong to each
    object (a cluster that merged two cars is cut to the masked one); solve again from there
    (warm: the default method's fine solves only, from the first result).
    A first round keeps a wide margin when the first result is poor, a second a tight one.
    A round is kept only when it fits the masks better. ``observations``: the result's (the
    extraction's as it stands, not rebuilt here). Returns the result and its observations."""
    from icpnp.objects import refine_with_extrinsic

    rms_px = np.nanmedian([o.edge_rms_px for o in result.observations])
    margins = [cfg.extraction.refine_margin_px]
    if not result.quality_ok and np.isfinite(rms_px):
        margins.insert(0, float(np.clip(3.0 * rms_px, 6.0, 40.0)))
    base = extraction.snapshot()  # every round re-selects from the original clusters
    # warm: the solve starts at the first one's answer, so the default method skips its coarse
    # stage (the far-start robustness) and goes straight to the fine solves
    warm = replace(cfg, default=replace(cfg.default, coarse_iterations=0))
    for margin in margins:
        kept = extraction.snapshot()
        extraction.restore(base)
        changed = refine_with_extrinsic(
            extraction, dataset, result.T_cam_lidar, cfg.extraction, margin_px=margin
        )
        refined = None
        if changed:
            try:
                obs = dataset_observations(dataset, cfg, extraction, fields, built)
                refined = solve(
                    obs, dataset.camera, result.T_cam_lidar, method, start="given", config=warm
                )
            except CalibrationError:
                refined = None
        if refined is not None:  # judged against the run's own start, not this round's
            refined.T_init, refined.start = result.T_init, result.start
            refined.checks = [c for c in refined.checks if c.code not in START_CHECKS]
            refined.checks += start_checks(
                refined.T_cam_lidar, result.T_init, cfg.quality, check_deviation
            )
        better = refined is not None and (
            (refined.quality_ok, -_edge_ratio(refined)) >= (result.quality_ok, -_edge_ratio(result))
        )
        if better and refined is not None:
            result, observations = refined, obs
        else:
            extraction.restore(kept)
    return result, observations


def _extract_if_needed(
    dataset: Dataset,
    T_init: FloatArray | None,
    mounting: str | None,
    cfg: CalibrationConfig,
    segmented: bool = False,
) -> Extraction | None:
    if not any(set(f.masks) - set(f.object_clouds) for f in dataset.frames):
        return None
    from icpnp.objects import extract_objects

    extraction = extract_objects(dataset, T_init, mounting, cfg.extraction, segmentation=segmented)
    for c in extraction.notes:
        log.info("%s", c.message)
    return extraction


OCCLUDER_MARGIN_PX = 3.0
"""A box side within this of a nearer object's box counts as behind it."""
OCCLUDER_NEARER_M = 0.5
"""An object at least this much nearer (median range of its points) occludes another."""


def visible_sides(
    sides: BoxSides, name: str, boxes: dict[str, Box], clouds: dict[str, PointCloud]
) -> BoxSides:
    """The box's sides without those behind a nearer object's box in the same frame (the
    object may go on behind it: KITTI boxes of partly occluded cars span the hidden part).
    Nearer: by the median range of the objects' points, or when either has none, by the box
    reaching lower in the image (objects on the ground)."""

    def depth(n: str) -> float | None:
        c = clouds.get(n)
        return float(np.median(np.linalg.norm(c.points, axis=1))) if c is not None else None

    mine, d_mine = boxes[name].box_px, depth(name)
    for other, box in boxes.items():
        if other == name:
            continue
        d = depth(other)
        if d is not None and d_mine is not None:
            nearer = d < d_mine - OCCLUDER_NEARER_M
        else:
            nearer = box.box_px[3] > mine[3] + OCCLUDER_MARGIN_PX
        if nearer:
            sides = sides.hidden_by(box.box_px, OCCLUDER_MARGIN_PX)
    return sides


def dataset_observations(
    dataset: Dataset,
    cfg: CalibrationConfig,
    extraction: Extraction | None = None,
    fields: dict[tuple[str, str], MaskField] | None = None,
    built: dict[tuple[str, str], tuple[object, Observation]] | None = None,
) -> list[Observation]:
    """One observation per (frame, object mask), with the object's lidar points.

    Uses ``frame.object_clouds`` when the dataset supplies them, else the extraction's points;
    observations without points are skipped (the extraction says why). ``fields`` caches the
    masks' look-up tables between calls (the masks do not change when the points are refined);
    ``built`` keeps each observation with the cloud it was made from, reused while that cloud is
    the same object (a refinement replaces only the clouds it changes).
    """
    obs: list[Observation] = []
    sideless: list[str] = []
    fields = {} if fields is None else fields
    built = {} if built is None else built
    for f in dataset.frames:
        seg = extraction.segmentation.get(f.stem) if extraction is not None else None
        geometry = seg.geometry if seg is not None else ScanGeometry.from_cloud(f.cloud)
        clouds: dict[str, PointCloud] = {}
        for name in f.masks:
            cloud = f.object_clouds.get(name)
            if cloud is None and extraction is not None:
                cloud = extraction.clouds.get((f.stem, name))
            if cloud is not None:
                clouds[name] = cloud
        for name, mask in f.masks.items():
            cloud = clouds.get(name)
            if cloud is None:
                continue
            key = (f.stem, name)
            if key not in fields and mask.any():
                fields[key] = MaskField.from_mask(mask)
            if key in built and built[key][0] is cloud:
                obs.append(built[key][1])
                continue
            box = f.boxes.get(name)
            sides = None
            if box is not None:
                cam = dataset.camera
                sides = visible_sides(
                    BoxSides.from_box(
                        box.box_px,
                        cam.width,
                        cam.height,
                        bottom=cfg.objective.box_bottom,
                        usable=box.sides_drawn,
                    ),
                    name,
                    f.boxes,
                    clouds,
                )
                if sides.n_known == 0:
                    sideless.append(f"{f.stem}/{name}")
                    log.warning(
                        "%s/%s: no side of its box is evidence (at the image border, behind a "
                        "nearer object, or not drawn in the image): not used",
                        f.stem,
                        name,
                    )
                    continue
            o = make_observation(
                f.stem,
                name,
                cloud.points,
                mask,
                dataset.camera,
                geometry,
                ring=cloud.field("ring"),
                bottom_edges=cfg.objective.bottom_edges or (sides is not None and sides.known[3]),
                min_points=cfg.quality.min_points,
                mask_field=fields.get(key),
                box=sides,
            )
            built[key] = (cloud, o)
            obs.append(o)
    if not obs and sideless:
        shown = ", ".join(sideless[:4]) + (", ..." if len(sideless) > 4 else "")
        raise CalibrationError(
            f"no box has a side that is evidence ({shown}): sides at the image border, behind "
            "a nearer object, or not drawn in the image (nuScenes' 2D boxes are projected 3D "
            "boxes) say nothing about the object's outline: give masks or detector boxes"
        )
    if not obs:
        why = list(extraction.dropped.values()) if extraction is not None else []
        shown = "; ".join(why[:3]) + ("; ..." if len(why) > 3 else "")
        raise CalibrationError(
            "no observation has object points: nothing to calibrate"
            + (f" ({shown})" if why else "")
        )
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
    _check_method(method, start)
    chosen = METHODS[method]
    start = start or chosen.start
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
        hypotheses = bearing_hypotheses(obs, camera, base, centers, cfg.start.roll_hypotheses)
    else:
        hypotheses = [T0]
    timings["hypotheses"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    trace = chosen.solve(obs, camera, hypotheses, cfg)
    timings["solve"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = assess(obs, camera, trace, T0, method, cfg, check_deviation=mounting != "all")
    result.start = {"mode": start, "hypotheses": len(hypotheses)}
    timings["quality"] = time.perf_counter() - t0
    result.timings_s = timings
    return result


def assess(
    obs: list[Observation],
    camera: Camera,
    trace: MethodTrace,
    T0: FloatArray,
    method: str,
    cfg: CalibrationConfig,
    check_deviation: bool = True,
    scene_terms: Sequence[SceneEdgeTerm] = (),
) -> CalibrationResult:
    """Judge a method's estimate: per-observation residuals, the covariance of the default
    objective at it (with ``scene_terms``, of the joint problem of the scene stage), and every
    check (the verdict is theirs)."""
    T = trace.T_cam_lidar
    reports = [
        observation_report(o, camera, T, cfg.objective.mask_sigma_px, cfg.objective.box_sigma_px)
        for o in obs
    ]
    model = SilhouetteModel(obs, camera, cfg.objective)
    objects = model.problem(T, mask_dilation_px=trace.mask_dilation_px or 0.0)
    problem: Problem | JointProblem = JointProblem(objects, scene_terms) if scene_terms else objects
    robust = fine_kernel(cfg.objective)
    unc = uncertainty(
        problem,
        T,
        robust,
        cfg.quality.covariance_inflation,
        model_error_prior(cfg.quality, cfg.objective) if cfg.quality.model_errors else None,
        [o.label for o in obs],
        trace.mask_dilation_px,
    )
    checks: list[Check] = result_checks(
        reports, unc, T, T0, trace.converged, cfg.quality, check_deviation, why=trace.message
    )
    if METHODS[method].paper:
        refined = levenberg_marquardt(problem, T, robust, MINIMUM_CHECK_ITERATIONS, cfg.solver)
        checks += minimum_check(T, refined.T_cam_lidar, unc, method, cfg.quality)
    checks += model_error_checks(unc.model_errors, cfg.quality)
    checks += data_checks(obs, reports, camera, cfg.quality)
    return CalibrationResult(
        T_cam_lidar=T,
        method=method,
        converged=trace.converged,
        iterations=trace.iterations,
        history=trace.history,
        observations=reports,
        uncertainty=unc,
        T_init=T0,
        start={},
        checks=checks,
        mask_dilation_px=trace.mask_dilation_px,
    )
