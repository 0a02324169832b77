"""What every residual term shares: the pose Jacobian, the rows a term returns, the term protocol.

A term is one kind of evidence about T_cam_lidar (an edge of the silhouette on the mask outline,
a point inside the mask, ...). Its :meth:`Term.linearize` returns residuals already divided by
their standard deviations (unit-less) and their Jacobian with respect to the left perturbation
``T <- exp(delta) T`` (:func:`icpnp.geometry.left_perturb`), delta = (rotation (3), translation
(3)) in camera axes. A :class:`~icpnp.residuals.problem.Problem` stacks the terms; the solver and
the covariance read only what it returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.matching import FieldStack
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]

INVALID_RESIDUAL = 10.0
"""Residual (in sigmas) given to a point that does not project (behind the camera): no gradient,
but it makes a hypothesis that loses the object score badly."""

EDGE, INTERIOR, COVERAGE, MISS = 0, 1, 2, 3
"""Codes of the terms (:attr:`Linearization.kind` of each row)."""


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


def chain_pose(points_cam: FloatArray, a: FloatArray) -> FloatArray:
    """Row vectors a (N, 3) times :func:`pose_jacobian` (N, 3, 6), in closed form: a . d(p)/dw is
    p x a, and a . d(p)/dv is a."""
    out = np.empty((len(a), 6))
    x, y, z = points_cam[:, 0], points_cam[:, 1], points_cam[:, 2]
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    # written out: np.cross spends most of its time moving axes for (N, 3) inputs
    out[:, 0] = y * az - z * ay
    out[:, 1] = z * ax - x * az
    out[:, 2] = x * ay - y * ax
    out[:, 3:] = a
    return out


GLOBAL_NUISANCES = ("mask du", "mask dv", "mask dilation", "range bias")
"""Model errors shared by every observation: all masks shifted (px), all outlines moved outwards
(px), every lidar range offset (m)."""
OBSERVATION_NUISANCES = ("du", "dv", "dilation")
"""Model errors of one observation's mask: shifted (px) and its outline moved outwards (px)."""


def n_nuisances(n_observations: int) -> int:
    """Columns of a nuisance Jacobian: the global ones, then each observation's."""
    return len(GLOBAL_NUISANCES) + len(OBSERVATION_NUISANCES) * n_observations


@dataclass
class Rows:
    """What a term returns: residuals r (K,) in sigmas, their Jacobian (None when not asked
    for), and how many of its points do not project (they count as :data:`INVALID_RESIDUAL`).

    The Jacobian is dense, J (K, 6), or, when ``J_rows`` is given, only the rows that can be
    nonzero: J (len(J_rows), 6) for rows ``J_rows`` (K,) of r, every other row zero (a hinge is
    flat for nearly all its points: they need no Jacobian).
    """

    r: FloatArray
    J: FloatArray | None
    n_invalid: int = 0
    J_rows: NDArray[np.int64] | None = None
    obs_index: NDArray[np.int64] | None = None
    """(K,) the observation of each row, when the term knows it (per-observation sums)."""

    def sparse_jacobian(self) -> tuple[NDArray[np.int64], FloatArray]:
        """(rows, J of those rows), whichever form the Jacobian was given in."""
        assert self.J is not None
        if self.J_rows is None:
            return np.arange(len(self.r)), self.J
        return self.J_rows, self.J

    def dense_jacobian(self) -> FloatArray:
        """J (K, 6)."""
        assert self.J is not None
        if self.J_rows is None:
            return self.J
        out = np.zeros((len(self.r), 6))
        out[self.J_rows] = self.J
        return out


def scatter_nuisances(
    local: FloatArray, obs_index: NDArray[np.int64], n_observations: int
) -> FloatArray:
    """Per-point model-error derivatives (N, 4): d(residual)/d(du, dv, dilation, range bias), into
    the problem's layout (N, :func:`n_nuisances`): the global columns, and each point's own
    observation's (du, dv, dilation) columns."""
    n_g, n_o = len(GLOBAL_NUISANCES), len(OBSERVATION_NUISANCES)
    out = np.zeros((len(local), n_nuisances(n_observations)))
    out[:, :n_g] = local
    rows = np.arange(len(local))
    for k in range(n_o):
        out[rows, n_g + n_o * obs_index + k] = local[:, k]
    return out


