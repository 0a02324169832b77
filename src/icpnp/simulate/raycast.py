"""Analytic ray casting against simple primitives (the simulator's renderer).

Every primitive implements ``intersect(origins, dirs) -> (t, normals)`` for rays ``o + t d`` with
unit ``dirs``: ``t`` (N,) is the distance to the first hit in front of the origin (``inf`` where the
ray misses) and ``normals`` (N, 3) the outward unit surface normal there. Everything is in the
world frame, vectorised over rays, float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_EPS = 1e-9
T_MIN = 1e-6
"""Hits closer than this to the ray origin are ignored (self-intersection guard)."""


@dataclass(frozen=True)
class Plane:
    """Infinite plane ``normal . x = offset`` (normal normalised here), hit from the front only."""

    normal: tuple[float, float, float]
    offset: float

    def bounding_sphere(self) -> tuple[FloatArray, float]:
        return np.zeros(3), float("inf")

    def intersect(self, o: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = np.asarray(self.normal, dtype=float)
        n = n / np.linalg.norm(n)
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.offset - o @ n) / denom
        t = np.where((denom < -_EPS) & (t > T_MIN), t, np.inf)
        return t, np.broadcast_to(n, d.shape)


@dataclass(frozen=True)
class Box:
    """Oriented box: centre (3,), rotation R_world_box (3, 3), half extents (3,) in metres."""

    center: FloatArray
    R: FloatArray
    half: FloatArray

    def bounding_sphere(self) -> tuple[FloatArray, float]:
        return np.asarray(self.center, float), float(np.linalg.norm(self.half))

    def intersect(self, o: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
        R = np.asarray(self.R, float)
        ol = (o - self.center) @ R  # into the box frame
        dl = d @ R
        half = np.asarray(self.half, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(dl) < _EPS, _EPS, dl)
            t1 = (-half - ol) * inv
            t2 = (half - ol) * inv
        tmin = np.minimum(t1, t2)
        tmax = np.maximum(t1, t2)
        t_near = tmin.max(axis=1)
        t_far = tmax.min(axis=1)
        axis = tmin.argmax(axis=1)
        hit = (t_near <= t_far) & (t_near > T_MIN)
        t = np.where(hit, t_near, np.inf)
        nl = np.zeros_like(dl)
        idx = np.arange(len(dl))
        nl[idx, axis] = -np.sign(dl[idx, axis])
        return t, nl @ R.T


@dataclass(frozen=True)
class Cylinder:
    """Capped cylinder from ``base`` (3,) along unit ``axis`` (3,), ``length`` and ``radius`` m."""

    base: FloatArray
    axis: FloatArray
    length: float
    radius: float

    def bounding_sphere(self) -> tuple[FloatArray, float]:
        a = np.asarray(self.axis, float)
        c = np.asarray(self.base, float) + 0.5 * self.length * a
        return c, float(np.hypot(0.5 * self.length, self.radius))

    def intersect(self, o: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
        a = np.asarray(self.axis, float)
        a = a / np.linalg.norm(a)
        w = o - self.base
        wa, da = w @ a, d @ a
        wp = w - wa[:, None] * a
        dp = d - da[:, None] * a
        A = np.einsum("ij,ij->i", dp, dp)
        B = 2.0 * np.einsum("ij,ij->i", wp, dp)
        C = np.einsum("ij,ij->i", wp, wp) - self.radius**2
        disc = B * B - 4 * A * C
        ok = (disc >= 0) & (A > _EPS)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        A_safe = np.where(A > _EPS, A, 1.0)
        t_side = np.full(len(d), np.inf)
        for sign in (-1.0, 1.0):
            ts = (-B + sign * sq) / (2 * A_safe)
            h = wa + ts * da
            good = ok & (ts > T_MIN) & (h >= 0) & (h <= self.length) & (ts < t_side)
            t_side = np.where(good, ts, t_side)
        t_cap = np.full(len(d), np.inf)
        cap_top = np.zeros(len(d), bool)
        for h0, top in ((0.0, False), (self.length, True)):
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (h0 - wa) / np.where(np.abs(da) < _EPS, np.nan, da)
            pc = wp + tc[:, None] * dp
            inside = np.einsum("ij,ij->i", pc, pc) <= self.radius**2
            good = np.isfinite(tc) & (tc > T_MIN) & inside & (tc < t_cap)
            t_cap = np.where(good, tc, t_cap)
            cap_top = np.where(good, top, cap_top)
        t = np.minimum(t_side, t_cap)
        side = t_side <= t_cap
        p = wp + np.where(np.isfinite(t), t, 0.0)[:, None] * dp
        n_side = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), _EPS)
        n_cap = np.where(cap_top[:, None], a, -a)
        return t, np.where(side[:, None], n_side, n_cap)


@dataclass(frozen=True)
class Ellipsoid:
    """Oriented ellipsoid: centre (3,), rotation R_world_body (3, 3), semi-axes (3,) in metres."""

    center: FloatArray
    R: FloatArray
    radii: FloatArray

    def bounding_sphere(self) -> tuple[FloatArray, float]:
        return np.asarray(self.center, float), float(np.max(self.radii))

    def intersect(self, o: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
        R = np.asarray(self.R, float)
        radii = np.asarray(self.radii, float)
        ol = ((o - self.center) @ R) / radii
        dl = (d @ R) / radii
        A = np.einsum("ij,ij->i", dl, dl)
        B = 2.0 * np.einsum("ij,ij->i", ol, dl)
        C = np.einsum("ij,ij->i", ol, ol) - 1.0
        disc = B * B - 4 * A * C
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t0 = (-B - sq) / (2 * A)
        t1 = (-B + sq) / (2 * A)
        t = np.where(ok & (t0 > T_MIN), t0, np.where(ok & (t1 > T_MIN), t1, np.inf))
        pl = ol + np.where(np.isfinite(t), t, 0.0)[:, None] * dl
        nl = pl / radii
        n = nl @ R.T
        return t, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), _EPS)


Primitive = Plane | Box | Cylinder | Ellipsoid


class _RayBins:
    """Rays binned by direction (azimuth, elevation; :data:`BIN_DEG` square bins) so that the
    rays near a direction are found without testing all of them."""

    BIN_DEG = 1.0

    def __init__(self, dirs: FloatArray, rays: NDArray[np.int64]) -> None:
        self.rays = rays
        self.n_az = round(360.0 / self.BIN_DEG)
        self.n_el = round(180.0 / self.BIN_DEG)
        d = dirs[rays]
        az, el = self._angles(d)
        ids = self._bin(az, el)
        order = np.argsort(ids, kind="stable")
        self.sorted_rays = rays[order]
        self.starts = np.searchsorted(ids[order], np.arange(self.n_az * self.n_el + 1))

    def _angles(self, d: FloatArray) -> tuple[FloatArray, FloatArray]:
        az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
        el = np.degrees(np.arcsin(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1.0, 1.0)))
        return az, el

    def _bin(self, az: FloatArray, el: FloatArray) -> NDArray[np.int64]:
        ia = np.clip(((az + 180.0) / self.BIN_DEG).astype(np.int64), 0, self.n_az - 1)
        ie = np.clip(((el + 90.0) / self.BIN_DEG).astype(np.int64), 0, self.n_el - 1)
        return ie * self.n_az + ia

    def near(self, oc: FloatArray, r: float) -> NDArray[np.int64]:
        """Every ray within the cone from the origin around ``oc`` (the centre of a sphere of
        radius ``r``, relative to the origin) that can meet the sphere, and some more; all rays
        when the origin is near the sphere (the exact test also keeps some rays pointing away)."""
        dist = float(np.linalg.norm(oc))
        if dist <= r * np.sqrt(2.0) * 1.001 + 1e-9:
            return self.rays
        half = np.degrees(np.arcsin(r / dist)) + 2.0 * self.BIN_DEG  # margin: bin edges
        az_c, el_c = (float(v[0]) for v in self._angles(oc[None, :]))
        e0, e1 = el_c - half, el_c + half
        if e0 <= -90.0 or e1 >= 90.0:
            return self.rays
        ie0 = int((e0 + 90.0) / self.BIN_DEG)
        ie1 = min(int((e1 + 90.0) / self.BIN_DEG), self.n_el - 1)
        # the cone's azimuth half-width is largest at the elevation farthest from the equator
        widest = max(abs(e0), abs(e1))
        ratio = np.sin(np.radians(half)) / np.cos(np.radians(widest))
        if ratio >= 1.0:
            az_ranges = [(0, self.n_az - 1)]
        else:
            w = np.degrees(np.arcsin(ratio)) + self.BIN_DEG
            a0 = int(np.floor((az_c - w + 180.0) / self.BIN_DEG))
            a1 = int(np.floor((az_c + w + 180.0) / self.BIN_DEG))
            if a1 - a0 + 1 >= self.n_az:
                az_ranges = [(0, self.n_az - 1)]
            elif a0 < 0:
                az_ranges = [(0, a1), (a0 + self.n_az, self.n_az - 1)]
            elif a1 >= self.n_az:
                az_ranges = [(a0, self.n_az - 1), (0, a1 - self.n_az)]
            else:
                az_ranges = [(a0, a1)]
        row = [ie * self.n_az for ie in range(ie0, ie1 + 1)]
        parts = [
            self.sorted_rays[self.starts[b + lo] : self.starts[b + hi + 1]]
            for b in row
            for lo, hi in az_ranges
        ]
        return np.sort(np.concatenate(parts)) if parts else self.rays[:0]


@dataclass
class Hits:
    """First hits of rays: distance (N,), primitive index (N,; -1 = miss), normal (N, 3)."""

    t: FloatArray
    primitive: NDArray[np.int64]
    normal: FloatArray


@dataclass
class Scene:
    """A list of primitives, each tagged with an instance id and an albedo (0-1 grey level)."""

    primitives: list[Primitive] = field(default_factory=list)
    instance: list[int] = field(default_factory=list)
    albedo: list[float] = field(default_factory=list)

    def add(self, primitive: Primitive, instance: int, albedo: float = 0.5) -> None:
        self.primitives.append(primitive)
        self.instance.append(int(instance))
        self.albedo.append(float(albedo))

    def extend(self, other: Scene) -> None:
        self.primitives += other.primitives
        self.instance += other.instance
        self.albedo += other.albedo

    def cast(self, origin: FloatArray, dirs: FloatArray) -> Hits:
        """First hit of rays from one ``origin`` (3,) along unit ``dirs`` (N, 3).

        Each bounded primitive is tested only on the rays within its bounding sphere's cone:
        :class:`_RayBins` finds a superset of them by direction, and the exact sphere test then
        keeps the same rays as testing every ray would; rays that already hit a surface nearer
        than the sphere are skipped too (the hits are identical)."""
        n = len(dirs)
        best_t = np.full(n, np.inf)
        best_i = np.full(n, -1, dtype=np.int64)
        best_n = np.zeros((n, 3))
        finite = np.isfinite(dirs).all(axis=1)
        o = np.broadcast_to(np.asarray(origin, float), (n, 3))
        every = np.nonzero(finite)[0]
        bins = _RayBins(dirs, every)
        for k, prim in enumerate(self.primitives):
            c, r = prim.bounding_sphere()
            if np.isfinite(r):
                # cull rays that miss the bounding sphere (most rays miss most primitives)
                oc = c - origin
                near = bins.near(oc, r)
                tc = dirs[near] @ oc
                d2 = oc @ oc - tc * tc
                cand = near[(d2 <= r * r) & ((tc > -r) | (oc @ oc <= r * r))]
                # a ray that hit something nearer than the sphere cannot hit closer inside it
                cand = cand[best_t[cand] > np.sqrt(oc @ oc) - r]
            else:
                cand = every
            if len(cand) == 0:
                continue
            t, nrm = prim.intersect(o[cand], dirs[cand])
            closer = t < best_t[cand]
            idx = cand[closer]
            best_t[idx] = t[closer]
            best_i[idx] = k
            best_n[idx] = nrm[closer]
        return Hits(best_t, best_i, best_n)

    def instance_of(self, primitive_index: NDArray[np.int64]) -> NDArray[np.int64]:
        """Instance id per hit (-1 where the ray missed)."""
        lut = np.asarray([*self.instance, -1], dtype=np.int64)
        return lut[primitive_index]

    def albedo_of(self, primitive_index: NDArray[np.int64]) -> FloatArray:
        """Albedo per hit (0 where the ray missed)."""
        lut = np.asarray([*self.albedo, 0.0], dtype=float)
        return lut[primitive_index]
