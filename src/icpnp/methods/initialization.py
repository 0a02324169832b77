"""Initial guesses that need no close prior: mountings and object bearings.

- The 24 axis-aligned **mountings** (the camera's optical axis along one of the lidar's six axis
  directions, its image "down" along one of the four perpendicular ones). The default is
  ``+x-z``: looking along lidar +x with the image's down along lidar -z (a forward camera).
- **Bearing alignment**: each observation gives the object's direction twice, as the centroid
  of its lidar points (lidar frame) and as the mean viewing ray of its mask pixels (camera frame).
  Two or more such pairs with distinct directions fix the rotation in closed form (Kabsch /
  Wahba); with one pair, or nearly parallel ones, the roll about the mean bearing stays free and
  several rolls are tried.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from icpnp.camera import Camera
from icpnp.errors import ConfigError
from icpnp.geometry import make_T
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]

_AXES = {
    "+x": (1, 0, 0),
    "-x": (-1, 0, 0),
    "+y": (0, 1, 0),
    "-y": (0, -1, 0),
    "+z": (0, 0, 1),
    "-z": (0, 0, -1),
}
MOUNTING_ALIASES = {
    "front": "+x-z",
    "forward": "+x-z",
    "back": "-x-z",
    "rear": "-x-z",
    "left": "+y-z",
    "right": "-y-z",
}
DEFAULT_MOUNTING = "+x-z"
MIN_BEARING_SPREAD_DEG = 8.0
"""Below this spread of object bearings the rotation about their mean is treated as unknown."""


def mounting_names() -> list[str]:
    """The 24 mounting codes: optical axis then image-down axis, in lidar axes (e.g. '+x-z')."""
    return [f"{a}{b}" for a, b in itertools.permutations(_AXES, 2) if a[1] != b[1]]


def mounting_rotation(name: str) -> FloatArray:
    """R_cam_lidar (3, 3) of a mounting code or alias (see :func:`mounting_names`)."""
    code = MOUNTING_ALIASES.get(name, name)
    if len(code) != 4 or code[:2] not in _AXES or code[2:] not in _AXES or code[1] == code[3]:
        raise ConfigError(
            f"unknown mounting {name!r}: use a code like +x-z (optical axis along lidar +x, image "
            f"down along lidar -z), an alias ({', '.join(MOUNTING_ALIASES)}) or 'all'"
        )
    z_cam = np.asarray(_AXES[code[:2]], float)
    y_cam = np.asarray(_AXES[code[2:]], float)
    x_cam = np.cross(y_cam, z_cam)
    R_lidar_cam = np.stack([x_cam, y_cam, z_cam], axis=1)
    return R_lidar_cam.T


def mask_bearing(obs: Observation, camera: Camera) -> FloatArray:
    """Mean unit viewing ray (3,) of an observation's mask pixels, camera frame."""
    return mean_ray(obs.field.pixels_uv, camera)


def mask_bearing_of_mask(mask: NDArray[np.bool_], camera: Camera) -> FloatArray:
    """Mean unit viewing ray (3,) of a mask's pixels, camera frame."""
    v, u = np.nonzero(mask)
    return mean_ray(np.stack([u, v], axis=1).astype(float), camera)


def mean_ray(pixels_uv: FloatArray, camera: Camera, max_pixels: int = 2000) -> FloatArray:
    """Mean unit viewing ray (3,) of pixels (N, 2), camera frame."""
    px = pixels_uv
    if len(px) > max_pixels:
        px = px[:: len(px) // max_pixels + 1]
    rays = camera.unproject(px)
    rays = rays[np.isfinite(rays).all(axis=1)]
    b = rays.mean(axis=0)
    return b / np.linalg.norm(b)


def lidar_bearing(obs: Observation, origin_lidar: FloatArray) -> FloatArray:
    """Unit direction (3,) from ``origin_lidar`` to the object's centroid, lidar frame."""
    d = obs.points_lidar.mean(axis=0) - origin_lidar
    return d / np.linalg.norm(d)


def kabsch(a: FloatArray, b: FloatArray, w: FloatArray | None = None) -> FloatArray:
    """Rotation R (3, 3) minimising sum w |b_i - R a_i|^2 for unit vectors a, b (N, 3)."""
    w = np.ones(len(a)) if w is None else w
    H = (a * w[:, None]).T @ b
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T


def _minimal_rotation(a: FloatArray, b: FloatArray) -> FloatArray:
    """Smallest rotation taking unit vector a onto unit vector b."""
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(v / s * np.arctan2(s, c)).as_matrix()


def bearing_hypotheses(
    observations: list[Observation],
    camera: Camera,
    base_rotations: list[FloatArray],
    camera_centers_lidar: list[FloatArray],
    n_roll: int,
) -> list[FloatArray]:
    """Candidate T_cam_lidar from object bearings (see the module docstring).

    Args:
        base_rotations: R_cam_lidar guesses (the user's init, mountings) used when the bearings
            do not fix the rotation on their own, and tried as they are too.
        camera_centers_lidar: guesses of the camera's position in the lidar frame (e.g. zero and
            the init's); the bearings are taken from there.
        n_roll: rotations about the mean bearing tried when it is free.
    """
    cam_b = np.array([mask_bearing(o, camera) for o in observations])
    out: list[FloatArray] = []
    for c in camera_centers_lidar:
        lid_b = np.array([lidar_bearing(o, c) for o in observations])
        spread = _max_angle_deg(lid_b)
        rotations: list[FloatArray] = []
        if spread >= MIN_BEARING_SPREAD_DEG:
            rotations.append(kabsch(lid_b, cam_b))
            free_axes = [cam_b.mean(axis=0)] if spread < 2 * MIN_BEARING_SPREAD_DEG else []
        else:
            mean_l = lid_b.mean(axis=0) / np.linalg.norm(lid_b.mean(axis=0))
            mean_c = cam_b.mean(axis=0) / np.linalg.norm(cam_b.mean(axis=0))
            for R0 in base_rotations:
                rotations.append(_minimal_rotation(R0 @ mean_l, mean_c) @ R0)
            free_axes = [mean_c]
        rolled = list(rotations)
        for axis in free_axes:
            axis = axis / np.linalg.norm(axis)
            for k in range(1, n_roll):
                Rr = Rotation.from_rotvec(axis * 2 * np.pi * k / n_roll).as_matrix()
                rolled += [Rr @ R for R in rotations]
        out += [make_T(R, -R @ c) for R in rolled]
        out += [make_T(R0, -R0 @ c) for R0 in base_rotations]
    return out


def _max_angle_deg(v: FloatArray) -> float:
    if len(v) < 2:
        return 0.0
    cos = np.clip(v @ v.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))
