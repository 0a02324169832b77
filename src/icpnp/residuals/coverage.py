"""The coverage term (coarse stage only): the mask outline must be covered by the projection.

Every outline sample of a mask is paired with the nearest projected point of its observation
(object points and silhouette points), so that a start far from the answer cannot collapse the
object's image into a corner of the mask where the hinges cost nothing. The pairing is biased by
the ring spacing (an outline between two rings is never exactly reached), so the term only steers
the coarse stage: it does not count in the covariance and the fine stage drops it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpnp.camera import Camera
from icpnp.geometry import transform_points
from icpnp.observations import Observation
from icpnp.residuals.base import COVERAGE, INVALID_RESIDUAL, Rows, chain_pose

FloatArray = NDArray[np.float64]

OUTLINE_STEP_PX = 2.0
"""Spacing of the outline samples along each mask's outline."""
SIGMA_FACTOR = 3.0
"""The term's sigma, in units of the mask's outline noise (the pairing's bias is a few px)."""


class CoverageTerm:
    """Outline samples to the nearest projected point of the same observation (2 rows each)."""

    kind = COVERAGE
    in_covariance = False

    def __init__(
        self,
        observations: list[Observation],
        camera: Camera,
        outlines_uv: list[FloatArray],
        sigma_px: float,
        weight: float,
    ) -> None:
        """Args: outlines_uv: per observation, (K_i, 2) outline samples of its mask;
        sigma_px: the mask's outline noise; weight: the term's relative weight."""
        self.obs, self.camera, self.outlines = observations, camera, outlines_uv
        self.sigma = SIGMA_FACTOR * sigma_px
        self.weight = weight

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """Not needed: the term does not count in the covariance."""
        raise NotImplementedError("the coverage term does not count in the covariance")

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        rs: list[FloatArray] = []
        Js: list[FloatArray] = []
        for o, m in zip(self.obs, self.outlines, strict=True):
            if len(m) == 0:
                continue
            pts = np.concatenate([o.points_lidar, o.silhouette.points_lidar])
            pc = transform_points(T_cam_lidar, pts)
            if jacobian:
                uv, valid, Ju = self.camera.project_with_jacobian(pc)
            else:
                (uv, valid), Ju = self.camera.project(pc), None
            w = np.sqrt(self.weight * len(o.silhouette) / len(m)) / self.sigma
            if valid.sum() == 0:
                rs.append(np.full(2 * len(m), INVALID_RESIDUAL))
                Js.append(np.zeros((2 * len(m), 6)))
                continue
            vi = np.nonzero(valid)[0]
            _, nn = cKDTree(uv[vi]).query(m)
            j = vi[nn]
            rs.append(((uv[j] - m) * w).ravel())  # the projected point should move onto m
            if jacobian:
                assert Ju is not None
                Juv = np.stack([chain_pose(pc[j], Ju[j, 0]), chain_pose(pc[j], Ju[j, 1])], 1)
                Js.append((Juv * w).reshape(-1, 6))
        if not rs:
            return Rows(np.zeros(0), np.zeros((0, 6)) if jacobian else None)
        return Rows(np.concatenate(rs), np.concatenate(Js) if jacobian else None)
