"""Image edges as oriented distance tables, for the scene stage's look-ups.

An image's edges (Canny on the grey image blurred by the stage's scale) are split by orientation
into :data:`N_ORIENTATIONS` bins. Table k holds, for every pixel, the distance to the nearest edge
whose normal lies within one bin of bin k, so that a lidar depth edge is pulled only by image
edges that run along it: a lane marking or a hedge's leaves across the depth edge do not count.
Tables are packed in a :class:`~icpnp.matching.FieldStack` (bilinear look-up with its gradient,
continued off the image), one per (frame, orientation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.matching import FieldStack

FloatArray = NDArray[np.float64]

N_ORIENTATIONS = 6
"""Orientation bins of the edge normal over 180 degrees (30 degrees each; a table takes its own
bin and both neighbours: +-45 degrees)."""
MAX_DISTANCE_PX = 64.0
"""Distances are capped here (a point that far from every edge has no useful pull)."""


def orientation_bin(normal_uv: FloatArray) -> NDArray[np.int64]:
    """Bin (N,) of unit normals (N, 2), modulo 180 degrees."""
    th = np.mod(np.arctan2(normal_uv[:, 1], normal_uv[:, 0]), np.pi)
    return np.asarray(np.floor(th / (np.pi / N_ORIENTATIONS) + 0.5), np.int64) % N_ORIENTATIONS


def grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The image in grey (BGR, BGRA or already grey)."""
    out: NDArray[np.uint8]
    if image.ndim == 2:
        out = image
    elif image.shape[2] == 4:
        out = np.asarray(cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY), np.uint8)
    elif image.shape[2] == 1:
        out = image[:, :, 0]
    else:
        out = np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    return out


