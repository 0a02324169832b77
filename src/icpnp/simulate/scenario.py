"""Simulated calibration scenes with exact ground truth.

A scenario is an observing robot with a spinning lidar and a camera mounted ahead of it, one or
more target objects that move between frames (or stay while the robot moves), a ground plane,
trees and a person standing behind the robot. Lidar scans are ray-cast beam by beam; masks are the
target's pixels in an occlusion-aware camera rendering (never derived from the lidar points), with
segmentation-like boundary noise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpnp.camera import Camera
from icpnp.config.loader import NON_NEGATIVE, POSITIVE, OneOf, Range, Section, load_section
from icpnp.dataset.clouds.pointcloud import PointCloud
from icpnp.dataset.types import SINGLE_OBJECT, Dataset, Frame
from icpnp.errors import ConfigError
from icpnp.geometry import R_from_rpy_deg, invert_T, make_T, perturb_T_cam_lidar
from icpnp.simulate import sensors, shapes
from icpnp.simulate.raycast import Plane, Scene

FloatArray = NDArray[np.float64]

# Camera body (x forward, y left, z up) -> optical frame (x right, y down, z forward)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

CAMERA_PRESETS: dict[str, dict[str, object]] = {
    # Intel RealSense D435-like colour stream at 640x480
    "realsense": {"width": 640, "height": 480, "f": 615.0, "model": "none", "D": ()},
    "realsense-distorted": {
        "width": 640,
        "height": 480,
        "f": 615.0,
        "model": "plumb_bob",
        "D": (-0.28, 0.09, 0.0008, -0.0005, -0.012),
    },
    "wide-rational": {
        "width": 1280,
        "height": 800,
        "f": 560.0,
        "model": "rational_polynomial",
        "D": (0.9, -0.3, 0.0004, -0.0003, 0.02, 1.25, -0.15, 0.06),
    },
    "fisheye": {
        "width": 1024,
        "height": 768,
        "f": 330.0,
        "model": "equidistant",
        "D": (-0.02, 0.004, -0.002, 0.0003),
    },
    "kitti": {"width": 1242, "height": 375, "f": 721.5, "model": "none", "D": ()},
}
"""Camera presets: image size, focal length (px; principal point at the centre), distortion."""


Count = Annotated[int, Range(ge=1)]


@dataclass(frozen=True)
class ScenarioConfig(Section):
    """Every knob of a simulated scene, checked like every config (:mod:`icpnp.config.loader`)."""

    object: Annotated[str, OneOf(tuple(shapes.SHAPES))] = "jackal"
    """Target shape: jackal, car or person."""
    n_objects: Count = 1
    """Targets in the scene (>= 2 writes masks/<stem>/<name>.png, several objects per frame)."""
    n_frames: Count = 2
    """Number of synchronized lidar+camera frames."""
    path: Literal["across", "spread"] = "across"
    """Target placement: 'across' (the paper: drives across the view, frames from 0.6 m left to
    0.6 m right of the optical axis at random depths in ``depth_range_m``), 'spread' (frames
    spread over the depths ``depth_range_m`` and the width of the view, random headings)."""
    depth_range_m: Annotated[tuple[float, float], POSITIVE] = (3.0, 4.0)
    """Range of target distances ahead of the robot, metres."""
    observer_step_m: float = 0.0
    """Forward motion of the observing robot between frames (0 = static robot), metres."""
    object_static: bool = False
    """Targets stay put (only meaningful with a moving observer: a parked car seen twice)."""
    lidar: Annotated[str, OneOf(tuple(sensors.LIDAR_PRESETS))] = "os1-32"
    """Beam layout: os1-16, vlp-16, os1-32, vlp-32c (non-uniform), hdl-64, os1-64, os1-128."""
    lidar_columns: Annotated[int, NON_NEGATIVE] = 0
    """Columns per revolution (0: the preset's, e.g. 1024 for os1-*)."""
    lidar_height_m: Annotated[float, POSITIVE] = 0.75
    """Height of the lidar above the ground."""
    range_noise_m: Annotated[float, NON_NEGATIVE] = 0.015
    """Lidar range noise (standard deviation), metres."""
    azimuth_stagger: Annotated[float, NON_NEGATIVE] = 1.0
    """Spread of the beams' firing azimuths, in columns: each beam of the unit gets a fixed random
    offset in [0, stagger) columns (real units are calibrated per beam; 0 = all beams aligned)."""
    dropout: Annotated[float, Range(ge=0, lt=1)] = 0.0
    """Probability that a lidar return is missing."""
    camera: Annotated[str, OneOf(tuple(CAMERA_PRESETS))] = "realsense"
    """Camera preset: realsense, realsense-distorted, wide-rational, fisheye, kitti."""
    camera_offset_m: tuple[float, float, float] = (0.25, 0.02, -0.12)
    """Camera position in the lidar frame (x forward, y left, z up): mounted ahead of the lidar."""
    camera_rpy_deg: tuple[float, float, float] = (0.5, 4.0, -1.0)
    """Camera tilt in the lidar frame (roll, pitch, yaw), on top of looking along lidar +x."""
    mount_jitter: Annotated[tuple[float, float], NON_NEGATIVE] = (2.0, 0.02)
    """Per-seed random change of the true mounting: degrees per axis, metres per axis."""
    mask_noise_px: Annotated[float, NON_NEGATIVE] = 1.0
    """Segmentation boundary noise (standard deviation of the outline displacement), pixels."""
    mask_noise_correlation_px: Annotated[float, POSITIVE] = 6.0
    """Correlation length of the outline displacement along the outline, pixels."""
    mask_bias_px: float = 0.0
    """Systematic over- (+) or under- (-) segmentation, pixels."""
    perturbed_frame: Annotated[int, NON_NEGATIVE] = 0
    """The frame the one-frame model errors below apply to (``frame_mask_*``)."""
    frame_mask_bias_px: float = 0.0
    """Extra over- (+) or under- (-) segmentation of that one frame's masks, pixels."""
    frame_mask_shift_px: tuple[float, float] = (0.0, 0.0)
    """Shift (du, dv) of that one frame's masks, pixels (a segmenter or sync error)."""
    range_bias_m: float = 0.0
    """Added to every lidar range (an uncalibrated range offset), metres."""
    time_offset_s: float = 0.0
    """Camera exposure minus lidar time: with ``object_speed_mps`` the camera sees every target
    displaced along its heading by speed x offset from where the lidar saw it."""
    object_speed_mps: float = 0.0
    """Speed of the targets along their heading (only matters with ``time_offset_s``)."""
    n_trees: Annotated[int, NON_NEGATIVE] = 6
    """Trees around the scene (static structure)."""
    person_behind: bool = True
    """A person standing behind the robot (out of the camera's view, in the lidar's)."""
    n_other_cars: Annotated[int, NON_NEGATIVE] = 0
    """Parked cars away from the target's path (distractors)."""
    n_traffic_cars: Annotated[int, NON_NEGATIVE] = 0
    """Traffic: cars in rows along the street ahead (parked at both kerbs and in the lanes,
    3-45 m ahead), some as close as 5.5 m to a target's position (clutter for association)."""
    traffic_moving: Annotated[float, Range(ge=0, le=1)] = 0.0
    """Share of the traffic cars that drive along the street (5-15 m/s, either way; frames are
    0.1 s apart)."""
    init_rot_deg: Annotated[float, NON_NEGATIVE] = 45.0
    """Initial-guess error per Euler axis (random signs), degrees (the paper: 45)."""
    init_trans_m: Annotated[float, NON_NEGATIVE] = 0.5
    """Initial-guess error per axis (random signs), metres (the paper: 0.5)."""
    n_poles: Annotated[int, NON_NEGATIVE] = 0
    """Street poles (0.06-0.12 m thick, 4-8 m tall) 4-30 m around (scene structure: thin,
    tall depth edges against the sky and the far scene)."""
    n_buildings: Annotated[int, NON_NEGATIVE] = 0
    """Buildings (boxes 5-14 m wide, 4-10 m tall) 14-40 m ahead at both sides of the view:
    their corners and roof lines are depth edges at 15-40 m."""
    lane_markings: bool = False
    """Paint dashed lane lines and solid edge lines on the ground (image edges that are no depth
    edge: the scene stage must not follow them)."""
    shadows: bool = False
    """Render the sun's shadows (image edges that are no depth edge)."""
    texture: Annotated[str, OneOf(sensors.TEXTURES)] = "sines"
    """Surface texture model of the images: sines, noise or flat (:data:`sensors.TEXTURES`)."""
    images: bool = True
    """Render and write camera images (masks are always written)."""
    object_clouds: bool = False
    """Also write each target's own lidar points under data/objects/ (skips extraction)."""

    def replace(self, **changes: Any) -> ScenarioConfig:
        return scenario_config(dataclasses.asdict(self) | changes)

    def problems(self) -> list[str]:
        lo, hi = self.depth_range_m
        return [] if lo <= hi else [f"depth_range_m: must be increasing, got {self.depth_range_m}"]


SCENARIOS: dict[str, dict[str, object]] = {
    "paper": {},
    "demo": {"n_frames": 6, "path": "spread", "depth_range_m": (2.0, 8.0)},
    "spread": {"n_frames": 8, "path": "spread", "depth_range_m": (2.0, 6.0)},
    "spread-16-distorted": {
        "n_frames": 8,
        "path": "spread",
        "depth_range_m": (2.0, 6.0),
        "lidar": "vlp-16",
        "camera": "realsense-distorted",
    },
    "fisheye": {
        "n_frames": 8,
        "path": "spread",
        "depth_range_m": (2.0, 6.0),
        "camera": "fisheye",
    },
    "car": {
        "object": "car",
        "n_frames": 4,
        "path": "spread",
        "depth_range_m": (7.0, 14.0),
        "lidar": "hdl-64",
        "camera": "kitti",
        "lidar_height_m": 1.73,
        "camera_offset_m": (0.27, -0.06, -0.08),
        "camera_rpy_deg": (0.0, 0.5, 0.0),
        "n_other_cars": 2,
        "person_behind": False,
    },
    "traffic": {
        "object": "car",
        "n_frames": 4,
        "path": "spread",
        "depth_range_m": (7.0, 14.0),
        "lidar": "hdl-64",
        "camera": "kitti",
        "lidar_height_m": 1.73,
        "camera_offset_m": (0.27, -0.06, -0.08),
        "camera_rpy_deg": (0.0, 0.5, 0.0),
        "n_trees": 4,
        "n_traffic_cars": 18,
        "traffic_moving": 0.3,
        "person_behind": False,
    },
    "person": {"object": "person", "n_frames": 4, "path": "spread", "depth_range_m": (3.0, 7.0)},
    "multi": {"n_objects": 2, "n_frames": 2, "path": "spread", "depth_range_m": (3.0, 5.5)},
    "street": {
        "n_trees": 8,
        "n_poles": 6,
        "n_buildings": 4,
        "n_other_cars": 3,
        "lane_markings": True,
        "shadows": True,
    },
}
"""Named scenarios: overrides of :class:`ScenarioConfig` defaults ('paper' is the paper's setup)."""


def scenario_config(values: dict[str, object]) -> ScenarioConfig:
    """Build a config from a dict: unknown keys, wrong types, values out of range and unknown
    presets are a :class:`ConfigError` naming the key."""
    return load_section(ScenarioConfig, values, "scenario")


def named_scenario(name: str, **overrides: object) -> ScenarioConfig:
    """The config of a named scenario (see :data:`SCENARIOS`) with optional overrides."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return scenario_config(SCENARIOS[name] | overrides)


def make_camera(preset: str) -> Camera:
    """The camera of a preset (principal point at the image centre)."""
    p = CAMERA_PRESETS[preset]
    w, h, f = int(p["width"]), int(p["height"]), float(p["f"])  # type: ignore[call-overload, arg-type]
    K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(w, h, K, str(p["model"]), tuple(p["D"]), name=preset)  # type: ignore[arg-type]


@dataclass
class Simulation:
    """A simulated dataset and everything that is true about it.

    Attributes:
        config: the scenario that made it; ``seed``: its random seed.
        dataset: camera, frames (whole scans, images, masks), as a reader would return them.
        T_cam_lidar_true: (4, 4) the exact extrinsic.
        T_cam_lidar_init: (4, 4) the perturbed initial guess the scenario prescribes.
        labels: per frame stem, the instance id of every point of ``frame.cloud`` (-1 never occurs:
            every point is a hit); ``object_ids``: object name -> instance id.
        T_world_lidar / T_world_objects: per frame stem, the lidar's pose and each object's.
    """

    config: ScenarioConfig
    seed: int
    dataset: Dataset
    T_cam_lidar_true: FloatArray
    T_cam_lidar_init: FloatArray
    labels: dict[str, NDArray[np.int32]]
    object_ids: dict[str, int]
    T_world_lidar: dict[str, FloatArray] = field(default_factory=dict)
    T_world_objects: dict[str, dict[str, FloatArray]] = field(default_factory=dict)
    views: dict[str, Simulation] = field(default_factory=dict)
    """The rig's other cameras (:func:`simulate`'s ``rig``), each the same scans seen by that
    camera: its own dataset (frames where it sees a target), truth and initial guess."""

    def object_points(self, stem: str, name: str) -> FloatArray:
        """The true object points (N, 3) of one object in one frame's scan, lidar frame."""
        frame = next(f for f in self.dataset.frames if f.stem == stem)
        return frame.cloud.points[self.labels[stem] == self.object_ids[name]]


