"""A long simulated drive: a street with parked and moving cars, an ego vehicle that drives,
and a camera that can be knocked at a given time (issue #16: drift monitoring).

The ego vehicle drives along the street's right lane (world +x) at ``ego_speed_mps``. Cars are
parked at both kerbs all along the street, others drive in both lanes, trees stand on the
pavements. Every recorded frame is one lidar revolution and one camera image taken
``frame_period_s`` apart; a segmenter's masks are the rendered masks of every car big enough in
the image, each named by its track (``car<k>``, the same name in every frame, as a tracker
would give them), with segmentation-like outline noise.

At ``knock_time_s`` the camera moves on its mount: from that frame on the true extrinsic is
``T_cam_lidar @ [R(knock_rpy_deg) | knock_xyz_m]`` (the change in lidar axes, as
:func:`icpnp.geometry.perturb_T_cam_lidar` and :func:`icpnp.geometry.pose_error` read it).

Frames are made one at a time (:func:`drive_frames` is a generator, :func:`write_drive`
writes each frame as it is made), so a drive of any length needs the memory of one frame.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from numpy.typing import NDArray

from icpnp.config.loader import NON_NEGATIVE, POSITIVE, OneOf, Range, Section, load_section
from icpnp.dataset.camera_info import write_camera_info
from icpnp.dataset.clouds.pointcloud import PointCloud, write_point_cloud
from icpnp.dataset.files import atomic_write_bytes, atomic_write_text
from icpnp.dataset.types import Frame
from icpnp.geometry import R_from_rpy_deg, invert_T, make_T, perturb_T_cam_lidar
from icpnp.simulate import sensors, shapes
from icpnp.simulate.raycast import Plane, Scene
from icpnp.simulate.scenario import CAMERA_PRESETS, R_BODY_OPTICAL, make_camera

FloatArray = NDArray[np.float64]

GROUND_ID, TREE_ID0, CAR_ID0 = 0, 100, 1000
"""Instance ids: the ground, trees from 100, cars from 1000 (car k is ``car<k>``)."""
LANE_Y_M = (-1.8, 1.8)
"""The lanes' centres (world y): the ego's lane (same direction) and the oncoming one."""
KERB_Y_M = (-5.0, 5.0)
"""Where parked cars stand (world y)."""
PAVEMENT_Y_M = (-8.0, 8.0)
"""Where the trees stand (world y)."""
VIEW_M = 70.0
"""Objects farther than this from the ego vehicle are left out of a frame's scene."""


@dataclass(frozen=True)
class DriveConfig(Section):
    """Every knob of a simulated drive (checked like every config)."""

    duration_s: Annotated[float, POSITIVE] = 60.0
    """Length of the drive, seconds."""
    frame_period_s: Annotated[float, POSITIVE] = 0.5
    """Time between recorded frames, seconds (0.5: 2 Hz keyframes, as nuScenes annotates; 0.1:
    every revolution of a 10 Hz lidar)."""
    ego_speed_mps: Annotated[float, NON_NEGATIVE] = 8.0
    """Speed of the ego vehicle along the street, m/s."""
    lidar: Annotated[str, OneOf(tuple(sensors.LIDAR_PRESETS))] = "hdl-64"
    """Beam layout (a KITTI-like HDL-64 by default)."""
    lidar_columns: Annotated[int, NON_NEGATIVE] = 0
    """Columns per revolution (0: the preset's)."""
    lidar_height_m: Annotated[float, POSITIVE] = 1.73
    """Lidar height above the ground."""
    range_noise_m: Annotated[float, NON_NEGATIVE] = 0.015
    """Lidar range noise (standard deviation), metres."""
    camera: Annotated[str, OneOf(tuple(CAMERA_PRESETS))] = "kitti"
    """Camera preset."""
    camera_offset_m: tuple[float, float, float] = (0.27, -0.06, -0.08)
    """Camera position in the lidar frame (x forward, y left, z up)."""
    camera_rpy_deg: tuple[float, float, float] = (0.0, 0.5, 0.0)
    """Camera tilt in the lidar frame (roll, pitch, yaw), on top of looking along lidar +x."""
    mount_jitter: Annotated[tuple[float, float], NON_NEGATIVE] = (2.0, 0.02)
    """Per-seed random change of the true mounting: degrees per axis, metres per axis."""
    mask_noise_px: Annotated[float, NON_NEGATIVE] = 1.0
    """Segmentation boundary noise (standard deviation), pixels."""
    mask_noise_correlation_px: Annotated[float, POSITIVE] = 6.0
    """Correlation length of the outline noise along the outline, pixels."""
    min_mask_px: Annotated[int, Range(ge=1)] = 600
    """A car with fewer pixels in the image gets no mask (a segmenter misses small objects)."""
    parked_spacing_m: Annotated[float, POSITIVE] = 11.0
    """Mean distance between parked cars along each kerb, metres (at least 6)."""
    n_moving: Annotated[int, NON_NEGATIVE] = 8
    """Cars driving in the two lanes (5-14 m/s)."""
    tree_spacing_m: Annotated[float, POSITIVE] = 15.0
    """Mean distance between trees along each pavement, metres."""
    knock_time_s: Annotated[float, NON_NEGATIVE] | None = None
    """When the camera is knocked on its mount (None: never), seconds from the start."""
    knock_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The knock's rotation in lidar axes (roll, pitch, yaw), degrees."""
    knock_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The knock's translation in lidar axes, metres."""
    images: bool = True
    """Render and write camera images (masks are always written)."""

    @property
    def n_frames(self) -> int:
        """Number of recorded frames."""
        return int(np.floor(self.duration_s / self.frame_period_s + 1e-9)) + 1


