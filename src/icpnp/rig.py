"""Rigs: one lidar and several cameras, calibrated in one run (no I/O).

:func:`calibrate_rig` first calibrates every camera alone, from its own observations
(:func:`icpnp.calibrate.calibrate_observed`). Known camera-to-camera extrinsics
(:class:`CameraLink`: a stereo pair's factory calibration, a rig's CAD) then tie cameras together
in one joint solve (:func:`solve_joint`):

- the parameters are every linked camera's T_cam_lidar;
- the cost is the sum of each camera's default objective (its own observations only, the fine
  robust kernel) plus each link's Gaussian prior on the relative pose
  ``T_to_from = T_to_lidar @ inv(T_from_lidar)``, in the link's sigmas;
- the start is the best, by that cost, of the cameras' own results and of every own result
  carried to the other cameras through the links (a weak camera's own result may be a wrong
  minimum: a strong camera's result and the link bring it to the right one).

A camera with no usable observation of its own gets its extrinsic from a linked camera and the
link (it is judged on that). Cameras without a link keep their own results: every extrinsic is
to the one lidar, so they are still one rig.

Each camera's result is judged by its own checks at the joint estimate
(:func:`icpnp.calibrate.assess`), with the rig's uncertainty: the camera's own information plus
the links' and the other cameras' (:func:`fuse_covariances`), and the rig checks:
``link-strained`` (the joint result departs from a link by more than
``rig.max_link_strain`` sigmas: the link is wrong, or the cameras' observations disagree with it)
and ``own-disagrees`` (the camera alone gives a different extrinsic than the rig, beyond
``rig.max_own_disagreement`` sigmas).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.calibrate import assess, calibrate_observed
from icpnp.camera import Camera
from icpnp.config import CalibrationConfig, ObjectiveConfig
from icpnp.dataset.links import CameraLink
from icpnp.dataset.types import Dataset
from icpnp.errors import CalibrationError, ConfigError
from icpnp.geometry import invert_T, pose_error
from icpnp.methods import MethodTrace
from icpnp.methods.lm import (
    coarse_kernel,
    fine_kernel,
    left_step,
    normal_equations,
)
from icpnp.observations import Observation
from icpnp.quality.checks import geometry_warnings
from icpnp.quality.covariance import Uncertainty, left_covariance, uncertainty_from_left
from icpnp.residuals import Problem, SilhouetteModel
from icpnp.result import CalibrationResult
from icpnp.verdict import FAIL, INFO, WARN, Check, Verdict, verdict_of

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

LINK_STEP = 1e-6
"""Finite-difference step of a link residual's Jacobian (rad, m): the residual is a few
matrix products, and 12 of them cost nothing next to one camera's projection."""


def link_jacobian(link: CameraLink, T_to_lidar: FloatArray, T_from_lidar: FloatArray) -> FloatArray:
    """(6, 12) d(link residual) / d(left perturbations of T_to_lidar, then T_from_lidar)."""
    J = np.zeros((6, 12))
    for k in range(12):
        d = np.zeros(6)
        d[k % 6] = LINK_STEP
        Ta, Tb = T_to_lidar, T_from_lidar
        plus = (left_step(Ta, d), Tb) if k < 6 else (Ta, left_step(Tb, d))
        minus = (left_step(Ta, -d), Tb) if k < 6 else (Ta, left_step(Tb, -d))
        J[:, k] = (link.residual(*plus) - link.residual(*minus)) / (2 * LINK_STEP)
    return J


def link_groups(names: Sequence[str], links: Sequence[CameraLink]) -> list[list[str]]:
    """The cameras in groups joined by links (each group in ``names`` order)."""
    neighbours: dict[str, set[str]] = {n: set() for n in names}
    for link in links:
        neighbours[link.to].add(link.from_)
        neighbours[link.from_].add(link.to)
    seen: set[str] = set()
    groups = []
    for n in names:
        if n in seen:
            continue
        group, queue = set(), deque([n])
        while queue:
            m = queue.popleft()
            if m in group:
                continue
            group.add(m)
            queue.extend(neighbours[m] - group)
        seen |= group
        groups.append([m for m in names if m in group])
    return groups