# Instance ids: 0 ground, 1.. targets, 100+ trees, 200 person behind, 300+ other cars,
# 400+ traffic, 600+ poles, 700+ buildings.
GROUND_ID, TREE_ID0, PERSON_ID, CAR_ID0, TRAFFIC_ID0 = 0, 100, 200, 300, 400
POLE_ID0, BUILDING_ID0 = 600, 700
FRAME_DT_S = 0.1
"""Time between simulated frames (a 10 Hz lidar), seconds."""


MIN_VIEW_MASK_PX = 200
"""A rig camera's target mask with fewer pixels than this is left out (the target is out of its
view, or barely in it); so is one the image border cuts (the rig cameras see whole targets)."""


def simulate(
    config: ScenarioConfig, seed: int = 0, rig: dict[str, FloatArray] | None = None
) -> Simulation:
    """Build the scene of ``config`` with random choices drawn from ``seed`` (deterministic).

    ``rig``: more cameras of the same preset on the robot, name -> T_<name>_<camera> (from the
    scenario's camera's optical frame to theirs); each sees the same scans (``views``), with its
    own random draws, so the scenario's camera is the same with or without them.
    """
    rng = np.random.default_rng(seed)
    camera = make_camera(config.camera)
    lidar = _lidar(config, np.random.default_rng([seed, 7]))
    T_cam_lidar = _true_extrinsic(config, rng)
    T_init = perturb_T_cam_lidar(
        T_cam_lidar,
        rng.choice([-1.0, 1.0], 3) * config.init_rot_deg,
        rng.choice([-1.0, 1.0], 3) * config.init_trans_m,
    )
    T_lidar_cam = invert_T(T_cam_lidar)
    names = (
        [config.object]
        if config.n_objects == 1
        else [f"{config.object}_{k + 1}" for k in range(config.n_objects)]
    )
    object_ids = {name: k + 1 for k, name in enumerate(names)}
    observer = _observer_poses(config)
    object_poses = _object_poses(config, camera, names, observer, rng)
    static = _static_scene(config, observer, object_poses, rng)
    traffic = _traffic(config, object_poses, np.random.default_rng([seed, 11]))

    frames, labels, T_world_lidar, T_world_objects = [], {}, {}, {}
    rig = rig or {}
    view_frames: dict[str, list[Frame]] = {v: [] for v in rig}
    view_T = {v: np.asarray(T, float) @ T_cam_lidar for v, T in rig.items()}
    view_rng = {v: np.random.default_rng([seed, 13, j]) for j, v in enumerate(rig)}
    for k in range(config.n_frames):
        stem = f"{k:06d}"
        T_wl = observer[k]
        sc = sensors.scan(
            _scene(config, static, names, object_poses, object_ids, k, traffic=traffic),
            lidar,
            T_wl,
            rng,
        )
        # the camera sees the targets where they are at its exposure (time_offset_s later)
        moved = config.object_speed_mps * config.time_offset_s
        seen = _scene(config, static, names, object_poses, object_ids, k, moved, traffic)
        view = sensors.render(seen, camera, T_wl @ T_lidar_cam, rng, *_look(config))
        one = k == config.perturbed_frame
        masks = {}
        for name in names:
            clean = view.instance == object_ids[name]
            masks[SINGLE_OBJECT if config.n_objects == 1 else name] = sensors.noisy_mask(
                clean,
                rng,
                config.mask_noise_px,
                config.mask_noise_correlation_px,
                config.mask_bias_px + (config.frame_mask_bias_px if one else 0.0),
                config.frame_mask_shift_px if one else (0.0, 0.0),
            )
        cloud = PointCloud(sc.points_lidar, {"intensity": sc.intensity, "ring": sc.ring})
        obj_clouds = {}
        if config.object_clouds:
            for name in names:
                key = SINGLE_OBJECT if config.n_objects == 1 else name
                obj_clouds[key] = cloud.select(sc.instance == object_ids[name])
        frames.append(
            Frame(
                stem,
                cloud,
                masks,
                view.image_bgr if config.images else None,
                obj_clouds,
                timestamp_ns=k * 100_000_000,
            )
        )
        for v, T_v in view_T.items():
            seen_v = sensors.render(seen, camera, T_wl @ invert_T(T_v), view_rng[v], *_look(config))
            masks_v = {}
            for name in names:
                clean = seen_v.instance == object_ids[name]
                cut = clean[0].any() or clean[-1].any() or clean[:, 0].any() or clean[:, -1].any()
                if clean.sum() >= MIN_VIEW_MASK_PX and not cut:
                    masks_v[SINGLE_OBJECT if config.n_objects == 1 else name] = sensors.noisy_mask(
                        clean,
                        view_rng[v],
                        config.mask_noise_px,
                        config.mask_noise_correlation_px,
                        config.mask_bias_px,
                    )
            if masks_v:
                image = seen_v.image_bgr if config.images else None
                own = {n: c for n, c in obj_clouds.items() if n in masks_v}
                view_frames[v].append(
                    Frame(stem, cloud, masks_v, image, own, timestamp_ns=k * 100_000_000)
                )
        labels[stem] = sc.instance
        T_world_lidar[stem] = T_wl
        T_world_objects[stem] = {n: object_poses[n][k] for n in names}
    key_ids = {SINGLE_OBJECT: 1} if config.n_objects == 1 else object_ids
    dataset = Dataset(camera, frames, None, T_cam_lidar)
    views = {
        v: Simulation(
            config,
            seed,
            Dataset(camera, view_frames[v], None, view_T[v]),
            view_T[v],
            np.asarray(rig[v], float) @ T_init,
            labels,
            key_ids,
            T_world_lidar,
            T_world_objects,
        )
        for v in rig
    }
    return Simulation(
        config,
        seed,
        dataset,
        T_cam_lidar,
        T_init,
        labels,
        key_ids,
        T_world_lidar,
        T_world_objects,
        views,
    )


