"""Tests of icpnp.simulate: determinism, consistency of the truth, occlusion, and every knob."""

from __future__ import annotations

import functools
import warnings

import cv2
import numpy as np
import pytest

from icpnp.camera import Camera
from icpnp.errors import ConfigError
from icpnp.geometry import R_from_rpy_deg, invert_T, make_T, pose_error, transform_points
from icpnp.matching import MaskField
from icpnp.simulate import (
    SCENARIOS,
    ScenarioConfig,
    Simulation,
    named_scenario,
    scenario_config,
    sensors,
    shapes,
    simulate,
)
from icpnp.simulate.raycast import Box, Plane, Scene
from icpnp.simulate.scenario import PERSON_ID, R_BODY_OPTICAL
from icpnp.simulate.sensors import LIDAR_PRESETS, LidarModel


@functools.lru_cache(maxsize=32)
def _sim(name: str, seed: int, items: tuple[tuple[str, object], ...]) -> Simulation:
    return simulate(named_scenario(name, **dict(items)), seed=seed)


def sim(name: str, seed: int = 0, **overrides: object) -> Simulation:
    """A simulated scene (cached: do not mutate it); 2 frames and no images unless asked."""
    overrides.setdefault("images", False)
    overrides.setdefault("n_frames", 2)
    return _sim(name, seed, tuple(sorted(overrides.items())))


def _in_mask(mask: np.ndarray, camera: Camera, T_cam_lidar: np.ndarray, points: np.ndarray):
    """Per point: projects into the image, and lands on a True pixel of ``mask`` (nearest pixel)."""
    uv, valid = camera.project(transform_points(T_cam_lidar, points))
    valid &= camera.in_image(uv)
    inside = np.zeros(len(points), bool)
    ij = np.rint(uv[valid]).astype(int)
    inside[valid] = mask[ij[:, 1], ij[:, 0]]
    return valid, inside


# --- determinism --------------------------------------------------------------------------------


def test_same_seed_same_scene() -> None:
    cfg = named_scenario("multi", n_frames=2)
    a, b = simulate(cfg, seed=11), simulate(cfg, seed=11)
    np.testing.assert_array_equal(a.T_cam_lidar_true, b.T_cam_lidar_true)
    np.testing.assert_array_equal(a.T_cam_lidar_init, b.T_cam_lidar_init)
    assert a.object_ids == b.object_ids
    for fa, fb in zip(a.dataset.frames, b.dataset.frames, strict=True):
        assert fa.stem == fb.stem
        np.testing.assert_array_equal(fa.cloud.points, fb.cloud.points)
        assert list(fa.cloud.fields) == list(fb.cloud.fields) == ["intensity", "ring"]
        for k in fa.cloud.fields:
            np.testing.assert_array_equal(fa.cloud.fields[k], fb.cloud.fields[k])
        assert list(fa.masks) == list(fb.masks) == ["jackal_1", "jackal_2"]
        for k in fa.masks:
            np.testing.assert_array_equal(fa.masks[k], fb.masks[k])
        assert fa.image is not None and fb.image is not None
        np.testing.assert_array_equal(fa.image, fb.image)
        np.testing.assert_array_equal(a.labels[fa.stem], b.labels[fb.stem])
        np.testing.assert_array_equal(a.T_world_lidar[fa.stem], b.T_world_lidar[fb.stem])


def test_different_seeds_differ() -> None:
    a, b = sim("paper", seed=0), sim("paper", seed=1)
    assert not np.allclose(a.T_cam_lidar_true, b.T_cam_lidar_true)
    assert not np.allclose(a.T_cam_lidar_init, b.T_cam_lidar_init)
    for fa, fb in zip(a.dataset.frames, b.dataset.frames, strict=True):
        pa, pb = fa.cloud.points, fb.cloud.points
        assert pa.shape != pb.shape or not np.allclose(pa, pb)
        assert not np.array_equal(fa.masks["object"], fb.masks["object"])


