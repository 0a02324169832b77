"""Deskewing a sweep: per-point time from the azimuth, constant-velocity motion, round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from icpnp.deskew import (
    KITTI_SWEEP_S,
    EgoMotion,
    deskew,
    motion_from_relative_pose,
    motion_from_velocities,
    pose_at,
    times_from_azimuth,
)
from icpnp.errors import ConfigError
from icpnp.geometry import R_from_rpy_deg, make_T

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
RAW = DATA / "kitti-raw-0926-0009" / "2011_09_26" / "2011_09_26_drive_0009_sync"


def _ray(az_deg: float) -> list[float]:
    a = np.radians(az_deg)
    return [10 * np.cos(a), 10 * np.sin(a), -1.0]


def test_kitti_times_run_clockwise_from_the_rear() -> None:
    p = np.array([_ray(a) for a in (179.9, 90.0, 0.0, -90.0, -179.9)])
    t = times_from_azimuth(p) / KITTI_SWEEP_S
    np.testing.assert_allclose(t, [0.0, 0.25, 0.5, 0.75, 1.0], atol=1e-3)
    ccw = times_from_azimuth(p, 1.0, seam_rad=0.0, clockwise=False)
    np.testing.assert_allclose(ccw, [0.4997, 0.25, 0.0, 0.75, 0.5003], atol=1e-3)


def test_deskew_undoes_the_motion_during_a_sweep() -> None:
    """A static scene measured from a lidar that drives and turns: deskewing the measured points
    with the true motion gives the scene as seen at the reference instant, to rounding."""
    rng = np.random.default_rng(0)
    world = rng.uniform(-30, 30, (5000, 3))  # points in the lidar frame at t_ref
    motion = EgoMotion(np.array([10.0, 0.4, 0.05]), np.radians([0.5, -1.0, 25.0]))
    t = rng.uniform(0.0, 0.1, len(world))
    t_ref = 0.05
    # where each point was in the lidar's frame at its own time: inverse of the lidar's pose
    R, trans = pose_at(motion, t - t_ref)
    measured = np.einsum("nji,nj->ni", R, world - trans)
    moved = np.linalg.norm(measured - world, axis=1)
    assert moved.max() > 0.5  # the skew is large before...
    np.testing.assert_allclose(deskew(measured, t, motion, t_ref), world, atol=1e-9)  # ...not after
    still = EgoMotion(np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(deskew(world, t, still, t_ref), world)
    straight = EgoMotion(np.array([8.0, 0.0, 0.0]), np.zeros(3))
    np.testing.assert_allclose(
        deskew(world, t, straight, t_ref) - world, np.outer(8.0 * (t - t_ref), [1, 0, 0])
    )


def test_motion_from_a_relative_pose_round_trips() -> None:
    T = make_T(R_from_rpy_deg([2.0, -3.0, 20.0]), [2.1, 0.3, -0.05])
    m = motion_from_relative_pose(T, 0.2)
    R, t = pose_at(m, [0.2])
    np.testing.assert_allclose(R[0], T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(t[0], T[:3, 3], atol=1e-12)
    tiny = motion_from_relative_pose(make_T(np.eye(3), [1.0, 0.0, 0.0]), 0.1)
    np.testing.assert_allclose(tiny.linear_mps, [10.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="positive"):
        motion_from_relative_pose(T, 0.0)


def test_the_lidar_moves_with_the_body_and_its_lever_arm() -> None:
    """Turning on the spot at 0.5 rad/s, a lidar 2 m ahead of the body moves sideways at 1 m/s;
    its frame is the body's turned by 90 degrees about z."""
    T_body_lidar = make_T(R_from_rpy_deg([0.0, 0.0, 90.0]), [2.0, 0.0, 0.0])
    T_lidar_body = np.linalg.inv(T_body_lidar)
    m = motion_from_velocities([0.0, 0.0, 0.0], [0.0, 0.0, 0.5], T_lidar_body)
    np.testing.assert_allclose(m.linear_mps, [1.0, 0.0, 0.0], atol=1e-12)  # body +y = lidar +x
    np.testing.assert_allclose(m.angular_radps, [0.0, 0.0, 0.5], atol=1e-12)
    with pytest.raises(ConfigError, match="3 finite"):
        EgoMotion(np.zeros(2), np.zeros(3))
    with pytest.raises(ConfigError, match="times"):
        deskew(np.zeros((3, 3)), np.zeros(2), m)


@pytest.mark.skipif(not RAW.is_dir(), reason="kitti-raw-0926-0009 sample absent")
def test_kitti_raw_sweeps_turn_clockwise() -> None:
    """Two raw scans 0.21 s apart, each deskewed with its OXTS velocity, then moved by that
    velocity onto each other: static structure lines up best with the clockwise sweep
    (measured: median gap 3.29 cm; 3.47 cm not deskewed; 3.71 cm deskewed anticlockwise)."""
    from icpnp.dataset.readers.kitti_oxts import raw_ego_motion, raw_sweep_timing

    def prepared(stem: str, clockwise: bool | None) -> tuple[np.ndarray, float, EgoMotion]:
        p = np.fromfile(RAW / "velodyne_points" / "data" / f"{stem}.bin", "<f4")
        p = p.reshape(-1, 4)[:, :3].astype(float)
        timing, motion = raw_sweep_timing(RAW, stem), raw_ego_motion(RAW, stem)
        mid = (timing.start_ns + timing.end_ns) / 2e9
        if clockwise is not None:
            t = times_from_azimuth(p, timing.sweep_s, clockwise=clockwise, seam_rad=np.pi)
            p = deskew(p, t, motion, timing.sweep_s / 2)
        near = (np.hypot(p[:, 0], p[:, 1]) > 3) & (np.hypot(p[:, 0], p[:, 1]) < 25)
        return p[near & (p[:, 2] > -1.3)], mid, motion

    gaps = {}
    for clockwise in (None, True, False):
        pa, ta, ma = prepared("0000000000", clockwise)
        pb, tb, mb = prepared("0000000002", clockwise)
        mean = EgoMotion(
            (ma.linear_mps + mb.linear_mps) / 2, (ma.angular_radps + mb.angular_radps) / 2
        )
        R, t = pose_at(mean, [tb - ta])
        d, _ = cKDTree(pa).query(pb @ R[0].T + t[0], distance_upper_bound=0.5)
        gaps[clockwise] = float(np.median(d[np.isfinite(d)]))
    assert gaps[True] < gaps[None] < gaps[False]