def _look(config: ScenarioConfig) -> tuple[str, bool, bool]:
    """The renderer's options of a scenario (texture model, lane markings, shadows)."""
    return config.texture, config.lane_markings, config.shadows


def _scene(
    config: ScenarioConfig,
    static: Scene,
    names: list[str],
    object_poses: dict[str, list[FloatArray]],
    object_ids: dict[str, int],
    k: int,
    forward_m: float = 0.0,
    traffic: list[tuple[list[FloatArray], int]] | None = None,
) -> Scene:
    """Frame k's scene: the static part, the traffic, and every target, moved ``forward_m``
    along its heading."""
    scene = Scene()
    scene.extend(static)
    for poses, car_id in traffic or []:
        scene.extend(shapes.car(poses[k], car_id))
    step = make_T(np.eye(3), [forward_m, 0.0, 0.0])
    for name in names:
        scene.extend(shapes.SHAPES[config.object](object_poses[name][k] @ step, object_ids[name]))
    return scene


def _lidar(config: ScenarioConfig, rng: np.random.Generator) -> sensors.LidarModel:
    base = sensors.LidarModel.preset(config.lidar)
    step = 2 * np.pi / base.n_columns
    offsets = rng.uniform(0.0, config.azimuth_stagger, len(base.elevations_deg)) * step
    if config.lidar_columns:
        base = dataclasses.replace(base, n_columns=int(config.lidar_columns))
    return dataclasses.replace(
        base,
        range_noise_m=config.range_noise_m,
        range_bias_m=config.range_bias_m,
        dropout=config.dropout,
        azimuth_offsets_rad=tuple(float(v) for v in offsets),
    )