@dataclass(frozen=True)
class ImageEdges:
    """One image's edges at one scale: the edge map and each edge pixel's orientation bin."""

    edges: NDArray[np.bool_]
    bins: NDArray[np.int8]
    """(H, W) orientation bin of each edge pixel (-1 elsewhere)."""
    scale: int = 1
    """The maps are this many times smaller than the image (pixel (u, v) of the image is
    ((u + 0.5) / scale - 0.5, ...) of the maps); distances in them are in their own pixels."""
    points_uv: NDArray[np.float32] | None = None
    """(M, 2) each edge pixel's sub-pixel place on its edge (raster order of ``edges``): the
    peak of the gradient magnitude across the edge, map pixels."""
    normals_uv: NDArray[np.float32] | None = None
    """(M, 2) each edge pixel's unit normal (the gradient's direction)."""

    @property
    def density(self) -> float:
        """Share of the pixels that are edges."""
        return float(self.edges.mean())

    def tables(self, bins: set[int] | None = None) -> list[NDArray[np.float32]]:
        """One distance table per orientation bin (see the module docstring); with ``bins``,
        only those (the others: a 2 x 2 table at :data:`MAX_DISTANCE_PX`)."""
        return [t for t, _ in self.tables_with_nearest(bins, nearest=False)]

    def tables_with_nearest(
        self, bins: set[int] | None = None, nearest: bool = True
    ) -> list[tuple[NDArray[np.float32], NDArray[np.int32] | None]]:
        """:meth:`tables`, each with (``nearest``) the index (into ``points_uv``) of the edge
        pixel nearest to every pixel (-1 where none is: an unused or empty table)."""
        out: list[tuple[NDArray[np.float32], NDArray[np.int32] | None]] = []
        rank = np.cumsum(self.edges.ravel(), dtype=np.int64) - 1 if nearest else None
        for k in range(N_ORIENTATIONS):
            if bins is not None and k not in bins:
                none: NDArray[np.int32] | None = np.full((2, 2), -1, np.int32) if nearest else None
                out.append((np.full((2, 2), MAX_DISTANCE_PX, np.float32), none))
                continue
            near = (k - 1) % N_ORIENTATIONS, k, (k + 1) % N_ORIENTATIONS
            on = np.isin(self.bins, near)
            if not on.any():
                none = (
                    np.full(self.edges.shape, -1, dtype=np.int32).reshape(self.edges.shape)
                    if nearest
                    else None
                )
                out.append((np.full(self.edges.shape, MAX_DISTANCE_PX, np.float32), none))
                continue
            off = (~on).astype(np.uint8)
            if rank is None:
                d = cv2.distanceTransform(off, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                out.append((np.minimum(d, MAX_DISTANCE_PX).astype(np.float32), None))
                continue
            d, lab = cv2.distanceTransformWithLabels(
                off, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL
            )
            # labels number the zero (edge) pixels from 1 in raster order
            pixel = np.flatnonzero(on.ravel())
            idx = rank[pixel][np.maximum(lab.ravel() - 1, 0)].astype(np.int32)
            out.append((np.minimum(d, MAX_DISTANCE_PX).astype(np.float32), idx.reshape(on.shape)))
        return out


def pyramid_scale(blur_px: float) -> int:
    """How much smaller a level's maps can be than the image: as long as the blur stays at least
    one map pixel (2 px at half size, 4 px at a quarter, 8 px at an eighth), it loses nothing
    the level can use."""
    k = 1
    while 2 * k <= blur_px and k < 8:
        k *= 2
    return k


def image_edges(
    image: NDArray[np.uint8],
    blur_px: float,
    high_quantile: float = 0.9,
    valid: NDArray[np.bool_] | None = None,
    scale: int = 1,
) -> ImageEdges:
    """Canny edges of the grey image blurred by ``blur_px`` (Gaussian sigma, image pixels),
    thresholds from the gradient magnitude's quantiles (``high_quantile``, and 40% of it for the
    low one), so that dark and bright images get alike many edges. ``valid`` (H, W): pixels
    that may hold an edge (a fisheye's image circle). ``scale``: find them in the image shrunk
    this many times (:func:`pyramid_scale`)."""
    g8 = grey(image)
    if scale > 1:
        h, w = g8.shape
        size = (max(w // scale, 2), max(h // scale, 2))
        g8 = np.asarray(cv2.resize(g8, size, interpolation=cv2.INTER_AREA), np.uint8)
        if valid is not None:
            valid = cv2.resize(valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    blur = blur_px / scale
    if blur > 0.3:
        g8 = np.asarray(cv2.GaussianBlur(g8, (0, 0), blur), np.uint8)
    g = g8.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    sample = mag.ravel()[:: max(mag.size // 40000, 1)]  # a quantile of 40k pixels is enough
    hi = max(float(np.quantile(sample, high_quantile)) if sample.size else 0.0, 4.0)
    edges = cv2.Canny(g8, 0.4 * hi, hi, L2gradient=True).astype(bool)
    if valid is not None:
        edges &= cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    th = np.mod(np.arctan2(gy, gx), np.pi)
    bins = np.full(edges.shape, -1, np.int8)
    b = np.floor(th[edges] / (np.pi / N_ORIENTATIONS) + 0.5).astype(np.int64) % N_ORIENTATIONS
    bins[edges] = b.astype(np.int8)
    points, normals = _subpixel(edges, gx, gy, mag)
    return ImageEdges(edges, bins, scale, points, normals)


def _subpixel(
    edges: NDArray[np.bool_], gx: NDArray[Any], gy: NDArray[Any], mag: NDArray[Any]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Each edge pixel's place on its edge: the vertex of the parabola through the gradient
    magnitude one pixel either side along the gradient (within half a pixel). A sharp step
    between two pixels has equal magnitudes on both and Canny keeps the first: half a pixel
    off, always the same way, without this."""
    v, u = np.nonzero(edges)
    g = np.stack([gx[v, u], gy[v, u]], axis=1).astype(np.float64)
    n = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    m = mag.astype(np.float32)

    h, w = m.shape

    def at(p: FloatArray) -> FloatArray:  # bilinear, clamped to the image
        x = np.clip(p[:, 0], 0.0, w - 1.0)
        y = np.clip(p[:, 1], 0.0, h - 1.0)
        x0 = np.minimum(x.astype(np.int64), max(w - 2, 0))
        y0 = np.minimum(y.astype(np.int64), max(h - 2, 0))
        a, b = x - x0, y - y0
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
        top = m[y0, x0] * (1 - a) + m[y0, x1] * a
        bottom = m[y1, x0] * (1 - a) + m[y1, x1] * a
        return np.asarray(top * (1 - b) + bottom * b, np.float64)

    p0 = np.stack([u, v], axis=1).astype(np.float64)
    if not len(p0):
        z = np.zeros((0, 2), np.float32)
        return z, z.copy()
    m0 = m[v, u].astype(np.float64)
    lo, hi = at(p0 - n), at(p0 + n)
    den = lo - 2.0 * m0 + hi
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den < -1e-9, 0.5 * (lo - hi) / den, 0.0)
    s = np.clip(np.nan_to_num(s), -0.5, 0.5)
    return (p0 + s[:, None] * n).astype(np.float32), n.astype(np.float32)


@dataclass(frozen=True)
class EdgeLines:
    """The edge pixels behind a :class:`~icpnp.matching.FieldStack` of orientation tables:
    per table pixel, the nearest edge pixel (``nearest``, laid out as the stack's tables;
    an index into ``points_uv`` / ``normals_uv``, -1: none), so that a point near an edge is
    measured to the edge's line through that pixel's sub-pixel place (not to the pixel's
    centre, up to half a pixel off)."""

    nearest: NDArray[np.int32]
    points_uv: NDArray[np.float32]
    normals_uv: NDArray[np.float32]


def stack_lines(
    per_frame: list[ImageEdges], bins: list[set[int]] | None = None
) -> tuple[FieldStack, EdgeLines]:
    """:func:`stack_tables` with the tables' :class:`EdgeLines`."""
    tables, nearest, points, normals = [], [], [], []
    base = 0
    for k, e in enumerate(per_frame):
        assert e.points_uv is not None and e.normals_uv is not None
        for t, near in e.tables_with_nearest(bins[k] if bins is not None else None):
            tables.append(t)
            assert near is not None
            nearest.append(np.where(near >= 0, near + base, -1).astype(np.int32).ravel())
        points.append(e.points_uv)
        normals.append(e.normals_uv)
        base += len(e.points_uv)
    stack = _stack(tables)
    z = np.zeros((0, 2), np.float32)
    lines = EdgeLines(
        np.concatenate(nearest) if nearest else np.zeros(0, np.int32),
        np.concatenate(points) if points else z,
        np.concatenate(normals) if normals else z.copy(),
    )
    return stack, lines


def stack_tables(per_frame: list[ImageEdges], bins: list[set[int]] | None = None) -> FieldStack:
    """The orientation tables of every frame, packed: table ``N_ORIENTATIONS * frame + bin``
    (with ``bins``, per frame only the bins it looks up)."""
    return _stack(
        [
            t
            for k, e in enumerate(per_frame)
            for t in e.tables(bins[k] if bins is not None else None)
        ]
    )


def _stack(tables: list[NDArray[np.float32]]) -> FieldStack:
    if not tables:
        z = np.zeros(0, np.int64)
        return FieldStack(
            np.zeros(0, np.float32), np.zeros(0, bool), z, z, z, np.zeros((0, 4), bool)
        )
    h = np.array([t.shape[0] for t in tables], np.int64)
    w = np.array([t.shape[1] for t in tables], np.int64)
    offset = np.r_[0, np.cumsum(h * w)[:-1]].astype(np.int64)
    sdf = np.concatenate([t.ravel() for t in tables])
    return FieldStack(sdf, np.zeros(len(sdf), bool), offset, w, h, np.zeros((len(tables), 4), bool))
