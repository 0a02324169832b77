"""Association in clutter (issue #11): the right car among many, ambiguity dropped with a
reason, border-cut objects, tracks across frames of a driving ego vehicle, and the pieces
(overlap, tracks, fragment merging, scan registration)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import sim
from icpnp.camera import Camera
from icpnp.config import ExtractionConfig
from icpnp.geometry import invert_T, make_T
from icpnp.objects import extract_objects, mask_summary
from icpnp.objects.associate import Candidate
from icpnp.objects.choose import MaskView, choose
from icpnp.objects.overlap import overlap
from icpnp.objects.segment import merge_fragments
from icpnp.objects.tracks import TrackPoint, off_track
from icpnp.simulate.truth import object_precision_recall

R_OPTICAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Lidar (x forward, y left, z up) -> optical (x right, y down, z forward)."""


def _camera() -> Camera:
    return Camera(640, 480, np.array([[700.0, 0.0, 320.0], [0.0, 700.0, 240.0], [0.0, 0.0, 1.0]]))


def test_traffic_scene_has_many_vehicles_and_the_target_is_found_among_them():
    """18 traffic cars (some moving) around the target; from the paper's 45 deg / 0.5 m start
    the extraction hands over the target's points and nothing else's."""
    s = sim("traffic", 0)
    lab = s.labels["000000"]
    assert len(np.unique(lab[lab >= 400])) >= 15
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    pr = object_precision_recall(s, ext.indices)
    found = [v for v in pr.values() if np.isfinite(v[0])]
    assert len(found) >= 3, (pr, ext.dropped)
    assert min(p for p, _ in found) >= 0.98, pr
    assert min(r for _, r in found) >= 0.9, pr


def test_traffic_scene_from_a_close_guess_uses_the_projection():
    s = sim("traffic", 1, init_rot_deg=1.0, init_trans_m=0.05)
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    assert ext.hypothesis in ("initial guess", "bearings")
    pr = object_precision_recall(s, ext.indices)
    assert all(p >= 0.98 and r >= 0.9 for p, r in pr.values()), pr


def _wall(depth_m: float, half_w_m: float, half_h_m: float, step_m: float) -> np.ndarray:
    """A vertical grid of points facing the lidar at ``depth_m`` ahead (lidar frame)."""
    y, z = np.meshgrid(
        np.arange(-half_w_m, half_w_m, step_m), np.arange(-half_h_m, half_h_m, step_m)
    )
    return np.stack([np.full(y.size, depth_m), y.ravel(), z.ravel()], 1)


def _candidate(label: int, index: np.ndarray, pts: np.ndarray, solid_sr: float) -> Candidate:
    c = pts[index].mean(axis=0)
    return Candidate("f", label, index, c, c / np.linalg.norm(c), solid_sr, 2.0)


def test_two_clusters_that_cover_the_mask_alike_are_dropped_with_the_reason():
    """A car-sized cluster at 10 m and one twice its size at 20 m project onto the same mask:
    nothing tells them apart, so the observation is dropped and the note says why."""
    cam = _camera()
    T = make_T(R_OPTICAL, np.zeros(3))
    near, far = _wall(10.0, 1.0, 0.6, 0.05), _wall(20.0, 2.0, 1.2, 0.1)
    pts = np.concatenate([near, far])
    uv, _ = cam.project(near @ R_OPTICAL.T)
    mask = np.zeros((480, 640), bool)
    mask[
        int(uv[:, 1].min()) : int(uv[:, 1].max()) + 1, int(uv[:, 0].min()) : int(uv[:, 0].max()) + 1
    ] = True
    view = MaskView(mask_summary("f", "car", mask, cam), mask)
    solid = view.summary.solid_angle_sr
    cands = [
        _candidate(0, np.arange(len(near)), pts, solid),
        _candidate(1, np.arange(len(near), len(pts)), pts, solid),
    ]
    out = choose([view], {"f": cands}, None, [T], cam, {"f": pts}, {"f": None}, {"f": 0.0},
                 ExtractionConfig())  # fmt: skip
    assert out.chosen == [None]
    assert any("ambiguous" in n and "10.0 m" in n and "20.0 m" in n for n in out.notes), out.notes
    # the same scene without the far cluster: chosen
    out = choose([view], {"f": cands[:1]}, None, [T], cam, {"f": pts}, {"f": None}, {"f": 0.0},
                 ExtractionConfig())  # fmt: skip
    assert out.chosen[0] is not None and out.chosen[0].label == 0