def _true_extrinsic(config: ScenarioConfig, rng: np.random.Generator) -> FloatArray:
    jr, jt = config.mount_jitter
    rpy = np.asarray(config.camera_rpy_deg) + rng.uniform(-jr, jr, 3)
    t = np.asarray(config.camera_offset_m) + rng.uniform(-jt, jt, 3)
    T_lidar_cam = make_T(R_from_rpy_deg(rpy) @ R_BODY_OPTICAL, t)
    return invert_T(T_lidar_cam)


def _observer_poses(config: ScenarioConfig) -> list[FloatArray]:
    """T_world_lidar per frame: the robot drives along world +x by observer_step_m per frame."""
    poses = []
    for k in range(config.n_frames):
        yaw = np.radians(2.0 * k) if config.observer_step_m > 0 else 0.0
        R = R_from_rpy_deg([0.0, 0.0, np.degrees(yaw)])
        poses.append(make_T(R, [config.observer_step_m * k, 0.0, config.lidar_height_m]))
    return poses


def _object_poses(
    config: ScenarioConfig,
    camera: Camera,
    names: list[str],
    observer: list[FloatArray],
    rng: np.random.Generator,
) -> dict[str, list[FloatArray]]:
    """T_world_object per object and frame, kept inside the camera's horizontal view."""
    half_fov = (
        np.arctan2(camera.width / 2.0, camera.fx)
        if camera.distortion_model != "equidistant"
        else np.radians(60.0)
    )
    lateral_frac = 0.55
    d0, d1 = config.depth_range_m
    n, m = config.n_frames, len(names)
    poses: dict[str, list[FloatArray]] = {name: [] for name in names}
    # targets are placed ahead of the camera: turn the layout by the camera's yaw on the robot
    T_view = make_T(R_from_rpy_deg([0.0, 0.0, config.camera_rpy_deg[2]]), np.zeros(3))
    tan = np.tan(half_fov) * lateral_frac
    for j, name in enumerate(names):
        if config.path == "across":
            # the paper: the target drives across the view at 3-4 m; frames are taken as it
            # crosses, from about 0.6 m left of the optical axis to 0.6 m right of it
            depth = rng.uniform(d0, d1, n)
            y_m = np.linspace(0.6, -0.6, n) + rng.uniform(-0.1, 0.1, n) if n > 1 else [0.0]
            side = np.asarray([y / (x * tan) for x, y in zip(depth, y_m, strict=True)])
        elif m == 1:
            depth = rng.permutation(np.linspace(d0, d1, n) if n > 1 else [(d0 + d1) / 2])
            side = np.resize([1.1, -0.9, 0.2, -0.2, 0.7, -0.6], n) + rng.uniform(-0.15, 0.15, n)
        else:
            # several objects per frame: spread across the view, left to right, near to far
            depth = np.full(n, d0 + (d1 - d0) * j / (m - 1)) + rng.uniform(-0.2, 0.2, n)
            side = np.full(n, 1.0 - 2.0 * (j + 0.5) / m) + rng.uniform(-0.1, 0.1, n)
        for k in range(n):
            x, y = float(depth[k]), float(side[k] * depth[k] * tan)
            yaw = (
                -90.0 + rng.uniform(-25, 25) if config.path == "across" else rng.uniform(-180, 180)
            )
            T_lidar_obj = T_view @ make_T(
                R_from_rpy_deg([0, 0, yaw]), [x, y, -config.lidar_height_m]
            )
            if config.object_static and k > 0:
                poses[name].append(poses[name][0])
                continue
            poses[name].append(observer[k if not config.object_static else 0] @ T_lidar_obj)
    return poses