# --- the truth is consistent: true object points project into their noise-free masks ----------


@pytest.mark.parametrize(
    ("name", "seed"),
    [
        ("paper", 0),
        ("paper", 1),
        ("spread", 2),
        ("spread", 3),
        ("car", 4),
        ("person", 5),
        ("person", 6),
        ("multi", 7),
        ("multi", 8),
        ("fisheye", 9),
    ],
)
def test_true_object_points_land_in_the_rendered_mask(name: str, seed: int) -> None:
    s = sim(name, seed, mask_noise_px=0.0)
    if name == "fisheye":
        assert s.dataset.camera.distortion_model == "equidistant"
    n_total = n_inside = n_near = 0
    for f in s.dataset.frames:
        assert f.masks
        for obj, mask in f.masks.items():
            pts = s.object_points(f.stem, obj)
            assert len(pts) >= 10, (f.stem, obj)
            valid, _ = _in_mask(mask, s.dataset.camera, s.T_cam_lidar_true, pts)
            uv, _ = s.dataset.camera.project(transform_points(s.T_cam_lidar_true, pts[valid]))
            sdf, _ = MaskField.from_mask(mask).signed_distance(uv)
            n_total += int(valid.sum())
            # inside the rendered outline, which is exact to the pixel grid (half a pixel)
            n_inside += int((sdf <= 0.5).sum())
            n_near += int((sdf <= 1.0).sum())
    assert n_inside >= 0.98 * n_total, (n_inside, n_total)
    assert n_near >= 0.995 * n_total, (n_near, n_total)
    # ... which a 1-degree error in the extrinsic would not give
    T_off = s.T_cam_lidar_true @ make_T(R_from_rpy_deg([0.0, 0.0, 1.0]), np.zeros(3))
    f = s.dataset.frames[0]
    obj = next(iter(f.masks))
    valid, inside_off = _in_mask(
        f.masks[obj], s.dataset.camera, T_off, s.object_points(f.stem, obj)
    )
    _, inside_true = _in_mask(
        f.masks[obj], s.dataset.camera, s.T_cam_lidar_true, s.object_points(f.stem, obj)
    )
    assert inside_off.sum() < inside_true.sum()


def test_labels_and_object_points_match_the_cloud() -> None:
    s = sim("multi", 1)
    assert s.object_ids == {"jackal_1": 1, "jackal_2": 2}
    for f in s.dataset.frames:
        labels = s.labels[f.stem]
        assert labels.shape == (len(f.cloud),) and labels.dtype == np.int32
        assert labels.min() >= 0
        for name, k in s.object_ids.items():
            np.testing.assert_array_equal(
                s.object_points(f.stem, name), f.cloud.points[labels == k]
            )


# --- occlusion: masks come from the camera's view, not from the lidar ---------------------------


def _occlusion_scene(with_box: bool) -> Scene:
    scene = Scene()
    scene.add(Plane((0.0, 0.0, 1.0), 0.0), 0, 0.4)
    scene.extend(shapes.jackal(make_T(np.eye(3), [4.0, 0.0, 0.0]), 1))
    if with_box:
        # 2 m ahead, below the camera's line of sight to the target's top: it hides the target's
        # left half (y > 0) from the camera at 0.6 m, but not from a lidar 1.8 m up
        scene.add(Box(np.array([2.0, 0.25, 0.25]), np.eye(3), np.array([0.05, 0.25, 0.25])), 5, 0.7)
    return scene


