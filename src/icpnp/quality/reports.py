"""Per-observation residuals of a finished estimate: how well each object fits its mask."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.footprint import footprint_mask
from icpnp.geometry import transform_points
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]


@dataclass
class ObservationReport:
    """Residuals of one observation (one object in one frame) under the final estimate."""

    frame: str
    object: str
    n_points: int
    n_edges: int
    iou: float
    """Intersection over union of the projected lidar footprint and the mask."""
    edge_rms_px: float
    """RMS distance of the silhouette edge points to the mask outline, pixels."""
    edge_rms_ratio: float
    """The same in units of the expected edge error (sampling gap / sqrt(12) and mask noise)."""
    inside_fraction: float
    """Fraction of the object points that project inside the mask."""
    outside_mean_px: float
    """Mean distance of the points outside the mask to it (the paper's Closest cost), pixels."""
    in_image_fraction: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def observation_report(
    obs: Observation, camera: Camera, T: FloatArray, mask_sigma_px: float
) -> ObservationReport:
    """Residuals of one observation under T_cam_lidar."""
    uv, valid = camera.project(transform_points(T, obs.points_lidar))
    inimg = valid & camera.in_image(uv)
    d = obs.field.signed_distance(uv[valid])[0] if valid.any() else np.zeros(0)
    ue, ve = camera.project(transform_points(T, obs.silhouette.points_lidar))
    ua, va = camera.project(transform_points(T, obs.silhouette.anchor_lidar))
    ve &= va
    de = obs.field.signed_distance(ue[ve])[0] if ve.any() else np.zeros(0)
    gap = 2.0 * np.linalg.norm(ue[ve] - ua[ve], axis=1)
    expected = np.sqrt(gap**2 / 12.0 + mask_sigma_px**2)
    if ve.any():
        keep = ~obs.field.is_cut(ue[ve])
        de, expected = de[keep], expected[keep]
    fp = footprint_mask(obs, camera, T)
    inter = np.logical_and(fp, obs.mask).sum()
    union = np.logical_or(fp, obs.mask).sum()
    outside = d[d > 0]
    return ObservationReport(
        frame=obs.frame,
        object=obs.name,
        n_points=len(obs.points_lidar),
        n_edges=len(obs.silhouette),
        iou=float(inter / union) if union else 0.0,
        edge_rms_px=float(np.sqrt(np.mean(de**2))) if len(de) else float("nan"),
        edge_rms_ratio=float(np.sqrt(np.mean((de / expected) ** 2))) if len(de) else float("nan"),
        inside_fraction=float((d <= 0).sum() / len(obs.points_lidar)),
        outside_mean_px=float(outside.mean()) if len(outside) else 0.0,
        in_image_fraction=float(inimg.mean()),
    )