def _static_scene(
    config: ScenarioConfig,
    observer: list[FloatArray],
    object_poses: dict[str, list[FloatArray]],
    rng: np.random.Generator,
) -> Scene:
    s = Scene()
    s.add(Plane((0.0, 0.0, 1.0), 0.0), GROUND_ID, 0.4)
    keep_clear = [T[:2, 3] for T in observer] + [
        T[:2, 3] for poses in object_poses.values() for T in poses
    ]
    segments = [(a, b) for a in keep_clear[: len(observer)] for b in keep_clear[len(observer) :]]
    placed = 0
    for _ in range(400):
        if placed >= config.n_trees:
            break
        r, a = rng.uniform(5.0, 20.0), rng.uniform(-np.pi, np.pi)
        xy = np.array([r * np.cos(a), r * np.sin(a)])
        if min((_dist_to_segment(xy, p, q) for p, q in segments), default=9.0) < 2.5:
            continue
        s.extend(
            shapes.tree(
                (xy[0], xy[1]), rng.uniform(0.1, 0.3), rng.uniform(2.5, 5.0), TREE_ID0 + placed
            )
        )
        placed += 1
    if config.person_behind:
        s.extend(shapes.person(make_T(np.eye(3), [-1.6, 0.4, 0.0]), PERSON_ID))
    if config.n_poles or config.n_buildings:
        # a separate random stream: scenarios without this structure do not change
        _structure(config, s, segments, np.random.default_rng([int(rng.integers(2**31)), 17]))
    placed = 0
    cars: list[FloatArray] = []
    for _ in range(400):
        if placed >= config.n_other_cars:
            break
        xy = np.array([rng.uniform(6.0, 25.0), rng.uniform(-10.0, 10.0)])
        if min((_dist_to_segment(xy, p, q) for p, q in segments), default=9.0) < 3.5:
            continue
        # cars are 4.4 m long: keep clear of every target position and of each other
        if min((float(np.linalg.norm(xy - c)) for c in keep_clear + cars), default=9.0) < 6.0:
            continue
        cars.append(xy)
        T = make_T(R_from_rpy_deg([0, 0, rng.uniform(-180, 180)]), [xy[0], xy[1], 0.0])
        s.extend(shapes.car(T, CAR_ID0 + placed))
        placed += 1
    return s


