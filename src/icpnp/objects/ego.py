"""Deskewing a driving recording's scans before extraction (``extraction.deskew``).

A spinning lidar on a driving car measures the points at the image's left edge ~13 ms before
those at its right edge (KITTI: 103.4 ms a turn), while the car moves 10 m/s: 6-12 px at the
image edges (benchmarks/deskew.py). :func:`deskew_dataset` moves every point of every scan to
the lidar's pose at the camera's instant, with the ego motion from registering consecutive
scans on the static scene (:func:`icpnp.registration.register_scans`: no IMU needed) and each
point's time from its azimuth (:func:`icpnp.deskew.times_from_azimuth`) or the scan's
``timestamp`` field. Scans whose motion cannot be found (a single frame, a failed registration)
are left as they are, and said so.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from icpnp.config import ExtractionConfig
from icpnp.dataset.types import Dataset, Frame
from icpnp.deskew import EgoMotion, deskew, motion_from_relative_pose, times_from_azimuth
from icpnp.errors import ConfigError
from icpnp.geometry import invert_T
from icpnp.objects.segment import remove_ground
from icpnp.registration import register_scans

FloatArray = NDArray[np.float64]

STATIC_RANGE_M = (2.0, 60.0)
"""Points used to register consecutive scans: this range band, ground removed."""


def _static_points(frame: Frame, cfg: ExtractionConfig) -> FloatArray:
    p = frame.cloud.points
    r = np.linalg.norm(p, axis=1)
    keep = (r >= STATIC_RANGE_M[0]) & (r <= STATIC_RANGE_M[1])
    ground = remove_ground(p, cfg, np.random.default_rng(0), candidates=keep).mask
    return p[keep & ~ground]


def frame_motions(dataset: Dataset, cfg: ExtractionConfig) -> dict[str, EgoMotion | None]:
    """Each frame's lidar body velocity, from registering it to its neighbour (the next frame,
    or the previous one for the last), over the time between their stamps."""
    frames = [f for f in dataset.frames if f.timestamp_ns is not None]
    out: dict[str, EgoMotion | None] = {f.stem: None for f in dataset.frames}
    if len(frames) < 2:
        return out
    static = {f.stem: _static_points(f, cfg) for f in frames}
    for k, f in enumerate(frames):
        g = frames[k + 1] if k + 1 < len(frames) else frames[k - 1]
        dt = 1e-9 * (g.timestamp_ns - f.timestamp_ns)  # type: ignore[operator]
        reg = register_scans(static[f.stem], static[g.stem])
        if not reg.ok or abs(dt) < 1e-3:
            continue
        T_f_g = reg.T_target_source  # g's pose in f's frame
        try:
            out[f.stem] = (
                motion_from_relative_pose(T_f_g, dt)
                if dt > 0
                else motion_from_relative_pose(invert_T(T_f_g), -dt)
            )
        except ConfigError:
            out[f.stem] = None
    return out


def point_times_s(frame: Frame, cfg: ExtractionConfig) -> tuple[FloatArray, float]:
    """Each point's time and the camera's instant, seconds from the sweep start.

    From the scan's ``timestamp`` field when it has one (the camera taken at the sweep's
    middle), else from the azimuth (``deskew_sweep_s``, the seam at ``deskew_seam_deg``,
    turning clockwise; the camera at half a sweep: KITTI triggers it when the lidar faces
    forward), plus ``deskew_camera_offset_s``."""
    stamps = frame.cloud.field("timestamp")
    if stamps is not None:
        t = np.asarray(stamps, dtype=float)
        t = t - float(np.nanmin(t))
        ref = 0.5 * float(np.nanmax(t))
    else:
        t = times_from_azimuth(
            frame.cloud.points, cfg.deskew_sweep_s, float(np.radians(cfg.deskew_seam_deg))
        )
        ref = 0.5 * cfg.deskew_sweep_s
    return t, ref + cfg.deskew_camera_offset_s


def deskew_dataset(dataset: Dataset, cfg: ExtractionConfig) -> tuple[Dataset, list[str]]:
    """The dataset with every scan whose motion is known moved to the camera's instant (see
    the module docstring), and what was done (one line per frame)."""
    motions = frame_motions(dataset, cfg)
    frames, said = [], []
    for f in dataset.frames:
        m = motions.get(f.stem)
        if m is None:
            frames.append(f)
            said.append(
                f"{f.stem}: not deskewed (no ego motion: one frame, or registration failed)"
            )
            continue
        t, ref = point_times_s(f, cfg)
        moved = deskew(f.cloud.points, t, m, ref)
        cloud = dataclasses.replace(f.cloud, points=moved)
        frames.append(dataclasses.replace(f, cloud=cloud))
        said.append(
            f"{f.stem}: deskewed at {m.speed_mps:.1f} m/s, "
            f"{np.degrees(np.linalg.norm(m.angular_radps)):.1f} deg/s"
        )
    return dataclasses.replace(dataset, frames=frames), said