def drive_config(values: dict[str, object]) -> DriveConfig:
    """A drive config from a dict (unknown keys and bad values: ConfigError naming the key)."""
    return load_section(DriveConfig, values, "drive")


@dataclass
class DriveFrame:
    """One frame of a drive and what is true about it.

    Attributes:
        frame: the frame as a reader returns it (scan with ring field, masks, image, time).
        time_s: seconds from the start of the drive.
        T_cam_lidar_true: (4, 4) the extrinsic at this frame (after the knock: the knocked one).
        T_world_lidar: (4, 4) the ego lidar's pose.
        labels: instance id of every scan point.
    """

    frame: Frame
    time_s: float
    T_cam_lidar_true: FloatArray
    T_world_lidar: FloatArray
    labels: NDArray[np.int32]


@dataclass(frozen=True)
class DriveTruth:
    """The extrinsic before and after the knock."""

    T_cam_lidar_before: FloatArray
    T_cam_lidar_after: FloatArray
    knock_time_s: float | None

    def at(self, time_s: float) -> FloatArray:
        """The true extrinsic at ``time_s``."""
        knocked = self.knock_time_s is not None and time_s >= self.knock_time_s - 1e-9
        return self.T_cam_lidar_after if knocked else self.T_cam_lidar_before


def drive_truth(config: DriveConfig, seed: int) -> DriveTruth:
    """The true extrinsic of a drive before and after its knock (no frame is made)."""
    rng = np.random.default_rng([seed, 1])
    jr, jt = config.mount_jitter
    rpy = np.asarray(config.camera_rpy_deg) + rng.uniform(-jr, jr, 3)
    t = np.asarray(config.camera_offset_m) + rng.uniform(-jt, jt, 3)
    before = invert_T(make_T(R_from_rpy_deg(rpy) @ R_BODY_OPTICAL, t))
    after = perturb_T_cam_lidar(before, config.knock_rpy_deg, config.knock_xyz_m)
    return DriveTruth(before, after, config.knock_time_s)


@dataclass(frozen=True)
class _Car:
    """A car of the street: where it is at t = 0, its speed along the street, its heading."""

    x0_m: float
    y_m: float
    speed_mps: float
    heading_deg: float
    instance: int

    def pose(self, time_s: float) -> FloatArray:
        x = self.x0_m + self.speed_mps * time_s
        return make_T(R_from_rpy_deg([0.0, 0.0, self.heading_deg]), [x, self.y_m, 0.0])