def _structure(
    config: ScenarioConfig,
    s: Scene,
    segments: list[tuple[FloatArray, FloatArray]],
    rng: np.random.Generator,
) -> None:
    """Poles and buildings (:attr:`ScenarioConfig.n_poles`, ``n_buildings``), kept clear of
    every line from the robot to a target."""
    placed = 0
    for _ in range(400):
        if placed >= config.n_poles:
            break
        r, a = rng.uniform(4.0, 30.0), rng.uniform(-1.2, 1.2)
        xy = np.array([r * np.cos(a), r * np.sin(a)])
        if min((_dist_to_segment(xy, p, q) for p, q in segments), default=9.0) < 1.5:
            continue
        s.extend(
            shapes.pole(
                (xy[0], xy[1]), rng.uniform(0.06, 0.12), rng.uniform(4.0, 8.0), POLE_ID0 + placed
            )
        )
        placed += 1
    placed = 0
    boxes: list[tuple[float, float, float]] = []
    for _ in range(400):
        if placed >= config.n_buildings:
            break
        x = rng.uniform(14.0, 40.0)
        side = 1.0 if placed % 2 == 0 else -1.0
        y = side * rng.uniform(0.25, 0.9) * x
        w, d, h = rng.uniform(5.0, 14.0), rng.uniform(4.0, 8.0), rng.uniform(4.0, 10.0)
        if any(abs(x - x2) < (w + w2) / 2 + 2.0 and abs(y - y2) < 10.0 for x2, y2, w2 in boxes):
            continue
        corners = [np.array([x + u, y + v]) for u in (-d / 2, d / 2) for v in (-w / 2, w / 2)]
        if any(_dist_to_segment(c, p, q) < 2.0 for c in corners for p, q in segments):
            continue
        yaw = rng.uniform(-15.0, 15.0)
        T = make_T(R_from_rpy_deg([0, 0, yaw]), [x, y, 0.0])
        s.extend(shapes.building(T, (d, w, h), BUILDING_ID0 + placed, rng.uniform(0.3, 0.7)))
        boxes.append((x, y, w))
        placed += 1


