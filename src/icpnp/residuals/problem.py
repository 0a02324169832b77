"""A problem: the residual terms of a set of observations, stacked for the solver.

:class:`SilhouetteModel` holds what does not change while solving (every observation's edges,
their correlations, the interior subsample, the mask outlines) and builds the default objective's
:class:`Problem` with the edge sampling errors evaluated at a chosen estimate
(:meth:`SilhouetteModel.problem`). A problem is immutable: a new estimate at which to evaluate
the sampling errors is a new problem, never hidden state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import ObjectiveConfig
from icpnp.observations import Observation
from icpnp.residuals.base import Term, stack_points
from icpnp.residuals.coverage import OUTLINE_STEP_PX, CoverageTerm
from icpnp.residuals.edge import EdgeGeometry, EdgeTerm, edge_sampling_px
from icpnp.residuals.hinge import InteriorTerm, MissTerm

FloatArray = NDArray[np.float64]


@dataclass
class Linearization:
    """Residuals r (K,), Jacobian J (K, 6) wrt the left perturbation, the term code of each row,
    which rows count in the covariance, and how many points did not project."""

    r: FloatArray
    J: FloatArray
    kind: NDArray[np.int8]
    in_covariance: NDArray[np.bool_]
    n_invalid: int


class Problem:
    """Terms whose residuals are stacked in order."""

    def __init__(self, terms: Sequence[Term]) -> None:
        self.terms = list(terms)

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Linearization:
        rows = [t.linearize(T_cam_lidar, jacobian) for t in self.terms]
        r = np.concatenate([x.r for x in rows]) if rows else np.zeros(0)
        kind = np.concatenate(
            [np.full(len(x.r), t.kind, np.int8) for t, x in zip(self.terms, rows, strict=True)]
        )
        cov = np.concatenate(
            [np.full(len(x.r), t.in_covariance) for t, x in zip(self.terms, rows, strict=True)]
        )
        J = (
            np.concatenate([x.J for x in rows if x.J is not None])
            if jacobian and rows
            else np.zeros((0, 6))
        )
        return Linearization(r, J, kind, cov.astype(bool), sum(x.n_invalid for x in rows))

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(r)/d(model errors) of the rows that count in the covariance, stacked in the order of
        :meth:`linearize` (its rows with ``in_covariance``): the columns are
        :data:`~icpnp.residuals.base.GLOBAL_NUISANCES`, then each observation's
        :data:`~icpnp.residuals.base.OBSERVATION_NUISANCES`."""
        blocks = [t.nuisances(T_cam_lidar) for t in self.terms if t.in_covariance]
        return np.concatenate(blocks) if blocks else np.zeros((0, 0))


def _subsample(points: FloatArray, n: int) -> FloatArray:
    """At most n points, evenly spread over the input order (scan order: spread in space)."""
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).round().astype(np.int64)]


class SilhouetteModel:
    """The default objective's fixed parts for a set of observations (see the module docstring).

    Terms: edge (:mod:`~icpnp.residuals.edge`), miss and interior
    (:mod:`~icpnp.residuals.hinge`), and, for the coarse stage, coverage
    (:mod:`~icpnp.residuals.coverage`).
    """

    def __init__(
        self, observations: list[Observation], camera: Camera, cfg: ObjectiveConfig
    ) -> None:
        self.obs, self.camera, self.cfg = list(observations), camera, cfg
        self.edges = EdgeGeometry.from_observations(self.obs, cfg.top_edge_weight)
        # the inside-the-mask hinge is zero for nearly every point: an even subsample suffices
        self.interior = stack_points(
            [_subsample(o.points_lidar, cfg.max_interior_points) for o in self.obs]
        )
        self.misses = stack_points([o.silhouette.miss_lidar for o in self.obs])
        self._outlines: list[FloatArray] | None = None

    @property
    def outlines(self) -> list[FloatArray]:
        """Per observation, (K, 2) samples of its mask outline (computed once, when needed)."""
        if self._outlines is None:
            self._outlines = [o.field.outline_uv(step_px=OUTLINE_STEP_PX) for o in self.obs]
        return self._outlines

    def problem(
        self, at: FloatArray, coverage: bool = False, mask_dilation_px: float = 0.0
    ) -> Problem:
        """The problem with every edge's sampling error evaluated at T_cam_lidar ``at``;
        ``coverage`` adds the coarse stage's coverage term; ``mask_dilation_px`` corrects every
        distance for masks drawn that much too wide (estimated by the default method)."""
        cfg, e = self.cfg, mask_dilation_px
        sampling = edge_sampling_px(self.edges, self.camera, at)
        sigma = cfg.mask_sigma_px
        terms: list[Term] = [
            EdgeTerm(self.obs, self.camera, cfg, self.edges, sampling, e),
            MissTerm(self.obs, self.camera, *self.misses, sigma, cfg.miss_weight, e),
            InteriorTerm(self.obs, self.camera, *self.interior, sigma, cfg.interior_weight, e),
        ]
        if coverage:
            terms.append(
                CoverageTerm(
                    self.obs, self.camera, self.outlines, cfg.mask_sigma_px, cfg.coverage_weight
                )
            )
        return Problem(terms)
