"""Does deskewing matter on each real set? (issue #11, item "real geometry")

Scans measured by a spinning lidar on a driving car are skewed: at 10.6 m/s KITTI raw's points at
the image edges are 6-12 px from where the camera saw them (benchmarks/deskew.py). Here, for
every observation of a real set (fixture masks, see real_sets.py), the object's points are
selected with the reference extrinsic (for scoring only) and the silhouette edge residual (in
units of its expected error) and the footprint-vs-mask IoU are computed under the reference,
from the scans as read and from the scans deskewed by ``extraction.deskew`` (ego motion from
registering consecutive scans; per-point time from the ``timestamp`` field or the azimuth). If
deskewing mattered at the objects, the residuals under the reference would drop.

What each set is: kitti-raw-0926-0009 is not motion compensated (10.6 m/s, frames 0.2 s apart);
kitti-odometry-04 already is (deskewing it again should change nothing or hurt); kitti360's
frames are 4-37 s apart in different places (no ego motion can be registered: left as read, and
said); sustech's PCDs have a timestamp field, frames 0.5 s apart.

Usage::

    python benchmarks/real_deskew.py [--sets kitti-raw-0926-0009 ...]
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

import real_sets
from icpnp.calibrate import dataset_observations
from icpnp.config import CalibrationConfig, ExtractionConfig
from icpnp.dataset.types import Dataset
from icpnp.objects import extract_objects, refine_with_extrinsic
from icpnp.objects.ego import deskew_dataset
from icpnp.quality import ObservationReport, observation_report


def residuals(ds: Dataset, T: np.ndarray) -> dict[tuple[str, str], ObservationReport]:
    """Each observation's report under ``T`` (points selected with ``T``, every object kept)."""
    cfg = CalibrationConfig(extraction=ExtractionConfig(min_return_ratio=0.0))
    ext = extract_objects(ds, T, None, cfg.extraction)
    refine_with_extrinsic(ext, ds, T, cfg.extraction)
    obs = dataset_observations(ds, cfg, ext)
    return {(o.frame, o.name): observation_report(o, ds.camera, T, 1.0) for o in obs}


def one_set(name: str) -> str:
    """Print the set's table; return its summary line."""
    ds, _ = real_sets.load(name)
    T = ds.T_cam_lidar_reference
    assert T is not None
    fixed, said = deskew_dataset(ds, ExtractionConfig(deskew=True))
    print(f"\n### {name}\n")
    for line in said:
        print(f"- {line}")
    n_fixed = sum("not deskewed" not in line for line in said)
    raw, desk = residuals(ds, T), residuals(fixed, T)
    both = sorted(set(raw) & set(desk))
    print("\n| observation | edge / expected raw | deskewed | IoU raw | deskewed |")
    print("|---|---|---|---|---|")
    for key in both:
        a, b = raw[key], desk[key]
        print(
            f"| {key[0]}/{key[1]} | {a.edge_rms_ratio:.2f}x | {b.edge_rms_ratio:.2f}x "
            f"| {a.iou:.2f} | {b.iou:.2f} |"
        )
    if not both:
        return f"| {name} | {n_fixed} / {len(said)} | - | - | - |"
    change = np.array([desk[k].edge_rms_ratio / raw[k].edge_rms_ratio for k in both])
    better = int(np.sum(change < 0.9))
    worse = int(np.sum(change > 1.1))
    return (
        f"| {name} | {n_fixed} / {len(said)} | {np.nanmedian(change):.2f} "
        f"| {better} / {worse} / {len(both)} "
        f"| {np.nanmedian([raw[k].edge_rms_ratio for k in both]):.2f}x |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sets", nargs="*", default=list(real_sets.SETS))
    a = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    rows = [one_set(name) for name in a.sets]
    print(
        "\n| set | scans deskewed | median of (edge residual deskewed / as read) "
        "| observations >10% better / >10% worse / all | median edge / expected, as read |"
    )
    print("|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
