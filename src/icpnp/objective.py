"""The default method's objective: a two-sided silhouette alignment over all observations.

Residuals, each divided by its expected standard deviation (so they are unit-less):

- **edge** (the unbiased core): the signed distance, in the mask's distance field, of the
  projection of every virtual boundary point (half-way between the last beam that hit the object
  and the first that missed, see :mod:`icpnp.silhouette`). Zero-mean at the true extrinsic, and it
  pushes outwards as well as inwards, so the footprint cannot shrink into the mask for free.
  Sigma: sqrt((gap_px / sqrt(12))^2 + mask_sigma_px^2).
- **interior** (the paper's Closest term as a hinge): max(0, signed distance) of every object
  point: points must fall inside the mask; zero cost inside.
- **coverage** (coarse stage only): every mask outline sample to the nearest projected point of
  its observation, so that a far-off start cannot collapse the object into a corner of the mask.
  It is biased by the ring spacing, which is why the fine stage drops it.

Residuals are robustified with a Huber loss (IRLS) by :func:`levenberg_marquardt`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpnp.camera import Camera
from icpnp.config import SolverConfig
from icpnp.geometry import left_perturb, transform_points
from icpnp.observations import Observation
from icpnp.silhouette import TOP

FloatArray = NDArray[np.float64]

INVALID_RESIDUAL = 10.0
"""Residual (in sigmas) given to a point that does not project (behind the camera): no gradient,
but it makes a hypothesis that loses the object score badly."""


def pose_jacobian(points_cam: FloatArray) -> FloatArray:
    """d(point)/d(delta) (N, 3, 6) for the left perturbation of
    :func:`icpnp.geometry.left_perturb`."""
    n = len(points_cam)
    J = np.zeros((n, 3, 6))
    x, y, z = points_cam[:, 0], points_cam[:, 1], points_cam[:, 2]
    # d(w x p)/dw = -[p]x
    J[:, 0, 1], J[:, 0, 2] = z, -y
    J[:, 1, 0], J[:, 1, 2] = -z, x
    J[:, 2, 0], J[:, 2, 1] = y, -x
    J[:, 0, 3] = J[:, 1, 4] = J[:, 2, 5] = 1.0
    return J


def _subsample(points: FloatArray, n: int) -> FloatArray:
    """At most n points, evenly spread over the input order (scan order: spread in space)."""
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).round().astype(np.int64)]


def chain_pose(points_cam: FloatArray, a: FloatArray) -> FloatArray:
    """Row vectors a (N, 3) times :func:`pose_jacobian` (N, 3, 6), in closed form: a . d(p)/dw is
    p x a, and a . d(p)/dv is a."""
    return np.concatenate([np.cross(points_cam, a), a], axis=1)


@dataclass
class Linearization:
    """Residuals r (K,), Jacobian J (K, 6) wrt the left perturbation, and the kind of each row."""

    r: FloatArray
    J: FloatArray
    kind: NDArray[np.int8]
    n_invalid: int


EDGE, INTERIOR, COVERAGE, MISS = 0, 1, 2, 3


class SilhouetteObjective:
    """Stacked residuals of all observations for a candidate T_cam_lidar."""

    def __init__(
        self,
        observations: list[Observation],
        camera: Camera,
        cfg: SolverConfig,
        coverage: bool = False,
    ) -> None:
        self.obs = observations
        self.camera = camera
        self.cfg = cfg
        self.coverage = coverage
        # the inside-the-mask hinge is zero for nearly every point: an even subsample suffices
        interior = [_subsample(o.points_lidar, cfg.max_interior_points) for o in observations]
        self.P = np.concatenate(interior)
        self.P_obs = np.concatenate([np.full(len(p), i) for i, p in enumerate(interior)])
        self.Q = np.concatenate([o.silhouette.points_lidar for o in observations])
        self.Q_anchor = np.concatenate([o.silhouette.anchor_lidar for o in observations])
        self.Q_miss = np.concatenate([o.silhouette.miss_lidar for o in observations])
        self.Q_obs = np.concatenate(
            [np.full(len(o.silhouette), i) for i, o in enumerate(observations)]
        )
        self.Q_weight = np.concatenate(
            [np.where(o.silhouette.kind == TOP, cfg.top_edge_weight, 1.0) for o in observations]
        )
        # edges that share a sampling error: one group id per (observation, silhouette group)
        keys = (
            np.concatenate(
                [
                    np.stack([np.full(len(o.silhouette), i), o.silhouette.group], 1)
                    for i, o in enumerate(observations)
                ]
            )
            if len(self.Q)
            else np.zeros((0, 2), np.int64)
        )
        _, self.Q_group = np.unique(keys, axis=0, return_inverse=True)
        self.Q_group = self.Q_group.reshape(-1)
        self.Q_prev, self.Q_rho = _neighbours(
            self.Q_group,
            np.concatenate([o.silhouette.position for o in observations]),
            np.concatenate([o.silhouette.kind for o in observations]),
        )
        self.outline = [o.field.outline_uv(step_px=2.0) for o in observations]
        self.edge_phase_px = np.full(len(self.Q), 1.0)

    def set_edge_sigmas(self, T_cam_lidar: FloatArray) -> None:
        """Sampling errors (px) from the gap between each virtual point and its anchor under T."""
        uq, okq = self.camera.project(transform_points(T_cam_lidar, self.Q))
        ua, oka = self.camera.project(transform_points(T_cam_lidar, self.Q_anchor))
        gap = 2.0 * np.linalg.norm(uq - ua, axis=1)
        gap = np.where(okq & oka & np.isfinite(gap), gap, 4.0)
        self.edge_phase_px = gap / np.sqrt(12.0)

    def _whiten_edges(
        self, d: FloatArray, Jd: FloatArray | None, usable: NDArray[np.bool_]
    ) -> tuple[FloatArray, FloatArray | None]:
        """Whiten edge residuals whose sampling errors correlate along their group.

        An edge's error is its sampling offset (sigma_phase = gap / sqrt(12)) plus mask noise
        (sigma_mask). Neighbours in a group (tops of adjacent columns of one ring; left ends of
        adjacent rings that fire at the same azimuth) sample the same stretch of outline with the
        same phase, so their errors correlate, decaying with distance along the group: an AR(1)
        model, whitened as (r_j / s_j - rho_j r_prev / s_prev) / sqrt(1 - rho_j^2).
        """
        cfg = self.cfg
        sigma = np.sqrt(cfg.mask_sigma_px**2 + self.edge_phase_px**2)
        sigma = sigma / np.sqrt(np.maximum(self.Q_weight * cfg.midpoint_weight, 1e-12))
        z = np.where(usable, d / sigma, 0.0)
        prev, rho = (
            self.Q_prev,
            self.Q_rho * (self.edge_phase_px**2 / sigma**2 * self.Q_weight * cfg.midpoint_weight),
        )
        has = (prev >= 0) & usable & usable[np.maximum(prev, 0)]
        rho = np.where(has, rho, 0.0)
        norm = 1.0 / np.sqrt(1.0 - rho * rho)
        zp = z[np.maximum(prev, 0)]
        r = (z - rho * zp) * norm
        if Jd is None:
            return r, None
        Jz = np.where(usable[:, None], Jd / sigma[:, None], 0.0)
        Jw = (Jz - rho[:, None] * Jz[np.maximum(prev, 0)]) * norm[:, None]
        return r, Jw

    def _field_terms(
        self, pts: FloatArray, obs_idx: NDArray, T: FloatArray, jacobian: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray | None, NDArray[np.bool_], NDArray[np.bool_]]:
        """Signed distance (N,), projections (N, 2), d(sdf)/d(delta) (N, 6) of points, whether
        they project, and whether they fall where the mask is cut by the image border."""
        pc = transform_points(T, pts)
        if jacobian:
            uv, valid, Ju = self.camera.project_with_jacobian(pc)
        else:
            (uv, valid), Ju = self.camera.project(pc), None
        d = np.zeros(len(pts))
        grad = np.zeros((len(pts), 2))
        cut = np.zeros(len(pts), dtype=bool)
        for i, o in enumerate(self.obs):
            sel = (obs_idx == i) & valid
            if sel.any():
                d[sel], grad[sel] = o.field.signed_distance(uv[sel])
                cut[sel] = o.field.is_cut(uv[sel])
        Jd = None
        if jacobian:
            assert Ju is not None
            a = grad[:, 0:1] * Ju[:, 0] + grad[:, 1:2] * Ju[:, 1]  # d(sdf)/d(point), (N, 3)
            Jd = chain_pose(pc, a)
            Jd[~valid] = 0.0
        return d, uv, Jd, valid, cut

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Linearization:
        cfg = self.cfg
        rows_r, rows_J, rows_k = [], [], []
        n_invalid = 0
        # edges: signed distance of the virtual boundary points, two-sided
        d, _, Jd, valid, cut = self._field_terms(self.Q, self.Q_obs, T_cam_lidar, jacobian)
        r, Jw = self._whiten_edges(d, Jd, valid & ~cut)
        r = np.where(valid, r, INVALID_RESIDUAL)
        n_invalid += int((~valid).sum())
        rows_r.append(r)
        rows_k.append(np.full(len(r), EDGE, np.int8))
        if jacobian:
            assert Jw is not None
            rows_J.append(Jw)
        # misses: the first ray past each edge must fall outside the mask (hinge)
        d, _, Jd, valid, cut = self._field_terms(self.Q_miss, self.Q_obs, T_cam_lidar, jacobian)
        w = np.sqrt(cfg.miss_weight) / cfg.mask_sigma_px
        inside = valid & (d < 0) & ~cut
        r = np.where(inside, -d * w, 0.0)
        rows_r.append(r)
        rows_k.append(np.full(len(r), MISS, np.int8))
        if jacobian:
            assert Jd is not None
            rows_J.append(np.where(inside[:, None], -Jd * w, 0.0))
        # interior: points must fall inside the mask (hinge)
        d, _, Jd, valid, cut = self._field_terms(self.P, self.P_obs, T_cam_lidar, jacobian)
        w = np.sqrt(cfg.interior_weight) / cfg.mask_sigma_px
        outside = valid & (d > 0) & ~cut
        r = np.where(outside, d * w, np.where(valid, 0.0, INVALID_RESIDUAL))
        n_invalid += int((~valid).sum())
        rows_r.append(r)
        rows_k.append(np.full(len(r), INTERIOR, np.int8))
        if jacobian:
            assert Jd is not None
            rows_J.append(np.where(outside[:, None], Jd * w, 0.0))
        if self.coverage:
            rc, Jc = self._coverage(T_cam_lidar, jacobian)
            rows_r.append(rc)
            rows_k.append(np.full(len(rc), COVERAGE, np.int8))
            if jacobian:
                assert Jc is not None
                rows_J.append(Jc)
        r_all = np.concatenate(rows_r)
        J_all = np.concatenate(rows_J) if jacobian else np.zeros((0, 6))
        return Linearization(r_all, J_all, np.concatenate(rows_k), n_invalid)

    def _coverage(self, T: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """Outline samples to the nearest projected point of the same observation (2 rows each)."""
        cfg = self.cfg
        sigma = 3.0 * cfg.mask_sigma_px
        rs, Js = [], []
        for i, o in enumerate(self.obs):
            pts = np.concatenate([o.points_lidar, o.silhouette.points_lidar])
            pc = transform_points(T, pts)
            if jacobian:
                uv, valid, Ju = self.camera.project_with_jacobian(pc)
            else:
                (uv, valid), Ju = self.camera.project(pc), None
            m = self.outline[i]
            if len(m) == 0:
                continue
            w = np.sqrt(cfg.coverage_weight * len(o.silhouette) / len(m)) / sigma
            if valid.sum() == 0:
                rs.append(np.full(2 * len(m), INVALID_RESIDUAL))
                if jacobian:
                    Js.append(np.zeros((2 * len(m), 6)))
                continue
            vi = np.nonzero(valid)[0]
            _, nn = cKDTree(uv[vi]).query(m)
            j = vi[nn]
            diff = uv[j] - m  # the projected point should move onto the outline sample
            rs.append((diff * w).ravel())
            if jacobian:
                assert Ju is not None
                Juv = np.stack([chain_pose(pc[j], Ju[j, 0]), chain_pose(pc[j], Ju[j, 1])], 1)
                Js.append((Juv * w).reshape(-1, 6))
        if not rs:
            return np.zeros(0), (np.zeros((0, 6)) if jacobian else None)
        return np.concatenate(rs), (np.concatenate(Js) if jacobian else None)


def robust_weights(r: FloatArray, k: float, loss: str = "huber") -> tuple[FloatArray, float]:
    """IRLS weights (K,) and total robust cost of normalised residuals.

    ``huber``: quadratic within k sigmas, linear beyond (convex: used where far from the answer).
    ``cauchy``: k^2/2 log(1 + (r/k)^2), redescending: a residual far beyond k barely counts
    (self-occlusion and segmentation blunders should not bend the answer).
    """
    a = np.abs(r)
    if loss == "cauchy":
        q = (a / k) ** 2
        return 1.0 / (1.0 + q), float((0.5 * k * k * np.log1p(q)).sum())
    w = np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
    cost = np.where(a <= k, 0.5 * r * r, k * a - 0.5 * k * k)
    return w, float(cost.sum())


CORRELATION_COLUMNS = 8.0
"""Correlation length of top/bottom edge errors along a ring, in columns."""
CORRELATION_RINGS = 2.0
"""Correlation length of left/right edge errors across rings of the same phase, in rings."""


def _neighbours(
    group: NDArray[np.int64], position: FloatArray, kind: NDArray[np.int8]
) -> tuple[NDArray[np.int64], FloatArray]:
    """Previous edge (-1 if first) in each group along ``position``, and the correlation with it."""
    order = np.lexsort((position, group))
    prev = np.full(len(group), -1, dtype=np.int64)
    if len(order) > 1:
        same = group[order[1:]] == group[order[:-1]]
        prev[order[1:][same]] = order[:-1][same]
    gap = np.abs(position - position[np.maximum(prev, 0)])
    length = np.where(kind >= TOP, CORRELATION_COLUMNS, CORRELATION_RINGS)
    rho = np.where(prev >= 0, np.exp(-gap / length), 0.0)
    return prev, np.minimum(rho, 0.98)


@dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`."""

    T_cam_lidar: FloatArray
    cost: float
    iterations: int
    converged: bool
    history: list[float]
    hessian: FloatArray