def _street(config: DriveConfig, rng: np.random.Generator) -> tuple[list[_Car], list[FloatArray]]:
    """The cars (parked and moving) and the trees' positions (x, y) of the whole street."""
    length = config.ego_speed_mps * config.duration_s + 2 * VIEW_M + 40.0
    cars: list[_Car] = []
    for y in KERB_Y_M:
        x = -VIEW_M + rng.uniform(0.0, config.parked_spacing_m)
        while x < length:
            heading = (0.0 if y < 0 else 180.0) + rng.uniform(-6.0, 6.0)
            cars.append(_Car(x, y + rng.uniform(-0.3, 0.3), 0.0, heading, CAR_ID0 + len(cars)))
            x += max(6.0, rng.normal(config.parked_spacing_m, 0.3 * config.parked_spacing_m))
    for _ in range(config.n_moving):
        oncoming = bool(rng.uniform() < 0.5)
        speed = float(rng.uniform(5.0, 14.0))
        if oncoming:  # meets the ego vehicle somewhere along the drive
            x0 = rng.uniform(0.0, length + speed * config.duration_s)
            cars.append(_Car(x0, LANE_Y_M[1], -speed, 180.0, CAR_ID0 + len(cars)))
        else:  # ahead of the ego vehicle in its lane, at about its speed
            x0 = rng.uniform(12.0, 60.0)
            v = max(0.0, config.ego_speed_mps + rng.uniform(-1.0, 1.0))
            if any(c.speed_mps > 0 and abs(c.x0_m - x0) < 9.0 for c in cars):
                continue
            cars.append(_Car(x0, LANE_Y_M[0], v, 0.0, CAR_ID0 + len(cars)))
    trees = []
    for y in PAVEMENT_Y_M:
        x = -VIEW_M + rng.uniform(0.0, config.tree_spacing_m)
        while x < length:
            trees.append(np.array([x, y + rng.uniform(-0.5, 0.5)]))
            x += max(3.0, rng.normal(config.tree_spacing_m, 0.4 * config.tree_spacing_m))
    return cars, trees


def _lidar(config: DriveConfig, rng: np.random.Generator) -> sensors.LidarModel:
    base = sensors.LidarModel.preset(config.lidar)
    columns = int(config.lidar_columns) or base.n_columns
    offsets = rng.uniform(0.0, 1.0, len(base.elevations_deg)) * (2 * np.pi / columns)
    return dataclasses.replace(
        base,
        n_columns=columns,
        range_noise_m=config.range_noise_m,
        azimuth_offsets_rad=tuple(float(v) for v in offsets),
    )


def drive_frames(
    config: DriveConfig, seed: int = 0, first: int = 0, stop: int | None = None
) -> Iterator[DriveFrame]:
    """The frames ``first`` .. ``stop - 1`` of a drive (None: to its end), one at a time.

    Deterministic in ``seed``, and each frame has its own random draws: a frame is the same
    whichever frames are made before it, and two drives that differ only by their knock have
    the same frames before it."""
    camera = make_camera(config.camera)
    lidar = _lidar(config, np.random.default_rng([seed, 3]))
    truth = drive_truth(config, seed)
    cars, trees = _street(config, np.random.default_rng([seed, 4]))
    tree_shapes = []
    tree_rng = np.random.default_rng([seed, 5])
    for k, xy in enumerate(trees):
        radius, height = tree_rng.uniform(0.12, 0.3), tree_rng.uniform(3.0, 6.0)
        tree_shapes.append((xy, shapes.tree((xy[0], xy[1]), radius, height, TREE_ID0 + k)))
    for k in range(first, config.n_frames if stop is None else min(stop, config.n_frames)):
        rng = np.random.default_rng([seed, 2, k])
        time_s = k * config.frame_period_s
        T_wl = make_T(
            np.eye(3), [config.ego_speed_mps * time_s, LANE_Y_M[0], config.lidar_height_m]
        )
        ego = T_wl[:2, 3]
        scene = Scene()
        scene.add(Plane((0.0, 0.0, 1.0), 0.0), GROUND_ID, 0.4)
        for xy, tree in tree_shapes:
            if abs(xy[0] - ego[0]) < VIEW_M:
                scene.extend(tree)
        seen_cars = []
        for car in cars:
            T = car.pose(time_s)
            # a moving car never drives through the ego vehicle (its lane is kept clear 6 m)
            if abs(T[0, 3] - ego[0]) < VIEW_M and not (
                abs(T[1, 3] - ego[1]) < 1.0 and abs(T[0, 3] - ego[0]) < 6.0
            ):
                scene.extend(shapes.car(T, car.instance))
                seen_cars.append(car.instance)
        sc = sensors.scan(scene, lidar, T_wl, rng)
        T_cam_lidar = truth.at(time_s)
        view = sensors.render(scene, camera, T_wl @ invert_T(T_cam_lidar), rng)
        masks = {}
        for inst in seen_cars:
            clean = view.instance == inst
            if int(clean.sum()) >= config.min_mask_px:
                masks[f"car{inst - CAR_ID0}"] = sensors.noisy_mask(
                    clean, rng, config.mask_noise_px, config.mask_noise_correlation_px
                )
        cloud = PointCloud(sc.points_lidar, {"intensity": sc.intensity, "ring": sc.ring})
        frame = Frame(
            f"{k:06d}",
            cloud,
            masks,
            view.image_bgr if config.images else None,
            timestamp_ns=round(time_s * 1e9),
        )
        yield DriveFrame(frame, time_s, T_cam_lidar, T_wl, sc.instance)


