"""How far to trust an estimate: residuals, footprint-vs-mask overlap, covariance, weak geometry.

Everything here evaluates a finished estimate; nothing feeds back into the solve.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.camera import Camera
from icpnp.config import QualityConfig, SolverConfig
from icpnp.geometry import invert_T, transform_points
from icpnp.objective import MISS, SilhouetteObjective, levenberg_marquardt, robust_weights
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]


@dataclass
class ObservationReport:
    """Residuals of one observation (one object in one frame) under the final estimate."""

    frame: str
    object: str
    n_points: int
    n_edges: int
    iou: float
    """Intersection over union of the projected lidar footprint and the mask."""
    edge_rms_px: float
    """RMS distance of the silhouette edge points to the mask outline, pixels."""
    edge_rms_ratio: float
    """The same in units of the expected edge error (sampling gap / sqrt(12) and mask noise)."""
    inside_fraction: float
    """Fraction of the object points that project inside the mask."""
    outside_mean_px: float
    """Mean distance of the points outside the mask to it (the paper's Closest cost), pixels."""
    in_image_fraction: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def footprint_mask(obs: Observation, camera: Camera, T_cam_lidar: FloatArray) -> NDArray[np.bool_]:
    """The object's lidar footprint in the image: each ring drawn as a band between its ends.

    Rings are polylines through their projected points (ordered by azimuth) extended to the
    half-way edge points, as thick as the image distance between neighbouring rings.
    """
    h, w = camera.height, camera.width
    out = np.zeros((h, w), np.uint8)
    uv, valid = camera.project(transform_points(T_cam_lidar, obs.points_lidar))
    if valid.sum() == 0:
        return out.astype(bool)
    az = np.arctan2(obs.points_lidar[:, 1], obs.points_lidar[:, 0])
    az = np.angle(np.exp(1j * (az - np.angle(np.exp(1j * az).mean()))))
    beams = np.unique(obs.beam[valid])
    rows = [np.nanmedian(uv[valid & (obs.beam == b), 1]) for b in beams]
    spacing = float(np.median(np.abs(np.diff(rows)))) if len(rows) > 1 else 3.0
    thick = int(np.clip(round(spacing), 1, 200))
    ue, ve = camera.project(transform_points(T_cam_lidar, obs.silhouette.points_lidar))
    for b in beams:
        sel = np.nonzero(valid & (obs.beam == b))[0]
        pts = uv[sel[np.argsort(az[sel])]]
        pts = _extend_with_edges(pts, ue, ve)
        poly = np.clip(np.rint(pts), -1e5, 1e5).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [poly], False, 1, thickness=thick)
        for p in poly[:, 0]:
            cv2.circle(out, (int(p[0]), int(p[1])), max(thick // 2, 1), 1, -1)
    return out.astype(bool)


def _extend_with_edges(pts: FloatArray, ue: FloatArray, ve: NDArray[np.bool_]) -> FloatArray:
    """Prepend/append the half-way edge points nearest to a ring's two ends."""
    if not ve.any() or len(pts) == 0:
        return pts
    e = ue[ve]
    ends = []
    for end in (pts[0], pts[-1]):
        d = np.linalg.norm(e - end, axis=1)
        k = int(np.argmin(d))
        ends.append(
            e[k]
            if d[k]
            < 3
            * max(
                np.median(np.linalg.norm(np.diff(pts, axis=0), axis=1)) if len(pts) > 1 else 5.0,
                1.0,
            )
            else end
        )
    return np.vstack([ends[0], pts, ends[1]])


def observation_report(
    obs: Observation, camera: Camera, T: FloatArray, mask_sigma_px: float
) -> ObservationReport:
    """Residuals of one observation under T_cam_lidar."""
    uv, valid = camera.project(transform_points(T, obs.points_lidar))
    inimg = valid & camera.in_image(uv)
    d = obs.field.signed_distance(uv[valid])[0] if valid.any() else np.zeros(0)
    ue, ve = camera.project(transform_points(T, obs.silhouette.points_lidar))
    ua, va = camera.project(transform_points(T, obs.silhouette.anchor_lidar))
    ve &= va
    de = obs.field.signed_distance(ue[ve])[0] if ve.any() else np.zeros(0)
    gap = 2.0 * np.linalg.norm(ue[ve] - ua[ve], axis=1)
    expected = np.sqrt(gap**2 / 12.0 + mask_sigma_px**2)
    if ve.any():
        keep = ~obs.field.is_cut(ue[ve])
        de, expected = de[keep], expected[keep]
    fp = footprint_mask(obs, camera, T)
    inter = np.logical_and(fp, obs.mask).sum()
    union = np.logical_or(fp, obs.mask).sum()
    outside = d[d > 0]
    return ObservationReport(
        frame=obs.frame,
        object=obs.name,
        n_points=len(obs.points_lidar),
        n_edges=len(obs.silhouette),
        iou=float(inter / union) if union else 0.0,
        edge_rms_px=float(np.sqrt(np.mean(de**2))) if len(de) else float("nan"),
        edge_rms_ratio=float(np.sqrt(np.mean((de / expected) ** 2))) if len(de) else float("nan"),
        inside_fraction=float((d <= 0).sum() / len(obs.points_lidar)),
        outside_mean_px=float(outside.mean()) if len(outside) else 0.0,
        in_image_fraction=float(inimg.mean()),
    )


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
    bootstrap: dict[str, Any] | None = None
    """The check of these sigmas by :func:`bootstrap_spread`, when it ran."""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


_NAMES = ("roll", "pitch", "yaw", "x", "y", "z")
UNDETERMINED_VARIANCE = 1e6
"""Variance (rad^2 or m^2) given to directions the final problem does not constrain at all."""


def uncertainty(
    observations: list[Observation],
    camera: Camera,
    T: FloatArray,
    objective: SilhouetteObjective,
    huber_k: float,
    loss: str,
    inflation: float = 1.0,
) -> Uncertainty:
    """Covariance of T_cam_lidar from the default objective at T (any method's result)."""
    objective.set_edge_sigmas(T)
    lin = objective.linearize(T)
    w, _ = robust_weights(lin.r, huber_k, loss)
    active = (np.abs(lin.J).sum(axis=1) > 0) & (lin.kind != MISS)
    H = lin.J.T @ (w[:, None] * lin.J)
    dof = max(int(active.sum()) - 6, 1)
    scale2 = float((w * lin.r**2)[active].sum() / dof)
    # a direction the data say nothing about gets a huge variance (pinv would give it zero,
    # i.e. "perfectly determined"); huge and finite, so the report stays valid JSON
    evals, evecs = np.linalg.eigh(0.5 * (H + H.T))
    tiny = evals <= 1e-12 * max(float(evals.max()), 1e-300)
    inv = np.where(tiny, UNDETERMINED_VARIANCE, 1.0 / np.where(tiny, 1.0, evals))
    cov_left = (evecs * inv) @ evecs.T * max(scale2, 1.0) * inflation**2
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    # left perturbation (w_cam, v_cam) -> rotation in lidar axes and translation error
    J_cam = np.block([[np.eye(3), np.zeros((3, 3))], [-tx, np.eye(3)]])
    J_lidar = np.block([[R.T, np.zeros((3, 3))], [np.zeros((3, 3)), R.T]]) @ J_cam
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
            "between": [_NAMES[i], _NAMES[3 + j]],
            "coefficient": float(corr[i, 3 + j]),
        },
        residual_scale=float(np.sqrt(scale2)),
        covariance=cov.tolist(),
    )


