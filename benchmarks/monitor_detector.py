"""The change detector alone (:func:`icpnp.fleet.change.detect_changes`, default settings): how
big a knock must be to be found, how soon, and how often a steady drive raises a false alarm.

The monitor's windows are modelled as they are made: every frame adds an independent error, a
window's estimate is the mean over its ``window_frames`` frames (so windows that share frames
are correlated), its sigma is the right one, and a frame every second. A knock of ``s`` window
sigmas moves every frame after it. Two cases: the knock at t = 30 s, as in
``benchmarks/monitor_knock.py`` (the baseline is then the first 4 windows, 20 s of drive, and
its own error dilutes every departure), and the knock after 10 minutes of steady drive (the
baseline has grown). Convert sigmas to degrees with the windows' sigma of a real run
(``monitor_knock.py`` prints it: about 0.07 deg with the floor on its KITTI-like drive).

    python benchmarks/monitor_detector.py [--trials 500]
"""

from __future__ import annotations

import argparse

import numpy as np

from icpnp.config import MonitorConfig
from icpnp.fleet.change import detect_changes


def _series(
    rng: np.random.Generator,
    n_frames: int,
    knock_frame: int | None,
    size: float,
    cfg: MonitorConfig,
) -> tuple[np.ndarray, ...]:
    w, e = cfg.window_frames, cfg.every_frames
    sigma_frame = 1.0
    frames = rng.normal(0.0, sigma_frame, (n_frames, 6))
    sigma_window = sigma_frame / np.sqrt(w)
    if knock_frame is not None:
        frames[knock_frame:, 1] += size * sigma_window
    ends = np.arange(w - 1, n_frames, e)
    csum = np.vstack([np.zeros(6), np.cumsum(frames, axis=0)])
    values = (csum[ends + 1] - csum[ends + 1 - w]) / w
    sig = np.full(values.shape, sigma_window)
    return ends.astype(float), values, sig, (ends - w + 1).astype(float)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--steady-windows", type=int, default=200_000)
    args = ap.parse_args()
    cfg = MonitorConfig(sigma_floor_deg=0.0, sigma_floor_m=0.0)
    sizes = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 12.0)
    print(
        f"window {cfg.window_frames} frames every {cfg.every_frames}, k = "
        f"{cfg.cusum_drift_sigma:g}, h = {cfg.cusum_threshold_sigma:g}, clip "
        f"{cfg.cusum_clip_sigma:g}; {args.trials} trials per cell; a frame a second\n"
    )
    print("| knock, window sigmas | knock at 30 s: found within 30 s, median delay | "
          "after 10 min: found within 30 s, median delay |")  # fmt: skip
    print("|---|---|---|")
    for size in sizes:
        cells = []
        for knock_s in (30, 600):
            delays = []
            for trial in range(args.trials):
                rng = np.random.default_rng([trial, int(size * 10), knock_s])
                t, v, s, first = _series(rng, knock_s + 31, knock_s, size, cfg)
                det = detect_changes(t, v, s, np.ones(len(t), bool), cfg, None, first)
                after = [c.alarm_time_s - knock_s for c in det.changes if c.alarm_time_s >= knock_s]
                delays.append(after[0] if after else np.inf)
            d = np.array(delays)
            found = np.isfinite(d)
            med = f"{np.median(d[found]):.0f} s" if found.any() else "-"
            cells.append(f"{100 * found.mean():.0f}%, {med}")
        print(f"| {size:g} | {cells[0]} | {cells[1]} |")
    rng = np.random.default_rng(1)
    n_frames = args.steady_windows * cfg.every_frames
    alarms, done = 0, 0
    while done < n_frames:  # in drives of 10,000 windows (14 hours)
        n = min(50_000, n_frames - done)
        t, v, s, first = _series(rng, n, None, 0.0, cfg)
        alarms += len(detect_changes(t, v, s, np.ones(len(t), bool), cfg, None, first).changes)
        done += n
    hours = args.steady_windows * cfg.every_frames / 3600
    print(f"\nsteady: {alarms} false alarms in {args.steady_windows} windows ({hours:.0f} hours)")


if __name__ == "__main__":
    main()