def propagate(
    anchor: str, T_anchor_lidar: FloatArray, group: Sequence[str], links: Sequence[CameraLink]
) -> dict[str, FloatArray]:
    """Every camera's T_cam_lidar in ``group`` from one camera's, through the links (breadth
    first: each camera from the first link that reaches it)."""
    out = {anchor: np.asarray(T_anchor_lidar, float)}
    queue = deque([anchor])
    while queue:
        a = queue.popleft()
        for link in links:
            if link.from_ == a and link.to not in out and link.to in group:
                out[link.to] = link.T_to_from @ out[a]
                queue.append(link.to)
            elif link.to == a and link.from_ not in out and link.from_ in group:
                out[link.from_] = invert_T(link.T_to_from) @ out[a]
                queue.append(link.from_)
    return out


class Member:
    """One camera of a joint solve: its intrinsics, observations (may be none) and the mask
    dilation its own solve estimated; the objective's fixed parts are built once."""

    def __init__(
        self,
        name: str,
        camera: Camera,
        observations: list[Observation],
        objective: ObjectiveConfig,
        mask_dilation_px: float = 0.0,
    ) -> None:
        self.name, self.camera, self.observations = name, camera, list(observations)
        self.mask_dilation_px = mask_dilation_px
        self.model = (
            SilhouetteModel(self.observations, camera, objective) if self.observations else None
        )


@dataclass
class JointSolution:
    """The outcome of :func:`solve_joint`.

    Attributes:
        T_cam_lidar: camera name -> (4, 4) its extrinsic.
        converged: every stage stopped at a minimum.
        iterations: LM steps over all stages.
        cost: the joint robust cost at the solution.
        start: which start won (``own``, or ``from <camera>``), with every start's cost.
        information: (6n, 6n) the Gauss-Newton matrix at the solution, in ``names`` order:
            the data (fine kernel weights) and the links.
        names: the order of the blocks of ``information``.
    """

    T_cam_lidar: dict[str, FloatArray]
    converged: bool
    iterations: int
    cost: float
    start: dict[str, Any]
    information: FloatArray = field(repr=False)
    names: list[str] = field(default_factory=list)


def _problems(
    members: list[Member], Ts: dict[str, FloatArray], coverage: bool = False
) -> dict[str, Problem]:
    """Each member's problem with its sampling errors evaluated at its estimate."""
    return {
        m.name: m.model.problem(Ts[m.name], coverage, m.mask_dilation_px)
        for m in members
        if m.model is not None
    }


def _evaluate(
    problems: dict[str, Problem],
    Ts: dict[str, FloatArray],
    links: Sequence[CameraLink],
    robust: Any,
    names: list[str],
    jacobian: bool,
) -> tuple[float, FloatArray | None, FloatArray | None]:
    """The joint cost, and with ``jacobian`` its Gauss-Newton matrix and gradient (6n)."""
    n = len(names)
    index = {name: k for k, name in enumerate(names)}
    H = np.zeros((6 * n, 6 * n)) if jacobian else None
    g = np.zeros(6 * n) if jacobian else None
    cost = 0.0
    for name, problem in problems.items():
        lin = problem.linearize(Ts[name], jacobian)
        w, c = robust.weights(lin.r)
        cost += c
        if H is not None and g is not None:
            Hc, gc = normal_equations(lin, w)
            s = slice(6 * index[name], 6 * index[name] + 6)
            H[s, s] += Hc
            g[s] += gc
    for link in links:
        r = link.residual(Ts[link.to], Ts[link.from_])
        cost += 0.5 * float(r @ r)
        if H is not None and g is not None:
            J = link_jacobian(link, Ts[link.to], Ts[link.from_])
            cols = np.r_[np.arange(6) + 6 * index[link.to], np.arange(6) + 6 * index[link.from_]]
            H[np.ix_(cols, cols)] += J.T @ J
            g[cols] += J.T @ r
    return cost, H, g


