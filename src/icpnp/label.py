"""2D-to-3D label transfer: LDLS label diffusion and the plain projection lookup (no I/O).

LDLS (B. H. Wang et al., "LDLS: 3-D object segmentation through label diffusion from 2-D
images", RA-L 4(3), 2019; the ICPnP paper's reference [1] and its Figure 4) labels lidar points
from 2D instance masks through a graph whose nodes are the lidar points in the camera's view and
the image pixels they project to:

- pixel nodes are seeded with the mask labels (one column per instance plus a background column
  for pixels in no mask) and keep them (their rows of the graph are the identity);
- each point is joined to the pixels of a small box around its projection (constant weight) and
  to its k nearest lidar points in 3D (Gaussian weight on the distance); the point rows are
  normalised to sum to 1;
- the label matrix is multiplied by the graph until it settles, each point takes the label of
  its highest score, and an instance keeps only the largest 3D-connected group of its points
  (LDLS's outlier removal).

Points near an object's outline thus follow their 3D neighbours rather than the one pixel they
hit, which mends segmentation noise and keeps most background points that project into a mask
(a wall or the road seen past the object's edge from the lidar, which sits elsewhere than the
camera) out of it. Ground right at the object's foot is joined to the object's lowest points and
still leaks a little both ways. With a wrong extrinsic the seeds land on the wrong points and
the diffusion cannot recover: this is what the paper's Figure 4 shows.

The diffusion is iterated to its fixed point (the absorption probabilities of a random walk on
the point graph that stops at a pixel): with the LDLS code's pixel weight (0.001) it needs
thousands of products, and the authors stop at 200, before it settles, so that the result
depends on the iteration count. Here the pixel weight is 0.03, which settles in ~50 products,
leaks less ground into objects and still mends the outline (``benchmarks/labels.py``);
``LabelConfig(pixel_weight=0.001)`` with ``max_iterations=200`` gives the authors' setting.

:func:`lookup_labels` is the baseline: each point takes the label of the pixel it projects to.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from icpnp.camera import MIN_DEPTH_M, Camera
from icpnp.config.loader import AT_LEAST_ONE, NON_NEGATIVE, POSITIVE, Range, Section
from icpnp.errors import ConfigError, DatasetError
from icpnp.geometry import is_rigid, transform_points

FloatArray = NDArray[np.float64]
MAX_PIXEL_KERNEL_PX = 101
"""Largest pixel box side (a box of k^2 pixels per point: 5 in LDLS; beyond this, memory)."""
BACKGROUND = 0
"""Label of background and unlabelled points (out of the camera's view, or in no mask)."""


Count = Annotated[int, AT_LEAST_ONE]
PosFloat = Annotated[float, POSITIVE]


@dataclass(frozen=True)
class LabelConfig(Section):
    """Parameters of the LDLS graph and diffusion (the LDLS authors' code, except the pixel
    weight: see the module docstring). Checked like every config (:mod:`icpnp.config.loader`)."""

    n_neighbors: Count = 10
    """Nearest lidar points each point is joined to (3D kNN, the point itself excluded)."""
    distance_scale_m: PosFloat = 1.0
    """sigma of the point-to-point weight exp(-d^2 / sigma^2), metres."""
    pixel_kernel_px: Annotated[int, Range(ge=1, le=MAX_PIXEL_KERNEL_PX)] = 5
    """Side of the pixel box around a point's projection that the point is joined to (odd, at
    most :data:`MAX_PIXEL_KERNEL_PX`)."""
    pixel_weight: PosFloat = 0.03
    """Weight of each point-to-pixel edge (before the row normalisation); the kNN edges weigh up
    to 1 each. Larger: labels follow the pixels more (less smoothing, settles sooner)."""
    self_weight: Annotated[float, NON_NEGATIVE] = 1.0
    """Weight of a point's edge to itself (a lazy walk; LDLS's kNN includes the point)."""
    max_iterations: Count = 200
    """Most graph multiplications."""
    tolerance: PosFloat = 1e-3
    """Settled when no label changed and the class-normalised scores moved by less than this
    (max over points) in one multiplication, for ``patience`` multiplications in a row."""
    patience: Count = 5
    """Multiplications in a row that must meet ``tolerance``."""
    outlier_removal: bool = True
    """Keep only the largest 3D-connected group of each instance's points (LDLS)."""

    def problems(self) -> list[str]:
        if self.pixel_kernel_px % 2 == 0:
            return [f"pixel_kernel_px: must be odd, got {self.pixel_kernel_px}"]
        return []


@dataclass
class LabelGraph:
    """The LDLS graph of one scan (pixel rows, the identity, are left implicit).

    Attributes:
        point_index: (M,) indices into the scan of the M in-view points (the point nodes).
        point_point: (M, M) CSR, row-normalised weights of point-to-point edges (kNN + self).
        point_pixel: (M, P) CSR, row-normalised weights of point-to-pixel edges; each row of
            ``point_point`` plus the same row of ``point_pixel`` sums to 1.
        pixel_index: (P,) linear index ``row * width + col`` of each pixel node.
    """

    point_index: NDArray[np.int64]
    point_point: sp.csr_matrix
    point_pixel: sp.csr_matrix
    pixel_index: NDArray[np.int64]


@dataclass
class Labelling:
    """Per-point labels of one scan.

    Attributes:
        labels: (N,) int32, 0 = background or unlabelled, k = instance ``names[k - 1]``.
        scores: (N, K + 1) float32, column 0 background, column k instance k: the diffused
            scores normalised over the classes (before outlier removal), or the one-hot lookup;
            rows of points out of the camera's view are 0.
        names: the K instance names, in label order.
        in_view: (N,) bool, the point is in front of the camera and projects into the image.
        uv_px: (N, 2) the points' pixel coordinates, NaN where not projected.
        iterations: graph multiplications done (0 for the lookup).
        converged: the diffusion settled before ``max_iterations`` (True for the lookup).
        timings_s: seconds per stage.
    """

    labels: NDArray[np.int32]
    scores: NDArray[np.float32]
    names: tuple[str, ...]
    in_view: NDArray[np.bool_]
    uv_px: FloatArray
    iterations: int = 0
    converged: bool = True
    timings_s: dict[str, float] = field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        """Points per label: ``background`` (out-of-view points included) and each name."""
        n = np.bincount(self.labels, minlength=len(self.names) + 1)
        return {"background": int(n[0])} | {
            name: int(n[k + 1]) for k, name in enumerate(self.names)
        }


def project_to_image(
    points_lidar: ArrayLike, camera: Camera, T_cam_lidar: ArrayLike
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Project lidar points into the image.

    Args:
        points_lidar: (N, 3) points in the lidar frame, metres.
        camera: the camera the masks belong to.
        T_cam_lidar: (4, 4) p_cam = T_cam_lidar p_lidar.
    Returns:
        uv_px: (N, 2) pixel coordinates (pixel centres at integers), NaN where not projected.
        in_view: (N,) bool, in front of the camera, inside the distortion model's valid range
            and inside the image.
    """
    points_cam = transform_points(T_cam_lidar, points_lidar)
    uv = np.full((len(points_cam), 2), np.nan)
    in_view = np.zeros(len(points_cam), bool)
    ahead = np.flatnonzero(points_cam[:, 2] > MIN_DEPTH_M)  # halves the distortion work
    uv_ahead, valid = camera.project(points_cam[ahead])
    uv[ahead] = uv_ahead
    in_view[ahead] = valid & camera.in_image(uv_ahead)
    return uv, in_view


def lookup_labels(
    points_lidar: ArrayLike,
    camera: Camera,
    T_cam_lidar: ArrayLike,
    masks: Mapping[str, ArrayLike],
) -> Labelling:
    """The baseline: each point takes the label of the pixel it projects to.

    Args:
        points_lidar: (N, 3) the scan, lidar frame, metres.
        camera: camera of the masks.
        T_cam_lidar: (4, 4) the extrinsic.
        masks: instance name -> (H, W) mask (nonzero = the instance), H, W the camera's size;
            where masks overlap the first one (in the mapping's order) wins.
    Raises:
        DatasetError: points not (N, 3), or a mask of another size than the camera's image.
        ConfigError: T_cam_lidar is not a rigid 4x4 transform.
    """
    t0 = time.perf_counter()
    points, names, stack = _check_inputs(points_lidar, camera, T_cam_lidar, masks)
    uv, in_view = project_to_image(points, camera, T_cam_lidar)
    labels = np.zeros(len(points), np.int32)
    idx = np.flatnonzero(in_view)
    if names:
        lin = _pixel_linear(uv[idx], camera.width)
        hit = stack.reshape(len(names), -1)[:, lin]  # (K, n_in_view)
        any_hit = hit.any(axis=0)
        labels[idx[any_hit]] = 1 + np.argmax(hit[:, any_hit], axis=0)
    scores = np.zeros((len(points), len(names) + 1), np.float32)
    scores[idx, labels[idx]] = 1.0
    return Labelling(
        labels, scores, names, in_view, uv, timings_s={"total": time.perf_counter() - t0}
    )


def diffuse_labels(
    points_lidar: ArrayLike,
    camera: Camera,
    T_cam_lidar: ArrayLike,
    masks: Mapping[str, ArrayLike],
    config: LabelConfig | None = None,
) -> Labelling:
    """LDLS: label the scan's points by diffusing the masks' labels over the 2D-3D graph.

    Args:
        points_lidar: (N, 3) the whole scan, lidar frame, metres (cut to the camera's view here;
            points behind the camera or outside the image are labelled 0).
        camera: camera of the masks.
        T_cam_lidar: (4, 4) the extrinsic, p_cam = T_cam_lidar p_lidar.
        masks: instance name -> (H, W) mask (nonzero = the instance); any number, empty masks
            allowed (their instance gets no point). Overlapping pixels seed each of their masks
            with an equal share.
        config: graph and diffusion parameters.
    Returns:
        The labels, the diffused scores and the stage timings.
    Raises:
        DatasetError: points not (N, 3), or a mask of another size than the camera's image.
        ConfigError: T_cam_lidar is not a rigid 4x4 transform.
    """
    cfg = config or LabelConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    points, names, stack = _check_inputs(points_lidar, camera, T_cam_lidar, masks)
    uv, in_view = project_to_image(points, camera, T_cam_lidar)
    timings["project"] = time.perf_counter() - t0
    graph = build_graph(points, uv, in_view, camera.size, cfg, timings)
    t1 = time.perf_counter()
    seeds = point_seeds(graph, stack)
    scores_in, iterations, converged = diffuse(graph, seeds, cfg)
    timings["diffuse"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    labels_in = _argmax_labels(scores_in)
    if cfg.outlier_removal:
        labels_in = remove_outliers(graph, labels_in, len(names))
    timings["outliers"] = time.perf_counter() - t1
    labels = np.zeros(len(points), np.int32)
    labels[graph.point_index] = labels_in
    scores = np.zeros((len(points), len(names) + 1), np.float32)
    scores[graph.point_index] = scores_in
    timings["total"] = time.perf_counter() - t0
    return Labelling(labels, scores, names, in_view, uv, iterations, converged, timings)


def build_graph(
    points_lidar: FloatArray,
    uv_px: FloatArray,
    in_view: NDArray[np.bool_],
    image_size: tuple[int, int],
    config: LabelConfig,
    timings: dict[str, float] | None = None,
) -> LabelGraph:
    """The LDLS graph over the in-view points and the pixels around their projections.

    Args:
        points_lidar: (N, 3) the scan, lidar frame, metres.
        uv_px: (N, 2) their projections (see :func:`project_to_image`).
        in_view: (N,) which points are graph nodes.
        image_size: (width, height) of the image, pixels; box pixels outside it are dropped.
        config: neighbours, weights, box size.
        timings: filled with the seconds of the kNN and pixel stages when given.
    """
    t0 = time.perf_counter()
    idx = np.flatnonzero(in_view).astype(np.int64)
    m = len(idx)
    knn_cols, knn_w = _knn_edges(points_lidar[idx], config)  # (m, k + 1) each
    t1 = time.perf_counter()
    box_cols, box_ok = _box_pixels(uv_px[idx], image_size, config.pixel_kernel_px)
    pixel_index, pix_cols = _compact(box_cols[box_ok])
    n_box = box_ok.sum(axis=1)
    inv = 1.0 / (knn_w.sum(axis=1) + config.pixel_weight * n_box)  # row normalisation
    A = _csr_rows(
        knn_cols.ravel(), (knn_w * inv[:, None]).ravel(), np.full(m, knn_cols.shape[1]), m
    )
    B = _csr_rows(pix_cols, np.repeat(config.pixel_weight * inv, n_box), n_box, len(pixel_index))
    if timings is not None:
        timings["knn"] = t1 - t0
        timings["pixels"] = time.perf_counter() - t1
    return LabelGraph(idx, A, B, pixel_index)


def point_seeds(graph: LabelGraph, mask_stack: NDArray[np.bool_]) -> NDArray[np.float32]:
    """The pixel nodes' fixed labels carried one step to the points: (M, K + 1).

    Args:
        graph: from :func:`build_graph`.
        mask_stack: (K, H, W) bool, the instance masks in label order.
    Returns:
        ``point_pixel @ Y_pixels``, Y_pixels (P, K + 1) one-hot (background where no mask
        covers the pixel, equal shares where several do).
    """
    k, h, w = mask_stack.shape
    hit = mask_stack.reshape(k, h * w)[:, graph.pixel_index].T.astype(np.float32)  # (P, K)
    n_hit = hit.sum(axis=1, keepdims=True)
    background = (n_hit == 0).astype(np.float32)
    Y = np.hstack([background, hit / np.maximum(n_hit, 1.0)])
    return np.asarray(graph.point_pixel @ Y, dtype=np.float32)


def diffuse(
    graph: LabelGraph, seeds: NDArray[np.float32], config: LabelConfig
) -> tuple[NDArray[np.float32], int, bool]:
    """Iterate Y <- point_point Y + seeds (the graph product with the pixel rows clamped).

    Returns:
        scores: (M, K + 1) normalised over the classes (rows sum to 1, or 0 without seeds);
        iterations: multiplications done; converged: settled before ``max_iterations``.
    """
    Y = seeds.copy()
    prev = _normalise(Y)
    labels = np.argmax(prev, axis=1)
    calm = 0
    for it in range(1, config.max_iterations + 1):
        Y = graph.point_point @ Y + seeds
        cur = _normalise(Y)
        new_labels = np.argmax(cur, axis=1)
        moved = float(np.max(np.abs(cur - prev), initial=0.0))
        calm = calm + 1 if moved < config.tolerance and np.array_equal(new_labels, labels) else 0
        prev, labels = cur, new_labels
        if calm >= config.patience:
            return cur, it, True
    return prev, config.max_iterations, False


def remove_outliers(
    graph: LabelGraph, labels: NDArray[np.int32], n_instances: int
) -> NDArray[np.int32]:
    """Keep, for each instance, only the largest connected group of its points in the kNN graph;
    the other points of the instance become background (LDLS's outlier removal).

    Args:
        graph: from :func:`build_graph`.
        labels: (M,) labels of the graph's points.
        n_instances: K.
    """
    out = labels.copy()
    for k in range(1, n_instances + 1):
        members = np.flatnonzero(labels == k)
        if len(members) < 2:
            continue
        sub = graph.point_point[members][:, members]
        _, comp = connected_components(sub, directed=False)
        largest = np.argmax(np.bincount(comp))
        out[members[comp != largest]] = BACKGROUND
    return out


# ----------------------------------------------------------------------------- helpers


def _check_inputs(
    points_lidar: ArrayLike,
    camera: Camera,
    T_cam_lidar: ArrayLike,
    masks: Mapping[str, ArrayLike],
) -> tuple[FloatArray, tuple[str, ...], NDArray[np.bool_]]:
    points = np.asarray(points_lidar, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise DatasetError(f"lidar points must have shape (N, 3), got {points.shape}")
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all() or not is_rigid(T, 1e-6):
        raise ConfigError("T_cam_lidar is not a rigid 4x4 transform")
    names = tuple(str(n) for n in masks)
    stack = np.zeros((len(names), camera.height, camera.width), bool)
    for k, (name, mask) in enumerate(masks.items()):
        m = np.asarray(mask)
        if m.shape != (camera.height, camera.width):
            got = f"{m.shape[1]}x{m.shape[0]}" if m.ndim == 2 else f"of shape {m.shape}"
            raise DatasetError(
                f"mask {name!r} is {got} but the camera image is {camera.width}x{camera.height}"
            )
        stack[k] = m != 0
    return points, names, stack


def _pixel_linear(uv_px: FloatArray, width: int) -> NDArray[np.int64]:
    """Linear index row * width + col of the pixel each (in-image) projection falls in."""
    col = np.rint(uv_px[:, 0]).astype(np.int64)
    row = np.rint(uv_px[:, 1]).astype(np.int64)
    return row * width + col


def _knn_edges(points: FloatArray, config: LabelConfig) -> tuple[NDArray[np.int64], FloatArray]:
    """Columns and weights (M, k + 1) of each point's edges: itself, then its k neighbours."""
    m = len(points)
    k = min(config.n_neighbors, m - 1)
    own = np.arange(m, dtype=np.int64)[:, None]
    if k < 1:
        return own, np.full((m, 1), config.self_weight)
    dist, nbr = cKDTree(points).query(points, k=k + 1)
    # the nearest "neighbour" is the point itself (or a duplicate at distance 0): its edge is the
    # self-loop of weight self_weight, then the k others with the Gaussian weight
    w = np.exp(-((dist[:, 1:] / config.distance_scale_m) ** 2))
    cols = np.hstack([own, nbr[:, 1:].astype(np.int64)])
    return cols, np.hstack([np.full((m, 1), config.self_weight), w])


def _box_pixels(
    uv_px: FloatArray, image_size: tuple[int, int], kernel_px: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Linear pixel index (M, kernel^2) of each point's box and whether it is inside the image."""
    width, height = image_size
    r = kernel_px // 2
    d = np.arange(-r, r + 1)
    dr, dc = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    col = np.rint(uv_px[:, 0]).astype(np.int64)[:, None] + dc
    row = np.rint(uv_px[:, 1]).astype(np.int64)[:, None] + dr
    ok = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return row * width + col, ok


def _csr_rows(
    cols: NDArray[np.int64], weights: FloatArray, per_row: NDArray[np.int64], n_cols: int
) -> sp.csr_matrix:
    """A float32 CSR matrix from row-major entries, ``per_row[i]`` of them in row i."""
    indptr = np.concatenate([[0], np.cumsum(per_row)]).astype(np.int32)
    return sp.csr_matrix(
        (weights.astype(np.float32), cols.astype(np.int32), indptr), shape=(len(per_row), n_cols)
    )


def _compact(lin: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The distinct pixels (sorted) and each entry's index among them."""
    if len(lin) == 0:
        return lin.copy(), lin.copy()
    n = int(lin.max()) + 1
    used = np.zeros(n, bool)
    used[lin] = True
    pixels = np.flatnonzero(used).astype(np.int64)
    remap = np.zeros(n, np.int64)
    remap[pixels] = np.arange(len(pixels))
    return pixels, remap[lin]


def _normalise(Y: NDArray[np.float32]) -> NDArray[np.float32]:
    """Rows scaled to sum to 1 (rows of zeros stay zero)."""
    s = Y.sum(axis=1, keepdims=True)
    return np.asarray(Y / np.maximum(s, np.float32(1e-30)), dtype=np.float32)


def _argmax_labels(scores: NDArray[np.float32]) -> NDArray[np.int32]:
    """Highest-score class per point; points without any score are background."""
    labels = np.argmax(scores, axis=1).astype(np.int32)
    labels[scores.sum(axis=1) <= 0] = BACKGROUND
    return labels


# ----------------------------------------------------------------------------- drawing

PALETTE_BGR: tuple[tuple[int, int, int], ...] = (
    (60, 220, 60),  # green (the paper's Figure 4 draws object points green)
    (0, 140, 255),  # orange
    (255, 120, 30),  # blue
    (220, 60, 220),  # magenta
    (230, 230, 0),  # cyan
    (0, 230, 230),  # yellow
    (40, 40, 230),  # red
    (160, 60, 120),  # purple
    (40, 100, 160),  # brown
    (180, 180, 255),  # pink
)
"""BGR colour of instance k: ``PALETTE_BGR[(k - 1) % len(PALETTE_BGR)]``."""
BACKGROUND_BGR = (150, 150, 150)


def draw_labels(
    labelling: Labelling,
    camera: Camera,
    image_bgr: NDArray[np.uint8] | None = None,
    masks: Mapping[str, ArrayLike] | None = None,
) -> NDArray[np.uint8]:
    """The labelled scan drawn over the camera image (an array; writing it is the caller's).

    Background points in view are single grey pixels; instance points are discs in the
    instance's colour (radius ~ image size / 250); mask outlines are drawn thin in the same
    colour, and a legend gives the point count per instance.

    Args:
        labelling: from :func:`diffuse_labels` or :func:`lookup_labels`.
        camera: gives the image size.
        image_bgr: (H, W, 3) uint8 image, dimmed under the points; None draws on dark grey.
        masks: name -> (H, W) mask, outlined when given (names as in ``labelling.names``).
    Returns:
        (H, W, 3) uint8 BGR picture.
    """
    import cv2

    h, w = camera.height, camera.width
    canvas = (
        np.full((h, w, 3), 40, np.uint8)
        if image_bgr is None
        else (0.7 * np.asarray(image_bgr, dtype=np.float32)[:h, :w]).astype(np.uint8)
    )
    colour = {k + 1: PALETTE_BGR[k % len(PALETTE_BGR)] for k in range(len(labelling.names))}
    for k, name in enumerate(labelling.names, start=1):
        if masks is not None and name in masks:
            m = (np.asarray(masks[name]) != 0).astype(np.uint8)
            contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(canvas, contours, -1, colour[k], max(1, w // 960), cv2.LINE_AA)
    uv_px = labelling.uv_px
    shown = labelling.in_view & np.isfinite(uv_px).all(axis=1)
    col = np.clip(np.rint(uv_px[shown, 0]), 0, w - 1).astype(np.int64)
    row = np.clip(np.rint(uv_px[shown, 1]), 0, h - 1).astype(np.int64)
    lab = labelling.labels[shown]
    bg = lab == BACKGROUND
    canvas[row[bg], col[bg]] = BACKGROUND_BGR
    radius = max(1, round(min(w, h) / 250))
    for k in colour:
        sel = lab == k
        _paint_discs(canvas, row[sel], col[sel], radius, colour[k])
    _legend(canvas, labelling, colour)
    return canvas


def _paint_discs(
    canvas: NDArray[np.uint8],
    row: NDArray[np.int64],
    col: NDArray[np.int64],
    radius: int,
    bgr: tuple[int, int, int],
) -> None:
    h, w = canvas.shape[:2]
    d = np.arange(-radius, radius + 1)
    dr, dc = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    disc = dr**2 + dc**2 <= radius**2 + 0.5
    rr = (row[:, None] + dr[disc]).ravel()
    cc = (col[:, None] + dc[disc]).ravel()
    ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    canvas[rr[ok], cc[ok]] = bgr


def _legend(
    canvas: NDArray[np.uint8], labelling: Labelling, colour: dict[int, tuple[int, int, int]]
) -> None:
    import cv2

    scale = max(0.4, canvas.shape[1] / 1600)
    thick = max(1, round(scale * 2))
    counts = labelling.counts()
    y = 0
    for k, name in enumerate(labelling.names, start=1):
        text = f"{name}: {counts[name]} points"
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
        y += th + base + 6
        cv2.rectangle(canvas, (4, y - th - base - 2), (12 + tw, y + 2), (0, 0, 0), -1)
        cv2.putText(
            canvas,
            text,
            (8, y - base),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            colour[k],
            thick,
            cv2.LINE_AA,
        )
