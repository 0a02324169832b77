"""A problem: the residual terms of a set of observations, stacked for the solver.

:class:`SilhouetteModel` holds what does not change while solving (every observation's edges,
their correlations, the interior subsample, the mask outlines) and builds the default objective's
:class:`Problem` with the edge sampling errors evaluated at a chosen estimate
(:meth:`SilhouetteModel.problem`). A problem is immutable: a new estimate at which to evaluate
the sampling errors is a new problem, never hidden state.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Protocol, cast

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import ObjectiveConfig
from icpnp.matching import FieldStack
from icpnp.observations import Observation
from icpnp.residuals.base import FieldSample, FieldTerm, Rows, Term, sample_points, stack_points
from icpnp.residuals.box import BoxTerm
from icpnp.residuals.coverage import OUTLINE_STEP_PX, CoverageTerm
from icpnp.residuals.edge import EdgeGeometry, EdgeTerm, edge_sampling_px
from icpnp.residuals.hinge import InteriorTerm, MissTerm

FloatArray = NDArray[np.float64]


class Linearization:
    """Residuals r (K,), their Jacobian wrt the left perturbation, the term code of each row,
    which rows count in the covariance, and how many points did not project.

    The Jacobian is computed when first asked for (a rejected solver step needs only the cost),
    and only for the rows that can be nonzero: :meth:`sparse_jacobian`; :attr:`J` is the dense
    (K, 6) form.
    """

    def __init__(
        self,
        r: FloatArray,
        kind: NDArray[np.int8],
        in_covariance: NDArray[np.bool_],
        n_invalid: int,
        jacobian: Callable[[], list[Rows]] | None,
        offsets: list[int],
        obs_index: NDArray[np.int64] | None = None,
    ) -> None:
        self.r, self.kind, self.in_covariance, self.n_invalid = r, kind, in_covariance, n_invalid
        self.obs_index = np.full(len(r), -1, np.int64) if obs_index is None else obs_index
        """(K,) the observation of each row (-1: not known)."""
        self._jacobian, self._offsets = jacobian, offsets
        self._sparse: tuple[NDArray[np.int64], FloatArray] | None = None

    def sparse_jacobian(self) -> tuple[NDArray[np.int64], FloatArray]:
        """(rows, J of those rows (len(rows), 6)); every other row of J is zero."""
        if self._sparse is None:
            if self._jacobian is None:
                raise ValueError("this linearization was made without a Jacobian")
            parts = [x.sparse_jacobian() for x in self._jacobian()]
            rows = [rw + o for (rw, _), o in zip(parts, self._offsets, strict=True)]
            self._sparse = (
                np.concatenate(rows) if rows else np.zeros(0, np.int64),
                np.concatenate([J for _, J in parts]) if parts else np.zeros((0, 6)),
            )
        return self._sparse

    @property
    def J(self) -> FloatArray:
        """(K, 6) the Jacobian, dense."""
        rows, Ja = self.sparse_jacobian()
        out = np.zeros((len(self.r), 6))
        out[rows] = Ja
        return out


class Stacked(Protocol):
    """What the solver and the covariance read of a problem: a :class:`Problem`, or the scene
    stage's :class:`~icpnp.residuals.scene.JointProblem`."""

    @property
    def evaluations(self) -> int: ...

    @property
    def n_points(self) -> int: ...

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Linearization: ...

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray: ...