def _traffic(
    config: ScenarioConfig,
    object_poses: dict[str, list[FloatArray]],
    rng: np.random.Generator,
) -> list[tuple[list[FloatArray], int]]:
    """Traffic cars (T_world_car per frame, instance id): rows along world x at the kerbs
    (y = +-5.5 m) and in the lanes (y = +-1.8 m), 3-45 m ahead; a share of them drive along
    the street. No car comes within 5.5 m (centres) of a target's position in any frame, nor
    within 5 m of another car of its row. A separate random stream: other scenarios' scenes do
    not change."""
    targets = [T[:2, 3] for poses in object_poses.values() for T in poses]
    out: list[tuple[list[FloatArray], int]] = []
    rows: dict[float, list[float]] = {}
    for _ in range(2000):
        if len(out) >= config.n_traffic_cars:
            break
        y = float(rng.choice([-5.5, -1.8, 1.8, 5.5])) + rng.uniform(-0.3, 0.3)
        x = rng.uniform(3.0, 45.0)
        moving = rng.uniform() < config.traffic_moving
        speed = rng.uniform(5.0, 15.0) * rng.choice([-1.0, 1.0]) if moving else 0.0
        heading = (0.0 if speed >= 0 else 180.0) + rng.uniform(-5.0, 5.0)
        track = [np.array([x + speed * FRAME_DT_S * k, y]) for k in range(config.n_frames)]
        if any(np.linalg.norm(p - t) < 5.5 for p in track for t in targets):
            continue
        row = round(y / 3.0) * 3.0
        if any(abs(x - x2) < 5.0 for x2 in rows.get(row, [])):
            continue
        rows.setdefault(row, []).append(x)
        R = R_from_rpy_deg([0.0, 0.0, heading])
        out.append(([make_T(R, [p[0], p[1], 0.0]) for p in track], TRAFFIC_ID0 + len(out)))
    return out


def _dist_to_segment(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))
