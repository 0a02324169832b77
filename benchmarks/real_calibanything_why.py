"""Why do CalibAnything's frames fit their SAM masks 2.4x worse than the expected error?
(issue #11 item 3; benchmarks/real_calibanything.py shows the 2.4x.)

Measured here, each under the sample's reference extrinsic and under icpnp's own result:

1. **The masks' width.** The median silhouette edge residual (in units of its expected error)
   with every SAM mask eroded or dilated by 1-3 px. If SAM drew outlines systematically wide
   (or narrow), one of these fits clearly better than the masks as given.
2. **The hand-drawn boxes.** For the three vehicles with a fixture box (drawn by eye on the
   images, tests/fixtures/boxes), the masks' bounding boxes minus the boxes, per side.
3. **Per object.** The residual of each observation: does one vehicle carry it?
4. **Motion and timing.** Each sweep's timestamp field: when the object's points were measured
   in the sweep, and how far a vehicle moving 1 m/s (or 5 m/s) would carry the lidar in the
   time between the object's points and the sweep's middle, in pixels at the object.
5. **Signed offsets.** Mean signed distance of the edge points to the outline per side (left,
   right, top): a time offset or a motion shifts both sides of an object the same way, a too
   wide mask moves them apart.

Usage::

    python benchmarks/real_calibanything_why.py [--data ../shared/data/calibanything-ours]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path

import cv2
import numpy as np

from icpnp.calibrate import calibrate, dataset_observations
from icpnp.config import CalibrationConfig
from icpnp.dataset.types import Dataset
from icpnp.geometry import transform_points
from icpnp.objects import extract_objects, refine_with_extrinsic
from icpnp.quality import observation_report
from icpnp.silhouette import LEFT, RIGHT, TOP
from real_calibanything import VEHICLES, load

BOX_NAMES = {"1-004": "truck", "2-002": "dark-car", "2-001": "silver-car"}


def with_masks_grown(ds: Dataset, px: int) -> Dataset:
    """Every mask dilated (px > 0) or eroded (px < 0) by |px| pixels."""
    if px == 0:
        return ds
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(px) + 1, 2 * abs(px) + 1))
    op = cv2.dilate if px > 0 else cv2.erode
    frames = [
        dataclasses.replace(
            f, masks={n: op(m.astype(np.uint8), k).astype(bool) for n, m in f.masks.items()}
        )
        for f in ds.frames
    ]
    return dataclasses.replace(ds, frames=frames)


def observations(ds: Dataset, T: np.ndarray):
    cfg = CalibrationConfig()
    ext = extract_objects(ds, T, None, cfg.extraction)
    refine_with_extrinsic(ext, ds, T, cfg.extraction)
    return dataset_observations(ds, cfg, ext), ext


def side_offsets(obs, camera, T) -> dict[str, float]:
    """Mean signed distance (px, + outside the mask) of the edge points per kind."""
    out = {}
    uv, ok = camera.project(transform_points(T, obs.silhouette.points_lidar))
    d, _ = obs.field.signed_distance(uv[ok])
    kinds = obs.silhouette.kind[ok]
    for name, k in (("left", LEFT), ("right", RIGHT), ("top", TOP)):
        sel = kinds == k
        if sel.any():
            out[name] = float(np.mean(d[sel]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    here = Path(__file__).resolve().parents[1]
    ap.add_argument("--data", type=Path, default=here.parent / "shared/data/calibanything-ours")
    a = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    ds = load(a.data)
    T_ref = ds.T_cam_lidar_reference
    assert T_ref is not None
    T_icpnp = calibrate(ds, T_ref).T_cam_lidar
    print("1. median edge residual / expected, masks grown by k px (negative: eroded)\n")
    print("| k px | under the reference | under icpnp's result |")
    print("|---|---|---|")
    for k in (-3, -2, -1, 0, 1, 2, 3):
        g = with_masks_grown(ds, k)
        row = []
        for T in (T_ref, T_icpnp):
            obs, _ = observations(g, T)
            row.append(
                np.median([observation_report(o, ds.camera, T, 1.0).edge_rms_ratio for o in obs])
            )
        print(f"| {k:+d} | {row[0]:.2f}x | {row[1]:.2f}x |")
    print("\n2. SAM mask bounding box minus the hand-drawn box (x_min, y_min, x_max, y_max), px\n")
    boxes = json.loads((here / "tests/fixtures/boxes/calibanything-ours.json").read_text())
    for f in ds.frames:
        for n, m in f.masks.items():
            want = BOX_NAMES.get(n)
            box = next((b["box_px"] for b in boxes.get(f.stem, []) if b["name"] == want), None)
            if box is None:
                continue
            ys, xs = np.nonzero(m)
            diff = np.array([xs.min(), ys.min(), xs.max(), ys.max()]) - np.array(box)
            print(f"- {n} ({want}): {' '.join(f'{v:+d}' for v in diff)}")
    print("\n3-5. per observation, under the reference and under icpnp's result\n")
    print("| object | T | points | edge / expected | edge px | left / right / top signed px "
          "| sweep time of its points (ms) | 1 m/s over that, px |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for label, T in (("reference", T_ref), ("icpnp", T_icpnp)):
        obs, ext = observations(ds, T)
        frames = {f.stem: f for f in ds.frames}
        for o in obs:
            rep = observation_report(o, ds.camera, T, 1.0)
            f = frames[rep.frame]
            stamps = f.cloud.field("timestamp")
            idx = ext.indices.get((rep.frame, rep.object))
            t_ms, px = float("nan"), float("nan")
            if stamps is not None and idx is not None:
                t = np.asarray(stamps, float)
                t_obj = float(np.median(t[idx]) - 0.5 * (t.min() + t.max()))
                t_ms = 1e3 * t_obj
                depth = float(np.median(transform_points(T, f.cloud.points[idx])[:, 2]))
                px = ds.camera.fx * abs(t_obj) * 1.0 / depth
            offs = side_offsets(o, ds.camera, T)
            sides = " / ".join(
                f"{offs.get(k, float('nan')):+.1f}" for k in ("left", "right", "top")
            )
            print(
                f"| {rep.frame}/{rep.object} | {label} | {rep.n_points} "
                f"| {rep.edge_rms_ratio:.2f}x | {rep.edge_rms_px:.1f} | {sides} "
                f"| {t_ms:+.1f} | {px:.2f} |"
            )
    print(f"\nvehicles: {VEHICLES}")


if __name__ == "__main__":
    main()
