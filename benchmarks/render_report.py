"""Render the demo's report.html with headless Chromium into docs/report.png (the README picture).

The demo scenario (``icpnp demo``: the paper's scene, seed 0) is simulated and calibrated in a
temporary folder, its report is screenshot at 1280 px wide, cropped to the top of the page (the
verdict, the numbers and the first frame's pictures), downscaled and posterized so that the PNG
stays small (< 300 KB)::

    python benchmarks/render_report.py                   # writes docs/report.png
    python benchmarks/render_report.py --keep /tmp/demo  # also keeps the results folder
    python benchmarks/render_report.py --rig             # writes docs/rig_report.png

``--rig``: the rig report of the simulated 3-camera rig of ``benchmarks/rig.py`` (seed 0; the
right camera with one frame), calibrated from the scenario's guesses.

Needs Chromium (Debian: ``apt-get install chromium``); nothing is fetched from the network.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from icpnp.dataset.files import atomic_write_bytes
from icpnp.pipeline import run_calibration
from icpnp.simulate import named_scenario, simulate
from icpnp.simulate.writer import write_simulation

ROOT = Path(__file__).resolve().parents[1]


def screenshot(html: Path, png: Path, width: int, height: int, profile: Path) -> None:
    """Screenshot ``html`` (a local file) at ``width`` x ``height`` CSS pixels into ``png``."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("chromium is not installed (Debian: apt-get install chromium)")
    cmd = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--hide-scrollbars",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        f"--window-size={width},{height}",
        f"--screenshot={png}",
        html.resolve().as_uri(),
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=180)


def shrink(img: np.ndarray, crop_px: int, width_px: int, levels_step: int) -> bytes:
    """Crop the top ``crop_px`` rows, resize to ``width_px`` wide, posterize, encode as PNG."""
    top = img[:crop_px]
    h = round(top.shape[0] * width_px / top.shape[1])
    small = cv2.resize(top, (width_px, h), interpolation=cv2.INTER_AREA).astype(np.int32)
    q = levels_step
    poster = np.clip(small // q * q + q // 2, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", poster, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        sys.exit("cannot encode the PNG")
    return bytes(buf.tobytes())


def rig_report(folder: Path, seed: int) -> str:
    """Calibrate benchmarks/rig.py's simulated rig and write its rig report into ``folder``;
    returns the rig's verdict."""
    import dataclasses

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import rig as bench  # benchmarks/rig.py: its scene and cameras
    from icpnp.report.rig import write_rig_report
    from icpnp.rig import CameraLink, calibrate_rig

    scene = dataclasses.replace(bench.SCENE, images=True)
    sim = simulate(scene, seed=seed, rig={"right": bench.T_RIGHT_LEFT, "side": bench.T_SIDE_LEFT})
    right, side = sim.views["right"], sim.views["side"]
    datasets = {
        "left": dataclasses.replace(sim.dataset, T_cam_lidar_reference=sim.T_cam_lidar_true),
        "right": dataclasses.replace(right.dataset, frames=right.dataset.frames[:1]),
        "side": side.dataset,
    }
    inits = {"left": sim.T_cam_lidar_init, "right": right.T_cam_lidar_init,
             "side": side.T_cam_lidar_init}  # fmt: skip
    rig = calibrate_rig(datasets, [CameraLink("right", "left", bench.T_RIGHT_LEFT)], inits)
    inputs = {"data": f"simulated 3-camera rig (benchmarks/rig.py, seed {seed})"}
    write_rig_report(folder, rig, datasets, inputs, {n: n for n in datasets})
    return rig.verdict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "report.png")
    ap.add_argument("--keep", type=Path, help="Also copy the demo's folder here.")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--crop", type=int, default=1520, help="Rows kept from the top, CSS px.")
    ap.add_argument("--width", type=int, default=1000, help="Width of the PNG, px.")
    ap.add_argument("--posterize", type=int, default=12, help="Colour level step (1 = none).")
    ap.add_argument("--rig", action="store_true", help="The rig report (docs/rig_report.png).")
    args = ap.parse_args()
    if args.rig and args.out == ROOT / "docs" / "report.png":
        args.out = ROOT / "docs" / "rig_report.png"
    out = args.out.resolve()
    if args.rig:
        with tempfile.TemporaryDirectory(prefix="icpnp-render-") as tmp:
            verdict = rig_report(Path(tmp), args.seed)
            shot = Path(tmp) / "shot.png"
            screenshot(Path(tmp) / "report.html", shot, 1280, 1400, Path(tmp) / "profile")
            img = cv2.imread(str(shot))
            if img is None:
                sys.exit(f"chromium wrote no screenshot to {shot}")
            blob = shrink(img, min(args.crop, img.shape[0]), args.width, max(args.posterize, 1))
            atomic_write_bytes(out, blob)
        print(f"rig verdict {verdict}; wrote {out} ({len(blob) / 1024:.0f} KB)")
        return
    with tempfile.TemporaryDirectory(prefix="icpnp-render-") as tmp:
        os.chdir(tmp)  # the report names the data by the relative path the demo uses
        demo = Path("icpnp-demo")
        data = write_simulation(simulate(named_scenario("paper"), seed=args.seed), demo / "sim")
        result = run_calibration(data, demo / "result", init=demo / "sim" / "init.yaml")
        shot = Path(tmp) / "shot.png"
        screenshot(demo / "result" / "report.html", shot, 1280, 2400, Path(tmp) / "profile")
        img = cv2.imread(str(shot))
        if img is None:
            sys.exit(f"chromium wrote no screenshot to {shot}")
        blob = shrink(img, args.crop, args.width, max(args.posterize, 1))
        atomic_write_bytes(out, blob)
        if args.keep:
            shutil.copytree(demo, args.keep, dirs_exist_ok=True)
    print(f"verdict {result.verdict}; wrote {out} ({len(blob) / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
