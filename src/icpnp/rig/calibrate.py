"""Calibrating a rig: every camera alone, then each link group jointly (see :mod:`icpnp.rig`)."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.calibrate import assess, calibrate_observed
from icpnp.config import CalibrationConfig
from icpnp.dataset.links import CameraLink
from icpnp.dataset.types import Dataset
from icpnp.errors import CalibrationError, ConfigError
from icpnp.geometry import pose_error
from icpnp.methods import MethodTrace
from icpnp.observations import Observation
from icpnp.quality.covariance import left_covariance, uncertainty_from_left
from icpnp.result import CalibrationResult
from icpnp.rig.joint import (
    Member,
    fuse_covariances,
    link_groups,
    propagate,
    solve_joint,
)
from icpnp.rig.judge import _link_checks, _own_check, _rig_only, _strain, _with_rig
from icpnp.verdict import FAIL, INFO, Check, Verdict, verdict_of

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


@dataclass
class RigResult:
    """A rig's calibration: every camera's result, and how the rig tied them.

    Attributes:
        cameras: camera name -> its result in the rig (the joint one for linked cameras); a
            camera that could not be calibrated is in ``errors`` instead.
        own: camera name -> its result alone (camera by camera), for comparison.
        errors: camera name -> why it has no result.
        links: the known camera-to-camera extrinsics used.
        joint: per link group (its cameras joined by ``+``), the joint solve's summary.
        timings_s: seconds per stage.
    """

    cameras: dict[str, CalibrationResult]
    own: dict[str, CalibrationResult]
    errors: dict[str, str]
    links: list[CameraLink]
    joint: dict[str, dict[str, Any]] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def verdict(self) -> Verdict:
        """The worst camera's verdict (FAIL when a camera has no result)."""
        if self.errors or not self.cameras:
            return "FAIL"
        return verdict_of([c for r in self.cameras.values() for c in r.checks])

    def link_errors(self) -> list[dict[str, Any]]:
        """Per link, how far the result's relative pose is from it (degrees, metres, sigmas)."""
        out = []
        for link in self.links:
            a, b = self.cameras.get(link.to), self.cameras.get(link.from_)
            if a is None or b is None:
                continue
            e = link.error(a.T_cam_lidar, b.T_cam_lidar)
            r = link.residual(a.T_cam_lidar, b.T_cam_lidar)
            out.append(
                {
                    "link": link.label,
                    "rotation_deg": float(np.degrees(np.linalg.norm(e[:3]))),
                    "translation_m": float(np.linalg.norm(e[3:])),
                    "sigmas": float(np.abs(r).max()),
                }
            )
        return out

    def summary(self) -> dict[str, Any]:
        """The rig file's status block."""
        return {
            "verdict": self.verdict,
            "cameras": {n: r.verdict for n, r in self.cameras.items()},
            "errors": self.errors,
            "links": self.link_errors(),
        }


