"""The uncertainty of an estimate, from the final problem's Jacobian and robust weights."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.config import QualityConfig
from icpnp.geometry import invert_T
from icpnp.methods.lm import RobustKernel
from icpnp.residuals import Problem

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


def model_error_prior(cfg: QualityConfig) -> ModelErrorPrior:
    """The model errors the configuration's sigmas allow for."""
    return ModelErrorPrior(
        cfg.model_mask_shift_px,
        cfg.model_mask_dilation_px,
        cfg.model_all_masks_shift_px,
        cfg.model_all_masks_dilation_px,
        cfg.model_range_bias_m,
    )


def uncertainty(
    problem: Problem,
    T: FloatArray,
    robust: RobustKernel,
    inflation: float = 1.0,
    prior: ModelErrorPrior | None = None,
    labels: list[str] | None = None,
) -> Uncertainty:
    """Covariance of T_cam_lidar from a problem at T (any method's result), with the robust
    weights of ``robust``; rows of terms that do not count in the covariance are left out.

    Two parts:

    - noise: the Gauss-Newton inverse, scaled by the weighted residual variance when it exceeds 1
      (the noise model is too optimistic) and by ``inflation``^2;
    - model errors (``prior``): errors the solve does not estimate (masks shifted or drawn too
      wide, a range offset) move the estimate by H^-1 J^T W J_n b; with b ~ N(0, P) that adds
      H^-1 B P B^T H^-1 (a "consider" covariance). Systematic errors do not average out over
      frames: this part keeps the sigmas honest where more data shrinks the noise part.

    ``labels`` name the observations (in the problem's order) in :attr:`Uncertainty.model_errors`.
    """
    lin = problem.linearize(T)
    w, _ = robust.weights(lin.r)
    rows = lin.in_covariance
    J, r, w = lin.J[rows], lin.r[rows], w[rows]
    active = np.abs(J).sum(axis=1) > 0
    H = J.T @ (w[:, None] * J)
    dof = max(int(active.sum()) - 6, 1)
    scale2 = float((w * r**2)[active].sum() / dof)
    # a direction the data say nothing about gets a huge variance (pinv would give it zero,
    # i.e. "perfectly determined"); huge and finite, so the report stays valid JSON
    evals, evecs = np.linalg.eigh(0.5 * (H + H.T))
    tiny = evals <= 1e-12 * max(float(evals.max()), 1e-300)
    inv = np.where(tiny, UNDETERMINED_VARIANCE, 1.0 / np.where(tiny, 1.0, evals))
    H_inv = (evecs * inv) @ evecs.T
    noise = max(scale2, 1.0) * inflation**2
    cov_left = H_inv * noise
    model: dict[str, Any] | None = None
    if prior is not None and len(J):
        Jn = problem.nuisances(T)
        P = prior.variances((Jn.shape[1] - 4) // 3)
        B = J.T @ (w[:, None] * Jn)  # (6, m)
        consider = H_inv @ (B * P) @ B.T @ H_inv
        model = model_error_estimates(Jn, J, r, w, H_inv, B, P, noise, labels)
        model["share_of_variance"] = _share(consider, cov_left + consider, T)
        cov_left = cov_left + consider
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
        residual_scale=float(np.sqrt(scale2)),
        covariance=cov.tolist(),
        model_errors=model,
    )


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


def model_error_estimates(
    Jn: FloatArray,
    J: FloatArray,
    r: FloatArray,
    w: FloatArray,
    H_inv: FloatArray,
    B: FloatArray,
    P: FloatArray,
    noise: float,
    labels: list[str] | None,
) -> dict[str, Any]:
    """The model errors estimated at the result: the residuals' evidence for each (with T free),
    combined with its prior (errors with a zero prior are not estimated).

    Solves ((Hnn - B^T H^-1 B) / noise + P^-1) b = -(gn - B^T H^-1 gT) / noise: the nuisances'
    normal equations with the extrinsic marginalised out. Returns a dict: ``prior_sigma``,
    ``global`` (mask du, dv, dilation in px, range bias in m: value and sigma) and
    ``observations`` (label -> du, dv, dilation with sigmas).
    """
    use = P > 0
    g_T, g_n = J.T @ (w * r), Jn.T @ (w * r)
    Hnn = Jn.T @ (w[:, None] * Jn)
    S = (Hnn - B.T @ H_inv @ B) / noise
    S = S[np.ix_(use, use)] + np.diag(1.0 / P[use])
    cov_b = np.linalg.pinv(0.5 * (S + S.T))
    b = np.zeros(len(P))
    sd = np.zeros(len(P))
    b[use] = -cov_b @ ((g_n - B.T @ H_inv @ g_T) / noise)[use]
    sd[use] = np.sqrt(np.maximum(np.diag(cov_b), 0.0))
    names = ("mask_du_px", "mask_dv_px", "mask_dilation_px", "range_bias_m")
    out: dict[str, Any] = {
        "prior_sigma": dict(zip(names, np.sqrt(P[:4]).tolist(), strict=True)),
        "global": {n: [float(b[k]), float(sd[k])] for k, n in enumerate(names)},
        "observations": {},
    }
    n_obs = (len(P) - 4) // 3
    for i in range(n_obs):
        k = 4 + 3 * i
        label = labels[i] if labels is not None and i < len(labels) else str(i)
        out["observations"][label] = {
            n: [float(b[k + j]), float(sd[k + j])]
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
