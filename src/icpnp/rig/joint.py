"""The joint solve of linked cameras: every camera's T_cam_lidar at once, the links as priors
(see :mod:`icpnp.rig`)."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig, ObjectiveConfig
from icpnp.dataset.links import CameraLink
from icpnp.errors import CalibrationError
from icpnp.geometry import invert_T
from icpnp.methods.lm import (
    coarse_kernel,
    damped_step,
    fine_kernel,
    left_step,
    normal_equations,
)
from icpnp.observations import Observation
from icpnp.residuals import Problem, SilhouetteModel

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
    """

    T_cam_lidar: dict[str, FloatArray]
    converged: bool
    iterations: int
    cost: float
    start: dict[str, Any]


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
            _add_link(H, link, Ts, index, g, r)
    return cost, H, g


def _add_link(
    H: FloatArray,
    link: CameraLink,
    Ts: dict[str, FloatArray],
    index: dict[str, int],
    g: FloatArray | None = None,
    r: FloatArray | None = None,
) -> None:
    """Add a link's information J'J to the joint matrix H (6n, 6n), and J'r to g when given."""
    J = link_jacobian(link, Ts[link.to], Ts[link.from_])
    cols = np.r_[np.arange(6) + 6 * index[link.to], np.arange(6) + 6 * index[link.from_]]
    H[np.ix_(cols, cols)] += J.T @ J
    if g is not None and r is not None:
        g[cols] += J.T @ r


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
            delta = damped_step(H, g, lam)
            if delta is None:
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
    return JointSolution(Ts, converged, iterations, cost, {"chosen": best, "costs": scores})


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
        _add_link(info, link, Ts, index)
    cov = np.linalg.pinv(info, hermitian=True)
    return {
        name: np.asarray(cov[6 * k : 6 * k + 6, 6 * k : 6 * k + 6], float)
        for k, name in enumerate(names)
    }
