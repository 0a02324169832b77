"""The scene term: every scan's depth edges on the image edges that run along them.

Rows are the distance (pixels) from each projected depth-edge point to the nearest image edge of
its orientation (:mod:`icpnp.scene.image`), divided by ``sigma_px`` and passed through a Cauchy
loss of scale ``scale_px`` inside the term (the residual returned is sign * sqrt(2 rho), the
robustified residual of Triggs et al.), so that a depth edge with no image edge near it (glass,
a dark car on dark asphalt, a texture edge it happens to be near) barely counts whatever kernel
the solver applies on top. Edges along one outline are not independent measurements: each row
is weighed by ``weight`` (the caller's share of independent samples, spacing / correlation
length).

:class:`JointProblem` stacks these rows after an object problem's, for the solver and the
covariance, which see one problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.matching import FieldStack
from icpnp.residuals.base import Rows, chain_pose
from icpnp.residuals.problem import Linearization, Problem

if TYPE_CHECKING:
    from icpnp.scene.image import EdgeLines

FloatArray = NDArray[np.float64]

SCENE = 4
"""Term code of the scene rows (after :data:`~icpnp.residuals.base.MISS`)."""
NO_EDGE_PX = 64.0
"""The distance of a point with no image edge of its orientation near it (the tables' cap), and
of a point whose table was not made (a placeholder): no pull either way."""
PLACEHOLDER_SIZE = 2
"""Tables of this width or less are placeholders (an orientation the frame does not look up)."""
LINE_REACH_PX = 3.0
"""Points this close to an edge (table pixels) are measured to its line (see
:class:`SceneEdgeTerm`); farther ones to the nearest edge pixel."""


class SceneEdgeTerm:
    """Depth-edge points (lidar frame) looked up in their (frame, orientation) tables."""

    kind = SCENE

    def __init__(
        self,
        points_lidar: FloatArray,
        table: NDArray[np.int64],
        tables: FieldStack,
        camera: Camera,
        sigma_px: float | FloatArray,
        scale_px: float,
        weight: float | FloatArray,
        n_nuisance_columns: int,
        in_covariance: bool = True,
        frame_index: NDArray[np.int64] | None = None,
        table_scale: int = 1,
        lines: EdgeLines | None = None,
    ) -> None:
        self.points_lidar = np.asarray(points_lidar, float)
        self.table = np.asarray(table, np.int64)
        self.tables, self.camera = tables, camera
        n = len(self.points_lidar)
        self.sigma_px = np.broadcast_to(np.asarray(sigma_px, float), (n,)).copy()
        self.c = float(scale_px) / self.sigma_px
        self.sqrt_w = np.sqrt(np.broadcast_to(np.asarray(weight, float), (n,)))
        self.n_nuisance_columns = n_nuisance_columns
        self.in_covariance = in_covariance
        self.frame_index = frame_index
        self.table_scale = int(table_scale)
        """The tables are this many times smaller than the image (a coarse level)."""
        self.lines = lines
        """The tables' edge pixels: a point within :data:`LINE_REACH_PX` of an edge is measured
        to that edge's line (signed), not to the nearest edge pixel's centre."""

    def lookup(self, uv: FloatArray, table: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """Distance (image pixels) and its gradient at image pixels uv (N, 2). Near an edge
        (with ``lines``) the distance is signed: the side of the edge's line the point is on."""
        k = self.table_scale
        q = uv if k == 1 else (uv + 0.5) / k - 0.5
        d, g, _ = self.tables.lookup(q, table)
        if self.lines is not None and len(q):
            self._to_lines(q, table, d, g)
        if len(q):
            # a placeholder is no image: its "off the image" continuation would pull the point
            none = self.tables.width[table] <= PLACEHOLDER_SIZE
            if none.any():
                d[none], g[none] = NO_EDGE_PX, 0.0
        return (d, g) if k == 1 else (d * k, g)

    def _to_lines(
        self, q: FloatArray, table: NDArray[np.int64], d: FloatArray, g: FloatArray
    ) -> None:
        """Replace (in place) the distance and gradient of points near an edge by the signed
        distance to the nearest edge pixel's line and its normal."""
        lines = self.lines
        assert lines is not None
        near = np.flatnonzero(d <= LINE_REACH_PX)
        if not len(near):
            return
        t = table[near]
        w, h = self.tables.width[t], self.tables.height[t]
        u, v = q[near, 0], q[near, 1]
        inside = (u >= -0.5) & (v >= -0.5) & (u < w - 0.5) & (v < h - 0.5)
        iu = np.clip(np.rint(u).astype(np.int64), 0, w - 1)
        iv = np.clip(np.rint(v).astype(np.int64), 0, h - 1)
        j = lines.nearest[self.tables.offset[t] + iv * w + iu].astype(np.int64)
        ok = inside & (j >= 0)
        near, j = near[ok], j[ok] + lines.base[t[ok]]
        e = lines.points_uv[j].astype(float)
        n = lines.normals_uv[j].astype(float)
        dq = q[near] - e
        perp = dq[:, 0] * n[:, 0] + dq[:, 1] * n[:, 1]
        along = dq[:, 1] * n[:, 0] - dq[:, 0] * n[:, 1]
        on = np.abs(along) <= 1.0  # beyond the pixel's span: the end of an edge, a point
        d[near[on]] = perp[on]
        g[near[on]] = n[on]

    def distances(self, T_cam_lidar: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """(N,) distance of each projected point to its nearest image edge of its orientation,
        pixels (inf where it does not project), and whether it projects."""
        T = np.asarray(T_cam_lidar, float)
        uv, valid = self.camera.project(self.points_lidar @ T[:3, :3].T + T[:3, 3])
        d = np.full(len(uv), np.inf)
        if valid.any():
            dv, _ = self.lookup(uv[valid], self.table[valid])
            d[valid] = np.abs(dv)
        return d, valid

    def _robust(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """sign(x) sqrt(2 rho(x)) and its derivative, rho = c^2/2 log(1 + (x/c)^2) (c per
        row)."""
        c = self.c
        q = (x / c) ** 2
        rho2 = c * c * np.log1p(q)
        r = np.sign(x) * np.sqrt(rho2)
        psi = x / (1.0 + q)
        small = np.abs(x) < 1e-6
        dr = np.where(small, 1.0, psi / np.where(small, 1.0, np.abs(r)) * np.sign(x))
        return r, np.where(small, 1.0, np.abs(dr))

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Rows:
        T = np.asarray(T_cam_lidar, float)
        pc = self.points_lidar @ T[:3, :3].T + T[:3, 3]
        n = len(pc)
        if jacobian:
            uv, valid, Ju = self.camera.project_with_jacobian(pc)
        else:
            uv, valid = self.camera.project(pc)
        x = 10.0 * self.c  # a point that does not project: a far miss, no pull
        g = np.zeros((n, 2))
        if valid.any():
            d, gv = self.lookup(uv[valid], self.table[valid])
            x[valid] = d / self.sigma_px[valid]
            g[valid] = gv / self.sigma_px[valid, None]
        r, dr = self._robust(x)
        r = r * self.sqrt_w
        if not jacobian:
            return Rows(r, None, int((~valid).sum()))
        a = (g[:, 0:1] * Ju[:, 0] + g[:, 1:2] * Ju[:, 1]) * (dr * self.sqrt_w)[:, None]
        J = chain_pose(pc, a)
        J[~valid] = 0.0
        return Rows(r, J, int((~valid).sum()))

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        """No mask or range model error moves an image edge (the range bias moves a depth edge
        along its ray, which barely moves its projection): zero rows."""
        return np.zeros((len(self.points_lidar), self.n_nuisance_columns))


class JointProblem:
    """An object problem's rows, then scene rows: one problem for the solver and covariance."""

    def __init__(self, objects: Problem | None, scene: Sequence[SceneEdgeTerm]) -> None:
        """``objects`` None: the scene rows alone (a test of where the scene's own minimum
        lies)."""
        self.objects, self.scene = objects, list(scene)
        self.terms = [*(objects.terms if objects is not None else []), *self.scene]
        self._evaluations = 0

    @property
    def evaluations(self) -> int:
        return self.objects.evaluations if self.objects is not None else self._evaluations

    @property
    def n_points(self) -> int:
        own = self.objects.n_points if self.objects is not None else 0
        return own + sum(len(t.points_lidar) for t in self.scene)

    def _objects(self, T_cam_lidar: FloatArray, jacobian: bool) -> Linearization:
        if self.objects is not None:
            return self.objects.linearize(T_cam_lidar, jacobian)
        self._evaluations += 1
        z = np.zeros(0)

        def none() -> list[Rows]:
            return [Rows(z, np.zeros((0, 6)))]

        return Linearization(z, np.zeros(0, np.int8), np.zeros(0, bool), 0, none, [0])

    def linearize(self, T_cam_lidar: FloatArray, jacobian: bool = True) -> Linearization:
        lo = self._objects(T_cam_lidar, jacobian)
        rows = [t.linearize(T_cam_lidar, jacobian) for t in self.scene]
        r = np.concatenate([lo.r, *[x.r for x in rows]])
        kind = np.concatenate([lo.kind, *[np.full(len(x.r), SCENE, np.int8) for x in rows]])
        cov = np.concatenate(
            [
                lo.in_covariance,
                *[
                    np.full(len(x.r), t.in_covariance)
                    for t, x in zip(self.scene, rows, strict=True)
                ],
            ]
        ).astype(bool)
        obs = np.concatenate([lo.obs_index, *[np.full(len(x.r), -1, np.int64) for x in rows]])
        offsets = [0, *np.cumsum([len(lo.r), *[len(x.r) for x in rows]])[:-1].tolist()]

        def jac() -> list[Rows]:
            idx, Ja = lo.sparse_jacobian()
            return [Rows(lo.r, Ja, J_rows=idx), *rows]

        return Linearization(
            r,
            kind,
            cov,
            lo.n_invalid + sum(x.n_invalid for x in rows),
            jac if jacobian else None,
            offsets,
            obs,
        )

    def nuisances(self, T_cam_lidar: FloatArray) -> FloatArray:
        if self.objects is None:
            n = self.scene[0].n_nuisance_columns if self.scene else 0
            own = np.zeros((0, n))
        else:
            own = self.objects.nuisances(T_cam_lidar)
        extra = [t.nuisances(T_cam_lidar) for t in self.scene if t.in_covariance]
        if not extra:
            return own
        return np.concatenate([own, *extra])
