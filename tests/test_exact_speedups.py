"""Speedups that must not change a result: each is checked against the plain computation."""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial.transform import Rotation

from conftest import sim, truth_observations
from icpnp.config import ObjectiveConfig
from icpnp.geometry import invert_T, make_T, perturb_T_cam_lidar, transform_points
from icpnp.objects import choose
from icpnp.residuals import SilhouetteModel
from icpnp.residuals.coverage import CoverageTerm


def _plain_polish(T, quality, floor, steps_deg):
    """The coordinate ascent as first written: every turn judged in full, nothing kept."""
    best_T, best_q = T, quality(T)
    if len(best_q) == 0 or best_q.mean() <= 0.0:
        return T
    centre = invert_T(T)[:3, 3]
    spent = 1
    for step in steps_deg:
        improved = True
        while improved and spent < choose.POLISH_EVALUATIONS:
            improved = False
            for axis, sign in itertools.product(range(3), (1.0, -1.0)):
                turn = Rotation.from_rotvec(np.radians(step) * sign * np.eye(3)[axis]).as_matrix()
                R = turn @ best_T[:3, :3]
                cand = make_T(R, -R @ centre)
                q = quality(cand)
                spent += 1
                kept = bool(np.all(q[best_q >= floor] >= floor))
                if kept and q.mean() > best_q.mean() + choose.POLISH_GAIN:
                    best_T, best_q, improved = cand, q, True
                    break
    return best_T


def _toy_overlaps(n_frames: int, per_frame: int, seed: int):
    """Overlaps in [0, 1] of masks in frames: how close a turned bearing comes to its target
    (each mask's own width), quantised like pixel counts, so that plateaus and ties occur."""
    rng = np.random.default_rng(seed)
    n = n_frames * per_frame
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    R_true = Rotation.from_rotvec(np.radians(rng.uniform(-6, 6, 3))).as_matrix()
    b = a @ R_true.T
    width = np.radians(rng.uniform(2.0, 8.0, n))

    def q_all(T):
        c = np.clip(np.sum((a @ T[:3, :3].T) * b, axis=1), -1, 1)
        return np.floor(100 * np.exp(-((np.arccos(c) / width) ** 2))) / 100

    frames = [np.arange(k * per_frame, (k + 1) * per_frame) for k in range(n_frames)]
    judged = [0]

    def parts(T):
        q = q_all(T)
        for idx in frames:
            judged[0] += 1
            yield idx, q[idx]

    return q_all, parts, n, judged


def test_polish_takes_the_same_turns_as_judging_every_turn_in_full():
    saved = 0
    for seed in range(12):
        q_all, parts, n, judged = _toy_overlaps(6, 2, seed)
        T0 = make_T(np.eye(3), np.array([0.1, -0.2, 0.3]))
        for floor in (0.3, 0.6, np.inf):
            plain_calls = [0]

            def counted(T, q_all=q_all, plain_calls=plain_calls):
                plain_calls[0] += 1
                return q_all(T)

            want = _plain_polish(T0, counted, floor, choose.POLISH_STEPS_DEG)
            judged[0] = 0
            got = choose._polish(T0, parts, n, floor)
            assert np.array_equal(got, want), (seed, floor)
            saved += 6 * plain_calls[0] - judged[0]
    assert saved > 0  # frames left unjudged (turns refused early, rotations judged before)


def test_coverage_pairs_each_outline_sample_with_its_own_observations_nearest_point():
    s = sim("spread", 5, n_frames=4)
    obs = truth_observations(s)
    model = SilhouetteModel(obs, s.dataset.camera, ObjectiveConfig())
    term = next(t for t in model.problem(s.T_cam_lidar_true, coverage=True).terms
                if isinstance(t, CoverageTerm))  # fmt: skip
    for T in (s.T_cam_lidar_init, perturb_T_cam_lidar(s.T_cam_lidar_true, [3, -2, 1], [0.1] * 3)):
        uv, valid = s.dataset.camera.project(transform_points(T, term.points_lidar))
        uv = np.where(valid[:, None], uv, 0.0)
        uv[::7] = [3e9, -5e8]  # far-off projections are clipped, and stay their own
        vi = np.flatnonzero(valid & (term.obs_index != 1))  # observation 1 has no point
        has = np.zeros(len(obs), bool)
        has[term.obs_index[vi]] = True
        ok = has[term._outline_obs]
        got = term._nearest(uv, vi, ok)
        P = np.clip(uv, -1e7, 1e7)
        for m, k, j in zip(term._outline[ok], term._outline_obs[ok], got, strict=True):
            mine = vi[term.obs_index[vi] == k]
            d = np.linalg.norm(P[mine] - m, axis=1)
            assert term.obs_index[j] == k
            assert np.isclose(np.linalg.norm(P[j] - m), d.min(), rtol=1e-9, atol=1e-6)
