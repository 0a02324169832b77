"""Simulated sensors: a spinning multi-beam lidar and a camera that renders masks and images."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter
from scipy.ndimage import shift as nd_shift

from icpnp.camera import Camera
from icpnp.errors import ConfigError
from icpnp.simulate.raycast import Scene

FloatArray = NDArray[np.float64]

# Real non-uniform layout: Velodyne VLP-32C beam elevations (deg), dense around the horizon.
_VLP32C = (
    -25.0,
    -15.639,
    -11.31,
    -8.843,
    -7.254,
    -6.148,
    -5.333,
    -4.667,
    -4.0,
    -3.667,
    -3.333,
    -3.0,
    -2.667,
    -2.333,
    -2.0,
    -1.667,
    -1.333,
    -1.0,
    -0.667,
    -0.333,
    0.0,
    0.333,
    0.667,
    1.0,
    1.333,
    1.667,
    2.333,
    3.333,
    4.667,
    7.0,
    10.333,
    15.0,
)

LIDAR_PRESETS: dict[str, tuple[tuple[float, ...], int]] = {
    "os1-16": (tuple(np.linspace(-16.6, 16.6, 16)), 1024),
    "vlp-16": (tuple(np.linspace(-15.0, 15.0, 16)), 1800),
    "os1-32": (tuple(np.linspace(-22.5, 22.5, 32)), 1024),
    "vlp-32c": (_VLP32C, 1800),
    "hdl-64": (tuple(np.linspace(2.0, -24.9, 64)[::-1]), 2048),
    "os1-64": (tuple(np.linspace(-22.5, 22.5, 64)), 1024),
    "os1-128": (tuple(np.linspace(-22.5, 22.5, 128)), 1024),
}
"""Beam layouts: name -> (beam elevations in degrees, columns per revolution)."""


@dataclass(frozen=True)
class LidarModel:
    """A spinning lidar: beam elevations, columns per turn, range limits and noise."""

    elevations_deg: tuple[float, ...]
    n_columns: int
    range_noise_m: float = 0.015
    min_range_m: float = 0.3
    max_range_m: float = 100.0
    dropout: float = 0.0
    range_bias_m: float = 0.0
    """Added to every range (an uncalibrated range offset: a model error icpnp does not fit)."""
    azimuth_offsets_rad: tuple[float, ...] = ()
    """Per-beam azimuth offset (real units fire their beams at staggered azimuths); empty = 0."""

    @classmethod
    def preset(cls, name: str, **kwargs: float) -> LidarModel:
        if name not in LIDAR_PRESETS:
            raise ConfigError(f"unknown lidar {name!r}; choose one of {', '.join(LIDAR_PRESETS)}")
        el, cols = LIDAR_PRESETS[name]
        return cls(tuple(sorted(el)), cols, **kwargs)  # type: ignore[arg-type]

    def ray_directions(self, azimuth_phase_rad: float) -> tuple[FloatArray, NDArray[np.uint16]]:
        """Unit ray directions (B*C, 3) in the lidar frame, column-major, and their ring ids."""
        el = np.radians(np.asarray(self.elevations_deg))
        az = azimuth_phase_rad + 2 * np.pi * np.arange(self.n_columns) / self.n_columns
        E, A = np.meshgrid(el, az)  # (C, B)
        if self.azimuth_offsets_rad:
            A = A + np.asarray(self.azimuth_offsets_rad)[None, :]
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
        ring = np.broadcast_to(np.arange(len(el), dtype=np.uint16), E.shape)
        return d.reshape(-1, 3), ring.reshape(-1).copy()


@dataclass
class LidarScan:
    """A simulated scan in the lidar frame, with per-point truth."""

    points_lidar: FloatArray
    intensity: NDArray[np.float32]
    ring: NDArray[np.uint16]
    instance: NDArray[np.int32]


def scan(
    scene: Scene, lidar: LidarModel, T_world_lidar: FloatArray, rng: np.random.Generator
) -> LidarScan:
    """Ray-cast one lidar revolution (a random azimuth phase; motion during the turn is ignored)."""
    dirs, ring = lidar.ray_directions(rng.uniform(0, 2 * np.pi / lidar.n_columns))
    R, o = T_world_lidar[:3, :3], T_world_lidar[:3, 3]
    hits = scene.cast(o, dirs @ R.T)
    keep = np.isfinite(hits.t) & (hits.t >= lidar.min_range_m) & (hits.t <= lidar.max_range_m)
    if lidar.dropout > 0:
        keep &= rng.random(len(keep)) >= lidar.dropout
    r = hits.t[keep] + rng.normal(0.0, lidar.range_noise_m, keep.sum()) + lidar.range_bias_m
    pts = dirs[keep] * r[:, None]
    cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal[keep], dirs[keep] @ R.T))
    albedo = scene.albedo_of(hits.primitive[keep])
    intensity = np.clip(255 * albedo * (0.3 + 0.7 * cos_inc) + rng.normal(0, 2, len(r)), 0, 255)
    return LidarScan(
        pts,
        intensity.astype(np.float32),
        ring[keep],
        scene.instance_of(hits.primitive[keep]).astype(np.int32),
    )


@dataclass
class CameraView:
    """A rendered camera frame: instance id per pixel (-1 = sky) and a BGR image."""

    instance: NDArray[np.int32]
    image_bgr: NDArray[np.uint8]


TEXTURES = ("sines", "noise", "flat")
"""Texture models of the rendered surfaces: ``sines`` (two crossed sine patterns in world
coordinates, the original renderer), ``noise`` (three octaves of value noise: blotchy, like
asphalt, bark and foliage), ``flat`` (albedo and shading only). The scene stage is tuned on
none of them alone."""

SUN = np.array([0.4, 0.3, 0.87]) / np.linalg.norm([0.4, 0.3, 0.87])
"""Direction towards the sun (world frame): Lambert shading and shadows."""


def _hash01(cells: NDArray[np.int64]) -> FloatArray:
    """A repeatable pseudo-random value in [0, 1) per integer cell (N, 3)."""
    h = (cells[:, 0] * 73856093) ^ (cells[:, 1] * 19349663) ^ (cells[:, 2] * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(float) / float(0x1000000)


def value_noise(p: FloatArray, frequency: float) -> FloatArray:
    """Trilinear value noise in [0, 1) at world points (N, 3), cells 1 / frequency wide."""
    q = p * frequency
    c = np.floor(q).astype(np.int64)
    f = q - c
    w = f * f * (3.0 - 2.0 * f)  # smoothstep
    out = np.zeros(len(p))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                corner = c + np.array([dx, dy, dz])
                wt = (
                    (w[:, 0] if dx else 1 - w[:, 0])
                    * (w[:, 1] if dy else 1 - w[:, 1])
                    * (w[:, 2] if dz else 1 - w[:, 2])
                )
                out += wt * _hash01(corner)
    return out


def texture(p: FloatArray, model: str) -> FloatArray:
    """Brightness factor (N,) around 1 of surface points (N, 3) under a texture model."""
    if model == "flat":
        return np.ones(len(p))
    if model == "noise":
        n = 0.5 * value_noise(p, 1.3) + 0.3 * value_noise(p, 4.1) + 0.2 * value_noise(p, 13.0)
        return 0.55 + 0.9 * n
    tex = 0.5 + 0.25 * np.sin(9.0 * p[:, 0] + 4.0 * p[:, 2]) * np.sin(7.0 * p[:, 1] + 3.0 * p[:, 2])
    tex += 0.15 * np.sin(31.0 * p[:, 0]) * np.sin(29.0 * p[:, 1] + 17.0 * p[:, 2])
    return 0.6 + 0.8 * tex


def lane_marking(p: FloatArray) -> NDArray[np.bool_]:
    """Ground points (N, 3) on a painted line: dashed lane lines at y = +-1.8 m (3 m of paint,
    6 m gap) and solid edge lines at y = +-5.2 m, 0.15 m wide, along world x."""
    y, x = p[:, 1], p[:, 0]
    dashed = (np.abs(np.abs(y) - 1.8) < 0.075) & (np.mod(x, 9.0) < 3.0)
    solid = np.abs(np.abs(y) - 5.2) < 0.075
    return dashed | solid


def in_shadow(scene: Scene, points: FloatArray, normals: FloatArray) -> NDArray[np.bool_]:
    """Surface points (N, 3) from which the sun is hidden by another surface."""
    o = points + 1e-3 * normals
    d = np.broadcast_to(SUN, o.shape)
    hidden = np.zeros(len(o), bool)
    for prim in scene.primitives:
        c, r = prim.bounding_sphere()
        if not np.isfinite(r):
            continue  # the ground does not shade itself
        oc = c - o
        tc = oc @ SUN
        d2 = np.einsum("ij,ij->i", oc, oc) - tc * tc
        cand = np.nonzero(~hidden & (d2 <= r * r) & (tc > -r))[0]
        if len(cand) == 0:
            continue
        t, _ = prim.intersect(o[cand], d[cand])
        hidden[cand[np.isfinite(t) & (t > 0)]] = True
    return hidden


def render(
    scene: Scene,
    camera: Camera,
    T_world_cam: FloatArray,
    rng: np.random.Generator,
    texture_model: str = "sines",
    lane_markings: bool = False,
    shadows: bool = False,
) -> CameraView:
    """Ray-cast every pixel centre through the camera model (occlusion included): Lambert shading
    under a fixed sun, a texture model (:data:`TEXTURES`), optionally painted lane lines on the
    ground and the sun's shadows."""
    if texture_model not in TEXTURES:
        raise ConfigError(f"unknown texture {texture_model!r}; choose one of {', '.join(TEXTURES)}")
    rays = camera.unproject(camera.pixel_grid())
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = rays @ R.T
    hits = scene.cast(o, dirs)
    inst = scene.instance_of(hits.primitive).reshape(camera.height, camera.width)
    lambert = np.clip(hits.normal @ SUN, 0.0, 1.0)
    albedo = scene.albedo_of(hits.primitive)
    hit = hits.primitive >= 0
    p = o + dirs * np.where(np.isfinite(hits.t), hits.t, 0.0)[:, None]
    if lane_markings or shadows:
        planes = np.array([not np.isfinite(q.bounding_sphere()[1]) for q in scene.primitives])
        on_ground = hit & np.r_[planes, False][hits.primitive]
        if lane_markings:
            albedo = np.where(on_ground & lane_marking(p), 0.85, albedo)
        if shadows:
            shade = np.zeros(len(p), bool)
            lit = np.nonzero(hit & (lambert > 0))[0]
            shade[lit] = in_shadow(scene, p[lit], hits.normal[lit])
            lambert = np.where(shade, 0.0, lambert)
    grey = albedo * (0.35 + 0.65 * lambert) * texture(p, texture_model)
    sky = 0.75 + 0.2 * np.clip(-dirs[:, 2], -1, 1)
    grey = np.where(hit, grey, sky)
    # pixels without a viewing ray (a fisheye's corners beyond its field of view) stay black
    grey = np.where(np.isfinite(dirs).all(axis=1), grey, 0.0)
    tint = np.array([0.9, 1.0, 1.05])
    img = np.clip(255 * grey[:, None] * tint + rng.normal(0, 2.0, (len(grey), 1)), 0, 255)
    return CameraView(
        inst.astype(np.int32), img.reshape(camera.height, camera.width, 3).astype(np.uint8)
    )


