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

``--monitor DRIVE``: ``icpnp monitor``'s page (docs/monitor.png) for a simulated drive folder
(``icpnp simulate-drive``, or one of ``benchmarks/monitor_knock.py``'s), the truth of its
``truth.yaml`` drawn as a dashed line, started from its ``init.yaml`` (or the truth perturbed
by 2 deg / 5 cm).

``--summary``: ``icpnp batch``'s summary.html (docs/summary.png) of a small simulated fleet:
two vans, six recordings each a day apart (the demo scene, seeds 0-11), the second van's camera
bumped by 1.5 deg of yaw after its third day, one recording of each van corrupt or FAIL.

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


def monitor_page(drive: Path, folder: Path) -> str:
    """Monitor a simulated drive and write its monitor.html (with the truth) into ``folder``;
    returns its changes, described."""
    import yaml

    from icpnp.dataset.extrinsic import read_extrinsic
    from icpnp.fleet.monitor import monitor
    from icpnp.fleet.monitor_files import write_monitor
    from icpnp.geometry import perturb_T_cam_lidar
    from icpnp.quality.covariance import error_lidar_axes

    doc = yaml.safe_load((drive / "truth.yaml").read_text())
    before = np.array(doc["T_cam_lidar_before"])
    after = np.array(doc["T_cam_lidar_after"])
    knock = doc.get("knock_time_s")
    init = drive / "init.yaml"
    T_init = (
        read_extrinsic(init)
        if init.is_file()
        else perturb_T_cam_lidar(before, (2.0, -2.0, 2.0), (0.05, -0.05, 0.05))
    )
    res = monitor(drive, T_init=T_init)

    def rel(T: np.ndarray) -> np.ndarray:
        e = error_lidar_axes(T, res.T_reference)
        return np.r_[np.degrees(e[:3]), e[3:]]

    t_end = res.windows[-1].time_s
    if knock is None:
        truth = [(0.0, rel(before)), (t_end, rel(before))]
    else:
        k = float(knock)
        truth = [(0.0, rel(before)), (k, rel(before)), (k, rel(after)), (t_end, rel(after))]
    write_monitor(folder, res, truth)
    return "; ".join(c.describe() for c in res.detection.changes) or "no change"


def fleet_summary(folder: Path) -> str:
    """Write a small simulated fleet and run ``icpnp batch`` on it; returns the counts."""
    import yaml

    from icpnp.fleet.batch import run_batch
    from icpnp.fleet.manifest import read_manifest

    rows = []
    for van in (1, 2):
        for day in range(6):
            seed = 6 * (van - 1) + day
            # one mounting per van (no per-seed jitter); van 2's camera turns 1.5 deg of yaw
            yaw = -1.0 + (1.5 if van == 2 and day >= 3 else 0.0)
            cfg = named_scenario(
                "demo", images=False, mount_jitter=(0.0, 0.0), camera_rpy_deg=(0.5, 4.0, yaw)
            )
            sim = simulate(cfg, seed=seed)
            data = write_simulation(sim, folder / f"van{van}-day{day}")
            if van == 1 and day == 4:  # a corrupt recording: its camera file truncated
                (data / "camera.yaml").write_text("image_width: 640\nimage_he")
            row = {
                "id": f"van{van}-day{day}",
                "path": str(data),
                "init": str(data.parent / "init.yaml"),
                "rig": f"van-{van}",
                "time": f"2026-12-{10 + day:02d}T09:00:00",
            }
            if van == 2 and day == 1:  # too little data: one frame
                row["max_frames"] = 1
            rows.append(row)
    manifest = folder / "manifest.yaml"
    manifest.write_text(yaml.safe_dump({"recordings": rows}, sort_keys=False))
    outcome = run_batch(read_manifest(manifest), folder / "results", workers=2, report=False)
    counts: dict[str, int] = {}
    for row in outcome.rows:
        key = str(row.get("verdict") or row["status"])
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))


def _summary_page(tmp: Path) -> tuple[Path, str]:
    return tmp / "results" / "summary.html", fleet_summary(tmp)


def _monitor_page(drive: Path, tmp: Path) -> tuple[Path, str]:
    return tmp / "monitor.html", monitor_page(drive, tmp)


def _rig_page(tmp: Path, seed: int) -> tuple[Path, str]:
    return tmp / "report.html", f"rig verdict {rig_report(tmp, seed)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "report.png")
    ap.add_argument("--keep", type=Path, help="Also copy the demo's folder here.")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--crop", type=int, default=1520, help="Rows kept from the top, CSS px.")
    ap.add_argument("--width", type=int, default=1000, help="Width of the PNG, px.")
    ap.add_argument("--posterize", type=int, default=12, help="Colour level step (1 = none).")
    ap.add_argument("--rig", action="store_true", help="The rig report (docs/rig_report.png).")
    ap.add_argument("--monitor", type=Path, help="A simulated drive: docs/monitor.png.")
    ap.add_argument("--summary", action="store_true", help="A fleet batch: docs/summary.png.")
    args = ap.parse_args()
    pages = {  # option: (default picture, page maker -> (page, what it found), height)
        "summary": ("summary.png", lambda tmp: _summary_page(tmp), 1500),
        "monitor": ("monitor.png", lambda tmp: _monitor_page(args.monitor.resolve(), tmp), 1100),
        "rig": ("rig_report.png", lambda tmp: _rig_page(tmp, args.seed), 1400),
    }
    chosen = [k for k in pages if getattr(args, k)]
    if chosen:
        name, make, height = pages[chosen[0]]
        if args.out == ROOT / "docs" / "report.png":
            args.out = ROOT / "docs" / name
        with tempfile.TemporaryDirectory(prefix="icpnp-render-") as tmp:
            page, found = make(Path(tmp))
            shot = Path(tmp) / "shot.png"
            screenshot(page, shot, 1280, height, Path(tmp) / "profile")
            img = cv2.imread(str(shot))
            if img is None:
                sys.exit(f"chromium wrote no screenshot to {shot}")
            blob = shrink(img, min(args.crop, img.shape[0]), args.width, max(args.posterize, 1))
            atomic_write_bytes(args.out.resolve(), blob)
        print(f"{found}; wrote {args.out} ({len(blob) / 1024:.0f} KB)")
        return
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