def _joint_lm(
    problems: dict[str, Problem],
    Ts: dict[str, FloatArray],
    links: Sequence[CameraLink],
    robust: Any,
    names: list[str],
    cfg: CalibrationConfig,
    max_iterations: int | None = None,
) -> tuple[dict[str, FloatArray], float, int, bool]:
    """Robust Levenberg-Marquardt on every camera's left perturbation at once (the same steps
    as :func:`icpnp.methods.lm.levenberg_marquardt`, over 6n parameters)."""
    tol_rot, tol_trans = np.radians(cfg.solver.tol_rotation_deg), cfg.solver.tol_translation_m
    cost, H, g = _evaluate(problems, Ts, links, robust, names, True)
    assert H is not None and g is not None
    lam, it, converged = 1e-3, 0, False
    limit = cfg.solver.max_iterations if max_iterations is None else max_iterations
    for it in range(1, limit + 1):  # noqa: B007 (the count is returned)
        improved, small = False, False
        for _ in range(10):
            A = H + lam * np.diag(np.maximum(np.diag(H), 1e-9))
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            steps = delta.reshape(-1, 6)
            small = bool(
                (np.linalg.norm(steps[:, :3], axis=1) < tol_rot).all()
                and (np.linalg.norm(steps[:, 3:], axis=1) < tol_trans).all()
            )
            if small:
                break
            T_new = {name: left_step(Ts[name], steps[k]) for k, name in enumerate(names)}
            cost_new, _, _ = _evaluate(problems, T_new, links, robust, names, False)
            if cost_new <= cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            converged = True
            break
        rel = (cost - cost_new) / max(cost, 1e-12)
        Ts = T_new
        cost, H, g = _evaluate(problems, Ts, links, robust, names, True)
        assert H is not None and g is not None
        lam = max(lam / 3.0, 1e-9)
        if rel < 1e-10:
            converged = True
            break
    return Ts, cost, it, converged


def _starts(
    members: list[Member],
    own: dict[str, FloatArray],
    links: Sequence[CameraLink],
    initial: dict[str, FloatArray] | None = None,
) -> dict[str, dict[str, FloatArray]]:
    """Candidate starts: the cameras' own results (a camera without one: carried from the first
    camera that has one), each own result carried to every camera through the links, and each
    camera's initial guess carried likewise (``initial``: when every camera failed alone, the
    rig's pooled observations may still tell from there)."""
    names = [m.name for m in members]
    anchors = [n for n in names if n in own]
    out: dict[str, dict[str, FloatArray]] = {}
    carried = {a: propagate(a, own[a], names, links) for a in anchors}
    out["own"] = {n: own[n] if n in own else carried[anchors[0]][n] for n in names}
    for a in anchors:
        out[f"from {a}"] = carried[a]
    for a, T in (initial or {}).items():
        out[f"from {a}'s initial guess"] = propagate(a, T, names, links)
    return out


def solve_joint(
    members: list[Member],
    own: dict[str, FloatArray],
    links: Sequence[CameraLink],
    cfg: CalibrationConfig,
    initial: dict[str, FloatArray] | None = None,
) -> JointSolution:
    """Every linked camera's extrinsic at once (see the module docstring).

    Args:
        members: the cameras of one link group (at least one with observations).
        own: camera name -> its own result (cameras without one are started from the links).
        links: the links among the members.
        initial: camera name -> its initial guess, carried to the others as more starts.
        cfg: the objective, solver and rig sections are read.
    Raises:
        CalibrationError: no member has observations, or the links leave a member unreached.
    """
    names = [m.name for m in members]
    if not any(m.observations for m in members) or not any(n in own for n in names):
        raise CalibrationError(f"cameras {', '.join(names)}: none has observations of its own")
    starts = _starts(members, own, links, initial)
    missing = [n for n in names if any(n not in s for s in starts.values())]
    if missing:
        raise CalibrationError(f"cameras {', '.join(missing)}: no link reaches them")
    coarse, fine = coarse_kernel(cfg.objective), fine_kernel(cfg.objective)
    # the default method's coarse stage from every start (with coverage), then scored alike
    scores, ends, iterations = {}, {}, 0
    for label, T0 in starts.items():
        T1, _, it, _ = _joint_lm(
            _problems(members, T0, True), T0, links, coarse, names, cfg,
            cfg.default.coarse_iterations,
        )  # fmt: skip
        iterations += it
        ends[label] = T1
        scores[label] = _evaluate(_problems(members, T1, True), T1, links, coarse, names, False)[0]
    best = min(scores, key=lambda k: scores[k])
    Ts = ends[best]
    converged = True
    for robust in (coarse, fine, fine):  # each stage's sampling errors at its start
        Ts, cost, it, ok = _joint_lm(_problems(members, Ts), Ts, links, robust, names, cfg)
        iterations, converged = iterations + it, converged and ok
    _, H, _ = _evaluate(_problems(members, Ts), Ts, links, fine, names, True)
    assert H is not None
    return JointSolution(
        Ts, converged, iterations, cost, {"chosen": best, "costs": scores}, H, names
    )