def calibrate_rig(
    datasets: dict[str, Dataset],
    links: Sequence[CameraLink] = (),
    T_init: dict[str, FloatArray] | None = None,
    method: str = "default",
    *,
    start: str | None = None,
    mounting: dict[str, str] | None = None,
    config: CalibrationConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> RigResult:
    """Calibrate every camera of a rig to its lidar (see the module docstring).

    Args:
        datasets: camera name -> its dataset (the same lidar scans, that camera's images and
            masks or boxes).
        links: known camera-to-camera extrinsics among the named cameras.
        T_init / mounting: per camera, an initial guess or a mounting code (see
            :func:`icpnp.calibrate.calibrate`); a camera without either starts from the default.
        method, start, config, progress: as for :func:`icpnp.calibrate.calibrate` (every camera).
    Raises:
        ConfigError: a link or an initial guess names a camera the rig does not have.
        CalibrationError: no camera can be calibrated (each one's reason named).
    """
    cfg = config or CalibrationConfig()
    names = list(datasets)
    T_init, mounting = T_init or {}, mounting or {}
    for what, keys in (("initial guess", T_init), ("mounting", mounting)):
        unknown = sorted(set(keys) - set(names))
        if unknown:
            raise ConfigError(f"{what} for unknown camera(s) {', '.join(unknown)}")
    for link in links:
        for n in (link.to, link.from_):
            if n not in datasets:
                raise ConfigError(
                    f"{link.source + ': ' if link.source else ''}link {link.label}: no camera "
                    f"{n!r} in the rig ({', '.join(names)})"
                )
    say = progress or (lambda stage: None)
    own, observed, errors, timings = {}, {}, {}, {}
    for name in names:
        t0 = time.perf_counter()
        say(f"camera {name}")
        try:
            own[name], observed[name] = calibrate_observed(
                datasets[name],
                T_init.get(name),
                method,
                start=start,
                mounting=mounting.get(name),
                config=cfg,
                progress=lambda s, n=name: say(f"{n}: {s}"),  # type: ignore[misc]
            )
        except CalibrationError as err:
            errors[name] = str(err)
            log.warning("camera %s: %s", name, err)
        timings[f"camera {name}"] = time.perf_counter() - t0
    if not own:
        raise CalibrationError(
            "no camera could be calibrated: " + "; ".join(f"{n}: {e}" for n, e in errors.items())
        )
    rig = RigResult(dict(own), own, {}, list(links), timings_s=timings)
    for group in link_groups(names, links):
        if len(group) > 1:
            t0 = time.perf_counter()
            used, notes = _restart_from_links(group, datasets, own, observed, errors, links, cfg,
                                              method, say)  # fmt: skip
            say(f"joint solve of {', '.join(group)}")
            _solve_group(rig, group, datasets, used, errors, cfg, method, notes, mounting)
            if _restart_again(group, own, rig, used):  # every camera failed alone, the rig not
                joint = {n: rig.cameras[n] for n in group if n in used}
                seen = {n: used[n][1] for n in joint}
                again, more = _restart_from_links(group, datasets, joint, seen, errors, links,
                                                  cfg, method, say)  # fmt: skip
                if any(again[n][0] is not joint.get(n) for n in again):
                    # a camera not restarted keeps its first round's own result and objects
                    # (its joint result holds the other cameras already)
                    again = {n: again[n] if again[n][0] is not joint.get(n) else used[n]
                             for n in again}  # fmt: skip
                    notes = {n: notes.get(n, []) + more.get(n, []) for n in group}
                    _solve_group(rig, group, datasets, again, errors, cfg, method, notes,
                                 mounting)  # fmt: skip
            rig.timings_s[f"joint {'+'.join(group)}"] = time.perf_counter() - t0
    rig.errors = {n: e for n, e in errors.items() if n not in rig.cameras}
    return rig


_RANK = {"PASS": 0, "WARN": 1, "FAIL": 2}


def _anchor(group: list[str], own: dict[str, CalibrationResult]) -> str | None:
    """The group's best own result: the best verdict, then the smallest rotation sigma."""
    have = [n for n in group if n in own]
    if not have:
        return None
    return min(have, key=lambda n: (_RANK[own[n].verdict], max(own[n].uncertainty.sigma_rpy_deg)))


def _restart_again(
    group: list[str],
    own: dict[str, CalibrationResult],
    rig: RigResult,
    used: dict[str, tuple[CalibrationResult, list[Observation]]],
) -> bool:
    """A second round of restarts, from the joint result: when no camera passed alone (the
    first round had no anchor), a camera passes in the rig and another still fails."""
    alone_ok = any(own[n].verdict != "FAIL" for n in group if n in own)
    joint = [rig.cameras[n].verdict for n in group if n in used and n in rig.cameras]
    return not alone_ok and "FAIL" in joint and any(v != "FAIL" for v in joint)


def _unrefined(
    group: list[str],
    datasets: dict[str, Dataset],
    own: dict[str, CalibrationResult],
    used: dict[str, tuple[CalibrationResult, list[Observation]]],
    notes: dict[str, list[Check]],
    cfg: CalibrationConfig,
    method: str,
    say: Callable[[str], None],
) -> dict[str, tuple[CalibrationResult, list[Observation]]]:
    """No camera passed alone: each one's objects as its extraction found them from its own
    start, not as its own (failed) result re-selected them, so that the pooled observations are
    the same objects the links tie together."""
    plain = dataclasses.replace(cfg, extraction=dataclasses.replace(cfg.extraction, refine=False))
    out = dict(used)
    for n in group:
        if n not in own or not cfg.extraction.refine:
            continue
        say(f"{n}: its objects as found from its start (every camera failed alone)")
        try:
            out[n] = calibrate_observed(datasets[n], own[n].T_init, method, config=plain)
        except CalibrationError as err:
            notes[n].append(Check("rig-restart", INFO, f"{n}: without refinement: {err}"))
            continue
        notes[n].append(
            Check(
                "rig-restart",
                INFO,
                f"{n}: every camera failed alone: its objects as found from its start (before "
                "its own result re-selected them) go into the joint solve",
            )
        )
    return out


def _restart_from_links(
    group: list[str],
    datasets: dict[str, Dataset],
    own: dict[str, CalibrationResult],
    observed: dict[str, list[Observation]],
    errors: dict[str, str],
    links: Sequence[CameraLink],
    cfg: CalibrationConfig,
    method: str,
    say: Callable[[str], None],
) -> tuple[dict[str, tuple[CalibrationResult, list[Observation]]], dict[str, list[Check]]]:
    """Each camera's result and observations for the joint solve: its own, unless it failed or
    is far from the best camera's result carried through the links; then it is calibrated
    again from that carried extrinsic, so that its objects are found with a good start (a weak
    camera's own objects may be the wrong ones: they would pull the rig off)."""
    used = {n: (own[n], observed[n]) for n in group if n in own}
    notes: dict[str, list[Check]] = {n: [] for n in group}
    anchor = _anchor(group, own)
    if anchor is None:
        return used, notes
    if own[anchor].verdict == "FAIL":
        return _unrefined(group, datasets, own, used, notes, cfg, method, say), notes
    group_links = [k for k in links if k.to in group and k.from_ in group]
    carried = propagate(anchor, own[anchor].T_cam_lidar, group, group_links)
    for n in group:
        if n == anchor or n not in carried:
            continue
        if n in own and own[n].verdict != "FAIL":
            d = pose_error(own[n].T_cam_lidar, carried[n])
            r = cfg.rig
            if (
                d.rotation_deg <= r.restart_rotation_deg
                and d.translation_m <= r.restart_translation_m
            ):
                continue
            why = f"{d.rotation_deg:.2f} deg / {100 * d.translation_m:.1f} cm from {anchor}'s"
        else:
            why = "it failed on its own" if n in own else f"none on its own ({errors.get(n)})"
        say(f"{n}: again from {anchor}'s result through the link")
        try:
            again = calibrate_observed(datasets[n], carried[n], method, start="given", config=cfg)
        except CalibrationError as err:
            notes[n].append(Check("rig-restart", INFO, f"{n}: from {anchor}'s result: {err}"))
            continue
        if n in own and own[n].verdict != "FAIL" and again[0].verdict == "FAIL":
            notes[n].append(
                Check("rig-restart", INFO, f"{n}: from {anchor}'s result it fails: kept its own")
            )
            continue
        used[n] = again
        notes[n].append(
            Check(
                "rig-restart",
                INFO,
                f"{n}: its own result ({why}) was replaced: calibrated again from {anchor}'s "
                "through the link (its objects found again from there)",
            )
        )
    return used, notes


def _solve_group(
    rig: RigResult,
    group: list[str],
    datasets: dict[str, Dataset],
    used: dict[str, tuple[CalibrationResult, list[Observation]]],
    errors: dict[str, str],
    cfg: CalibrationConfig,
    method: str,
    notes: dict[str, list[Check]],
    mounting: dict[str, str],
) -> None:
    """Solve one link group jointly and put its cameras' results into ``rig.cameras``."""
    links = [k for k in rig.links if k.to in group and k.from_ in group]
    members = [
        Member(
            n,
            datasets[n].camera,
            used[n][1] if n in used else [],
            cfg.objective,
            (used[n][0].mask_dilation_px or 0.0) if n in used else 0.0,
        )
        for n in group
    ]
    base_of = {n: used[n][0] for n in used}
    own_T = {n: base_of[n].T_cam_lidar for n in group if n in base_of}
    initial = {n: base_of[n].T_init for n in own_T if base_of[n].verdict == "FAIL"}
    try:
        joint = solve_joint(members, own_T, links, cfg, initial)
    except CalibrationError as err:
        for n in group:
            errors.setdefault(n, str(err))
        return
    rig.joint["+".join(group)] = {
        "cameras": group,
        "converged": joint.converged,
        "iterations": joint.iterations,
        "cost": joint.cost,
        "start": joint.start,
    }
    # each camera's own evidence judged at the joint estimate (its checks and covariance there:
    # not at its own result, which may be a wrong minimum with a tight covariance)
    judged: dict[str, CalibrationResult] = {}
    for m in members:
        base = base_of.get(m.name)
        if base is None:
            continue
        T = joint.T_cam_lidar[m.name]
        trace = MethodTrace(
            T, joint.converged, joint.iterations, [], "" if joint.converged else "joint solve",
            base.mask_dilation_px,
        )  # fmt: skip
        first = rig.own.get(m.name, base)  # the user's start, also after a restart
        judged[m.name] = assess(
            m.observations, m.camera, trace, first.T_init, method, cfg,
            check_deviation=mounting.get(m.name) != "all",
        )  # fmt: skip
    cov_at = {n: left_covariance(r.uncertainty, r.T_cam_lidar) for n, r in judged.items()}
    strain = {k.label: _strain(k, joint) for k in links}
    trusted = [k for k in links if strain[k.label] <= cfg.rig.max_link_strain]
    fused = fuse_covariances(group, cov_at, joint.T_cam_lidar, trusted)
    for m in members:
        rig_checks = _link_checks(m.name, links, strain, joint, cfg)
        T = joint.T_cam_lidar[m.name]
        unc = uncertainty_from_left(fused[m.name], T)
        if m.name in judged:
            own = rig.own.get(m.name, base_of[m.name])  # compared with the camera truly alone
            result = judged[m.name]
            unc.residual_scale = result.uncertainty.residual_scale
            unc.model_errors = result.uncertainty.model_errors
            unc.bootstrap = own.uncertainty.bootstrap
            rig_checks += _own_check(m.name, T, own, cov_at[m.name], fused[m.name], unc, cfg)
            result = _with_rig(result, base_of[m.name], own, unc, rig_checks, joint, cfg)
        else:
            result = _rig_only(m.name, T, joint, unc, links, errors, cfg, method)
            result.checks += rig_checks
        result.checks = notes.get(m.name, []) + result.checks
        rig.cameras[m.name] = result
    observed = [m.name for m in members if m.name in base_of]
    if all(rig.cameras[n].verdict == "FAIL" for n in observed):
        for m in members:  # carried from cameras that all failed: no better than they are
            if m.name not in base_of:
                rig.cameras[m.name].checks.append(
                    Check(
                        "rig-only",
                        FAIL,
                        f"{m.name}: carried from camera(s) {', '.join(observed)}, and every one "
                        "of them failed",
                    )
                )