class Term(Protocol):
    """One kind of residual over all observations of a problem."""

    kind: int
    """The term's code (:data:`EDGE`, :data:`INTERIOR`, ...)."""
    in_covariance: bool
    """Whether the term's rows count in the covariance (a term that is biased by design, such as
    the coarse stage's coverage, only steers the solve)."""

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        """Residuals (and Jacobian) at T_cam_lidar."""
        ...

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(residuals)/d(model errors) (K, :func:`n_nuisances`) at T_cam_lidar: how the rows
        change with errors the solve does not estimate (needed when ``in_covariance``)."""
        ...


class FieldTerm(Term, Protocol):
    """A term whose rows come from projecting its own points and looking them up in their
    masks: a :class:`~icpnp.residuals.problem.Problem` of such terms projects the points of all
    of them at once (one projection and one look-up per evaluation, whatever the terms)."""

    points_lidar: FloatArray
    """(N, 3) the points the term projects, lidar frame, metres."""
    obs_index: NDArray[np.int64]
    """(N,) the observation of each."""
    needs_field: bool
    """Whether its rows read the masks' distance fields (else only the projections)."""
    camera: Camera
    """The camera the points project with."""

    def rows(self, s: FieldSample, jacobian: bool) -> Rows:
        """The term's rows from the sample of its points (:func:`sample_points`)."""
        ...

    def nuisance_rows(self, s: FieldSample) -> FloatArray:
        """:meth:`Term.nuisances` from the sample of its points."""
        ...


@dataclass
class FieldSample:
    """Points of several observations projected and looked up in their masks' distance fields.

    Attributes:
        d: (N,) signed distance to the mask outline, pixels (< 0 inside; 0 where not valid or
            not looked up).
        uv: (N, 2) projections (NaN where not valid). valid: (N,) the point projects.
        cut: (N,) the point falls where its mask is cut by the image border (no evidence).
        grad: (N, 2) d(d)/d(uv). points_cam: (N, 3) the points in the camera frame;
            points_lidar: (N, 3) as given.
        Jd: (N, 6) d(d)/d(delta) (only from :func:`sample_fields` with a Jacobian; zero rows
            where the point does not project); :meth:`pose_rows` gives any rows of it.
        Jn: (N, 4) d(d)/d(mask du, mask dv, mask dilation, range bias) (only when asked for):
            how the distance changes with the model errors the solve does not estimate.
    """

    d: FloatArray
    uv: FloatArray
    valid: NDArray[np.bool_]
    cut: NDArray[np.bool_]
    grad: FloatArray
    points_cam: FloatArray
    points_lidar: FloatArray
    camera: Camera
    R_cam_lidar: FloatArray
    Jd: FloatArray | None = None
    Jn: FloatArray | None = None
    memo: dict[str, object] = field(default_factory=dict)
    """What a term computed from this sample and may need again (the coverage pairing)."""

    def part(self, sl: slice) -> FieldSample:
        """The sample of a contiguous range of its points (views, no copies)."""
        return FieldSample(
            self.d[sl],
            self.uv[sl],
            self.valid[sl],
            self.cut[sl],
            self.grad[sl],
            self.points_cam[sl],
            self.points_lidar[sl],
            self.camera,
            self.R_cam_lidar,
            None if self.Jd is None else self.Jd[sl],
            None if self.Jn is None else self.Jn[sl],
        )

    def _d_point(self, sel: NDArray[np.int64]) -> FloatArray:
        """d(d)/d(camera point) (len(sel), 3) of points ``sel``."""
        _, _, Ju = self.camera.project_with_jacobian(self.points_cam[sel])
        g = self.grad[sel]
        return g[:, 0:1] * Ju[:, 0] + g[:, 1:2] * Ju[:, 1]

    def pose_rows(self, sel: NDArray[np.int64]) -> FloatArray:
        """d(d)/d(delta) (len(sel), 6) of points ``sel`` (zero where a point does not project);
        computed only for the rows asked for."""
        if self.Jd is not None:
            return self.Jd[sel]
        J = chain_pose(self.points_cam[sel], self._d_point(sel))
        J[~self.valid[sel]] = 0.0
        return J

    def nuisance_rows(self, sel: NDArray[np.int64] | None = None) -> FloatArray:
        """Jn (N, 4) of every point (see the class docstring), or (len(sel), 4) of points
        ``sel`` only."""
        if self.Jn is not None:
            return self.Jn if sel is None else self.Jn[sel]
        idx = np.arange(len(self.d)) if sel is None else sel
        n = len(idx)
        a = self._d_point(idx)
        # a mask shifted by s: sdf(u - s); an outline moved outwards by e: sdf(u) - e;
        # a range offset b moves each point along its lidar ray: p_cam += b R p/|p|
        p = self.points_lidar[idx]
        ray = p / np.maximum(np.linalg.norm(p, axis=1), 1e-9)[:, None]
        dr = np.einsum("nk,nk->n", a, ray @ self.R_cam_lidar.T)
        g = self.grad[idx]
        Jn = np.stack([-g[:, 0], -g[:, 1], -np.ones(n), dr], axis=1)
        Jn[~self.valid[idx]] = 0.0
        return Jn


