"""Render the demo's report.html with headless Chromium into docs/report.png (the README picture).

The demo scenario (``icpnp demo``: the paper's scene, seed 0) is simulated and calibrated in a
temporary folder, its report is screenshot at 1280 px wide, cropped to the top of the page (the
verdict, the numbers and the first frame's pictures), downscaled and posterized so that the PNG
stays small (< 300 KB)::

    python benchmarks/render_report.py                   # writes docs/report.png
    python benchmarks/render_report.py --keep /tmp/demo  # also keeps the results folder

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "report.png")
    ap.add_argument("--keep", type=Path, help="Also copy the demo's folder here.")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--crop", type=int, default=1520, help="Rows kept from the top, CSS px.")
    ap.add_argument("--width", type=int, default=1000, help="Width of the PNG, px.")
    ap.add_argument("--posterize", type=int, default=12, help="Colour level step (1 = none).")
    args = ap.parse_args()
    out = args.out.resolve()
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
