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
from icpnp.residuals.scene import NO_EDGE_PX, PLACEHOLDER_SIZE

FloatArray = NDArray[np.float64]

N_ORIENTATIONS = 6
"""Orientation bins of the edge normal over 180 degrees (30 degrees each; a table takes its own
bin and both neighbours: +-45 degrees)."""
MAX_DISTANCE_PX = NO_EDGE_PX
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
        self,
        bins: set[int] | None = None,
        nearest: bool = True,
        out: list[tuple[NDArray[np.float32], NDArray[np.int32]]] | None = None,
    ) -> list[tuple[NDArray[np.float32], NDArray[np.int32] | None]]:
        """:meth:`tables`, each with (``nearest``) the index (into ``points_uv``) of the edge
        pixel nearest to every pixel (-1 where none is: an unused or empty table). ``out``: per
        bin, the arrays to write them into (shaped as :func:`table_shapes` says), e.g. views of
        one stack's flat arrays, so that nothing is copied after."""
        tables: list[tuple[NDArray[np.float32], NDArray[np.int32] | None]] = []
        flat = np.flatnonzero(self.edges.ravel())  # raster order, as points_uv
        edge_bins = self.bins.ravel()[flat].astype(np.int64)
        for k, shape in enumerate(table_shapes(self.edges.shape, bins)):
            if out is not None:
                d, idx = out[k]
                if d.shape != shape or idx.shape != shape:
                    raise ValueError(f"table {k}: shape {d.shape}, not {shape}")
                idx_out: NDArray[np.int32] | None = idx
            else:
                d = np.empty(shape, np.float32)
                idx_out = np.empty(shape, np.int32) if nearest else None
            tables.append((d, idx_out))
            near = np.zeros(N_ORIENTATIONS, bool)
            near[[(k - 1) % N_ORIENTATIONS, k, (k + 1) % N_ORIENTATIONS]] = True
            sel = np.flatnonzero(near[edge_bins]) if shape == self.edges.shape else flat[:0]
            if not len(sel):  # unused (a 2 x 2 placeholder) or no edge of these orientations
                d.fill(MAX_DISTANCE_PX)
                if idx_out is not None:
                    idx_out.fill(-1)
                continue
            off = np.ones(self.edges.shape, np.uint8)
            off.ravel()[flat[sel]] = 0
            if idx_out is None:
                cv2.distanceTransform(off, cv2.DIST_L2, cv2.DIST_MASK_PRECISE, dst=d)
            else:
                _, lab = cv2.distanceTransformWithLabels(
                    off, cv2.DIST_L2, cv2.DIST_MASK_5, dst=d, labelType=cv2.DIST_LABEL_PIXEL
                )
                # labels number the zero (edge) pixels from 1 in raster order
                labels = np.asarray(lab, np.int64 if lab.dtype != np.int32 else np.int32)
                labels -= 1
                np.take(sel.astype(np.int32), labels, out=idx_out, mode="clip")
            np.minimum(d, MAX_DISTANCE_PX, out=d)
        return tables


def table_shapes(map_shape: tuple[int, ...], bins: set[int] | None) -> list[tuple[int, int]]:
    """Per orientation bin, the shape of its table for an edge map of ``map_shape``: the map's
    for the bins in ``bins`` (all when None), 2 x 2 for the others (never looked up)."""
    h, w = int(map_shape[0]), int(map_shape[1])
    none = (PLACEHOLDER_SIZE, PLACEHOLDER_SIZE)
    return [(h, w) if bins is None or k in bins else none for k in range(N_ORIENTATIONS)]