def test_an_object_with_too_few_returns_is_dropped_for_good():
    """A black car returns from its lights, plate and wheels only: its returns cover a third of
    its mask, its scan lines end inside it. Dropped, with the reason, and settled."""
    cam = _camera()
    T = make_T(R_OPTICAL, np.zeros(3))
    car = _wall(10.0, 1.0, 0.6, 0.05)
    uv, _ = cam.project(car @ R_OPTICAL.T)
    mask = np.zeros((480, 640), bool)
    mask[
        int(uv[:, 1].min()) : int(uv[:, 1].max()) + 1, int(uv[:, 0].min()) : int(uv[:, 0].max()) + 1
    ] = True
    view = MaskView(mask_summary("f", "car", mask, cam), mask)
    sparse = _candidate(0, np.arange(len(car)), car, 0.3 * view.summary.solid_angle_sr)
    out = choose([view], {"f": [sparse]}, None, [T], cam, {"f": car}, {"f": None}, {"f": 0.0},
                 ExtractionConfig())  # fmt: skip
    assert out.chosen == [None] and out.settled == {0}
    assert any("returns cover 30%" in n for n in out.notes), out.notes


def test_overlap_counts_points_past_a_border_the_mask_touches():
    """A lead car whose bumper is below the bottom edge: its points there are not outside."""
    cam = _camera()
    T = make_T(R_OPTICAL, np.zeros(3))
    car = _wall(5.0, 1.0, 1.0, 0.02) - [0.0, 0.0, 1.0]  # 0-2 m below the axis at 5 m
    mask = np.zeros((480, 640), bool)
    uv, _ = cam.project(car @ R_OPTICAL.T)
    inside = (uv[:, 1] < 480) & (uv[:, 1] >= 0)
    mask[int(uv[inside, 1].min()) :, int(uv[:, 0].min()) : int(uv[:, 0].max()) + 1] = True
    assert (uv[:, 1] >= 480).mean() > 0.1  # part of the car is beyond the bottom edge
    ov = overlap(car, mask, cam, T, 3)
    assert ov.inside > 0.98 and ov.coverage > 0.9
    mask[-1] = False  # a mask that stops short of the border: those points are outside
    assert overlap(car, mask, cam, T, 3).inside < 0.9


def test_track_of_a_parked_car_drops_the_cluster_in_the_next_lane():
    pts = [TrackPoint(k, 0.2 * k, np.array([10.0, 3.0, 0.0]) + 0.3 * k) for k in range(4)]
    pts.append(TrackPoint(9, 1.0, np.array([10.5, 0.0, 0.0])))
    bad, doubt = off_track(pts, static=True, tolerance_m=1.5)
    assert list(bad) == [9] and not doubt
    # two frames that disagree: neither can be blamed
    bad, doubt = off_track(pts[:1] + pts[-1:], static=True, tolerance_m=1.5)
    assert doubt and set(bad) == {0, 9}


def test_track_of_a_moving_car_needs_four_frames_to_blame_one():
    line = [TrackPoint(k, 0.1 * k, np.array([20.0 - 2.8 * k, 8.5, 0.0])) for k in range(4)]
    off = TrackPoint(7, 0.45, np.array([20.0 - 2.8 * 4.5, 1.0, 0.0]))
    bad, doubt = off_track([*line, off], static=False, tolerance_m=1.5)
    assert list(bad) == [7] and not doubt
    bad, doubt = off_track([*line[:2], off], static=False, tolerance_m=1.5)
    assert doubt