def _link_frames(src: Path, root: Path, stop: int, config: DriveConfig, lines: list[str]) -> int:
    """Symbolic links to the first ``stop`` frames of the drive in ``src``; returns ``stop``."""
    for k in range(min(stop, config.n_frames)):
        stem = f"{k:06d}"
        for rel in (f"lidar/{stem}.pcd", f"images/{stem}.png", f"masks/{stem}"):
            target = src / rel
            if target.exists():
                link = root / rel
                link.parent.mkdir(parents=True, exist_ok=True)
                if link.is_symlink() or link.exists():
                    link.unlink()
                link.symlink_to(target.resolve())
        lines.append(f"{stem} {round(k * config.frame_period_s * 1e9)}")
    return min(stop, config.n_frames)


TRUTH_FILE = "truth.yaml"
"""The drive's true extrinsics and knock (written next to the data; never read by icpnp)."""


def write_drive(
    config: DriveConfig,
    seed: int,
    out: str | os.PathLike[str],
    frames: int | None = None,
    same_until: tuple[str | os.PathLike[str], int] | None = None,
) -> Path:
    """Write a drive in the icpnp folder layout, frame by frame, with ``times.txt`` (each
    frame's time) and ``truth.yaml`` (the extrinsic before and after the knock).

    ``frames``: write only the first this many frames (None: the whole drive).
    ``same_until``: (folder, k): frames before k are those of the drive in ``folder`` (the same
    seed and street, another knock), linked from there instead of made again.
    """
    from icpnp.dataset.readers.folder import TIMES_FILE, png_bytes

    root = Path(out)
    (root / "lidar").mkdir(parents=True, exist_ok=True)
    camera = make_camera(config.camera)
    write_camera_info(root / "camera.yaml", camera)
    truth = drive_truth(config, seed)
    doc = {
        "seed": seed,
        "drive": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(config).items()},
        "T_cam_lidar_before": truth.T_cam_lidar_before.tolist(),
        "T_cam_lidar_after": truth.T_cam_lidar_after.tolist(),
        "knock_time_s": config.knock_time_s,
    }
    atomic_write_text(root / TRUTH_FILE, yaml.safe_dump(doc, sort_keys=False))
    lines: list[str] = []
    first = 0
    if same_until is not None:
        first = _link_frames(Path(same_until[0]), root, same_until[1], config, lines)
    for df in drive_frames(config, seed, first, frames):
        f = df.frame
        write_point_cloud(root / "lidar" / f"{f.stem}.pcd", f.cloud)
        if f.image is not None:
            atomic_write_bytes(root / "images" / f"{f.stem}.png", png_bytes(f.image))
        for name, mask in f.masks.items():
            p = root / "masks" / f.stem / f"{name}.png"
            atomic_write_bytes(p, png_bytes(mask.astype(np.uint8) * 255))
        lines.append(f"{f.stem} {f.timestamp_ns}")
    atomic_write_text(root / TIMES_FILE, "\n".join(lines) + "\n")
    return root


__all__ = [
    "DriveConfig",
    "DriveFrame",
    "DriveTruth",
    "drive_config",
    "drive_frames",
    "drive_truth",
    "write_drive",
]