def levenberg_marquardt(
    objective: SilhouetteObjective,
    T0: FloatArray,
    max_iterations: int,
    huber_k: float,
    tol_rotation_rad: float,
    tol_translation_m: float,
    loss: str = "huber",
) -> LMResult:
    """Robust (IRLS) Levenberg-Marquardt on the left perturbation of T_cam_lidar."""
    T = np.asarray(T0, dtype=float).copy()
    lin = objective.linearize(T)
    w, cost = robust_weights(lin.r, huber_k, loss)
    lam = 1e-3
    history = [cost]
    converged = False
    it = 0
    H = np.zeros((6, 6))
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        H = lin.J.T @ (w[:, None] * lin.J)
        g = lin.J.T @ (w * lin.r)
        improved = False
        for _ in range(10):
            A = H + lam * np.diag(np.maximum(np.diag(H), 1e-9))
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            T_new = left_perturb(T, delta)
            lin_new = objective.linearize(T_new)
            w_new, cost_new = robust_weights(lin_new.r, huber_k, loss)
            if cost_new <= cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            converged = True  # no downhill step exists at this damping: a (local) minimum
            break
        small = (
            np.linalg.norm(delta[:3]) < tol_rotation_rad
            and np.linalg.norm(delta[3:]) < tol_translation_m
        )
        rel = (cost - cost_new) / max(cost, 1e-12)
        T, lin, w, cost = T_new, lin_new, w_new, cost_new
        history.append(cost)
        lam = max(lam / 3.0, 1e-9)
        if small or rel < 1e-10:
            converged = True
            break
    H = lin.J.T @ (w[:, None] * lin.J)
    return LMResult(T, cost, it, converged, history, H)
