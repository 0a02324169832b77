"""How far deskewing moves the points a camera sees, on each real set (issue #11, item 3).

Usage::

    python benchmarks/deskew.py            # needs ../shared/data

For the points inside the image (found with the set's reference extrinsic: this measures, it
calibrates nothing), deskewing to the camera's instant moves each point by the ego motion during
the time between its firing and that instant. Reported per set: the ego speed and yaw rate, the
time from the image's left to its right edge, and the median displacement (metres) and image
shift (pixels) of the points in the 60-pixel bands at the left edge, the centre and the right
edge.

Ego motion per set: KITTI raw from its OXTS packets (deskewed to the image_02 stamp, 10.5 ms
after the lidar faced forward, and to that trigger instant itself); KITTI odometry from its
poses (its scans are already compensated: the row shows what raw scans would have); SUSTech from
registering consecutive sweeps (0.5 s apart; 5.56 m/s along -y, stable to 1% over registration
settings, residual 0.3-0.4 m from the sweeps' own skew and the traffic), deskewed to when the
lidar faces the image centre (the cameras have no stamps); KITTI-360 and CalibAnything have no
ego motion in the samples (their frames are different scenes): shown for a stated speed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from icpnp.camera import Camera
from icpnp.deskew import (
    EgoMotion,
    deskew,
    motion_from_relative_pose,
    times_from_azimuth,
)
from icpnp.geometry import invert_T, transform_points

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BAND_PX = 60


def bands(
    camera: Camera, T_cam_lidar: np.ndarray, points: np.ndarray, moved: np.ndarray
) -> tuple[list[float], list[float]]:
    """Median displacement (m) and image shift (px) in the left, centre and right bands."""
    uv, ok = camera.project(transform_points(T_cam_lidar, points))
    uv2, ok2 = camera.project(transform_points(T_cam_lidar, moved))
    ok &= ok2 & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    d = np.linalg.norm(moved - points, axis=1)
    px = np.linalg.norm(uv2 - uv, axis=1)
    u = uv[:, 0]
    sel = [
        ok & (u >= 0) & (u < BAND_PX),
        ok & (np.abs(u - camera.width / 2) < BAND_PX / 2),
        ok & (u >= camera.width - BAND_PX) & (u < camera.width),
    ]
    return (
        [float(np.median(d[s])) if s.any() else float("nan") for s in sel],
        [float(np.median(px[s])) if s.any() else float("nan") for s in sel],
    )


def edge_times(camera: Camera, T_cam_lidar: np.ndarray, points: np.ndarray, t: np.ndarray) -> float:
    uv, ok = camera.project(transform_points(T_cam_lidar, points))
    left = ok & (uv[:, 0] >= 0) & (uv[:, 0] < BAND_PX)
    right = ok & (uv[:, 0] >= camera.width - BAND_PX) & (uv[:, 0] < camera.width)
    return 1e3 * float(np.median(t[right]) - np.median(t[left]))


def line(name: str, motion: EgoMotion, span_ms: float, d: list[float], px: list[float]) -> str:
    yaw = np.degrees(motion.angular_radps[2])
    return (
        f"| {name} | {motion.speed_mps:.1f} | {yaw:+.1f} | {span_ms:+.1f} | "
        f"{d[0]:.3f} / {d[1]:.3f} / {d[2]:.3f} | {px[0]:.1f} / {px[1]:.1f} / {px[2]:.1f} |"
    )


def kitti_raw() -> list[str]:
    from icpnp.dataset import load_dataset
    from icpnp.dataset.readers.kitti_oxts import raw_ego_motion, raw_sweep_timing

    drive = DATA / "kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync"
    if not drive.is_dir():
        return []
    ds = load_dataset(drive)
    assert ds.T_cam_lidar_reference is not None
    rows = []
    for f in ds.frames[:: max(len(ds.frames) // 3, 1)]:
        timing, motion = raw_sweep_timing(drive, f.stem), raw_ego_motion(drive, f.stem)
        assert f.timestamp_ns is not None
        t = times_from_azimuth(f.cloud.points, timing.sweep_s)
        span = edge_times(ds.camera, ds.T_cam_lidar_reference, f.cloud.points, t)
        for what, stamp in (("image_02 stamp", f.timestamp_ns), ("trigger", timing.forward_ns)):
            t_cam = (stamp - timing.start_ns) / 1e9  # the camera's instant, in the sweep
            moved = deskew(f.cloud.points, t, motion, t_cam)
            d, px = bands(ds.camera, ds.T_cam_lidar_reference, f.cloud.points, moved)
            rows.append(line(f"KITTI raw {f.stem} (OXTS; to the {what})", motion, span, d, px))
    return rows


def kitti_odometry() -> list[str]:
    from icpnp.dataset import load_dataset
    from icpnp.dataset.readers.kitti_odometry import odometry_lidar_poses

    root = DATA / "kitti-odometry-04"
    if not root.is_dir():
        return []
    ds = load_dataset(root)
    poses = odometry_lidar_poses(root)
    assert ds.T_cam_lidar_reference is not None
    f0, f1 = ds.frames[2], ds.frames[3]
    assert f0.timestamp_ns is not None and f1.timestamp_ns is not None
    dt = (f1.timestamp_ns - f0.timestamp_ns) / 1e9
    motion = motion_from_relative_pose(invert_T(poses[f0.stem]) @ poses[f1.stem], dt)
    t = times_from_azimuth(f1.cloud.points)
    moved = deskew(f1.cloud.points, t, motion, float(np.median(t)))
    d, px = bands(ds.camera, ds.T_cam_lidar_reference, f1.cloud.points, moved)
    span = edge_times(ds.camera, ds.T_cam_lidar_reference, f1.cloud.points, t)
    return [line(f"KITTI odometry {f1.stem} (poses; already compensated)", motion, span, d, px)]


def kitti360() -> list[str]:
    from icpnp.dataset import ReadOptions, load_dataset

    root = DATA / "kitti360-seq3000"
    if not root.is_dir():
        return []
    ds = load_dataset(root, options=ReadOptions(max_frames=1))
    f = ds.frames[0]
    assert ds.T_cam_lidar_reference is not None
    t = times_from_azimuth(f.cloud.points)
    rows = []
    for label, motion in (
        ("9.7 m/s", EgoMotion(np.array([9.7, 0, 0]), np.zeros(3))),
        ("9.7 m/s, 27 deg/s", EgoMotion(np.array([9.7, 0, 0]), np.radians([0, 0, 27.0]))),
    ):
        moved = deskew(f.cloud.points, t, motion, 0.5 * 0.1034)
        d, px = bands(ds.camera, ds.T_cam_lidar_reference, f.cloud.points, moved)
        span = edge_times(ds.camera, ds.T_cam_lidar_reference, f.cloud.points, t)
        rows.append(line(f"KITTI-360 {f.stem} (README's top speed {label})", motion, span, d, px))
    return rows


def sustech() -> list[str]:
    from icpnp.dataset import ReadOptions
    from icpnp.dataset.readers.sustech import read_sustech
    from icpnp.registration import register

    root = DATA / "sustech-3cam"
    if not root.is_dir():
        return []
    rows = []
    for cam in ("front", "left", "right"):
        ds = read_sustech(root, ReadOptions(kitti_camera=cam))
        a, b = ds.frames[0], ds.frames[1]
        ta, tb = a.cloud.fields["timestamp"], b.cloud.fields["timestamp"]
        reg = register(a.cloud.points, b.cloud.points, downsampling_m=0.3, max_correspondence_m=1.5)
        motion = motion_from_relative_pose(
            reg.T_target_source, float(np.median(tb) - np.median(ta))
        )
        assert ds.T_cam_lidar_reference is not None
        T = ds.T_cam_lidar_reference
        uv, ok = ds.camera.project(transform_points(T, b.cloud.points))
        centre = ok & (np.abs(uv[:, 0] - ds.camera.width / 2) < BAND_PX / 2)
        t_ref = float(np.median(tb[centre]))  # no camera stamps: when the lidar faces the centre
        moved = deskew(b.cloud.points, tb, motion, t_ref)
        d, px = bands(ds.camera, T, b.cloud.points, moved)
        span = edge_times(ds.camera, T, b.cloud.points, tb)
        what = f"registered sweeps, rmse {reg.rmse_m:.2f} m"
        rows.append(line(f"SUSTech {cam} {b.stem} ({what})", motion, span, d, px))
    return rows


def calibanything() -> list[str]:
    from icpnp.dataset.readers.calibanything import read_calibanything

    rows = []
    for k in (1, 2, 3):
        folder = DATA / "calibanything-ours" / str(k)
        if not folder.is_dir():
            continue
        ds = read_calibanything(folder)
        f = ds.frames[0]
        t = f.cloud.fields["timestamp"]
        assert ds.T_cam_lidar_reference is not None
        T = ds.T_cam_lidar_reference
        uv, ok = ds.camera.project(transform_points(T, f.cloud.points))
        centre = ok & (np.abs(uv[:, 0] - ds.camera.width / 2) < BAND_PX / 2)
        motion = EgoMotion(np.array([1.0, 0, 0]), np.zeros(3))
        moved = deskew(f.cloud.points, t, motion, float(np.median(t[centre])))
        d, px = bands(ds.camera, T, f.cloud.points, moved)
        span = edge_times(ds.camera, T, f.cloud.points, t)
        rows.append(line(f"CalibAnything {k} (per 1 m/s forward)", motion, span, d, px))
    return rows


def main() -> None:
    print("| set, frame (motion from) | speed m/s | yaw deg/s | right - left edge ms | "
          "moved m: left / centre / right | shift px: left / centre / right |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for rows in (kitti_raw(), kitti_odometry(), kitti360(), sustech(), calibanything()):
        for r in rows:
            print(r)


if __name__ == "__main__":
    main()
