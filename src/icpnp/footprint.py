"""The object's lidar footprint in the image (the paper's eq. 4).

Each return is drawn as the cell of the scan grid it samples: half a column and half the gap to
the neighbouring beams on each side, at its range. At the true extrinsic the cells cover the mask
(area within a few percent) instead of an inflated band around the rings, so the footprint is
comparable with a mask: the keypoint method matches it, the quality checks measure its IoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.errors import ConfigError
from icpnp.geometry import transform_points
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]

SHADINGS = ("none", "depth")
CANVAS_REACH = 2
"""The footprint is drawn up to this many image sizes beyond each border of the image."""
ROI_PAD_PX = 24
"""Margin around the footprint on its canvas (descriptor support, ORB's border)."""


@dataclass
class Footprint:
    """A rendered footprint and what is needed to lift its pixels back to 3D.

    Attributes:
        image: (h, w) float32 in [0, 1]: 1 on the footprint (or its depth shading), 0 elsewhere,
            on a canvas around the footprint that may reach beyond the camera image.
        origin_uv: (u, v) image pixel of the canvas pixel (0, 0).
        uv_px: (K, 2) projections of the observation's points that project (distorted pixels).
        depth_m: (K,) their depth along the optical axis. index: (K,) their rows in points_lidar.
    """

    image: NDArray[np.float32]
    origin_uv: tuple[int, int]
    uv_px: FloatArray
    depth_m: FloatArray
    index: NDArray[np.int64]


def _sphere(points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Range, azimuth (unwrapped around the mean bearing) and elevation of lidar points."""
    r = np.linalg.norm(points, axis=1)
    az = np.arctan2(points[:, 1], points[:, 0])
    ref = np.arctan2(np.sin(az).mean(), np.cos(az).mean())
    az = ref + np.angle(np.exp(1j * (az - ref)))
    el = np.arcsin(np.clip(points[:, 2] / np.maximum(r, 1e-9), -1.0, 1.0))
    return r, az, el


def _cell_extent(
    beam: NDArray[np.int64], az: FloatArray, el: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Half a column (rad), and each point's half gap down and up to the next beams (rad)."""
    beams = np.unique(beam)
    el_b = np.array([np.median(el[beam == b]) for b in beams])
    steps = [np.diff(np.sort(az[beam == b])) for b in beams]
    d = np.concatenate(steps) if steps else np.zeros(0)
    d = d[d > 1e-7]
    half_az = 0.5 * float(np.median(d)) if len(d) else float(np.radians(0.1))
    if len(beams) > 1:
        per_index = np.diff(el_b) / np.maximum(np.diff(beams), 1)  # gap per beam index
        up, down = np.r_[per_index, per_index[-1]], np.r_[per_index[0], per_index]
    else:
        up = down = np.array([2.0 * half_az])
    pos = np.searchsorted(beams, beam)
    return half_az, 0.5 * down[pos], 0.5 * up[pos]


def render_footprint(
    obs: Observation, camera: Camera, T_cam_lidar: FloatArray, shading: str = "none"
) -> Footprint:
    """Eq. (4): the object's footprint under T_cam_lidar, drawn as the scan-grid cells of its
    returns.

    Args:
        obs: the observation; camera: its camera; T_cam_lidar: (4, 4) the current estimate.
        shading: ``none`` (binary, comparable with a mask) or ``depth`` (near cells bright, far
            cells dim, drawn far to near).
    """
    if shading not in SHADINGS:
        raise ConfigError(f"unknown keypoint shading {shading!r}; choose {', '.join(SHADINGS)}")
    p = obs.points_lidar
    r, az, el = _sphere(p)
    half_az, down, up = _cell_extent(obs.beam, az, el)
    corners = []
    for da, de in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        a, e = az + da * half_az, el + np.where(de < 0, -down, up)
        corners.append(
            np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], 1) * r[:, None]
        )
    uv_c, ok_c = camera.project(transform_points(T_cam_lidar, np.concatenate(corners)))
    n = len(p)
    uv_c, ok = uv_c.reshape(4, n, 2), ok_c.reshape(4, n).all(axis=0)
    p_cam = transform_points(T_cam_lidar, p)
    uv, valid = camera.project(p_cam)
    index = np.nonzero(valid)[0]
    quads = np.transpose(uv_c[:, ok], (1, 0, 2))
    image, origin = _canvas(quads, camera)
    if len(quads):
        q = np.rint((quads - np.array(origin, dtype=float)) * 16.0)  # 4 fractional bits
        q = np.clip(q, -(2**24), 2**24).astype(np.int32)
        if shading == "none":
            cv2.fillPoly(image, list(q), 1.0, lineType=cv2.LINE_8, shift=4)
        else:
            _fill_by_depth(image, q, p_cam[ok, 2])
    return Footprint(image, origin, uv[index], p_cam[index, 2], index)


def _canvas(quads: FloatArray, camera: Camera) -> tuple[NDArray[np.float32], tuple[int, int]]:
    """An empty canvas around projected cells (Q, 4, 2), within :data:`CANVAS_REACH` image sizes
    beyond each border of the image, and the image pixel of its (0, 0)."""
    w, h = camera.width, camera.height
    if len(quads) == 0:
        return np.zeros((1, 1), np.float32), (0, 0)
    lo = np.floor(quads.reshape(-1, 2).min(axis=0)) - ROI_PAD_PX
    hi = np.ceil(quads.reshape(-1, 2).max(axis=0)) + ROI_PAD_PX
    k = CANVAS_REACH
    u0, v0 = int(np.clip(lo[0], -k * w, (k + 1) * w)), int(np.clip(lo[1], -k * h, (k + 1) * h))
    u1, v1 = int(np.clip(hi[0], -k * w, (k + 1) * w)), int(np.clip(hi[1], -k * h, (k + 1) * h))
    return np.zeros((max(v1 - v0, 1), max(u1 - u0, 1)), np.float32), (u0, v0)


def _fill_by_depth(image: NDArray[np.float32], quads: NDArray[np.int32], z: FloatArray) -> None:
    """Draw cells far to near, brightness 1 at the nearest depth falling to 0.3 at the farthest."""
    span = max(float(z.max() - z.min()), 1e-6)
    shade = 1.0 - 0.7 * (z - z.min()) / span
    for k in np.argsort(-z):
        cv2.fillPoly(image, [quads[k]], float(shade[k]), lineType=cv2.LINE_8, shift=4)


def footprint_mask(obs: Observation, camera: Camera, T_cam_lidar: FloatArray) -> NDArray[np.bool_]:
    """The footprint of :func:`render_footprint` in the image: (H, W) bool."""
    fp = render_footprint(obs, camera, T_cam_lidar)
    out = np.zeros((camera.height, camera.width), bool)
    u0, v0 = fp.origin_uv
    h, w = fp.image.shape
    # the part of the canvas that overlaps the image
    iu0, iv0 = max(u0, 0), max(v0, 0)
    iu1, iv1 = min(u0 + w, camera.width), min(v0 + h, camera.height)
    if iu1 > iu0 and iv1 > iv0:
        out[iv0:iv1, iu0:iu1] = fp.image[iv0 - v0 : iv1 - v0, iu0 - u0 : iu1 - u0] > 0
    return out