def error_lidar_axes(T: FloatArray, T_ref: FloatArray) -> FloatArray:
    """(6,) small difference T vs T_ref in the covariance's axes: rotation (rad) about the lidar
    axes, then translation (m) in lidar axes (the first-order map used by :func:`uncertainty`)."""
    D = T @ invert_T(T_ref)  # left perturbation, camera axes
    w = Rotation.from_matrix(D[:3, :3]).as_rotvec()
    v = D[:3, 3]
    R, t = T_ref[:3, :3], T_ref[:3, 3]
    return np.r_[R.T @ w, R.T @ (v - np.cross(w, t))]


def bootstrap_spread(
    observations: list[Observation],
    camera: Camera,
    T: FloatArray,
    cfg: SolverConfig,
    reported: Uncertainty,
    samples: int,
    seed: int = 0,
    max_iterations: int = 8,
) -> dict[str, Any]:
    """Check the reported sigmas: resample the observations (frames/objects) with replacement,
    re-solve the final problem from T on each resample, and measure the spread of the results.

    Returns a dict: ``samples``, ``observations``, ``sigma_rpy_deg`` and ``sigma_xyz_m`` (the
    bootstrap standard deviations in the axes of :class:`Uncertainty`) and ``ratio`` (bootstrap
    sigma / reported sigma per axis, roll pitch yaw x y z).
    """
    rng = np.random.default_rng(seed)
    n = len(observations)
    errors = []
    for _ in range(samples):
        idx = rng.integers(0, n, n)
        while n > 1 and len(set(idx.tolist())) < 2:
            idx = rng.integers(0, n, n)
        objective = SilhouetteObjective([observations[i] for i in idx], camera, cfg)
        objective.set_edge_sigmas(T)
        r = levenberg_marquardt(
            objective,
            T,
            max_iterations,
            cfg.huber_k,
            np.radians(cfg.tol_rotation_deg),
            cfg.tol_translation_m,
            cfg.fine_loss,
        )
        errors.append(error_lidar_axes(r.T_cam_lidar, T))
    # half the central 68% range: the std of a normal, robust to the heavy tail of resamples
    # that happen to keep only a few distinct observations (measured: plain std overstates the
    # spread of repeated-noise errors 1.6-4.5x, this 0.9-1.7x; benchmarks/uncertainty.py)
    e = np.array(errors)
    sd = (np.percentile(e, 84, axis=0) - np.percentile(e, 16, axis=0)) / 2.0
    rep = np.r_[np.radians(reported.sigma_rpy_deg), reported.sigma_xyz_m]
    return {
        "samples": samples,
        "observations": n,
        "sigma_rpy_deg": [float(np.degrees(v)) for v in sd[:3]],
        "sigma_xyz_m": [float(v) for v in sd[3:]],
        "ratio": [float(b / max(r, 1e-15)) for b, r in zip(sd, rep, strict=True)],
    }


def geometry_warnings(u: Uncertainty, cfg: QualityConfig) -> list[str]:
    """One plain-language warning when the data leave some directions poorly determined, with
    what to record to fix it."""
    weak = [
        f"{_NAMES[k]} {s:.2f} deg"
        for k, s in enumerate(u.sigma_rpy_deg)
        if s > cfg.max_sigma_rotation_deg
    ]
    cam_axes = ("camera x (sideways)", "camera y (vertical)", "camera z (depth)")
    weak += [
        f"{cam_axes[k]} {100 * s:.1f} cm"
        for k, s in enumerate(u.sigma_cam_xyz_m)
        if s > cfg.max_sigma_translation_m
    ]
    if not weak:
        return []
    coef = float(u.strongest_correlation["coefficient"])  # type: ignore[arg-type]
    names = [str(n) for n in u.strongest_correlation["between"]]  # type: ignore[attr-defined]
    coupled = ""
    if abs(coef) > 0.95:
        coupled = f"; {names[0]} and {names[1]} are nearly interchangeable ({coef:+.3f})"
    return [
        "weak geometry: sigma " + ", ".join(weak) + coupled + ". Add frames with the object at "
        "other distances and in other parts of the image (or several objects)"
    ]
