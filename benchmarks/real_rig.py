"""icpnp on the real rigs in ../shared/data: every camera of one lidar, camera by camera and
jointly where a camera-to-camera link is known (issue #12, multi-camera).

Rigs (boxes: the fixture boxes drawn by eye, tests/fixtures/boxes; each is an observation of
its own, as ``icpnp calibrate-rig --boxes``):

- ``kitti-raw-0926-0009``: image_00 (grey) and image_02 (colour), 8 frames; the link is KITTI's
  own stereo calibration (``--links dataset``: calib_cam_to_cam.txt, made without the lidar);
- ``sustech-3cam``: front, left, right, 3 frames; no link is known (each camera's calibration
  file is its own), so every camera is calibrated alone;
- ``nuscenes``: the six cameras of one mmdetection3d nuScenes sample (one sweep); no link.

``--reference-links`` gives the rigs without a known link (SUSTech, nuScenes) links from their
references' relative poses, as a rig's CAD would give them: it says what the joint solve makes
of a rig whose cameras are weak one by one, and it is NOT a calibration of the links (they come
from the references; only the rig's one pose to the lidar is estimated then).

Start: the nominal axes of each camera, the axis-aligned mounting nearest its reference (which
way the camera faces, no offset: what a user knows of a rig), from the default start. Errors
are against each set's reference (an estimate itself: SUSTech's right camera is visibly off).

Usage::

    python benchmarks/real_rig.py [--rigs kitti-raw-0926-0009 sustech-3cam nuscenes]
        [--box-masks]
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from pathlib import Path

import numpy as np

from icpnp.dataset.links import links_from_references
from icpnp.dataset.rigs import camera_folder_name, load_rig
from icpnp.dataset.types import ReadOptions
from icpnp.geometry import pose_error, rotation_angle_deg
from icpnp.methods.initialization import mounting_names, mounting_rotation
from icpnp.rig import calibrate_rig
from icpnp.verdict import FAIL

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
BOXES = ROOT / "tests" / "fixtures" / "boxes"

RIGS: dict[str, tuple[str, dict[str, str], bool]] = {
    # name: (path under DATA, camera -> fixture box file, use the dataset's stereo links)
    "kitti-raw-0926-0009": (
        "kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync",
        {
            "image_00": "kitti-raw-0926-0009-image_00.json",
            "image_02": "kitti-raw-0926-0009-image_02.json",
        },
        True,
    ),
    "sustech-3cam": (
        "sustech-3cam",
        {c: f"sustech-3cam-{c}.json" for c in ("front", "left", "right")},
        False,
    ),
    "nuscenes": (
        "mmdet3d-demo/nuscenes",
        {
            c: f"nuscenes-{c}.json"
            for c in (
                "CAM_FRONT",
                "CAM_FRONT_LEFT",
                "CAM_FRONT_RIGHT",
                "CAM_BACK",
                "CAM_BACK_LEFT",
                "CAM_BACK_RIGHT",
            )
        },
        False,
    ),
}


def nominal_mounting(T_ref: np.ndarray) -> str:
    """The axis-aligned mounting nearest the reference's rotation (no offset)."""
    return min(
        mounting_names(), key=lambda m: rotation_angle_deg(mounting_rotation(m), T_ref[:3, :3])
    )


def run(name: str, box_masks: bool, reference_links: bool = False) -> list[str]:
    path, files, stereo = RIGS[name]
    with tempfile.TemporaryDirectory() as tmp:
        for cam, f in files.items():  # a camera whose file holds no box: the source's own
            if any(json.loads((BOXES / f).read_text()).values()):
                (Path(tmp) / f"{camera_folder_name(cam)}.json").symlink_to(BOXES / f)
        data = load_rig(
            DATA / path, list(files), options=ReadOptions(box_masks=box_masks), boxes=tmp
        )
    refs = data.references
    mountings = {n: nominal_mounting(T) for n, T in refs.items() if T is not None}
    links = data.stereo_links if stereo else []
    if reference_links and not links:  # a CAD's camera-to-camera poses, emulated (see above)
        links = links_from_references(refs, 0.05, 0.002, "the references' relative poses")
    rig = calibrate_rig(data.datasets, links, mounting=mountings)
    rows = []
    for cam in files:
        ds, T_ref = data.datasets[cam], refs[cam]
        boxes = sum(len(f.masks) for f in ds.frames)
        cells = []
        for results in (rig.own, rig.cameras):
            r = results.get(cam)
            if r is None:
                cells.append("none")
                continue
            e = pose_error(r.T_cam_lidar, T_ref)
            cells.append(f"{e.rotation_deg:.2f} deg / {100 * e.translation_m:.1f} cm {r.verdict}")
        r = rig.cameras.get(cam)
        if r is not None:  # every failed check's code: the reason in short
            why = ", ".join(dict.fromkeys(c.code for c in r.checks if c.level == FAIL))
        else:
            why = rig.errors.get(cam, "")
        joint = cells[1] if links else "(no link)"
        rows.append(
            f"| {name} | {cam} | {mountings.get(cam)} | {boxes} | {cells[0]} | {joint} | "
            f"{why[:140]} |"
        )
    for e in rig.link_errors():
        rows.append(
            f"| {name} | link {e['link']} | | | | departs {e['rotation_deg']:.3f} deg / "
            f"{100 * e['translation_m']:.2f} cm ({e['sigmas']:.1f} sigmas) | |"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", nargs="+", default=list(RIGS), choices=list(RIGS))
    ap.add_argument("--box-masks", action="store_true", help="GrabCut masks of the boxes")
    ap.add_argument(
        "--reference-links",
        action="store_true",
        help="rigs without a known link get the references' relative poses as links",
    )
    a = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if not DATA.is_dir():
        raise SystemExit(f"{DATA}: the real samples are not here")
    print("| rig | camera | start | observations | camera by camera | joint | first reason |")
    print("|---|---|---|---|---|---|---|")
    for name in a.rigs:
        for row in run(name, a.box_masks, a.reference_links):
            print(row, flush=True)


if __name__ == "__main__":
    main()
