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

    @property
    def density(self) -> float:
        """Share of the pixels that are edges."""
        return float(self.edges.mean())

    def tables(self) -> list[NDArray[np.float32]]:
        """One distance table per orientation bin (see the module docstring)."""
        out = []
        for k in range(N_ORIENTATIONS):
            near = (k - 1) % N_ORIENTATIONS, k, (k + 1) % N_ORIENTATIONS
            on = np.isin(self.bins, near)
            if not on.any():
                out.append(np.full(self.edges.shape, MAX_DISTANCE_PX, np.float32))
                continue
            d = cv2.distanceTransform((~on).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            out.append(np.minimum(d, MAX_DISTANCE_PX).astype(np.float32))
        return out


def pyramid_scale(blur_px: float) -> int:
    """How much smaller a level's maps can be than the image: a blur of 2 px or more loses
    nothing at half the resolution, 8 px at a quarter (the blur is at least one map pixel)."""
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
    return ImageEdges(edges, bins, scale)


def stack_tables(per_frame: list[ImageEdges]) -> FieldStack:
    """The orientation tables of every frame, packed: table ``N_ORIENTATIONS * frame + bin``."""
    tables = [t for e in per_frame for t in e.tables()]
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