def noisy_mask(
    mask: NDArray[np.bool_],
    rng: np.random.Generator,
    boundary_noise_px: float,
    correlation_px: float = 6.0,
    bias_px: float = 0.0,
    shift_px: tuple[float, float] = (0.0, 0.0),
) -> NDArray[np.bool_]:
    """Segmentation-like mask errors: the outline moves by a smooth random field.

    The clean outline is shifted outwards by ``bias_px`` plus a Gaussian random field with standard
    deviation ``boundary_noise_px`` and correlation length ``correlation_px`` (as segmenters do:
    wobbly, locally consistent outlines rather than salt-and-pepper noise); ``shift_px`` (du, dv)
    moves the whole mask (sub-pixel: the signed distance field is shifted, then thresholded).
    """
    if boundary_noise_px <= 0 and bias_px == 0 and shift_px == (0.0, 0.0):
        return mask.copy()
    m = mask.astype(np.uint8)
    d_in = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sdf = np.where(mask, -(d_in - 0.5), d_out - 0.5)
    if shift_px != (0.0, 0.0):
        sdf = nd_shift(sdf, (shift_px[1], shift_px[0]), order=1, mode="nearest")
    field = np.zeros(mask.shape)
    if boundary_noise_px > 0:
        white = rng.normal(size=mask.shape)
        field = gaussian_filter(white, correlation_px, mode="reflect")
        field *= boundary_noise_px / max(field.std(), 1e-12)
    return np.asarray((sdf - bias_px - field) < 0, dtype=bool)