def test_masks_respect_occlusion_the_lidar_does_not_see() -> None:
    camera = Camera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]))
    T_world_cam = make_T(R_BODY_OPTICAL, [0.0, 0.0, 0.6])
    T_world_lidar = make_T(np.eye(3), [0.0, 0.0, 1.8])
    T_cam_lidar = invert_T(T_world_cam) @ T_world_lidar
    rng = np.random.default_rng(0)
    free = sensors.render(_occlusion_scene(False), camera, T_world_cam, rng)
    view = sensors.render(_occlusion_scene(True), camera, T_world_cam, rng)
    unoccluded = free.instance == 1
    mask = view.instance == 1
    box = view.instance == 5
    hidden = unoccluded & box
    assert mask.sum() > 300 and hidden.sum() > 0.2 * unoccluded.sum()
    np.testing.assert_array_equal(mask, unoccluded & ~box)  # exactly the visible part
    assert not (mask & box).any()
    # the lidar sees over the box: some of its target points lie in the hidden part of the view
    scan = sensors.scan(_occlusion_scene(True), LidarModel.preset("os1-128"), T_world_lidar, rng)
    target = scan.points_lidar[scan.instance == 1]
    _, in_hidden = _in_mask(hidden, camera, T_cam_lidar, target)
    _, in_mask = _in_mask(mask, camera, T_cam_lidar, target)
    assert in_hidden.sum() > 20
    assert not (in_hidden & in_mask).any()


def test_fisheye_pixels_outside_the_lens_are_black_without_warnings() -> None:
    """Pixels beyond the fisheye's field of view have no ray: a defined colour, no NaN cast."""
    camera = Camera(
        200, 150, np.array([[50.0, 0, 99.5], [0, 50.0, 74.5], [0, 0, 1]]), "equidistant", ()
    )
    no_ray = ~np.isfinite(camera.unproject(camera.pixel_grid())).all(axis=1)
    assert no_ray.any()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        view = sensors.render(
            _occlusion_scene(True),
            camera,
            make_T(R_BODY_OPTICAL, [0.0, 0.0, 0.6]),
            np.random.default_rng(0),
        )
    corners = view.image_bgr.reshape(-1, 3)[no_ray]
    assert corners.max() <= 10  # black plus the sensor noise
    assert (view.instance.ravel()[no_ray] == -1).all()


# --- knobs --------------------------------------------------------------------------------------


@pytest.mark.parametrize("lidar", list(LIDAR_PRESETS))
def test_lidar_presets_set_the_rings(lidar: str) -> None:
    s = sim("paper", 0, lidar=lidar, n_frames=1)
    cloud = s.dataset.frames[0].cloud
    ring = cloud.fields["ring"]
    expected = np.sort(LIDAR_PRESETS[lidar][0])
    n_beams = {"os1-16": 16, "vlp-16": 16, "vlp-32c": 32, "hdl-64": 64, "os1-128": 128}
    assert len(expected) == n_beams.get(lidar, len(expected))
    assert ring.dtype == np.uint16
    np.testing.assert_array_equal(np.unique(ring), np.arange(len(expected)))
    # every ring is one beam: its points share the preset's elevation (ring 0 = lowest)
    p = cloud.points
    elevation = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    for r in range(len(expected)):
        np.testing.assert_allclose(elevation[ring == r], expected[r], atol=1e-9)


def test_vlp32c_is_non_uniform() -> None:
    el = np.sort(LIDAR_PRESETS["vlp-32c"][0])
    spacing = np.diff(el)
    assert spacing.min() < 0.35 and spacing.max() > 9.0  # dense at the horizon, sparse below
    uniform = np.diff(np.sort(LIDAR_PRESETS["os1-32"][0]))
    np.testing.assert_allclose(uniform, uniform[0])


def test_range_noise_changes_the_ranges_only() -> None:
    clean = sim("paper", 4, range_noise_m=0.0, n_frames=1).dataset.frames[0].cloud.points
    noisy = sim("paper", 4, range_noise_m=0.05, n_frames=1).dataset.frames[0].cloud.points
    assert clean.shape == noisy.shape
    r0, r1 = np.linalg.norm(clean, axis=1), np.linalg.norm(noisy, axis=1)
    np.testing.assert_allclose(clean / r0[:, None], noisy / r1[:, None], atol=1e-12)
    dr = r1 - r0
    assert abs(np.std(dr) - 0.05) < 0.005 and abs(np.mean(dr)) < 0.005


