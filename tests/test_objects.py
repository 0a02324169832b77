"""Object extraction from raw scans against the simulator's labels, and on real data."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import sim, verify_result
from icpnp.calibrate import calibrate
from icpnp.geometry import perturb_T_cam_lidar, transform_points
from icpnp.objects import extract_objects
from icpnp.simulate.truth import object_precision_recall


def _precision_recall(s, indices):
    return object_precision_recall(s, indices)


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("paper", {}),
        ("paper", {"lidar": "os1-16"}),
        ("paper", {"lidar": "os1-128"}),
        ("paper", {"lidar": "vlp-32c"}),
        ("spread", {"n_frames": 4}),
        ("multi", {"n_frames": 2, "n_objects": 3}),
        ("car", {}),
        ("person", {}),
    ],
)
def test_extraction_precision_and_recall(scenario, overrides):
    """Object points of a calibration from raw scans (extraction, then refinement)."""
    for seed in (0, 1):
        s = sim(scenario, seed, **overrides)
        res = calibrate(s.dataset, s.T_cam_lidar_init)
        pr = _precision_recall(s, res.object_indices)
        prec = np.nanmean([p for p, _ in pr.values()])
        rec = np.mean([r for _, r in pr.values()])
        assert prec >= 0.95 and rec >= 0.90, f"seed {seed}: {pr}"


def test_raw_extraction_is_already_precise():
    s = sim("paper", 2)
    pr = _precision_recall(s, extract_objects(s.dataset, s.T_cam_lidar_init).indices)
    assert min(p for p, _ in pr.values()) >= 0.95 and min(r for _, r in pr.values()) >= 0.85, pr


def test_extraction_with_a_moving_observer_and_a_parked_car():
    s = sim("car", 2, observer_step_m=1.0, object_static=True)
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    assert ext.observer_static is False
    pr = _precision_recall(s, ext.indices)
    assert min(p for p, _ in pr.values()) >= 0.95 and np.mean([r for _, r in pr.values()]) >= 0.9, (
        pr
    )


def test_motion_cues_and_object_motion():
    s = sim("paper", 3)
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    assert ext.observer_static is True
    seg = ext.segmentation["000000"]
    chosen = seg.labels[ext.indices[("000000", "object")][0]]
    moved = {c.label: c.moved_fraction for c in seg.candidates}
    assert moved[chosen] > 0.5 > np.median(list(moved.values()))
    (motion,) = ext.object_motion["object"]
    assert np.isfinite(motion["delta_yaw_deg"]) and len(motion["delta_position_m"]) == 3


def test_in_view_cut_drops_the_person_behind_the_robot():
    s = sim("paper", 0)
    ext = extract_objects(s.dataset, None)  # the nominal forward mounting
    f = s.dataset.frames[0]
    person = s.labels[f.stem] == 200
    assert person.any()
    assert not ext.segmentation[f.stem].in_view[person].any()
    assert ext.segmentation[f.stem].in_view.mean() < 0.8


def test_a_mask_without_a_matching_object_is_dropped_with_a_reason():
    s = sim("spread", 4, n_frames=4, n_trees=0)
    ds = s.dataset
    frames = [f for f in ds.frames]
    # move frame 2's mask up into the sky: no cluster can fit it
    m = frames[2].masks["object"]
    moved = np.zeros_like(m)
    moved[:-120] = m[120:]
    frames[2].masks["object"] = moved
    ext = extract_objects(ds, s.T_cam_lidar_init)
    frames[2].masks["object"] = m  # restore the cached scene
    assert ("000002", "object") in ext.dropped
    notes = [c for c in ext.notes if "000002" in c.message]
    assert notes and {c.code for c in notes} == {"observation-dropped"}
    assert all(c.level == "info" for c in ext.notes)
    assert len(ext.indices) == 3


def test_calibrate_on_raw_scans_end_to_end():
    s = sim("spread", 5, n_frames=6)
    res = calibrate(s.dataset, s.T_cam_lidar_init)
    verify_result(res.T_cam_lidar, s.T_cam_lidar_true, 0.6, 0.03)


def test_real_calibanything_frame_vehicles_are_found(shared_data):
    from icpnp.dataset.readers.calibanything import read_calibanything

    ds = read_calibanything(shared_data / "calibanything-ours" / "1", mask_names=["003", "004"])
    T_ref = ds.T_cam_lidar_reference
    f = ds.frames[0]
    for signs in [(1, 1, 1), (-1, 1, -1), (1, -1, -1)]:
        T0 = perturb_T_cam_lidar(T_ref, np.array(signs) * 20.0, [0.0, 0.0, 0.0])
        ext = extract_objects(ds, T0)
        for name, expected_range in (("003", 21.9), ("004", 29.6)):  # car, truck
            idx = ext.indices[(f.stem, name)]
            pts = f.cloud.points[idx]
            assert len(idx) > 200
            assert abs(np.median(np.linalg.norm(pts, axis=1)) - expected_range) < 2.0
            uv, ok = ds.camera.project(transform_points(T_ref, pts))
            ok &= ds.camera.in_image(uv)
            inside = f.masks[name][np.rint(uv[ok, 1]).astype(int), np.rint(uv[ok, 0]).astype(int)]
            assert inside.mean() > 0.8, f"{name}: {inside.mean():.2f} of its points in its mask"


def test_a_raw_scan_calibration_whose_only_notes_are_extraction_info_passes():
    """Extraction notes (a dropped observation, points found again) are info: they never make
    a good calibration WARN; the verdict comes from the checks alone."""
    s = sim("spread", 2, n_frames=8, n_trees=2)
    frames = s.dataset.frames
    # a mask of something the lidar does not see (up in the sky): dropped, with a reason
    ghost = np.zeros_like(frames[3].masks["object"])
    ghost[10:40, 20:60] = True
    frames[3].masks["ghost"] = ghost
    try:
        r = calibrate(s.dataset, s.T_cam_lidar_init)
    finally:
        del frames[3].masks["ghost"]
    info = {c.code for c in r.checks if c.level == "info"}
    assert "observation-dropped" in info, r.checks
    assert r.verdict == "PASS", [c for c in r.checks if c.level != "info"]
    assert not r.warnings and r.verdict_reasons == [] and r.notes
    verify_result(r.T_cam_lidar, s.T_cam_lidar_true, 0.3, 0.02)