def _merge_reference(points, labels, max_gap_m, max_ratio):
    """The original quadratic merge (every cluster against every bigger one)."""
    from scipy.spatial import cKDTree

    uniq, counts = np.unique(labels[labels >= 0], return_counts=True)
    out = labels.copy()
    big = []
    for k in np.argsort(-counts, kind="stable"):
        lab, n = int(uniq[k]), int(counts[k])
        pts = points[labels == lab]
        target = next(
            (
                b
                for b, bn, tree in big
                if n <= max_ratio * bn
                and np.isfinite(tree.query(pts, distance_upper_bound=max_gap_m)[0]).any()
            ),
            None,
        )
        if target is None:
            if n >= 30:
                big.append((lab, n, cKDTree(pts)))
        else:
            out[out == lab] = target
    return out


def test_merge_fragments_matches_the_all_pairs_rule():
    rng = np.random.default_rng(3)
    centres = rng.uniform(-20, 20, (60, 3))
    sizes = rng.integers(3, 300, 60)
    pts = np.concatenate(
        [c + rng.normal(0, 0.3, (n, 3)) for c, n in zip(centres, sizes, strict=True)]
    )
    labels = np.repeat(np.arange(60), sizes)
    labels[rng.uniform(size=len(labels)) < 0.05] = -1
    got = merge_fragments(pts, labels, 0.4, 0.25)
    want = _merge_reference(pts, labels, 0.4, 0.25)
    assert np.array_equal(got, want)
    assert len(np.unique(got)) < len(np.unique(labels))  # something did merge


def test_scans_of_a_driving_car_are_aligned_metres_apart():
    """The ego vehicle drives 2.2 m between scans (KITTI raw's kept frames): each scan's pose
    is found by chained coarse-to-fine registration, and the parked target is found in each."""
    s = sim("car", 4, observer_step_m=2.2, object_static=True, n_frames=4)
    ext = extract_objects(s.dataset, s.T_cam_lidar_init)
    ref = s.T_world_lidar["000000"]
    for f in s.dataset.frames:
        T = ext.segmentation[f.stem].T_ref_lidar
        assert T is not None, f.stem
        truth = invert_T(ref) @ s.T_world_lidar[f.stem]
        assert np.linalg.norm(T[:3, 3] - truth[:3, 3]) < 0.1, (f.stem, T[:3, 3], truth[:3, 3])
    pr = object_precision_recall(s, ext.indices)
    assert all(p >= 0.98 and r >= 0.9 for p, r in pr.values()), pr


@pytest.fixture
def kitti_raw(shared_data):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import real_sets

    return real_sets


def test_real_frame_the_right_cars_among_many(kitti_raw):
    """KITTI raw frame 10: 20+ clusters in view (parked cars both sides, walls, trees, poles);
    from the nominal axes the dark hatchback gets its own points. The black car on the left
    returns from its lights, plate and wheels only (28% of its mask): dropped, and said why;
    with the rule off, the points chosen for it are its own."""
    ds, how = kitti_raw.load("kitti-raw-0926-0009", ["0000000010", "0000000012"])
    assert how["0000000010/dark-hatchback"] == "box_mask"
    ext = extract_objects(ds, None)
    assert len(ext.segmentation["0000000010"].candidates) >= 20
    p, r, *_ = kitti_raw.precision_recall(ds, ext.indices)[("0000000010", "dark-hatchback")]
    assert p >= 0.9 and r >= 0.85, (p, r)
    assert "returns cover" in ext.dropped[("0000000010", "left-black-car")]
    assert ("0000000010", "left-black-car") in ext.settled
    ext = extract_objects(ds, None, config=ExtractionConfig(min_return_ratio=0.0))
    p, r, *_ = kitti_raw.precision_recall(ds, ext.indices)[("0000000010", "left-black-car")]
    assert p >= 0.9 and r >= 0.85, (p, r)


def test_real_border_cut_object(kitti_raw):
    """KITTI raw frame 12: the dark hatchback 4.5 m ahead touches the bottom edge (GrabCut
    mask included); its points below the edge are kept, nothing else's."""
    ds, how = kitti_raw.load("kitti-raw-0926-0009", ["0000000012"])
    mask = ds.frames[0].masks["dark-hatchback"]
    assert mask[-1].any() and how["0000000012/dark-hatchback"] == "box_mask"
    ext = extract_objects(ds, None)
    p, r, n_sel, _ = kitti_raw.precision_recall(ds, ext.indices)[("0000000012", "dark-hatchback")]
    assert p >= 0.95 and r >= 0.9 and n_sel > 1000
