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
from icpnp.observations import Observation
from icpnp.residuals.base import (
    INTERIOR,
    INVALID_RESIDUAL,
    MISS,
    FieldSample,
    Rows,
    sample_fields,
    scatter_nuisances,
)

FloatArray = NDArray[np.float64]


class _Hinge:
    """max(0, side * corrected signed distance) of points, in units of the mask's noise."""

    kind: int
    in_covariance = True
    side: float
    """+1: the points must be inside (a positive distance costs); -1: outside."""
    counts_invalid: bool
    """Points that do not project cost :data:`INVALID_RESIDUAL` (and are counted)."""

    def __init__(
        self,
        observations: list[Observation],
        camera: Camera,
        points_lidar: FloatArray,
        obs_index: NDArray[np.int64],
        sigma_px: float,
        weight: float,
        mask_dilation_px: float = 0.0,
    ) -> None:
        """Args: points_lidar (N, 3) and obs_index (N,): the points and their observations;
        sigma_px: the mask's outline noise; weight: the term's relative weight;
        mask_dilation_px: the masks' estimated dilation (distances are corrected by it)."""
        self.obs, self.camera = observations, camera
        self.points, self.obs_index = points_lidar, obs_index
        self.w = np.sqrt(weight) / sigma_px
        self.dilation = mask_dilation_px

    def _active(self, s: FieldSample) -> NDArray[np.bool_]:
        return s.valid & (self.side * (s.d + self.dilation) > 0) & ~s.cut

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        s = sample_fields(self.obs, self.camera, self.points, self.obs_index, T_cam_lidar, jacobian)
        on = self._active(s)
        off = np.where(s.valid, 0.0, INVALID_RESIDUAL) if self.counts_invalid else 0.0
        r = np.where(on, self.side * (s.d + self.dilation) * self.w, off)
        J = None if s.Jd is None else np.where(on[:, None], self.side * s.Jd * self.w, 0.0)
        return Rows(r, J, int((~s.valid).sum()) if self.counts_invalid else 0)

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(r)/d(model errors), rows of the active hinges only."""
        s = sample_fields(
            self.obs, self.camera, self.points, self.obs_index, T_cam_lidar, False, True
        )
        assert s.Jn is not None
        Jn = scatter_nuisances(s.Jn, self.obs_index, len(self.obs))
        return np.where(self._active(s)[:, None], self.side * Jn * self.w, 0.0)


class InteriorTerm(_Hinge):
    """Object points (a subsample: the hinge is zero for nearly all) must project inside."""

    kind = INTERIOR
    side = 1.0
    counts_invalid = True


class MissTerm(_Hinge):
    """The first missed ray past each edge, at the edge's range, must project outside."""

    kind = MISS
    side = -1.0
    counts_invalid = False
