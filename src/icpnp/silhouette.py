"""The object's silhouette as the lidar sees it: edge points on every scan line.

A spinning lidar samples the scene on a grid of beams (elevations) and columns (azimuths). Along a
scan line, the object's outline lies between the last beam that hit the object and the first one
that did not, so the unbiased estimate of where the outline crosses that scan line is the ray
half-way between them, at the edge point's range. Those virtual boundary points (left and right
ends of each ring; the top of each column, where the next beam up missed) must project onto the
mask outline: this is what removes the paper's depth drift (a filled mask alone lets the object
shrink into it for free).

The sampling error of an edge (where the outline falls inside the gap) is shared by edges that
sample the same outline with the same phase: the tops of all columns of one ring, or the left ends
of rings whose beams fire at the same azimuths. Each edge carries a ``group`` id so that the
objective can count such a group as one measurement, not many.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.rings import fit_lines, nearest_line, recover_scan_lines

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

LEFT, RIGHT, TOP, BOTTOM = 0, 1, 2, 3
RING_GAP_RAD = float(np.radians(0.08))
"""Elevation gap that separates two rings in :func:`cluster_rings`, the last resort for a cloud
whose scan lines :func:`icpnp.rings.recover_scan_lines` cannot find (it finds one "ring" per
0.08 degrees of any smooth surface, so only tiny or synthetic clouds should reach it)."""
SAME_PHASE_COLUMNS = 0.15
"""Beams whose firing azimuths agree within this fraction of a column share edge errors."""
DEFAULT_STEP_RAD = float(np.radians(0.2))


@dataclass(frozen=True)
class ScanGeometry:
    """How the lidar samples the scene.

    A beam (scan line) is a cone from its own origin, ``heights_m`` above the lidar origin:
    ``z = h + rho tan(e)`` (rho = horizontal range). Real multi-laser heads fire from offset
    origins (the HDL-64E's lasers ~0.15-0.25 m above the origin KITTI's points are given in),
    which the elevation seen from the lidar origin does not show.

    Attributes:
        elevations_rad: (B,) beam elevations, ascending, radians (seen from each beam's origin).
        azimuth_step_rad: angle between two columns, radians.
        phase_rad: (B,) each beam's firing azimuth modulo the step, radians (NaN when unknown).
        heights_m: (B,) each beam's origin height above the lidar origin, metres; None = 0.
        ring_ids: (B,) the ring field value of each beam, when the scan had a ring field (then
            :func:`object_beams` maps ring values exactly); None otherwise.
    """

    elevations_rad: FloatArray
    azimuth_step_rad: float
    phase_rad: FloatArray
    heights_m: FloatArray | None = None
    ring_ids: IntArray | None = None

    @property
    def heights(self) -> FloatArray:
        """(B,) beam origin heights, metres (zeros when not known)."""
        if self.heights_m is None:
            return np.zeros(len(self.elevations_rad))
        return self.heights_m

    @classmethod
    def from_cloud(cls, cloud: PointCloud) -> ScanGeometry:
        """Estimate from a whole scan: its ring field if present, else the scan lines recovered
        from the point order or the elevations (:func:`icpnp.rings.recover_scan_lines`), else
        (no line structure found) elevation clusters split at :data:`RING_GAP_RAD`."""
        p = cloud.points
        if len(p) < 10:
            return cls(np.zeros(0), DEFAULT_STEP_RAD, np.zeros(0))
        ring = cloud.field("ring")
        if ring is not None:
            return cls.from_labels(p, ring.astype(np.int64), keep_ids=True)
        lines = recover_scan_lines(p)
        if lines is None:
            el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
            return cls.from_labels(p, cluster_rings(el))
        return cls.from_labels(p, lines.ring)

    @classmethod
    def from_labels(
        cls, points: FloatArray, labels: IntArray, keep_ids: bool = False
    ) -> ScanGeometry:
        """The geometry of a scan whose points carry beam labels.

        Args:
            points: (N, 3) the whole scan, lidar frame, metres.
            labels: (N,) any integer beam label per point (ring ids need not be ordered by
                elevation); negative = unknown, ignored.
            keep_ids: store the label of each beam as :attr:`ring_ids`.
        """
        p = np.asarray(points, dtype=float)
        use = labels >= 0
        p, labels = p[use], labels[use]
        if len(p) < 3:
            return cls(np.zeros(0), DEFAULT_STEP_RAD, np.zeros(0))
        ids, dense = np.unique(labels, return_inverse=True)
        dense = dense.reshape(-1).astype(np.int64)
        n = len(ids)
        elev, height = fit_lines(p, dense, n)
        az = np.arctan2(p[:, 1], p[:, 0])
        step = _azimuth_step(az, dense, n)
        z = np.exp(2j * np.pi * az / step)
        counts = np.bincount(dense, minlength=n)
        zsum = np.bincount(dense, z.real, minlength=n) + 1j * np.bincount(
            dense, z.imag, minlength=n
        )
        zmean = zsum / np.maximum(counts, 1)
        phase = np.where(
            (counts >= 3) & (np.abs(zmean) >= 0.5),
            (np.angle(zmean) / (2 * np.pi)) % 1.0 * step,
            np.nan,
        )
        ok = np.isfinite(elev)
        srt = np.nonzero(ok)[0][np.argsort(elev[ok])]
        return cls(
            elev[srt],
            step,
            phase[srt],
            height[srt],
            ids[srt].astype(np.int64) if keep_ids else None,
        )


def _azimuth_step(az: FloatArray, beam: IntArray, n_beams: int) -> float:
    """Median azimuth difference between neighbouring points of one beam, radians."""
    order = np.argsort(beam + (az + np.pi) / (2 * np.pi + 1e-9))  # by beam, then azimuth
    same = beam[order][1:] == beam[order][:-1]
    d = np.diff(az[order])[same]
    d = d[d > 1e-7]
    return float(np.median(d)) if len(d) else DEFAULT_STEP_RAD


def cluster_rings(elevation_rad: FloatArray, gap_rad: float = RING_GAP_RAD) -> IntArray:
    """Ring label per point from elevations alone (split where sorted elevations jump by > gap).

    The last resort of :meth:`ScanGeometry.from_cloud`: on a real scan it splits one scan line
    into many wherever a surface spans elevations continuously; use
    :func:`icpnp.rings.recover_scan_lines`."""
    order = np.argsort(elevation_rad)
    jumps = np.diff(elevation_rad[order]) > gap_rad
    labels_sorted = np.concatenate([[0], np.cumsum(jumps)])
    labels = np.empty(len(order), dtype=np.int64)
    labels[order] = labels_sorted
    return labels


def azimuth_step(points: FloatArray, rings: IntArray) -> float:
    """Median azimuth difference between neighbouring points of the same ring, radians."""
    az = np.arctan2(points[:, 1], points[:, 0])
    diffs = []
    for r in np.unique(rings):
        a = np.sort(az[rings == r])
        if len(a) > 2:
            d = np.diff(a)
            diffs.append(d[d > 1e-7])
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    return float(np.median(d)) if len(d) else DEFAULT_STEP_RAD


def beam_phase(az: FloatArray, step: float) -> float:
    """Circular mean of azimuths modulo the column step, radians in [0, step); NaN if too few."""
    if len(az) < 3:
        return float("nan")
    z = np.exp(2j * np.pi * az / step).mean()
    if abs(z) < 0.5:  # azimuths do not sit on a regular grid
        return float("nan")
    return float((np.angle(z) / (2 * np.pi)) % 1.0 * step)


@dataclass
class Silhouette:
    """Virtual boundary points of one object observation (lidar frame).

    Attributes:
        points_lidar: (M, 3) half-way rays beyond the edge points, at the outline's range.
        miss_lidar: (M, 3) the first ray that missed the object, at the same range: it must
            project outside the mask (as the last hit must project inside).
        sigma_rad: (M,) one-sigma angular sampling error of each (gap / sqrt(12), uniform phase).
        kind: (M,) LEFT, RIGHT, TOP or BOTTOM.
        group: (M,) edges with the same id may share their sampling error (same phase).
        position: (M,) where the edge sits along its group: the beam index for left/right edges,
            the azimuth in columns for top/bottom edges (errors of neighbours correlate).
        anchor_lidar: (M, 3) the real edge point (last hit) each virtual point extends; the
            distance between their projections is half the gap in pixels.
    """

    points_lidar: FloatArray
    miss_lidar: FloatArray
    sigma_rad: FloatArray
    kind: NDArray[np.int8]
    group: IntArray
    position: FloatArray
    anchor_lidar: FloatArray

    def __len__(self) -> int:
        return len(self.points_lidar)


def _direction(az: FloatArray, el: FloatArray) -> FloatArray:
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def object_beams(
    points: FloatArray, ring_field: NDArray | None, geometry: ScanGeometry
) -> IntArray:
    """Beam index (into ``geometry.elevations_rad``) of every object point.

    With a ring field: exact when the geometry knows each beam's ring value (it came from a scan
    with that field), else each ring value goes to the beam its points fit best. Without one:
    the beam whose cone (elevation from its own origin height) passes closest to each point.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    table = geometry.elevations_rad
    if len(table) == 0:
        return cluster_rings(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    heights = geometry.heights
    if ring_field is None:
        return nearest_line(p, table, heights)
    ring = np.asarray(ring_field).astype(np.int64)
    out = np.empty(len(p), dtype=np.int64)
    known = np.zeros(len(p), dtype=bool)
    if geometry.ring_ids is not None:
        order = np.argsort(geometry.ring_ids)
        ids = geometry.ring_ids[order]
        pos = np.clip(np.searchsorted(ids, ring), 0, len(ids) - 1)
        known = ids[pos] == ring
        out[known] = order[pos[known]]
    # ring values the geometry does not know: each to the beam its points fit best
    for r in np.unique(ring[~known]):
        sel = (ring == r) & ~known
        votes = np.bincount(nearest_line(p[sel], table, heights), minlength=len(table))
        out[sel] = int(np.argmax(votes))
    return out


def _phase_groups(beams: IntArray, geometry: ScanGeometry) -> dict[int, int]:
    """Beams -> group id: beams that fire at (nearly) the same azimuth phase share a group.

    Phases are binned by :data:`SAME_PHASE_COLUMNS` of a column; beams of unknown phase all share
    group 0 (conservatively: as if they fired together).
    """
    step = geometry.azimuth_step_rad
    ph = geometry.phase_rad
    out: dict[int, int] = {}
    n_bins = max(round(1.0 / SAME_PHASE_COLUMNS), 1)
    for b in beams:
        b = int(b)
        if b < len(ph) and np.isfinite(ph[b]):
            out[b] = 1 + int(np.floor((ph[b] / step) % 1.0 * n_bins)) % n_bins
        else:
            out[b] = 0
    return out


def extract_silhouette(
    points_lidar: FloatArray,
    beam: IntArray,
    geometry: ScanGeometry,
    bottom_edges: bool = False,
) -> Silhouette:
    """Left/right ends of every ring and top (optionally bottom) ends of every column.

    Args:
        points_lidar: (N, 3) the object's points, lidar frame.
        beam: (N,) beam index of each point into ``geometry.elevations_rad`` (see
            :func:`object_beams`).
        geometry: the lidar's sampling.
        bottom_edges: also use the lowest hit of each column (off by default: where the object
            stands on the ground, ground removal cuts its bottom and the edge would be biased).
    """
    p = np.asarray(points_lidar, dtype=float)
    rng = np.linalg.norm(p, axis=1)
    az = np.arctan2(p[:, 1], p[:, 0])
    ref = np.arctan2(np.sin(az).mean(), np.cos(az).mean())
    az = ref + np.angle(np.exp(1j * (az - ref)))  # unwrapped around the object's bearing
    el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    dphi = geometry.azimuth_step_rad
    beams = np.unique(beam)
    phase_group = _phase_groups(beams, geometry)
    # one edge: (point, kind, azimuth and elevation steps to the first miss, sampling sigma, group)
    edges: list[tuple[int, int, float, float, float, int]] = []
    for b in beams:
        idx = np.nonzero(beam == b)[0]
        for kind, sign in ((LEFT, 1.0), (RIGHT, -1.0)):
            j = int(idx[np.argmax(sign * az[idx])])
            group = 1000 * kind + phase_group[int(b)]
            edges.append((j, kind, sign * dphi, 0.0, dphi / np.sqrt(12.0), group))
    table = geometry.elevations_rad
    if len(table) >= 2:
        by_beam = {int(b): np.sort(az[beam == b]) for b in beams}
        for kind, step in [(TOP, 1)] + ([(BOTTOM, -1)] if bottom_edges else []):
            beyond = _beyond(by_beam, step)
            for b in by_beam:
                nb = b + step
                if nb < 0 or nb >= len(table):
                    continue  # the object reaches the edge of the lidar's field of view
                idx = np.nonzero(beam == b)[0]
                # the end of its column: no point of the object in ANY beam beyond (a return
                # missing inside the object, on glass or black paint, is not its outline)
                free = _no_neighbour(az[idx], beyond.get(b), dphi)
                gap = float(table[nb] - table[b])
                edges += [
                    (int(j), kind, 0.0, gap, abs(gap) / np.sqrt(12.0), 1000 * kind + b)
                    for j in idx[free]
                ]
    if not edges:
        z3 = np.zeros((0, 3))
        z = np.zeros(0)
        return Silhouette(z3, z3, z, np.zeros(0, np.int8), np.zeros(0, np.int64), z, z3)
    cols = [np.asarray(v) for v in zip(*edges, strict=True)]
    pt, kinds = cols[0].astype(np.int64), cols[1].astype(np.int8)
    daz, del_, sigma = cols[2], cols[3], cols[4].astype(float)
    groups: IntArray = cols[5].astype(np.int64)
    r_edge = _outline_range(p, rng, az, el, pt, kinds, del_, dphi)
    mid = _direction(az[pt] + daz / 2, el[pt] + del_ / 2) * r_edge[:, None]
    miss = _direction(az[pt] + daz, el[pt] + del_) * r_edge[:, None]
    position = np.where(kinds <= RIGHT, beam[pt], az[pt] / dphi).astype(float)
    return Silhouette(mid, miss, sigma, kinds, groups, position, p[pt])


def _outline_range(
    p: FloatArray,
    rng: FloatArray,
    az: FloatArray,
    el: FloatArray,
    j: IntArray,
    kind: NDArray,
    del_: FloatArray,
    dphi: float,
) -> FloatArray:
    """Range at which each edge's outline lies along its half-way ray.

    Usually the last hit's range. Exception: looking down on an object, its top outline is the far
    edge of its top surface, beyond the last hit (seen from a camera offset from the lidar, the
    difference would bias the edge by a pixel or two). The half-way ray reaches the height of the
    object's top (the highest point nearby) at that edge's range.
    """
    r_edge = rng[j].copy()
    el_mid = el[j] + del_ / 2
    for k in np.nonzero((kind == TOP) & (el_mid < 0.0))[0]:
        near = np.abs(az - az[j[k]]) <= 3.0 * dphi
        z_top = float(p[near, 2].max())
        if z_top < 0:
            # no farther than the farthest point seen nearby (small parts: a mast, a head)
            r_max = float(rng[near].max()) + 0.05
            r_edge[k] = float(np.clip(z_top / np.sin(el_mid[k]), rng[j[k]], max(r_max, rng[j[k]])))
    return r_edge


def _beyond(by_beam: dict[int, FloatArray], step: int) -> dict[int, FloatArray]:
    """For each beam, the sorted azimuths of the object's points in all beams beyond it (above
    for step +1, below for -1)."""
    out: dict[int, FloatArray] = {}
    acc = np.zeros(0)
    for b in sorted(by_beam, reverse=step > 0):
        out[b] = acc
        acc = np.sort(np.concatenate([acc, by_beam[b]]))
    return out


def _no_neighbour(
    az: FloatArray, next_beam_az: FloatArray | None, dphi: float
) -> NDArray[np.bool_]:
    """True where no point of the next beam lies within one column of the azimuth.

    Beams fire at staggered azimuths, so columns are not aligned across beams: a point of the next
    beam up to one column away still counts as "the object continues".
    """
    if next_beam_az is None or len(next_beam_az) == 0:
        return np.ones(len(az), dtype=bool)
    pos = np.clip(np.searchsorted(next_beam_az, az), 0, len(next_beam_az) - 1)
    near = np.abs(next_beam_az[pos] - az)
    prev = np.clip(pos - 1, 0, len(next_beam_az) - 1)
    near = np.minimum(near, np.abs(next_beam_az[prev] - az))
    return near > dphi
