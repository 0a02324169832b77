"""An observation: one object in one frame, as both sensors saw it.

Several objects in one frame and one object in several frames are the same thing to the solver:
a list of observations, each with its own lidar points and its own mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.errors import CalibrationError
from icpnp.matching import MaskField
from icpnp.silhouette import ScanGeometry, Silhouette, extract_silhouette, object_beams

FloatArray = NDArray[np.float64]


@dataclass
class Observation:
    """The object's lidar points and its mask in one frame.

    Attributes:
        frame: frame stem; name: object name (the pair names the observation in reports).
        points_lidar: (N, 3) the object's points, lidar frame, metres.
        beam: (N,) beam index of each point (see :mod:`icpnp.silhouette`).
        silhouette: the virtual boundary points of the object's scan lines.
        field: look-up tables of the mask.
    """

    frame: str
    name: str
    points_lidar: FloatArray
    beam: NDArray[np.int64]
    silhouette: Silhouette
    field: MaskField

    @property
    def label(self) -> str:
        return f"{self.frame}/{self.name}"

    @property
    def mask(self) -> NDArray[np.bool_]:
        return self.field.mask


def make_observation(
    frame: str,
    name: str,
    points_lidar: FloatArray,
    mask: NDArray[np.bool_],
    camera: Camera,
    geometry: ScanGeometry,
    ring: NDArray | None = None,
    bottom_edges: bool = False,
    min_points: int = 6,
    mask_field: MaskField | None = None,
) -> Observation:
    """Check one object's points and mask and precompute what the solver needs.

    Raises:
        CalibrationError: too few points, NaNs, a mask of the wrong size, or an empty mask.
    """
    p = np.asarray(points_lidar, dtype=float).reshape(-1, 3)
    where = f"frame '{frame}', object '{name}'"
    if not np.all(np.isfinite(p)):
        raise CalibrationError(f"{where}: object points contain NaN or inf")
    if len(p) < min_points:
        raise CalibrationError(
            f"{where}: only {len(p)} object points (at least {min_points} needed)"
        )
    if mask.shape != (camera.height, camera.width):
        raise CalibrationError(
            f"{where}: mask is {mask.shape[1]}x{mask.shape[0]}, "
            f"camera is {camera.width}x{camera.height}"
        )
    if not mask.any():
        raise CalibrationError(f"{where}: mask is empty")
    beam = object_beams(p, ring, geometry)
    sil = extract_silhouette(p, beam, geometry, bottom_edges=bottom_edges)
    field = mask_field if mask_field is not None else MaskField.from_mask(mask)
    return Observation(frame, name, p, beam, sil, field)