def sample_points(
    stack: FieldStack,
    camera: Camera,
    points_lidar: FloatArray,
    obs_index: NDArray[np.int64],
    T_cam_lidar: FloatArray,
    lookup: NDArray[np.bool_] | None = None,
) -> FieldSample:
    """Project points (N, 3) of observations ``obs_index`` (N,) with T_cam_lidar and look each up
    in its own mask's table of ``stack`` (all in one pass: no Jacobian; see
    :meth:`FieldSample.pose_rows`). ``lookup`` (N,): only these points are looked up (the
    others get d = 0, no cut)."""
    T = np.asarray(T_cam_lidar, dtype=float)
    pc = points_lidar @ T[:3, :3].T + T[:3, 3]
    uv, valid = camera.project(pc)
    n = len(points_lidar)
    d = np.zeros(n)
    grad = np.zeros((n, 2))
    cut = np.zeros(n, dtype=bool)
    look = valid if lookup is None else valid & lookup
    if look.all():
        d, grad, cut = stack.lookup(uv, obs_index)
    elif look.any():
        d[look], grad[look], cut[look] = stack.lookup(uv[look], obs_index[look])
    return FieldSample(d, uv, valid, cut, grad, pc, points_lidar, camera, T[:3, :3])


def sample_fields(
    observations: list[Observation] | FieldStack,
    camera: Camera,
    points_lidar: FloatArray,
    obs_index: NDArray[np.int64],
    T_cam_lidar: FloatArray,
    jacobian: bool,
    nuisances: bool = False,
) -> FieldSample:
    """:func:`sample_points` with the Jacobian of every point (``jacobian``) and the model-error
    derivatives (``nuisances``) filled in; ``observations`` are the masks' observations or
    their packed tables."""
    stack = (
        observations
        if isinstance(observations, FieldStack)
        else FieldStack.from_fields([o.field for o in observations])
    )
    s = sample_points(stack, camera, points_lidar, obs_index, T_cam_lidar)
    if jacobian or nuisances:
        s.Jd = s.pose_rows(np.arange(len(s.d)))
    if nuisances:
        s.Jn = s.nuisance_rows()
    return s


def stack_points(
    per_observation: list[FloatArray],
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Concatenate per-observation point sets (each (N_i, 3)) with the observation index of each
    point."""
    if not per_observation:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    pts = np.concatenate(per_observation)
    idx = np.concatenate([np.full(len(p), i, np.int64) for i, p in enumerate(per_observation)])
    return pts, idx