def test_mask_noise_moves_the_outline_and_keeps_the_area() -> None:
    clean = sim("paper", 5, mask_noise_px=0.0)
    noisy = sim("paper", 5, mask_noise_px=1.5)
    for fc, fn in zip(clean.dataset.frames, noisy.dataset.frames, strict=True):
        m0, m1 = fc.masks["object"], fn.masks["object"]
        changed = m0 ^ m1
        assert changed.sum() > 0.05 * m0.sum()
        assert abs(m1.sum() / m0.sum() - 1.0) < 0.1
        # the changes hug the clean outline (within 4 sigma of it)
        m8 = m0.astype(np.uint8)
        dist = np.minimum(
            cv2.distanceTransform(m8, cv2.DIST_L2, 5), cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5)
        )
        assert dist[changed].max() <= 6.5


def test_mask_bias_grows_the_mask() -> None:
    clean = sim("paper", 5, mask_noise_px=0.0).dataset.frames[0].masks["object"]
    grown = sim("paper", 5, mask_noise_px=0.0, mask_bias_px=2.0).dataset.frames[0].masks["object"]
    assert (grown | clean).sum() == grown.sum() and grown.sum() > 1.1 * clean.sum()


@pytest.mark.parametrize(("rot_deg", "trans_m"), [(45.0, 0.5), (10.0, 0.2), (0.0, 0.0)])
def test_init_error_knob_is_exact(rot_deg: float, trans_m: float) -> None:
    s = sim("paper", 6, init_rot_deg=rot_deg, init_trans_m=trans_m, n_frames=1)
    e = pose_error(s.T_cam_lidar_init, s.T_cam_lidar_true)
    np.testing.assert_allclose(np.abs(e.rpy_deg), rot_deg, atol=1e-9)
    np.testing.assert_allclose(np.abs(e.translation_xyz_m), trans_m, atol=1e-12)


def test_person_behind_the_robot() -> None:
    with_person = sim("paper", 7, n_frames=1)
    f = with_person.dataset.frames[0]
    person = f.cloud.points[with_person.labels[f.stem] == PERSON_ID]
    assert PERSON_ID == 200 and len(person) > 50
    assert (person[:, 0] < 0).all()
    # ... out of the camera's view: none of its points project into the image
    camera = with_person.dataset.camera
    uv, valid = camera.project(transform_points(with_person.T_cam_lidar_true, person))
    assert not (valid & camera.in_image(uv)).any()
    without = sim("paper", 7, n_frames=1, person_behind=False)
    assert not (without.labels[without.dataset.frames[0].stem] == PERSON_ID).any()


def test_unknown_options_are_rejected() -> None:
    with pytest.raises(ConfigError, match=r"scenario\.bogus: unknown option"):
        named_scenario("paper", bogus=1)
    with pytest.raises(ConfigError, match=r"scenario\.n_frame: unknown option"):
        scenario_config({"n_frame": 3})
    with pytest.raises(ConfigError, match=r"scenario\.colour: unknown option"):
        ScenarioConfig().replace(colour="red")
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        named_scenario("nope")
    for key, value in (("object", "tank"), ("lidar", "vlp-8"), ("camera", "gopro"), ("path", "x")):
        with pytest.raises(ConfigError, match=f"scenario.{key}: '{value}' is not one of"):
            named_scenario("paper", **{key: value})
    with pytest.raises(ConfigError, match="n_frames"):
        named_scenario("paper", n_frames=0)
    with pytest.raises(ConfigError, match="depth_range_m"):
        named_scenario("paper", depth_range_m=(4.0, 3.0))


def test_every_named_scenario_is_a_valid_config() -> None:
    for name in SCENARIOS:
        assert isinstance(named_scenario(name), ScenarioConfig)
