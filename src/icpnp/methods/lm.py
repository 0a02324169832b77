"""Robust Levenberg-Marquardt on T_cam_lidar, and the robust kernels it weighs residuals with.

The solver sees only a :class:`~icpnp.residuals.problem.Problem` (residuals in sigmas and their
Jacobian wrt the left perturbation) and a kernel; it knows nothing of masks or lidars.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from icpnp.config import ObjectiveConfig, SolverConfig
from icpnp.config.calibration import Loss
from icpnp.residuals import Linearization
from icpnp.residuals.problem import Stacked

FloatArray = NDArray[np.float64]


class RobustKernel(Protocol):
    """A robust loss rho(r) of normalised residuals, used by IRLS."""

    @property
    def name(self) -> str:
        """The loss's name (``huber``, ``cauchy``)."""
        ...

    def weights(self, r: FloatArray, scale: FloatArray | None = None) -> tuple[FloatArray, float]:
        """IRLS weights (K,) and the total robust cost sum rho(r_i); with ``scale`` (K,), each
        row counts that many times (weights and cost multiplied by it)."""
        ...


@dataclass(frozen=True)
class Huber:
    """Quadratic within k sigmas, linear beyond (convex: used where far from the answer)."""

    k: float
    name: str = "huber"

    def weights(self, r: FloatArray, scale: FloatArray | None = None) -> tuple[FloatArray, float]:
        a = np.abs(r)
        w = np.where(a <= self.k, 1.0, self.k / np.maximum(a, 1e-12))
        cost = np.where(a <= self.k, 0.5 * r * r, self.k * a - 0.5 * self.k * self.k)
        return _scaled(w, cost, scale)


@dataclass(frozen=True)
class Cauchy:
    """k^2/2 log(1 + (r/k)^2), redescending: a residual far beyond k barely counts
    (self-occlusion and segmentation blunders should not bend the answer)."""

    k: float
    name: str = "cauchy"

    def weights(self, r: FloatArray, scale: FloatArray | None = None) -> tuple[FloatArray, float]:
        q = (np.abs(r) / self.k) ** 2
        return _scaled(1.0 / (1.0 + q), 0.5 * self.k * self.k * np.log1p(q), scale)


def _scaled(w: FloatArray, cost: FloatArray, scale: FloatArray | None) -> tuple[FloatArray, float]:
    if scale is None:
        return w, float(cost.sum())
    return w * scale, float((cost * scale).sum())


def kernel(name: Loss, k: float) -> RobustKernel:
    """The kernel of a configured loss name (``huber`` or ``cauchy``) at scale k (sigmas)."""
    return Cauchy(k) if name == "cauchy" else Huber(k)


def coarse_kernel(cfg: ObjectiveConfig) -> RobustKernel:
    """Huber at the configured scale: the far-from-the-answer stages."""
    return Huber(cfg.huber_k)


def fine_kernel(cfg: ObjectiveConfig) -> RobustKernel:
    """The configured final loss (Cauchy by default): the last stage and the covariance."""
    return kernel(cfg.fine_loss, cfg.huber_k)


@dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`: the estimate, its robust cost, the iterations run,
    whether it stopped at a minimum, the cost per iteration, the evaluations made, and the last
    linearization with its robust weights (the final Gauss-Newton matrix :attr:`hessian`)."""

    T_cam_lidar: FloatArray
    cost: float
    iterations: int
    converged: bool
    history: list[float]
    evaluations: int
    """Residual evaluations (projections of every point) the solve made."""
    final: Linearization = field(repr=False)
    weights: FloatArray = field(repr=False)

    @property
    def hessian(self) -> FloatArray:
        """The Gauss-Newton matrix J'WJ (6, 6) at the estimate (computed when asked for)."""
        return normal_equations(self.final, self.weights)[0]


def levenberg_marquardt(
    problem: Stacked,
    T0: FloatArray,
    robust: RobustKernel,
    max_iterations: int,
    solver: SolverConfig,
    observation_weights: FloatArray | None = None,
) -> LMResult:
    """Robust (IRLS) Levenberg-Marquardt on the left perturbation of T_cam_lidar, from T0.

    Converged when a step is below the solver's tolerances, the relative cost decrease is
    negligible, or no downhill step exists (a local minimum). ``max_iterations = 0`` only
    evaluates the cost at T0 (used to score an estimate). ``observation_weights`` (n,): each
    observation's rows count that many times (a bootstrap resample without rebuilding the
    problem; every row must know its observation).
    """
    tol_rot, tol_trans = np.radians(solver.tol_rotation_deg), solver.tol_translation_m
    T = np.asarray(T0, dtype=float).copy()

    def weigh(lin: Linearization) -> tuple[FloatArray, float]:
        if observation_weights is None:
            return robust.weights(lin.r)
        if (lin.obs_index < 0).any():
            raise ValueError("observation weights need every row's observation")
        return robust.weights(lin.r, observation_weights[lin.obs_index])

    lin = problem.linearize(T)
    w, cost = weigh(lin)
    evaluations = 1
    lam = 1e-3
    history = [cost]
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        H, g = normal_equations(lin, w)
        improved = False
        for _ in range(10):
            step = damped_step(H, g, lam)
            if step is None:
                lam *= 10
                continue
            delta: FloatArray = step
            if np.linalg.norm(delta[:3]) < tol_rot and np.linalg.norm(delta[3:]) < tol_trans:
                break  # a step this small ends the solve whether it is taken or not: no need
                # to evaluate it (at a minimum, the kinks of the hinges reject tiny steps)
            T_new = left_step(T, delta)
            lin_new = problem.linearize(T_new)  # its Jacobian only if the step is taken
            w_new, cost_new = weigh(lin_new)
            evaluations += 1
            if cost_new <= cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            # no downhill step exists at this damping, or the next step is negligible: a
            # (local) minimum
            converged = True
            break
        small = np.linalg.norm(delta[:3]) < tol_rot and np.linalg.norm(delta[3:]) < tol_trans
        rel = (cost - cost_new) / max(cost, 1e-12)
        T, lin, w, cost = T_new, lin_new, w_new, cost_new
        history.append(cost)
        lam = max(lam / 3.0, 1e-9)
        if small or rel < 1e-10:
            converged = True
            break
    return LMResult(T, cost, it, converged, history, evaluations, lin, w)


def damped_step(H: FloatArray, g: FloatArray, lam: float) -> FloatArray | None:
    """The Levenberg-Marquardt step -(H + lam diag(H))^-1 g (diag floored at 1e-9), or None
    when that system is singular (the caller raises the damping)."""
    A = H + lam * np.diag(np.maximum(np.diag(H), 1e-9))
    try:
        return np.asarray(-np.linalg.solve(A, g), dtype=float)
    except np.linalg.LinAlgError:
        return None


def normal_equations(lin: Linearization, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """J'WJ (6, 6) and J'Wr (6,) from the Jacobian's nonzero rows only."""
    rows, Ja = lin.sparse_jacobian()
    wa = w[rows]
    return Ja.T @ (wa[:, None] * Ja), Ja.T @ (wa * lin.r[rows])


def left_step(T: FloatArray, delta: FloatArray) -> FloatArray:
    """:func:`icpnp.geometry.left_perturb` written out (Rodrigues' formula): the solver takes
    thousands of steps, and building a scipy Rotation costs more than a whole step's algebra."""
    w = delta[:3]
    th = float(np.sqrt(w @ w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        R = np.eye(3) + W
    else:
        R = np.eye(3) + (np.sin(th) / th) * W + ((1.0 - np.cos(th)) / (th * th)) * (W @ W)
    out = np.empty((4, 4))
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = R @ T[:3, 3] + delta[3:]
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out