def map_shape(image_shape: tuple[int, ...], scale: int) -> tuple[int, int]:
    """The edge maps' shape of an image of ``image_shape`` at pyramid ``scale`` (see
    :func:`image_edges`)."""
    h, w = int(image_shape[0]), int(image_shape[1])
    return (h, w) if scale <= 1 else (max(h // scale, 2), max(w // scale, 2))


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
    tables: set[int] | None = None,
) -> ImageEdges:
    """Canny edges of the grey image blurred by ``blur_px`` (Gaussian sigma, image pixels),
    thresholds from the gradient magnitude's quantiles (``high_quantile``, and 40% of it for the
    low one), so that dark and bright images get alike many edges. ``valid`` (H, W): pixels
    that may hold an edge (a fisheye's image circle). ``scale``: find them in the image shrunk
    this many times (:func:`pyramid_scale`). ``tables``: the orientation tables that will be
    made of them (None: all); the edges none of them holds keep their pixel's place (they are
    never measured to)."""
    g8 = grey(image)
    if scale > 1:
        # whole blocks of scale x scale pixels only (the last rows and columns that do not fill
        # one are left off the map), so that map pixel i is image pixels [scale i, scale i + 1)
        h, w = map_shape(g8.shape, scale)
        g8 = _block_mean(g8, h, w, scale)
        if valid is not None:
            valid = _block_mean(valid.astype(np.uint8) * 255, h, w, scale) == 255
    blur = blur_px / scale
    if blur > 0.3:
        g8 = np.asarray(cv2.GaussianBlur(g8, (0, 0), blur), np.uint8)
    g = g8.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)
    sample = mag.ravel()[:: max(mag.size // 40000, 1)]  # a quantile of 40k pixels is enough
    hi = max(_quantile(sample, high_quantile), 4.0)
    edges = cv2.Canny(g8, 0.4 * hi, hi, L2gradient=True).astype(bool)
    if valid is not None:
        edges &= cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    v, u = np.nonzero(edges)
    ex, ey = gx[v, u].astype(np.float64), gy[v, u].astype(np.float64)
    th = np.mod(np.arctan2(ey, ex), np.pi)
    bins = np.full(edges.shape, -1, np.int8)
    b = np.floor(th / (np.pi / N_ORIENTATIONS) + 0.5).astype(np.int64) % N_ORIENTATIONS
    bins[v, u] = b.astype(np.int8)
    if tables is None:
        points, normals = _subpixel(v, u, ex, ey, mag)
    else:  # only the edges some table holds are ever measured to
        window = np.zeros(N_ORIENTATIONS, bool)
        for k in tables:
            window[[(k - 1) % N_ORIENTATIONS, k, (k + 1) % N_ORIENTATIONS]] = True
        held = np.flatnonzero(window[b])
        points = np.stack([u, v], axis=1).astype(np.float32)
        normals = np.zeros((len(u), 2), np.float32)
        points[held], normals[held] = _subpixel(v[held], u[held], ex[held], ey[held], mag)
    return ImageEdges(edges, bins, scale, points, normals)


def _quantile(sample: NDArray[Any], q: float) -> float:
    """The ``q`` quantile of ``sample`` (the lower of the two values around it; 0 when
    empty): a partition, not a sort."""
    if not sample.size:
        return 0.0
    k = min(int(q * (sample.size - 1)), sample.size - 1)
    return float(np.partition(sample, k)[k])


def _block_mean(image: NDArray[np.uint8], h: int, w: int, k: int) -> NDArray[np.uint8]:
    """(h, w) means of the k x k blocks of ``image`` (padded by its edge when it is smaller than
    h k x w k)."""
    need_h, need_w = h * k, w * k
    if image.shape[0] < need_h or image.shape[1] < need_w:
        image = np.pad(
            image,
            ((0, max(need_h - image.shape[0], 0)), (0, max(need_w - image.shape[1], 0))),
            mode="edge",
        )
    crop = np.ascontiguousarray(image[:need_h, :need_w])
    return np.asarray(cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA), np.uint8)


def _subpixel(
    v: NDArray[np.int64], u: NDArray[np.int64], gx: FloatArray, gy: FloatArray, mag: NDArray[Any]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Each edge pixel's (rows v, columns u, gradient gx, gy there) place on its edge: the
    vertex of the parabola through the gradient magnitude ``mag`` one pixel either side along
    the gradient (within half a pixel). A sharp step between two pixels has equal magnitudes
    on both and Canny keeps the first: half a pixel off, always the same way, without this."""
    g = np.stack([gx, gy], axis=1)
    n = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    m = mag.astype(np.float32, copy=False)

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
    per table pixel, the nearest edge pixel (``nearest``, laid out as the stack's tables; an
    index into its frame's edge pixels, -1: none; ``base`` per table: where that frame's edge
    pixels start in ``points_uv`` / ``normals_uv``), so that a point near an edge is measured to
    the edge's line through that pixel's sub-pixel place (not to the pixel's centre, up to half
    a pixel off)."""

    nearest: NDArray[np.int32]
    points_uv: NDArray[np.float32]
    normals_uv: NDArray[np.float32]
    base: NDArray[np.int64]


@dataclass(frozen=True)
class FrameTables:
    """One image's edges at one level, its tables written into a :class:`TableStack`."""

    edges: ImageEdges
    frame: int


class TableStack:
    """The orientation tables of every frame at one level, allocated at once (table
    ``N_ORIENTATIONS * frame + bin``), so that each frame's tables are written in place by
    :func:`frame_tables` (from any thread: frames write disjoint parts) and nothing is copied
    to pack them."""

    def __init__(self, shapes: list[tuple[int, int]], bins: list[set[int] | None]) -> None:
        """``shapes``: each frame's edge-map shape (:func:`map_shape`); ``bins``: the bins
        each looks up (None: all)."""
        sizes = [s for shape, b in zip(shapes, bins, strict=True) for s in table_shapes(shape, b)]
        h = np.array([s[0] for s in sizes], np.int64)
        w = np.array([s[1] for s in sizes], np.int64)
        self.offset = np.r_[0, np.cumsum(h * w)[:-1]].astype(np.int64)
        self.height, self.width = h, w
        total = int((h * w).sum())
        self.sdf = np.empty(total, np.float32)
        self.nearest = np.empty(total, np.int32)
        self.bins = bins

    def views(self, frame: int) -> list[tuple[NDArray[np.float32], NDArray[np.int32]]]:
        """The frame's tables (distance, nearest edge pixel) as (H, W) views."""
        out = []
        for k in range(N_ORIENTATIONS * frame, N_ORIENTATIONS * (frame + 1)):
            a, n = int(self.offset[k]), int(self.height[k] * self.width[k])
            shape = (int(self.height[k]), int(self.width[k]))
            out.append((self.sdf[a : a + n].reshape(shape), self.nearest[a : a + n].reshape(shape)))
        return out

    def finish(self, frames: list[FrameTables]) -> tuple[FieldStack, EdgeLines]:
        """The stack and its :class:`EdgeLines` once every frame's tables are written."""
        frames = sorted(frames, key=lambda f: f.frame)
        if [f.frame for f in frames] != list(range(len(self.bins))):
            raise ValueError("TableStack.finish needs every frame's tables")
        counts = [len(f.edges.points_uv) if f.edges.points_uv is not None else 0 for f in frames]
        start = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
        z = np.zeros((0, 2), np.float32)
        pts = [f.edges.points_uv for f in frames if f.edges.points_uv is not None]
        nrm = [f.edges.normals_uv for f in frames if f.edges.normals_uv is not None]
        lines = EdgeLines(
            self.nearest,
            np.concatenate(pts) if pts else z,
            np.concatenate(nrm) if nrm else z.copy(),
            np.repeat(start, N_ORIENTATIONS),
        )
        n = len(self.offset)
        stack = FieldStack(
            self.sdf,
            np.zeros(len(self.sdf), bool),
            self.offset,
            self.width,
            self.height,
            np.zeros((n, 4), bool),
        )
        return stack, lines


def frame_tables(
    image: NDArray[np.uint8],
    blur_px: float,
    stack: TableStack,
    frame: int,
    valid: NDArray[np.bool_] | None = None,
    scale: int = 1,
) -> FrameTables:
    """:func:`image_edges` and its tables with their nearest edge pixels, written into
    ``stack``'s part of ``frame``: one frame's work at one level, independent of every other
    frame's (the scene stage runs them side by side)."""
    e = image_edges(image, blur_px, valid=valid, scale=scale, tables=stack.bins[frame])
    e.tables_with_nearest(stack.bins[frame], out=stack.views(frame))
    return FrameTables(e, frame)


def stack_frames(
    per_frame: list[ImageEdges], bins: list[set[int]] | None = None
) -> tuple[FieldStack, EdgeLines]:
    """Every frame's tables packed (table ``N_ORIENTATIONS * frame + bin``) with their
    :class:`EdgeLines` (``bins``: per frame, the bins it looks up)."""
    b: list[set[int] | None] = list(bins) if bins is not None else [None] * len(per_frame)
    stack = TableStack([e.edges.shape for e in per_frame], b)
    done = []
    for i, e in enumerate(per_frame):
        e.tables_with_nearest(b[i], out=stack.views(i))
        done.append(FrameTables(e, i))
    return stack.finish(done)


def stack_lines(
    per_frame: list[ImageEdges], bins: list[set[int]] | None = None
) -> tuple[FieldStack, EdgeLines]:
    """:func:`stack_tables` with the tables' :class:`EdgeLines`."""
    return stack_frames(per_frame, bins)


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
