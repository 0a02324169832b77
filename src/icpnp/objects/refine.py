"""Object points re-selected with a calibration: the masks tell which points are the object."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config import ExtractionConfig
from icpnp.dataset.types import Dataset, Frame
from icpnp.geometry import transform_points
from icpnp.objects.extract import Extraction, FrameSegmentation
from icpnp.verdict import INFO, Check

FloatArray = NDArray[np.float64]


def refine_with_extrinsic(
    ext: Extraction,
    dataset: Dataset,
    T_cam_lidar: FloatArray,
    cfg: ExtractionConfig,
    margin_px: float | None = None,
) -> int:
    """Re-select each object's points with a calibration: its cluster's points that project into
    the (slightly dilated) mask, plus other non-ground points that project well inside it at the
    object's depth (fragments, wheels). Updates ``ext`` in place; returns how many points changed.
    """
    camera = dataset.camera
    frames = {f.stem: f for f in dataset.frames}
    k = int(np.ceil(cfg.refine_margin_px if margin_px is None else margin_px))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    changed = 0
    for key in [k for k in ext.dropped if k not in ext.settled]:
        # masks no cluster fitted: try again with the calibration (not those dropped for good:
        # ambiguous, too few returns, off their track)
        seed_idx = _mask_cluster(
            frames[key[0]],
            ext.segmentation[key[0]],
            key[1],
            camera,
            T_cam_lidar,
            cfg.min_cluster_points,
        )
        if seed_idx is not None:
            ext.indices[key] = seed_idx
            del ext.dropped[key]
            ext.notes.append(
                Check(
                    "points-found-again",
                    INFO,
                    f"{key[0]}/{key[1]}: object points found again with the calibration",
                )
            )
    # each scan projected once, whatever its number of objects
    projected: dict[
        str, tuple[FloatArray, FloatArray, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.int64]]
    ] = {}
    ranges: dict[str, FloatArray] = {}
    for key, idx in list(ext.indices.items()):
        f, seg = frames[key[0]], ext.segmentation[key[0]]
        dil, ero = _dilate_erode(f.masks[key[1]], kernel, k)
        if f.stem not in projected:
            pc = transform_points(T_cam_lidar, f.cloud.points)
            uv, valid = camera.project(pc)
            ok = valid & camera.in_image(uv)
            px = np.zeros((len(uv), 2), np.int64)
            px[ok] = np.rint(uv[ok]).astype(np.int64)
            projected[f.stem] = (pc, uv, valid, ok, px)
        pc, uv, valid, ok, px = projected[f.stem]
        in_dil = ok & dil[px[:, 1], px[:, 0]]
        in_ero = ok & ero[px[:, 1], px[:, 0]]
        # the cluster's points beyond an image border the mask touches cannot be judged: keep
        # (points behind the camera have no pixel: never "beyond" a border)
        beyond = valid & ~ok & _beyond_touched_border(uv, f.masks[key[1]])
        own = idx[in_dil[idx] | beyond[idx]]
        if len(own) < cfg.min_cluster_points:
            # the chosen cluster does not project into its mask under the calibration: it was
            # the wrong one (a neighbour chosen under a few degrees of error): take the cluster
            # the calibration puts there, or nothing
            found = _mask_cluster(f, seg, key[1], camera, T_cam_lidar, cfg.min_cluster_points)
            if found is None:
                continue
            own = found
        if f.stem not in ranges:
            ranges[f.stem] = np.linalg.norm(f.cloud.points, axis=1)
        r = ranges[f.stem]
        lo, hi = np.percentile(r[own], [5, 95])
        others = np.nonzero(in_ero & (seg.labels >= 0) & (r >= lo - 0.5) & (r <= hi + 0.5))[0]
        new = _visible(np.union1d(own, others), pc, uv, valid)
        delta = len(np.setxor1d(new, idx))
        if delta:
            changed += delta
            ext.indices[key] = new
            ext.clouds[key] = f.cloud.select(new)
    ext.refined = changed > 0
    return changed


def _dilate_erode(
    mask: NDArray[np.bool_], kernel: NDArray[Any], k: int
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The mask dilated and eroded by ``kernel`` (radius k), computed on the mask's box grown by
    k + 1 pixels only (nothing changes farther out; an image border inside the box is the
    image's own, so the border rule is the same)."""
    dil = np.zeros(mask.shape, bool)
    ero = np.zeros(mask.shape, bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return dil, ero
    h, w = mask.shape
    r0, r1 = max(int(rows[0]) - k - 1, 0), min(int(rows[-1]) + k + 2, h)
    c0, c1 = max(int(cols[0]) - k - 1, 0), min(int(cols[-1]) + k + 2, w)
    m8 = mask[r0:r1, c0:c1].astype(np.uint8)
    dil[r0:r1, c0:c1] = cv2.dilate(m8, kernel).astype(bool)
    ero[r0:r1, c0:c1] = cv2.erode(m8, kernel).astype(bool)
    return dil, ero


def _beyond_touched_border(uv: FloatArray, mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Pixels off the image (or NaN) past a side of the image that the mask touches."""
    h, w = mask.shape
    u, v = np.nan_to_num(uv[:, 0], nan=-1e9), np.nan_to_num(uv[:, 1], nan=-1e9)
    return (
        ((u < -0.5) & bool(mask[:, 0].any()))
        | ((u > w - 0.5) & bool(mask[:, -1].any()))
        | ((v < -0.5) & bool(mask[0].any()))
        | ((v > h - 0.5) & bool(mask[-1].any()))
    )


def _mask_cluster(
    frame: Frame, seg: FrameSegmentation, name: str, camera: Camera, T: FloatArray, min_points: int
) -> NDArray[np.int64] | None:
    """The cluster with most points projecting into the mask, restricted to those points."""
    uv, ok = camera.project(transform_points(T, frame.cloud.points))
    ok &= camera.in_image(uv) & (seg.labels >= 0)
    px = np.rint(uv[ok]).astype(np.int64)
    inside = np.zeros(len(uv), bool)
    inside[np.nonzero(ok)[0]] = frame.masks[name][px[:, 1], px[:, 0]]
    if inside.sum() < min_points:
        return None
    labels, counts = np.unique(seg.labels[inside], return_counts=True)
    best = labels[np.argmax(counts)]
    idx = np.nonzero(inside & (seg.labels == best))[0]
    return idx if len(idx) >= min_points else None


def _visible(
    idx: NDArray[np.int64],
    points_cam: FloatArray,
    uv: FloatArray,
    valid: NDArray[np.bool_],
    cell_px: int = 4,
) -> NDArray[np.int64]:
    """Drop points the camera cannot see: farther along its rays than the nearest points that
    project near them (something behind the object that the offset lidar saw past its edge)."""
    idx = idx[valid[idx] & np.isfinite(uv[idx]).all(axis=1)]
    if len(idx) == 0:
        return idx
    z = points_cam[idx, 2]
    # points far past a border (kept for a border-cut object) share the edge cells
    cells = np.floor(np.clip(uv[idx], -4000.0, 8000.0) / cell_px).astype(np.int64)
    cells -= cells.min(axis=0)
    h, w = cells[:, 1].max() + 1, cells[:, 0].max() + 1
    zbuf = np.full((h + 2, w + 2), np.inf)
    np.minimum.at(zbuf, (cells[:, 1] + 1, cells[:, 0] + 1), z)
    near = zbuf.copy()  # nearest depth in the 3x3 neighbourhood of each cell
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near[1:-1, 1:-1] = np.minimum(
                near[1:-1, 1:-1], zbuf[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx]
            )
    ref = near[cells[:, 1] + 1, cells[:, 0] + 1]
    keep = z <= ref + np.maximum(0.8, 0.08 * ref)
    return idx[keep]
