"""The uncertainty of an estimate, from the final problem's Jacobian and robust weights."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.config import ObjectiveConfig, QualityConfig
from icpnp.geometry import invert_T
from icpnp.methods.lm import RobustKernel
from icpnp.residuals.problem import Stacked

FloatArray = NDArray[np.float64]


@dataclass
class Uncertainty:
    """Standard deviations of an estimate, from the final problem's Jacobian and robust weights.

    Axes: rotation about the lidar axes (roll x, pitch y, yaw z) in degrees; translation error of
    T_cam_lidar in lidar axes and in camera axes (z = along the optical axis) in metres.
    """

    sigma_rpy_deg: tuple[float, float, float]
    sigma_xyz_m: tuple[float, float, float]
    sigma_cam_xyz_m: tuple[float, float, float]
    strongest_correlation: dict[str, object]
    residual_scale: float
    """sqrt of the weighted residual variance (1 = the noise model fits); the covariance is
    inflated by it when it exceeds 1."""
    covariance: list[list[float]]
    """(6, 6): rotation (rad, lidar axes) then translation (m, lidar axes)."""
    model_errors: dict[str, Any] | None = None
    """The model errors the covariance allows for (their prior sigmas and their share of each
    variance) and their estimates at the result (:func:`model_error_estimates`)."""
    bootstrap: dict[str, Any] | None = None
    """The check of these sigmas by :func:`bootstrap_spread`, when it ran."""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


AXIS_NAMES = ("roll", "pitch", "yaw", "x", "y", "z")
"""The axes of the covariance: rotation about the lidar axes, then translation in them."""
UNDETERMINED_VARIANCE = 1e6
"""Variance (rad^2 or m^2) given to directions the final problem does not constrain at all."""


@dataclass(frozen=True)
class ModelErrorPrior:
    """Standard deviations of the model errors the solve does not estimate (0: left out).

    Attributes:
        mask_shift_px: each observation's mask shifted (a segmenter's or sync error), pixels.
        mask_dilation_px: each observation's outline drawn too far out (+) or in, pixels.
        all_masks_shift_px: every mask shifted alike (a pixel-centre convention), pixels.
        all_masks_dilation_px: every outline too wide or narrow alike (a segmenter's habit).
        range_bias_m: every lidar range offset alike, metres.
    """

    mask_shift_px: float = 0.0
    mask_dilation_px: float = 0.0
    all_masks_shift_px: float = 0.0
    all_masks_dilation_px: float = 0.0
    range_bias_m: float = 0.0

    def variances(self, n_observations: int) -> FloatArray:
        """(:func:`~icpnp.residuals.base.n_nuisances`,) prior variances in the problem's order."""
        g = [self.all_masks_shift_px, self.all_masks_shift_px, self.all_masks_dilation_px]
        o = [self.mask_shift_px, self.mask_shift_px, self.mask_dilation_px]
        return np.square(np.r_[g, self.range_bias_m, np.tile(o, n_observations)])


def model_error_prior(cfg: QualityConfig, objective: ObjectiveConfig) -> ModelErrorPrior:
    """The model errors the configuration's sigmas allow for."""
    return ModelErrorPrior(
        cfg.model_mask_shift_px,
        cfg.model_mask_dilation_px,
        cfg.model_all_masks_shift_px,
        objective.mask_dilation_prior_px,
        cfg.model_range_bias_m,
    )


def uncertainty(
    problem: Stacked,
    T: FloatArray,
    robust: RobustKernel,
    inflation: float = 1.0,
    prior: ModelErrorPrior | None = None,
    labels: list[str] | None = None,
    mask_dilation_px: float | None = None,
) -> Uncertainty:
    """Covariance of T_cam_lidar from a problem at T (any method's result), with the robust
    weights of ``robust``; rows of terms that do not count in the covariance are left out.

    Two parts:

    - noise: the Gauss-Newton inverse, scaled by the weighted residual variance when it exceeds 1
      (the noise model is too optimistic) and by ``inflation``^2;
    - model errors (``prior``): errors the solve does not estimate (masks shifted or drawn too
      wide, a range offset) move the estimate by C A^T W J_n b; with b ~ N(0, P) that adds
      C B P B^T C (a "consider" covariance). Systematic errors do not average out over frames:
      this part keeps the sigmas honest where more data shrinks the noise part.

    ``mask_dilation_px``: the shared mask dilation the method estimated with the extrinsic (None:
    not estimated). Then it is a parameter of the covariance, with its prior, instead of a
    considered error. ``labels`` name the observations in :attr:`Uncertainty.model_errors`.
    """
    lin = problem.linearize(T)
    w, _ = robust.weights(lin.r)
    rows = lin.in_covariance
    J, r, w = lin.J[rows], lin.r[rows], w[rows]
    active = np.abs(J).sum(axis=1) > 0
    dof = max(int(active.sum()) - 6, 1)
    scale2 = float((w * r**2)[active].sum() / dof)
    noise = max(scale2, 1.0) * inflation**2
    noise_only = _inverse(J.T @ (w[:, None] * J) / noise)
    cov_left, model = noise_only, None
    if prior is not None and len(J):
        Jn = problem.nuisances(T)
        P = prior.variances((Jn.shape[1] - 4) // 3)
        # a row with no pose and no model-error derivative adds nothing to any sum below (an
        # inactive hinge: most rows): leave such rows out of the dense products
        keep = active | (Jn != 0.0).any(axis=1)
        J, r, w, Jn = J[keep], r[keep], w[keep], Jn[keep]
        est = [DILATION] if mask_dilation_px is not None and P[DILATION] > 0 else []
        con = [k for k in range(len(P)) if k not in est and P[k] > 0]
        A = np.concatenate([J, Jn[:, est]], axis=1)  # the estimated parameters' Jacobian
        info = A.T @ (w[:, None] * A) / noise
        info[6:, 6:] += np.diag(1.0 / P[est])
        C = _inverse(info)
        Bc = A.T @ (w[:, None] * Jn[:, con]) / noise
        consider = C @ (Bc * P[con]) @ Bc.T @ C
        cov_left = C[:6, :6] + consider[:6, :6]
        model = _estimates(Jn, A, r, w, noise, P, est, C, labels)
        if est:
            model["global"]["mask_dilation_px"] = [mask_dilation_px, float(np.sqrt(C[6, 6]))]
        model["share_of_variance"] = _share(cov_left - noise_only, cov_left, T)
    return uncertainty_from_left(cov_left, T, float(np.sqrt(scale2)), model)


def uncertainty_from_left(
    cov_left: FloatArray,
    T: FloatArray,
    residual_scale: float = 1.0,
    model_errors: dict[str, Any] | None = None,
) -> Uncertainty:
    """The :class:`Uncertainty` of a (6, 6) covariance of the left perturbation of T (the
    solver's parameters: rotation vector, then translation, both in camera axes)."""
    J_cam, J_lidar = _axes(T)
    cov = J_lidar @ cov_left @ J_lidar.T
    cov_cam = J_cam @ cov_left @ J_cam.T
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    sd_cam = np.sqrt(np.maximum(np.diag(cov_cam), 0.0))[3:]
    corr = cov / np.outer(np.maximum(sd, 1e-15), np.maximum(sd, 1e-15))
    block = np.abs(corr[:3, 3:])
    i, j = np.unravel_index(int(np.argmax(block)), block.shape)
    return Uncertainty(
        sigma_rpy_deg=tuple(float(np.degrees(v)) for v in sd[:3]),  # type: ignore[arg-type]
        sigma_xyz_m=tuple(float(v) for v in sd[3:]),  # type: ignore[arg-type]
        sigma_cam_xyz_m=tuple(float(v) for v in sd_cam),  # type: ignore[arg-type]
        strongest_correlation={
            "between": [AXIS_NAMES[i], AXIS_NAMES[3 + j]],
            "coefficient": float(corr[i, 3 + j]),
        },
        residual_scale=residual_scale,
        covariance=cov.tolist(),
        model_errors=model_errors,
    )


def left_covariance(unc: Uncertainty, T: FloatArray) -> FloatArray:
    """(6, 6) the covariance of T's left perturbation behind ``unc`` (the inverse of
    :func:`uncertainty_from_left`)."""
    _, J_lidar = _axes(T)
    Ji = np.linalg.inv(J_lidar)
    return np.asarray(Ji @ np.asarray(unc.covariance, float) @ Ji.T)


DILATION = 2
"""Column of the shared mask dilation among the nuisances (see
:data:`~icpnp.residuals.base.GLOBAL_NUISANCES`)."""


def _inverse(info: FloatArray) -> FloatArray:
    """Inverse of an information matrix; a direction the data say nothing about gets a huge
    variance (pinv would give it zero, i.e. "perfectly determined"); huge and finite, so the
    report stays valid JSON."""
    evals, evecs = np.linalg.eigh(0.5 * (info + info.T))
    tiny = evals <= 1e-12 * max(float(evals.max()), 1e-300)
    inv = np.where(tiny, UNDETERMINED_VARIANCE, 1.0 / np.where(tiny, 1.0, evals))
    return np.asarray((evecs * inv) @ evecs.T)


def _axes(T: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Jacobians from the left perturbation (w_cam, v_cam) to (rotation, translation error) in
    camera axes and in lidar axes."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    J_cam = np.block([[np.eye(3), np.zeros((3, 3))], [-tx, np.eye(3)]])
    J_lidar = np.block([[R.T, np.zeros((3, 3))], [np.zeros((3, 3)), R.T]]) @ J_cam
    return J_cam, J_lidar


def _share(part: FloatArray, total: FloatArray, T: FloatArray) -> list[float]:
    """Per axis (roll, pitch, yaw, x, y, z in lidar axes), the part's share of the variance."""
    _, J_lidar = _axes(T)
    p = np.diag(J_lidar @ part @ J_lidar.T)
    q = np.diag(J_lidar @ total @ J_lidar.T)
    return [float(a / b) if b > 0 else 0.0 for a, b in zip(p, q, strict=True)]


EVIDENCE_PRIOR_FACTOR = 4.0
"""The estimates the checks weigh use priors this many times wider than the sigmas allow for:
weak enough that the data decide where they can, strong enough to tame what the data cannot
tell from the pose (a shift common to every mask is nearly a turn of the camera)."""


def _data_only(
    Jk: FloatArray,
    A: FloatArray,
    r: FloatArray,
    w: FloatArray,
    noise: float,
    C: FloatArray,
    prior_var: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Model errors b (k,) and their sigmas from the residuals, the parameters of A (the pose,
    an estimated dilation; covariance C) free, under a weak prior: the residuals are
    r = r_true + Jk b, so (Jk'W Jk - Bk' C Bk + diag(1/prior_var)) b = Jk'W r - Bk' C A'W r,
    with Bk = A'W Jk (data terms in units of the noise)."""
    Bk = A.T @ (w[:, None] * Jk) / noise
    S = Jk.T @ (w[:, None] * Jk) / noise - Bk.T @ C @ Bk + np.diag(1.0 / prior_var)
    g = Jk.T @ (w * r) / noise - Bk.T @ C @ (A.T @ (w * r) / noise)
    cov = np.linalg.inv(0.5 * (S + S.T))
    return cov @ g, np.sqrt(np.maximum(np.diag(cov), 0.0))


def _estimates(
    Jn: FloatArray,
    A: FloatArray,
    r: FloatArray,
    w: FloatArray,
    noise: float,
    P: FloatArray,
    est: list[int],
    C: FloatArray,
    labels: list[str] | None,
) -> dict[str, Any]:
    """The model errors the residuals show at the result, the evidence the checks weigh: the
    range offset alone, and every observation's (du, dv, dilation) together, each from the data
    with the estimated parameters free and a weak prior (:func:`_data_only`). Values are errors
    of the data (a mask drawn too wide has a positive dilation), with one-sigma uncertainties.
    The shared mask dilation is filled in by the caller when the method estimated it."""
    nan = [float("nan"), float("nan")]
    names = ("mask_du_px", "mask_dv_px", "mask_dilation_px", "range_bias_m")
    out: dict[str, Any] = {
        "prior_sigma": dict(zip(names, np.sqrt(P[:4]).tolist(), strict=True)),
        "global": {n: list(nan) for n in names},
        "observations": {},
    }
    wide = EVIDENCE_PRIOR_FACTOR**2 * np.maximum(P, 1e-12)
    if P[3] > 0:
        b, sd = _data_only(Jn[:, [3]], A, r, w, noise, C, wide[[3]])
        out["global"]["range_bias_m"] = [float(b[0]), float(sd[0])]
    n_obs = (len(P) - 4) // 3
    b, sd = _data_only(Jn[:, 4:], A, r, w, noise, C, wide[4:])
    for i in range(n_obs):
        label = labels[i] if labels is not None and i < len(labels) else str(i)
        out["observations"][label] = {
            n: [float(b[3 * i + j]), float(sd[3 * i + j])]
            for j, n in enumerate(("du_px", "dv_px", "dilation_px"))
        }
    return out


def error_lidar_axes(T: FloatArray, T_ref: FloatArray) -> FloatArray:
    """(6,) small difference T vs T_ref in the covariance's axes: rotation (rad) about the lidar
    axes, then translation (m) in lidar axes (the first-order map used by :func:`uncertainty`)."""
    D = T @ invert_T(T_ref)  # left perturbation, camera axes
    w = Rotation.from_matrix(D[:3, :3]).as_rotvec()
    v = D[:3, 3]
    R, t = T_ref[:3, :3], T_ref[:3, 3]
    return np.r_[R.T @ w, R.T @ (v - np.cross(w, t))]
