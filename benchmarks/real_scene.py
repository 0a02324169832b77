"""The scene stage (issue #13) on real sets: objects only against objects + scene, and where the
scene's own minimum lies.

The real-scenes issue (#11) is not done: icpnp's extraction does not yet give the right object
points on these sets from a far start. As issue #13 allows, the objects here are given: each
observation's points are those of its scan inside its mask under the reference, the largest 3D
part (``real_sets.object_points``, the scoring helper). That uses the reference to choose the
points, so the objects-only figures are better than icpnp would get alone; the scene stage
never sees the reference (its depth edges are the whole scan's, minus ground and these points).

Per set and start (the reference itself, and the reference turned 2 deg and shifted 5 cm per
axis with random signs, seeds 0-2):

- ``objects``: icpnp's solve on the given object points (``start="given"``);
- ``scene``: the scene stage from there (what ``icpnp calibrate`` does by default), and its
  status (refined, or why not);
- ``scene only``: the scene rows alone solved from the reference (no object rows, no gate):
  where the whole-scan edges' own minimum lies, the floor under the stage on this set.

Usage::

    python benchmarks/real_scene.py [--sets kitti-raw-0926-0009 kitti360-seq3000] [--seeds 3]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

import real_sets
from icpnp.calibrate import solve
from icpnp.config import CalibrationConfig
from icpnp.errors import IcpnpError
from icpnp.geometry import perturb_T_cam_lidar, pose_error
from icpnp.observations import Observation, make_observation
from icpnp.scene import refine_scene
from icpnp.scene.refine import scene_alone
from icpnp.silhouette import ScanGeometry


def observations(ds: Any, cfg: CalibrationConfig) -> list[Observation]:
    T_ref = ds.T_cam_lidar_reference
    out = []
    for f in ds.frames:
        ground = real_sets.ground_of(f)
        geometry = ScanGeometry.from_cloud(f.cloud)
        ring = f.cloud.field("ring")
        for name, mask in f.masks.items():
            idx = real_sets.object_points(f.cloud.points, mask, ds.camera, T_ref, ground)
            if len(idx) >= 30:
                out.append(
                    make_observation(
                        f.stem,
                        name,
                        f.cloud.points[idx],
                        mask,
                        ds.camera,
                        geometry,
                        ring=ring[idx] if ring is not None else None,
                        bottom_edges=cfg.objective.bottom_edges,
                    )
                )
    return out


def scene_only(ds: Any, obs: list[Observation], cfg: CalibrationConfig) -> np.ndarray:
    """The scene rows alone, coarse to fine, from the reference."""
    return scene_alone(ds, obs, ds.T_cam_lidar_reference, cfg)


def err(T: np.ndarray, T_ref: np.ndarray) -> str:
    e = pose_error(T, T_ref)
    return f"{e.rotation_deg:.2f}°, {100 * e.translation_m:.1f} cm"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", nargs="*", default=["kitti-raw-0926-0009", "kitti360-seq3000"])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    cfg = CalibrationConfig()
    print(
        "| set | start | objects | scene stage | status | sharp edges matched (chance) "
        "| joint answer (used or not) | its move from the objects' |"
    )
    print("|---|---|---|---|---|---|---|---|")
    floors = []
    for name in args.sets:
        ds, _ = real_sets.load(name)
        T_ref = ds.T_cam_lidar_reference
        obs = observations(ds, cfg)
        starts = [("reference", T_ref)]
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            starts.append(
                (
                    str(seed),
                    perturb_T_cam_lidar(
                        T_ref, rng.choice([-1.0, 1.0], 3) * 2.0, rng.choice([-1.0, 1.0], 3) * 0.05
                    ),
                )
            )
        for label, T0 in starts:
            t0 = time.perf_counter()
            try:
                res = solve(obs, ds.camera, T0, config=cfg, start="given")
            except IcpnpError as exc:
                print(f"| {name} | {label} | failed: {exc} | | | | | |")
                continue
            t1 = time.perf_counter()
            out = refine_scene(ds, obs, res.T_cam_lidar, cfg, res.mask_dilation_px or 0.0)
            t2 = time.perf_counter()
            joint = out.T_joint if out.T_joint is not None else out.T_cam_lidar
            print(
                f"| {name} | {label} | {err(res.T_cam_lidar, T_ref)} "
                f"| {err(out.T_cam_lidar, T_ref)} | {out.status} "
                f"| {100 * out.support_after:.0f}% of {out.n_judged} "
                f"({100 * out.chance:.0f}%) "
                f"| {err(joint, T_ref)} | {err(joint, res.T_cam_lidar)} |",
                flush=True,
            )
            _ = (t1 - t0, t2 - t1)
        floors.append((name, err(scene_only(ds, obs, cfg), T_ref)))
    print("\n| set | scene rows alone, from the reference |\n|---|---|")
    for name, e in floors:
        print(f"| {name} | {e} |")


if __name__ == "__main__":
    main()
