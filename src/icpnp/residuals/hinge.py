"""One-sided terms: where a point must be, not exactly where.

- :class:`InteriorTerm` (the paper's Closest, as a hinge): every object point must project inside
  its mask; zero cost inside, the distance to the mask outside.
- :class:`MissTerm`: the first ray past each silhouette edge (it missed the object) must project
  outside the mask; zero cost outside.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.matching import FieldStack
from icpnp.observations import Observation
from icpnp.residuals.base import (
    INTERIOR,
    INVALID_RESIDUAL,
    MISS,
    FieldSample,
    Rows,
    n_nuisances,
    sample_points,
    scatter_nuisances,
)

FloatArray = NDArray[np.float64]


class _Hinge:
    """A one-sided distance of points to their masks, zero on the allowed side (``side`` -1:
    the points belong inside, +1: outside)."""

    kind: int
    in_covariance = True
    needs_field = True
    side: float
    invalid: float
    """The residual of a point that does not project."""

    def __init__(
        self,
        observations: list[Observation],
        camera: Camera,
        points_lidar: FloatArray,
        obs_index: NDArray[np.int64],
        sigma_px: float,
        weight: float,
        mask_dilation_px: float = 0.0,
        fields: FieldStack | None = None,
    ) -> None:
        """Args: points_lidar (N, 3) and obs_index (N,): the points and their observations;
        sigma_px: the mask's outline noise; weight: the term's relative weight;
        mask_dilation_px: the masks' estimated dilation (distances are corrected by it);
        fields: the observations' packed mask tables (built here when not given)."""
        self.obs, self.camera = observations, camera
        self.fields = fields or FieldStack.from_fields([o.field for o in observations])
        self.points_lidar, self.obs_index = points_lidar, obs_index
        self.w = np.sqrt(weight) / sigma_px
        self.dilation = mask_dilation_px

    def _sample(self, T_cam_lidar: FloatArray) -> FieldSample:
        return sample_points(
            self.fields, self.camera, self.points_lidar, self.obs_index, T_cam_lidar
        )

    def _active(self, s: FieldSample) -> NDArray[np.bool_]:
        """Points on the wrong side of their mask's outline (the hinge's nonzero rows)."""
        return s.valid & (-self.side * (s.d + self.dilation) > 0) & ~s.cut

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        return self.rows(self._sample(T_cam_lidar), jacobian)

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(r)/d(model errors), rows of the active hinges only."""
        return self.nuisance_rows(self._sample(T_cam_lidar))

    def nuisance_rows(self, s: FieldSample) -> FloatArray:
        active = np.flatnonzero(self._active(s))  # the other rows are zero: not computed
        out = np.zeros((len(s.d), n_nuisances(len(self.obs))))
        local = s.nuisance_rows(active)
        out[active] = scatter_nuisances(local, self.obs_index[active], len(self.obs))
        out[active] *= -self.side * self.w
        return out

    def rows(self, s: FieldSample, jacobian: bool) -> Rows:
        """Rows: the distance on the wrong side, :attr:`invalid` where a point does not
        project; the Jacobian only of the active rows (the hinge is flat elsewhere)."""
        invalid = self.invalid
        active = self._active(s)
        k = -self.side * self.w
        r = np.where(active, k * (s.d + self.dilation), np.where(s.valid, 0.0, invalid))
        n_invalid = int((~s.valid).sum()) if invalid else 0
        if not jacobian:
            return Rows(r, None, n_invalid, obs_index=self.obs_index)
        rows = np.flatnonzero(active)
        return Rows(r, k * s.pose_rows(rows), n_invalid, rows, self.obs_index)


class InteriorTerm(_Hinge):
    """max(0, signed distance) of object points (a subsample: the hinge is zero for nearly all)."""

    kind = INTERIOR
    side = -1.0
    invalid = INVALID_RESIDUAL


class MissTerm(_Hinge):
    """max(0, -signed distance) of the first missed ray past each edge (the points are the
    missed rays at the edge's range)."""

    kind = MISS
    side = 1.0
    invalid = 0.0  # a missed ray that does not project is simply not inside the mask
