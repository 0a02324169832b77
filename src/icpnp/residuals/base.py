"""What every residual term shares: the pose Jacobian, the rows a term returns, the term protocol.

A term is one kind of evidence about T_cam_lidar (an edge of the silhouette on the mask outline,
a point inside the mask, ...). Its :meth:`Term.linearize` returns residuals already divided by
their standard deviations (unit-less) and their Jacobian with respect to the left perturbation
``T <- exp(delta) T`` (:func:`icpnp.geometry.left_perturb`), delta = (rotation (3), translation
(3)) in camera axes. A :class:`~icpnp.residuals.problem.Problem` stacks the terms; the solver and
the covariance read only what it returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.geometry import transform_points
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
    return np.concatenate([np.cross(points_cam, a), a], axis=1)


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
    """What a term returns: residuals r (K,) in sigmas, their Jacobian J (K, 6) (None when not
    asked for), and how many of its points do not project (they count as
    :data:`INVALID_RESIDUAL`)."""

    r: FloatArray
    J: FloatArray | None
    n_invalid: int = 0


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


@dataclass
class FieldSample:
    """Points of several observations looked up in their masks' distance fields.

    Attributes:
        d: (N,) signed distance to the mask outline, pixels (< 0 inside).
        uv: (N, 2) projections. Jd: (N, 6) d(d)/d(delta) (None without Jacobian; zero rows
            where the point does not project). valid: (N,) the point projects.
        cut: (N,) the point falls where its mask is cut by the image border (no evidence).
        Jn: (N, 4) d(d)/d(mask du, mask dv, mask dilation, range bias) (only when asked for):
            how the distance changes with the model errors the solve does not estimate.
    """

    d: FloatArray
    uv: FloatArray
    Jd: FloatArray | None
    valid: NDArray[np.bool_]
    cut: NDArray[np.bool_]
    Jn: FloatArray | None = None


def sample_fields(
    observations: list[Observation],
    camera: Camera,
    points_lidar: FloatArray,
    obs_index: NDArray[np.int64],
    T_cam_lidar: FloatArray,
    jacobian: bool,
    nuisances: bool = False,
) -> FieldSample:
    """Project points (N, 3) of observations ``obs_index`` (N,) with T_cam_lidar and look each up
    in its own observation's mask field (``nuisances``: also the model-error derivatives)."""
    pc = transform_points(T_cam_lidar, points_lidar)
    jacobian = jacobian or nuisances
    if jacobian:
        uv, valid, Ju = camera.project_with_jacobian(pc)
    else:
        (uv, valid), Ju = camera.project(pc), None
    n = len(points_lidar)
    d = np.zeros(n)
    grad = np.zeros((n, 2))
    cut = np.zeros(n, dtype=bool)
    for i, o in enumerate(observations):
        sel = (obs_index == i) & valid
        if sel.any():
            d[sel], grad[sel] = o.field.signed_distance(uv[sel])
            cut[sel] = o.field.is_cut(uv[sel])
    Jd = Jn = None
    if jacobian:
        assert Ju is not None
        a = grad[:, 0:1] * Ju[:, 0] + grad[:, 1:2] * Ju[:, 1]  # d(sdf)/d(point), (N, 3)
        Jd = chain_pose(pc, a)
        Jd[~valid] = 0.0
        if nuisances:
            # a mask shifted by s: sdf(u - s); an outline moved outwards by e: sdf(u) - e;
            # a range offset b moves each point along its lidar ray: p_cam += b R p/|p|
            ray = points_lidar / np.maximum(np.linalg.norm(points_lidar, axis=1), 1e-9)[:, None]
            dr = np.einsum("nk,nk->n", a, ray @ T_cam_lidar[:3, :3].T)
            Jn = np.stack([-grad[:, 0], -grad[:, 1], -np.ones(n), dr], axis=1)
            Jn[~valid] = 0.0
    return FieldSample(d, uv, Jd, valid, cut, Jn)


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
