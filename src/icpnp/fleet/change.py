"""Change detection on a series of calibrations: when did the camera move on its mount, by how
much, about which axis.

Each window's estimate is compared with a baseline (the median of the first windows, or a given
reference) on six axes, rotation about the lidar axes (roll, pitch, yaw, degrees) and
translation in them (x, y, z, metres), the axes of the calibration's covariance. The departure
on each axis is standardised by the window's own sigma (with a floor added in quadrature: a
window's estimate also moves with the objects it happened to see) and fed to a two-sided CUSUM
(Page 1954): ``S+ = max(0, S+ + w z - k)``, ``S- = max(0, S- - w z - k)``, with each ``z``
clipped to ``cusum_clip_sigma``. Overlapping windows share frames, so their departures are
correlated: the sum of n windows that each share half their frames varies like that of 2n
independent ones. Each is weighed ``w = sqrt(every / window)``, the variance of the sum is then
that of independent windows, and the threshold means the same whatever the overlap. A change
is flagged when a sum exceeds ``h``: a departure of a few sigmas that persists over windows,
never one wild window.

The baseline is the median of the first ``baseline_windows`` windows, growing with later ones
once they are ``2 * baseline_windows`` windows old and while no sum is above ``h / 2`` (up to
``baseline_pool_windows``), and its own error counts in ``z``
(with the median of its windows' variances: one weak window does not blind the detector).
A change's onset is the window after the sum last stood at zero, and its size the new baseline
minus the old (or the mean departure from the onset to the alarm when the recording ends
first). After a change the baseline is taken again from the windows that start after the alarm,
so a second knock is found as well.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from icpnp.config import MonitorConfig

FloatArray = NDArray[np.float64]

AXES = ("roll", "pitch", "yaw", "x", "y", "z")
UNITS = ("deg", "deg", "deg", "m", "m", "m")


@dataclass(frozen=True)
class Change:
    """A detected change of the extrinsic.

    Attributes:
        axis: the axis whose CUSUM raised the alarm (``roll`` .. ``z``).
        alarm_window / alarm_time_s: the window that raised it and its time.
        onset_window / onset_time_s: the first window of the change (after the sum last stood
            at zero), and its (last frame's) time; ``onset_after_s``: the first frame's time of
            the window used before it (NaN when there is none): the change happened between
            the two (a window that holds only a few frames after it may not move the sums).
        size: the change on ``axis`` (degrees or metres); ``size_sigma``: the same in sigmas.
        sizes: the change on all six axes (degrees, degrees, degrees, m, m, m).
        settled: the sizes are the new baseline minus the old (the windows after the change
            gave one); else the mean departure from the onset to the alarm (the recording
            ended first).
    """

    axis: str
    alarm_window: int
    alarm_time_s: float
    onset_window: int
    onset_after_s: float
    onset_time_s: float
    size: float
    size_sigma: float
    sizes: tuple[float, float, float, float, float, float]
    settled: bool = True

    @property
    def unit(self) -> str:
        return UNITS[AXES.index(self.axis)]

    def describe(self) -> str:
        """One line: when, how much, which axis."""
        digits = 3 if self.unit == "deg" else 4
        when = (
            f"between t = {self.onset_after_s:.1f} and {self.onset_time_s:.1f} s"
            if np.isfinite(self.onset_after_s)
            else f"by t = {self.onset_time_s:.1f} s"
        )
        return (
            f"{self.axis} changed by {self.size:+.{digits}f} {self.unit} "
            f"({self.size_sigma:+.1f} sigma) {when} (flagged at t = {self.alarm_time_s:.1f} s"
            + ("" if self.settled else "; size from the windows up to the flag")
            + ")"
        )

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "sizes": list(self.sizes), "unit": self.unit}


@dataclass
class Detection:
    """The detector's state over the series (per window) and the changes it found.

    Attributes:
        baseline: (n, 6) the baseline each window is compared with (NaN while it is taken).
        z: (n, 6) standardised departures; ``cusum_pos`` / ``cusum_neg``: (n, 6) the sums.
        changes: the changes found, in order.
    """

    baseline: FloatArray
    z: FloatArray
    cusum_pos: FloatArray
    cusum_neg: FloatArray
    changes: list[Change]


def detect_changes(
    times_s: FloatArray,
    values: FloatArray,
    sigmas: FloatArray,
    valid: NDArray[np.bool_],
    cfg: MonitorConfig,
    reference: FloatArray | None = None,
    first_times_s: FloatArray | None = None,
) -> Detection:
    """Run the detector over a series of windows (see the module docstring).

    Args:
        times_s: (n,) each window's time (its last frame's).
        values: (n, 6) each window's estimate on the six axes (degrees, metres), relative to any
            fixed extrinsic.
        sigmas: (n, 6) their standard deviations.
        valid: (n,) windows to use (a FAIL window or one not calibrated is skipped).
        cfg: allowance, threshold, floors and the number of baseline windows.
        reference: (6,) a known baseline on the same axes (the fleet's last good calibration),
            used until the first change; None: the median of the first
            ``cfg.baseline_windows`` valid windows, grown with the later ones as the module
            docstring says, its own error counted in ``z``.
        first_times_s: (n,) each window's first frame's time: after a change, the new baseline
            is taken only from windows that start after the window that flagged it (a window
            that straddles the change mixes both extrinsics). None: ``times_s``.
    """
    n = len(times_s)
    starts = np.asarray(times_s if first_times_s is None else first_times_s, float)
    floor = np.array([cfg.sigma_floor_deg] * 3 + [cfg.sigma_floor_m] * 3)
    # overlapping windows share frames: n of them weigh as n * every / window independent ones
    share = min(1.0, cfg.every_frames / cfg.window_frames)
    weight = float(np.sqrt(share))
    base = np.full((n, 6), np.nan)
    z = np.full((n, 6), np.nan)
    s_pos = np.zeros((n, 6))
    s_neg = np.zeros((n, 6))
    found: list[dict[str, object]] = []
    k, h = cfg.cusum_drift_sigma, cfg.cusum_threshold_sigma
    fixed = None if reference is None else np.asarray(reference, float)
    pool: list[int] = []  # the windows the baseline is the median of
    after = -np.inf  # a new baseline's windows start after this time
    sp, sn = np.zeros(6), np.zeros(6)
    zero_pos = np.full(6, -1)  # the last window where each sum stood at zero
    zero_neg = np.full(6, -1)
    since: list[int] = []  # windows compared with the current baseline
    used: list[int] = []  # every window the detector used, in order
    sig = np.asarray(sigmas, float)
    usable = (
        np.asarray(valid, bool) & np.isfinite(values).all(axis=1) & np.isfinite(sig).all(axis=1)
    )
    current, var_base = np.zeros(6), np.zeros(6)
    for i in range(n):
        if not usable[i]:
            s_pos[i], s_neg[i] = sp, sn
            continue
        used.append(i)
        sd2 = sig[i] ** 2 + floor**2
        if fixed is None and len(pool) < cfg.baseline_windows:
            if starts[i] > after:  # not a window that straddles the last change
                pool.append(i)
                current, var_base = _baseline(values, sig, pool, floor, share)
                if len(pool) == cfg.baseline_windows:
                    sp, sn = np.zeros(6), np.zeros(6)
                    zero_pos[:] = i
                    zero_neg[:] = i
                    since = []
                    if found and found[-1]["new_baseline"] is None:
                        found[-1]["new_baseline"] = np.median(values[pool], axis=0)
            s_pos[i], s_neg[i] = sp, sn
            continue
        if fixed is not None:
            current, var_base = fixed, np.zeros(6)
        base[i] = current
        z[i] = (values[i] - current) / np.sqrt(sd2 + var_base)
        zc = weight * np.clip(z[i], -cfg.cusum_clip_sigma, cfg.cusum_clip_sigma)
        sp = np.maximum(0.0, sp + zc - k)
        sn = np.maximum(0.0, sn - zc - k)
        since.append(i)
        zero_pos[sp == 0] = i
        zero_neg[sn == 0] = i
        s_pos[i], s_neg[i] = sp, sn
        over = np.maximum(sp, sn)
        if over.max() <= h:
            # the baseline grows with the windows compared with it, each once it is
            # 2 * baseline_windows windows old, and not while a sum stands above h / 2: a
            # change has that long to build up before its windows join, and then they are a
            # minority of the median's for as long again
            if fixed is None and over.max() < h / 2:
                grown = len(pool)
                old_enough = len(since) - 2 * cfg.baseline_windows  # since[:old_enough] may join
                while len(pool) < cfg.baseline_pool_windows:
                    nxt = len(pool) - cfg.baseline_windows  # the windows join in their order
                    if nxt >= old_enough:
                        break
                    pool.append(since[nxt])
                if len(pool) > grown:
                    current, var_base = _baseline(values, sig, pool, floor, share)
                    if found and len(pool) <= SETTLE_POOLS * cfg.baseline_windows:
                        found[-1]["new_baseline"] = current  # the change's size, settling
            continue
        a = int(np.argmax(over))
        last_zero = zero_pos[a] if sp[a] >= sn[a] else zero_neg[a]
        span = [j for j in since if j > last_zero] or [i]
        before = max((j for j in used if j < span[0]), default=-1)
        found.append(
            {
                "axis": a,
                "alarm": i,
                "onset": span[0],
                "before": before,
                "old_baseline": current,
                "span_mean": np.mean(values[span], axis=0),
                "span_sigma": np.sqrt(np.median(sig[span] ** 2, axis=0)),
                "new_baseline": None,
            }
        )
        # a new baseline from the windows wholly after this one (the camera stays where it went)
        fixed, pool, after = None, [], float(times_s[i])
        sp, sn = np.zeros(6), np.zeros(6)
    changes = [_change(f, times_s, starts, floor) for f in found]
    return Detection(base, z, s_pos, s_neg, changes)


SETTLE_POOLS = 3
"""A change's size is the new baseline minus the old, the new one taken over up to this many
times ``baseline_windows`` windows after the change."""


def _baseline(
    values: FloatArray, sig: FloatArray, pool: list[int], floor: FloatArray, share: float
) -> tuple[FloatArray, FloatArray]:
    """The pool's median and that median's variance (1.57 sigma^2 / n, sigma^2 the median of
    the pool's variances, n the pool's independent windows)."""
    pool_sd2 = np.median(sig[pool] ** 2, axis=0) + floor**2
    return np.median(values[pool], axis=0), 1.57 * pool_sd2 / max(len(pool) * share, 1.0)


def _change(
    f: dict[str, object], times_s: FloatArray, starts: FloatArray, floor: FloatArray
) -> Change:
    """A found change: its size is the new baseline minus the old when the new one was taken,
    else the mean departure from the onset to the alarm."""
    a = int(f["axis"])  # type: ignore[call-overload]
    old = np.asarray(f["old_baseline"], float)
    new = f["new_baseline"]
    sizes = (np.asarray(new, float) if new is not None else np.asarray(f["span_mean"])) - old
    sd = float(np.sqrt(np.asarray(f["span_sigma"], float)[a] ** 2 + floor[a] ** 2))
    before = int(f["before"])  # type: ignore[call-overload]
    onset = int(f["onset"])  # type: ignore[call-overload]
    alarm = int(f["alarm"])  # type: ignore[call-overload]
    return Change(
        axis=AXES[a],
        alarm_window=alarm,
        alarm_time_s=float(times_s[alarm]),
        onset_window=onset,
        onset_after_s=float(starts[before]) if before >= 0 else float("nan"),
        onset_time_s=float(times_s[onset]),
        size=float(sizes[a]),
        size_sigma=float(sizes[a] / sd),
        sizes=tuple(float(v) for v in sizes),  # type: ignore[arg-type]
        settled=new is not None,
    )


__all__ = ["AXES", "UNITS", "Change", "Detection", "detect_changes"]