class Problem:
    """Terms whose residuals are stacked in order.

    When every term is a :class:`~icpnp.residuals.base.FieldTerm` and the packed mask tables
    are given, one evaluation projects the points of all terms together and looks them up in
    one pass (the cost of an iteration is then about one projection and one look-up).
    """

    def __init__(self, terms: Sequence[Term], fields: FieldStack | None = None) -> None:
        self.terms = list(terms)
        self.fields = fields
        self.evaluations = 0
        """Residual evaluations so far (each one projection of every point): a counter for the
        tests that guard the work done, never read by the solve."""
        self._layout_cache: (
            tuple[
                tuple[int, ...],
                tuple[NDArray[np.int8], NDArray[np.bool_], NDArray[np.int64], list[int]],
            ]
            | None
        ) = None
        self._fused: list[FieldTerm] | None = None
        if fields is not None and all(hasattr(t, "rows") for t in self.terms):
            self._fused = cast(list[FieldTerm], self.terms)
            pts = [t.points_lidar for t in self._fused]
            self._points = np.concatenate(pts) if pts else np.zeros((0, 3))
            self._obs = np.concatenate([t.obs_index for t in self._fused]).astype(np.int64)
            self._lookup = np.concatenate(
                [np.full(len(t.points_lidar), t.needs_field) for t in self._fused]
            )
            bounds = np.cumsum([0] + [len(p) for p in pts])
            self._slices = [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]

    @property
    def n_points(self) -> int:
        """Points one evaluation projects."""
        if self._fused is not None:
            return len(self._points)
        return sum(len(getattr(t, "points_lidar", ())) for t in self.terms)

    def _sample(self, T_cam_lidar: FloatArray) -> list[FieldSample]:
        assert self._fused is not None and self.fields is not None
        s = sample_points(
            self.fields, self._fused[0].camera, self._points, self._obs, T_cam_lidar, self._lookup
        )
        return [s.part(sl) for sl in self._slices]

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Linearization:
        """Residuals at T_cam_lidar (the Jacobian on demand; ``jacobian=False``: never)."""
        self.evaluations += 1
        if self._fused is not None and self._fused:
            parts = self._sample(T_cam_lidar)
            rows = [t.rows(p, False) for t, p in zip(self._fused, parts, strict=True)]

            def jac() -> list[Rows]:
                return [t.rows(p, True) for t, p in zip(self._fused or [], parts, strict=True)]

        else:
            rows = [t.linearize(T_cam_lidar, jacobian) for t in self.terms]
            full = rows

            def jac() -> list[Rows]:
                return full

        r = np.concatenate([x.r for x in rows]) if rows else np.zeros(0)
        kind, cov, obs, offsets = self._layout(rows)
        return Linearization(
            r, kind, cov, sum(x.n_invalid for x in rows), jac if jacobian else None, offsets, obs
        )

    def _layout(
        self, rows: list[Rows]
    ) -> tuple[NDArray[np.int8], NDArray[np.bool_], NDArray[np.int64], list[int]]:
        """Each row's term code, whether it counts in the covariance, its observation, and
        where each term's rows start: the same at every evaluation while the terms return as
        many rows (kept, not rebuilt every iteration)."""
        sizes = tuple(len(x.r) for x in rows)
        if self._layout_cache is not None and self._layout_cache[0] == sizes:
            return self._layout_cache[1]
        kind = np.concatenate(
            [np.full(len(x.r), t.kind, np.int8) for t, x in zip(self.terms, rows, strict=True)]
        )
        cov = np.concatenate(
            [np.full(len(x.r), t.in_covariance) for t, x in zip(self.terms, rows, strict=True)]
        ).astype(bool)
        offsets = np.cumsum([0, *sizes])[:-1].tolist()
        obs_parts = [
            x.obs_index if x.obs_index is not None else np.full(len(x.r), -1) for x in rows
        ]
        obs = np.concatenate(obs_parts).astype(np.int64) if rows else np.zeros(0, np.int64)
        layout = (kind, cov, obs, offsets)
        self._layout_cache = (sizes, layout)
        return layout

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(r)/d(model errors) of the rows that count in the covariance, stacked in the order of
        :meth:`linearize` (its rows with ``in_covariance``): the columns are
        :data:`~icpnp.residuals.base.GLOBAL_NUISANCES`, then each observation's
        :data:`~icpnp.residuals.base.OBSERVATION_NUISANCES`."""
        if self._fused is not None and self._fused:
            parts = self._sample(T_cam_lidar)
            blocks = [
                t.nuisance_rows(p)
                for t, p in zip(self._fused, parts, strict=True)
                if t.in_covariance
            ]
        else:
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
    (:mod:`~icpnp.residuals.coverage`). A box observation has no outline, only its sides: the
    box term (:mod:`~icpnp.residuals.box`) replaces its edge, miss, interior and coverage rows
    (a points-inside hinge on the filled box would count the box's sides at a mask's precision:
    with 3 px box noise the reported sigmas were 1.2-2.1x too small with it, 0.5-0.8x without,
    ``benchmarks/boxes.py --sigmas``).
    """

    def __init__(
        self, observations: list[Observation], camera: Camera, cfg: ObjectiveConfig
    ) -> None:
        self.obs, self.camera, self.cfg = list(observations), camera, cfg
        outlined = [not o.is_box for o in self.obs]
        self.has_boxes = not all(outlined)
        self.edges = EdgeGeometry.from_observations(self.obs, cfg.top_edge_weight, outlined)
        # the inside-the-mask hinge is zero for nearly every point: an even subsample suffices
        self.interior = stack_points(  # not for boxes: their sides are the box term's
            [
                _subsample(o.points_lidar, cfg.max_interior_points)
                if not o.is_box
                else np.zeros((0, 3))
                for o in self.obs
            ]
        )
        self.misses = stack_points(
            [o.silhouette.miss_lidar if not o.is_box else np.zeros((0, 3)) for o in self.obs]
        )
        self.fields = FieldStack.from_fields([o.field for o in self.obs])
        self._outlines: list[FloatArray] | None = None

    @property
    def outlines(self) -> list[FloatArray]:
        """Per observation, (K, 2) samples of its mask outline (computed once, when needed)."""
        if self._outlines is None:
            self._outlines = [
                o.field.outline_uv(step_px=OUTLINE_STEP_PX) if not o.is_box else np.zeros((0, 2))
                for o in self.obs
            ]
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
        f = self.fields
        terms: list[Term] = [
            EdgeTerm(self.obs, self.camera, cfg, self.edges, sampling, e, f),
            MissTerm(self.obs, self.camera, *self.misses, sigma, cfg.miss_weight, e, f),
            InteriorTerm(self.obs, self.camera, *self.interior, sigma, cfg.interior_weight, e, f),
        ]
        if self.has_boxes:
            terms.append(BoxTerm(self.obs, self.camera, at, cfg.box_sigma_px, cfg.box_weight, e))
        if coverage:
            terms.append(
                CoverageTerm(
                    self.obs, self.camera, self.outlines, cfg.mask_sigma_px, cfg.coverage_weight
                )
            )
        return Problem(terms, self.fields)
