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
    Rows,
    sample_fields,
    scatter_nuisances,
)

FloatArray = NDArray[np.float64]


class InteriorTerm:
    """max(0, signed distance) of object points (a subsample: the hinge is zero for nearly all)."""

    kind = INTERIOR
    in_covariance = True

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

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        s = sample_fields(self.obs, self.camera, self.points, self.obs_index, T_cam_lidar, jacobian)
        d = s.d + self.dilation
        outside = s.valid & (d > 0) & ~s.cut
        r = np.where(outside, d * self.w, np.where(s.valid, 0.0, INVALID_RESIDUAL))
        J = None if s.Jd is None else np.where(outside[:, None], s.Jd * self.w, 0.0)
        return Rows(r, J, int((~s.valid).sum()))

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(r)/d(model errors), rows of the active hinges only."""
        s = sample_fields(
            self.obs, self.camera, self.points, self.obs_index, T_cam_lidar, False, True
        )
        assert s.Jn is not None
        outside = s.valid & (s.d + self.dilation > 0) & ~s.cut
        Jn = scatter_nuisances(s.Jn, self.obs_index, len(self.obs))
        return np.where(outside[:, None], Jn * self.w, 0.0)


class MissTerm:
    """max(0, -signed distance) of the first missed ray past each edge."""

    kind = MISS
    in_covariance = True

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
        """Args as :class:`InteriorTerm`; the points are the missed rays at the edge's range."""
        self.obs, self.camera = observations, camera
        self.points, self.obs_index = points_lidar, obs_index
        self.w = np.sqrt(weight) / sigma_px
        self.dilation = mask_dilation_px

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        s = sample_fields(self.obs, self.camera, self.points, self.obs_index, T_cam_lidar, jacobian)
        d = s.d + self.dilation
        inside = s.valid & (d < 0) & ~s.cut
        r = np.where(inside, -d * self.w, 0.0)
        J = None if s.Jd is None else np.where(inside[:, None], -s.Jd * self.w, 0.0)
        return Rows(r, J, 0)

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """d(r)/d(model errors), rows of the active hinges only."""
        s = sample_fields(
            self.obs, self.camera, self.points, self.obs_index, T_cam_lidar, False, True
        )
        assert s.Jn is not None
        inside = s.valid & (s.d + self.dilation < 0) & ~s.cut
        Jn = scatter_nuisances(s.Jn, self.obs_index, len(self.obs))
        return np.where(inside[:, None], -Jn * self.w, 0.0)