def fuse_covariances(
    names: list[str],
    covariances: dict[str, FloatArray],
    Ts: dict[str, FloatArray],
    links: Sequence[CameraLink],
) -> dict[str, FloatArray]:
    """Each camera's (6, 6) left-perturbation covariance in the rig: the information of every
    camera's own covariance (``covariances``; a camera without one contributes none) plus the
    links', inverted jointly, the camera's block kept."""
    n = len(names)
    index = {name: k for k, name in enumerate(names)}
    info = np.zeros((6 * n, 6 * n))
    for name, C in covariances.items():
        s = slice(6 * index[name], 6 * index[name] + 6)
        info[s, s] += np.linalg.pinv(C, hermitian=True)
    for link in links:
        J = link_jacobian(link, Ts[link.to], Ts[link.from_])
        cols = np.r_[np.arange(6) + 6 * index[link.to], np.arange(6) + 6 * index[link.from_]]
        info[np.ix_(cols, cols)] += J.T @ J
    cov = np.linalg.pinv(info, hermitian=True)
    return {
        name: np.asarray(cov[6 * k : 6 * k + 6, 6 * k : 6 * k + 6], float)
        for k, name in enumerate(names)
    }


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


CARRIED_CHECKS = ("bootstrap-disagrees",)
"""Checks of a camera's own run that the judging at the joint estimate does not redo (the
bootstrap ran on the camera's own estimate): kept in its rig result."""


def _with_rig(
    result: CalibrationResult,
    base: CalibrationResult,
    own: CalibrationResult,
    unc: Uncertainty,
    rig_checks: list[Check],
    joint: JointSolution,
    cfg: CalibrationConfig,
) -> CalibrationResult:
    """A camera's judged result with the rig's uncertainty and checks."""
    own_level = [c for c in result.checks if c.code not in ("undetermined", "weak-geometry")]
    result.checks = (
        [c for c in base.checks if c.level == INFO or c.code in CARRIED_CHECKS]
        + own_level
        + _determination_checks(unc, cfg)
        + rig_checks
    )
    result.uncertainty = unc
    result.start = {**own.start, "rig": joint.start["chosen"]}
    result.extraction, result.object_indices = base.extraction, base.object_indices
    result.timings_s = dict(base.timings_s)
    return result


def _rig_only(
    name: str,
    T: FloatArray,
    joint: JointSolution,
    unc: Uncertainty,
    links: list[CameraLink],
    errors: dict[str, str],
    cfg: CalibrationConfig,
    method: str,
) -> CalibrationResult:
    """A camera without any observation of its own: the links carry another camera's result."""
    why = errors.get(name, "no observation")
    carried = [k.from_ if k.to == name else k.to for k in links if name in (k.to, k.from_)]
    checks = [
        Check(
            "rig-only",
            WARN,
            f"{name}: no observation of its own ({why}): its extrinsic is camera "
            f"{', '.join(carried)}'s through the known link, and as good as that link",
        ),
        *_determination_checks(unc, cfg),
    ]
    return CalibrationResult(
        T, method, joint.converged, joint.iterations, [], [], unc, T, {"mode": "rig"}, checks
    )


def _determination_checks(unc: Uncertainty, cfg: CalibrationConfig) -> list[Check]:
    """``undetermined`` / ``weak-geometry`` on the rig's uncertainty (see quality.checks)."""
    q = cfg.quality
    rot = float(np.max(np.nan_to_num(np.asarray(unc.sigma_rpy_deg, float), nan=np.inf)))
    trans = float(np.max(np.nan_to_num(np.asarray(unc.sigma_cam_xyz_m, float), nan=np.inf)))
    if rot > q.fail_sigma_rotation_deg or trans > q.fail_sigma_translation_m:
        return [
            Check(
                "undetermined",
                FAIL,
                f"the rig does not determine this camera's extrinsic: sigma up to {rot:.1f} deg "
                f"and {100 * trans:.0f} cm (limits {q.fail_sigma_rotation_deg:.1f} deg, "
                f"{100 * q.fail_sigma_translation_m:.0f} cm)",
            )
        ]
    return [Check("weak-geometry", WARN, w) for w in geometry_warnings(unc, q)]


