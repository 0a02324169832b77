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
from icpnp.residuals.base import (
    COVERAGE,
    INVALID_RESIDUAL,
    FieldSample,
    Rows,
    chain_pose,
    stack_points,
)

FloatArray = NDArray[np.float64]

OUTLINE_STEP_PX = 2.0
"""Spacing of the outline samples along each mask's outline."""
CLIP_PX = 1e7
"""Projections are clipped to this (a point far behind the image plane projects anywhere)."""
GROUP_SPACING_PX = 1e8
"""Spacing of the observations' cells in the nearest-point tree: farther than any two
clipped projections of one observation can be apart (2.9e7 px), so no sample's nearest point
is another observation's; small enough that 64 x 64 cells keep 1e-6 px of precision."""
SIGMA_FACTOR = 3.0
"""The term's sigma, in units of the mask's outline noise (the pairing's bias is a few px)."""


class CoverageTerm:
    """Outline samples to the nearest projected point of the same observation (2 rows each)."""

    kind = COVERAGE
    in_covariance = False
    needs_field = False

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
        # the projected points: each observation's object points and silhouette points
        self.points_lidar, self.obs_index = stack_points(
            [np.concatenate([o.points_lidar, o.silhouette.points_lidar]) for o in observations]
        )
        used = [k for k, m in enumerate(outlines_uv) if len(m)]
        self._used = np.array(used, np.int64)
        self._outline = np.concatenate([outlines_uv[k] for k in used]) if used else np.zeros((0, 2))
        self._outline_obs = (
            np.concatenate([np.full(len(outlines_uv[k]), k, np.int64) for k in used])
            if used
            else np.zeros(0, np.int64)
        )
        self._outline_in_cells = self._outline + self._group_shift(self._outline_obs)
        # each outline sample's row weight: sqrt(weight * silhouette size / outline size) / sigma
        self._w = (
            np.concatenate(
                [
                    np.full(
                        len(outlines_uv[k]),
                        np.sqrt(self.weight * len(observations[k].silhouette) / len(outlines_uv[k]))
                        / self.sigma,
                    )
                    for k in used
                ]
            )
            if used
            else np.zeros(0)
        )

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """Not needed: the term does not count in the covariance."""
        raise NotImplementedError("the coverage term does not count in the covariance")

    def nuisance_rows(self, s: FieldSample) -> FloatArray:
        """Not needed: the term does not count in the covariance."""
        raise NotImplementedError("the coverage term does not count in the covariance")

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        pc = transform_points(T_cam_lidar, self.points_lidar)
        uv, valid = self.camera.project(pc)
        n = len(pc)
        s = FieldSample(
            np.zeros(n),
            uv,
            valid,
            np.zeros(n, bool),
            np.zeros((n, 2)),
            pc,
            self.points_lidar,
            self.camera,
            np.asarray(T_cam_lidar)[:3, :3],
        )
        return self.rows(s, jacobian)

    def _nearest(
        self, uv: FloatArray, vi: NDArray[np.int64], ok: NDArray[np.bool_]
    ) -> NDArray[np.int64]:
        """For each outline sample ``ok``, the index of its observation's nearest projected
        point among ``vi``. One 2-D tree of every observation's projections, each observation's
        moved to its own cell of a grid far apart (``GROUP_SPACING_PX``), so that a sample's
        nearest point is its own observation's: one build and one query instead of one per
        observation (20% less time on 8 observations; a 3-D tree with the observation as the
        third axis is slower). Unbalanced, not compacted, 32 points a leaf: built in a third
        less time than balanced, queried as fast."""
        shift = self._group_shift(self.obs_index[vi])
        tree = cKDTree(
            np.clip(uv[vi], -CLIP_PX, CLIP_PX) + shift,
            leafsize=32,
            balanced_tree=False,
            compact_nodes=False,
        )
        _, nn = tree.query(self._outline_in_cells[ok])
        return vi[nn]

    @staticmethod
    def _group_shift(obs: NDArray[np.int64]) -> FloatArray:
        """Each observation's offset: cell (k mod 64, k div 64) of a grid GROUP_SPACING_PX apart."""
        return GROUP_SPACING_PX * np.stack([obs % 64, obs // 64], axis=1).astype(float)

    def rows(self, s: FieldSample, jacobian: bool) -> Rows:
        """Each outline sample paired with its observation's nearest projection (a KD-tree of
        each observation's projections)."""
        m, mo = self._outline, self._outline_obs
        if len(m) == 0:
            return Rows(np.zeros(0), np.zeros((0, 6)) if jacobian else None)
        vi = np.flatnonzero(s.valid)
        has = np.zeros(len(self.obs), bool)
        has[self.obs_index[vi]] = True
        ok = has[mo]  # outline samples whose observation has a projected point
        r = np.full((len(m), 2), INVALID_RESIDUAL)
        j = np.zeros(0, np.int64)
        if ok.any():
            memo = s.memo.get("coverage")
            if isinstance(memo, np.ndarray):
                j = memo
            else:
                j = s.memo["coverage"] = self._nearest(s.uv, vi, ok)
            r[ok] = (s.uv[j] - m[ok]) * self._w[ok, None]  # the projected point moves onto m
        r_flat = r.ravel()
        obs = np.repeat(mo, 2)
        if not jacobian:
            return Rows(r_flat, None, obs_index=obs)
        _, _, Ju = self.camera.project_with_jacobian(s.points_cam[j])
        pc, w = s.points_cam[j], self._w[ok, None]
        J = np.stack([chain_pose(pc, Ju[:, 0]) * w, chain_pose(pc, Ju[:, 1]) * w], 1)
        k = np.flatnonzero(ok)
        rows = np.stack([2 * k, 2 * k + 1], 1).ravel()
        return Rows(r_flat, J.reshape(-1, 6), 0, rows, obs)
