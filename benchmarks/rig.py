"""A simulated 3-camera rig: the joint solve against camera by camera, same trials.

One lidar (OS1-32) and three cameras of the KITTI preset (1242x375) on a car-sized robot, a car
target seen in 6 frames spread over 5-10 m:

- ``left``: the scenario's camera, sees every frame;
- ``right``: a stereo partner 0.54 m to the right of ``left`` (KITTI's baseline), the link
  ``T_right_left`` known (the stereo calibration) and used; it is the weak camera: only its
  first ``--weak-frames`` frames have masks (a camera whose segmenter found the target rarely);
- ``side``: turned 35 deg to the right, no link (it shares only the lidar): calibrated alone in
  both runs.

Every camera starts from the scenario's initial guess (45 deg off in roll, pitch and yaw,
0.5 m on each axis; the right camera from the same guess through the link). Each trial is
calibrated from the whole scans (extraction included) by :func:`icpnp.rig.calibrate_rig`,
which keeps each camera's own result (camera by camera) next to the rig's: the two are the
same observations, so the comparison is paired.

Printed: per camera, the median and 90th percentile of the rotation and translation errors,
and the verdicts, camera by camera and joint.

Usage::

    python benchmarks/rig.py --seeds 10 [--weak-frames 1] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
from typing import Any

import numpy as np

from icpnp.geometry import R_from_rpy_deg, make_T, pose_error
from icpnp.rig import CameraLink, calibrate_rig
from icpnp.simulate import simulate
from icpnp.simulate.scenario import ScenarioConfig

BASELINE_M = 0.54
T_RIGHT_LEFT = make_T(np.eye(3), [-BASELINE_M, 0.0, 0.0])
"""Right camera of a stereo pair: its optical centre 0.54 m along the left one's +x."""
T_SIDE_LEFT = make_T(R_from_rpy_deg([0.0, -35.0, 0.0]), [0.1, 0.0, -0.1])
"""Turned 35 deg to the right (about the optical y axis, which points down: its optical axis
is (0.57, 0, 0.82) in the left camera's frame, x to the right)."""
SCENE = ScenarioConfig(
    object="car",
    n_frames=6,
    path="spread",
    depth_range_m=(5.0, 10.0),
    lidar="os1-32",
    camera="kitti",
    images=False,
)


def trial(args: tuple[int, int]) -> list[tuple[str, str, float, float, str]]:
    seed, weak_frames = args
    sim = simulate(SCENE, seed=seed, rig={"right": T_RIGHT_LEFT, "side": T_SIDE_LEFT})
    right, side = sim.views["right"], sim.views["side"]
    datasets = {
        "left": sim.dataset,
        "right": dataclasses.replace(right.dataset, frames=right.dataset.frames[:weak_frames]),
        "side": side.dataset,
    }
    truth = {
        "left": sim.T_cam_lidar_true,
        "right": right.T_cam_lidar_true,
        "side": side.T_cam_lidar_true,
    }
    inits = {
        "left": sim.T_cam_lidar_init,
        "right": right.T_cam_lidar_init,
        "side": side.T_cam_lidar_init,
    }
    out: list[tuple[str, str, float, float, str]] = []
    try:
        rig = calibrate_rig(datasets, [CameraLink("right", "left", T_RIGHT_LEFT)], inits)
    except Exception as err:  # a trial that cannot run counts as a failure
        return [(n, k, np.nan, np.nan, f"error {err}") for n in datasets for k in ("own", "rig")]
    for name in datasets:
        for kind, results in (("own", rig.own), ("rig", rig.cameras)):
            r = results.get(name)
            if r is None:
                out.append((name, kind, np.nan, np.nan, "none"))
                continue
            e = pose_error(r.T_cam_lidar, truth[name])
            out.append((name, kind, e.rotation_deg, 100 * e.translation_m, r.verdict))
    return out


def _stats(v: list[float]) -> str:
    a = np.asarray(v, float)
    a = np.where(np.isfinite(a), a, np.inf)
    # "nearest": a trial without a result (inf) stays inf instead of turning the value to nan
    return f"{np.median(a):.2f} ({np.percentile(a, 90, method='nearest'):.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--weak-frames", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    jobs = [(a.first_seed + s, a.weak_frames) for s in range(a.seeds)]
    with mp.Pool(a.workers) as pool:
        rows = [r for trial_rows in pool.imap(trial, jobs) for r in trial_rows]
    print(
        f"{a.seeds} seeds, right camera with {a.weak_frames} frame(s); median (90th percentile)\n"
    )
    print("| camera | solve | rotation deg | translation cm | verdicts |")
    print("|---|---|---|---|---|")
    for name in ("left", "right", "side"):
        for kind in ("own", "rig"):
            sel = [r for r in rows if r[0] == name and r[1] == kind]
            verdicts: dict[str, Any] = {}
            for r in sel:
                verdicts[r[4]] = verdicts.get(r[4], 0) + 1
            label = "camera by camera" if kind == "own" else "joint"
            v = ", ".join(f"{k} {n}" for k, n in sorted(verdicts.items()))
            print(
                f"| {name} | {label} | {_stats([r[2] for r in sel])} | "
                f"{_stats([r[3] for r in sel])} | {v} |"
            )


if __name__ == "__main__":
    main()