def _strain(link: CameraLink, joint: JointSolution) -> float:
    """How far the joint result departs from a link, in the link's sigmas (largest axis)."""
    T = joint.T_cam_lidar
    return float(np.abs(link.residual(T[link.to], T[link.from_])).max())


def _link_checks(
    name: str,
    links: list[CameraLink],
    strain: dict[str, float],
    joint: JointSolution,
    cfg: CalibrationConfig,
) -> list[Check]:
    """Each link of this camera (both of its cameras are told): how far the rig departs from
    it; WARN beyond ``rig.max_link_strain`` sigmas, FAIL beyond ``rig.fail_link_strain``."""
    out = []
    for link in links:
        if name not in (link.to, link.from_):
            continue
        e = link.error(joint.T_cam_lidar[link.to], joint.T_cam_lidar[link.from_])
        k = strain[link.label]
        text = (
            f"link {link.label}: the rig's result departs from it by "
            f"{np.degrees(np.linalg.norm(e[:3])):.3f} deg / {100 * np.linalg.norm(e[3:]):.2f} cm "
            f"({k:.1f} of its sigmas)"
        )
        if k > cfg.rig.fail_link_strain:
            out.append(
                Check(
                    "link-strained",
                    FAIL,
                    text + ": the cameras' observations contradict the link (a wrong link, or a "
                    "camera that moved since it was measured): neither camera can be trusted",
                )
            )
        elif k > cfg.rig.max_link_strain:
            out.append(
                Check(
                    "link-strained",
                    WARN,
                    text + ": the cameras' observations strain the link (left out of the "
                    "rig's sigmas; check the link and the masks)",
                )
            )
        else:
            out.append(Check("rig-link", INFO, text))
    return out


def _own_check(
    name: str,
    T: FloatArray,
    own: CalibrationResult,
    cov_own: FloatArray,
    cov_rig: FloatArray,
    unc: Uncertainty,
    cfg: CalibrationConfig,
) -> list[Check]:
    """The camera alone against the rig: WARN when they differ beyond their sigmas and beyond
    3 of the rig's sigmas (the sigmas of two cameras' fusion count shared model errors, a
    segmenter's common habit, as independent)."""
    d = pose_error(own.T_cam_lidar, T)
    # the two estimates share this camera's data: their difference's covariance is about the
    # own one minus the rig's (the rig's is the more certain)
    delta = _left_difference(own.T_cam_lidar, T)
    try:
        m2 = float(delta @ np.linalg.solve(cov_own - cov_rig + 1e-12 * np.eye(6), delta))
    except np.linalg.LinAlgError:
        m2 = float("inf")
    sig = float(np.sqrt(max(m2, 0.0)))
    far = d.rotation_deg > 3 * max(unc.sigma_rpy_deg) or d.translation_m > 3 * max(unc.sigma_xyz_m)
    bad = sig > cfg.rig.max_own_disagreement and far and own.verdict != "FAIL"
    text = (
        f"{name} alone: {d.rotation_deg:.3f} deg / {100 * d.translation_m:.2f} cm from the "
        f"rig's result ({sig:.1f} sigmas)"
    )
    if bad:
        text += ": its own observations and the rig disagree (check the links and the masks)"
    return [Check("own-disagrees" if bad else "rig-own", WARN if bad else INFO, text)]


def _left_difference(T_a: FloatArray, T_b: FloatArray) -> FloatArray:
    """(6,) the left perturbation that takes T_b to T_a (rotation vector, then translation)."""
    D = T_a @ invert_T(T_b)
    return np.r_[Rotation.from_matrix(D[:3, :3]).as_rotvec(), T_a[:3, 3] - D[:3, :3] @ T_b[:3, 3]]


__all__ = [
    "CameraLink",
    "JointSolution",
    "Member",
    "RigResult",
    "calibrate_rig",
    "fuse_covariances",
    "link_groups",
    "link_jacobian",
    "propagate",
    "solve_joint",
]
