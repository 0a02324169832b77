"""Drift monitoring over a long recording (``icpnp monitor``): sliding windows of frames, each
calibrated, and a change detector on the series (:mod:`icpnp.fleet.change`).

The recording is read a chunk of ``every_frames`` frames at a time
(:func:`icpnp.dataset.readers.stream.stream_frames`). The first window is calibrated in full
(from ``--init`` or the mounting, far starts included). After it, each new chunk's objects are
found with the current extrinsic (so association in traffic uses the projection of the last
result) and turned into observations at once; the scans are then let go. A window is the
observations of the last ``window_frames`` frames; it is solved warm, from the previous
window's result (the fine solve only), and judged with the usual checks and covariance. Memory
therefore holds one chunk of scans and one window of observations, whatever the length of the
recording.

Every window's estimate, in the covariance's six axes relative to the reference (the first good
window, or ``reference``), and its sigmas go to the change detector.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from icpnp.calibrate import (
    _extract_if_needed,
    calibrate_observed,
    dataset_observations,
    solve,
)
from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.dataset.readers.stream import stream_frames
from icpnp.dataset.types import Dataset, ReadOptions
from icpnp.errors import CalibrationError, ConfigError
from icpnp.fleet.change import Detection, detect_changes
from icpnp.observations import Observation
from icpnp.quality.covariance import error_lidar_axes
from icpnp.result import CalibrationResult

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

SKIPPED = "SKIPPED"
"""The verdict of a window that was not calibrated (too few observations, or no solution)."""


@dataclass
class WindowResult:
    """One window's calibration.

    Attributes:
        index: the window's number; ``stems``: its frames.
        time_s: its last frame's time from the recording's first frame, seconds;
            ``first_time_s``: its first frame's.
        n_observations: the observations it was solved with.
        verdict: PASS / WARN / FAIL, or :data:`SKIPPED`; ``reasons``: why (FAIL, WARN, SKIPPED).
        T_cam_lidar: (4, 4) its estimate (None when skipped).
        sigmas: (6,) sigmas on the covariance's axes (roll, pitch, yaw deg; x, y, z m).
        full: calibrated from the start (the first window, or one after a failure) rather than
            warm from the previous window.
        timings_s: finding the objects of its new frames and solving it.
    """

    index: int
    stems: list[str]
    time_s: float
    first_time_s: float
    n_observations: int
    verdict: str
    reasons: list[str]
    T_cam_lidar: FloatArray | None = None
    sigmas: FloatArray | None = None
    full: bool = False
    timings_s: dict[str, float] = field(default_factory=dict)


@dataclass
class MonitorResult:
    """Every window, the series the detector saw and what it found.

    Attributes:
        windows: in order.
        T_reference: (4, 4) the extrinsic the values are measured from.
        values: (n, 6) each window's estimate relative to ``T_reference`` on the covariance's
            axes (degrees, metres); NaN for skipped windows.
        sigmas: (n, 6) their sigmas.
        detection: the change detector's state and changes.
        frames_read: frames decoded; ``duration_s``: the recording's time span read;
            ``wall_s``: the monitor's wall time.
        camera: the camera; ``source``: the recording.
        reference_given: ``T_reference`` was given (else: the first good window's).
    """

    windows: list[WindowResult]
    T_reference: FloatArray
    values: FloatArray
    sigmas: FloatArray
    detection: Detection
    frames_read: int
    duration_s: float
    wall_s: float
    camera: Camera
    source: str
    reference_given: bool = False
    config: CalibrationConfig = field(default_factory=CalibrationConfig)

    @property
    def realtime_factor(self) -> float:
        """Recording time per second of monitoring (above 1: faster than real time)."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


@dataclass
class _Held:
    """A frame of the current window: its time and observations (its scan is gone)."""

    stem: str
    time_s: float
    observations: list[Observation]


@dataclass
class _Clock:
    """Frame times from the recording's first frame: the timestamps, or (with ``period_s``, or
    for frames without one) the frame's index in the recording times ``period_s``."""

    period_s: float | None
    stride: int
    t0_ns: int | None = None
    count: int = 0

    def times(self, dataset: Dataset) -> list[float]:
        out = []
        for f in dataset.frames:
            index = self.count * self.stride
            self.count += 1
            if f.timestamp_ns is not None and self.period_s is None:
                if self.t0_ns is None:
                    self.t0_ns = f.timestamp_ns
                out.append((f.timestamp_ns - self.t0_ns) * 1e-9)
            elif self.period_s is not None:
                out.append(index * self.period_s)
            else:
                raise ConfigError(
                    f"{dataset.root}: frame '{f.stem}' has no timestamp; give the frame period "
                    "(--frame-period-s)"
                )
        return out


def choose_frame_objects(dataset: Dataset, n_max: int) -> Dataset:
    """Each frame with at most ``n_max`` of its masks: those wholly in view and big enough,
    the most varied in size and image position (:func:`icpnp.selection.choose_observations`).
    Frames left without a mask stay (they carry time), with no mask."""
    from icpnp.selection import choose_observations, rect_of_mask

    cam = dataset.camera
    frames = []
    for f in dataset.frames:
        rects = [rect_of_mask(f.stem, n, m) for n, m in f.masks.items() if m.any()]
        kept = set(choose_observations(rects, cam.width, cam.height, n_max).kept)
        masks = {n: m for n, m in f.masks.items() if (f.stem, n) in kept}
        frames.append(dataclasses.replace(f, masks=masks))
    return dataclasses.replace(dataset, frames=frames)


def _chunk_observations(
    dataset: Dataset, T_cam_lidar: FloatArray, cfg: CalibrationConfig
) -> dict[str, list[Observation]]:
    """The observations of a chunk's frames, their objects found with ``T_cam_lidar`` (the
    frames without a mask are left out)."""
    dataset = dataclasses.replace(dataset, frames=[f for f in dataset.frames if f.masks])
    if not dataset.frames:
        return {}
    # no re-selection of the points with T_cam_lidar (icpnp calibrate's refinement): after a
    # knock the current extrinsic is off, and points chosen to fit it would pull the windows
    # back towards it; the association (projection cue with a close guess) picks the clusters
    extraction = _extract_if_needed(dataset, T_cam_lidar, None, cfg)
    try:
        obs = dataset_observations(dataset, cfg, extraction)
    except CalibrationError as err:
        log.info("%s: no observation in frames %s (%s)", dataset.root, _span(dataset), err)
        return {}
    out: dict[str, list[Observation]] = {f.stem: [] for f in dataset.frames}
    for o in obs:
        out[o.frame].append(o)
    return out


def _span(dataset: Dataset) -> str:
    stems = [f.stem for f in dataset.frames]
    return f"{stems[0]}..{stems[-1]}" if stems else "(none)"


def _window_row(
    index: int,
    held: list[_Held],
    result: CalibrationResult | None,
    why: str | None,
    full: bool,
    timings: dict[str, float],
) -> WindowResult:
    n_obs = sum(len(h.observations) for h in held)
    stems = [h.stem for h in held]
    t_first, t_last = held[0].time_s, held[-1].time_s
    if result is None:
        return WindowResult(
            index, stems, t_last, t_first, n_obs, SKIPPED, [why or ""], None, None, full, timings
        )
    u = result.uncertainty
    sig = np.r_[u.sigma_rpy_deg, u.sigma_xyz_m] if u is not None else np.full(6, np.nan)
    return WindowResult(
        index,
        stems,
        t_last,
        t_first,
        n_obs,
        str(result.verdict),
        list(result.verdict_reasons),
        result.T_cam_lidar,
        sig,
        full,
        timings,
    )


def monitor(
    path: str | os.PathLike[str],
    *,
    format: str | None = None,
    options: ReadOptions | None = None,
    T_init: FloatArray | None = None,
    mounting: str | None = None,
    reference: FloatArray | None = None,
    config: CalibrationConfig | None = None,
    frame_period_s: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> MonitorResult:
    """Calibrate sliding windows over a recording and look for changes (module docstring).

    Args:
        path: the recording (a layout whose reader lists its frames is streamed).
        format, options: the reader and its options (masks, boxes, camera...).
        T_init / mounting: the first window's start (as ``icpnp calibrate``).
        reference: (4, 4) a known extrinsic the changes are measured from (the last good
            calibration); None: the first good window's.
        config: every section; ``config.monitor`` sets the windows and the detector.
        frame_period_s: time between frames when the recording has no timestamps (or to
            override them).
        progress: called with a short text per window.
    Raises:
        DatasetError: the recording cannot be read (named).
        ConfigError: a bad option, or frames without time and no ``frame_period_s``.
    """
    t_start = time.perf_counter()
    cfg = config or CalibrationConfig()
    mcfg = cfg.monitor
    say = progress or (lambda text: None)
    # warm windows: the fine solve from the previous result (no far-start coarse stage)
    warm = replace(cfg, default=replace(cfg.default, coarse_iterations=0))
    close = replace(cfg, extraction=replace(cfg.extraction, close_guess=True))
    stream = stream_frames(path, format, options, mcfg.stride)
    if not stream.streamed:
        log.warning(
            "%s: this reader cannot list its frames; the recording is read whole (bound it with "
            "--max-frames)",
            path,
        )
    held: deque[_Held] = deque()
    windows: list[WindowResult] = []
    T_cur = None if T_init is None else np.asarray(T_init, float)
    full_pending: list[tuple[Dataset, list[float]]] = []
    need_full = True
    clock = _Clock(frame_period_s, mcfg.stride)
    camera: Camera | None = None
    frames_read, t_last = 0, 0.0
    for chunk in stream.chunks(mcfg.every_frames):
        times = clock.times(chunk)
        chunk = choose_frame_objects(chunk, mcfg.frame_observations)
        frames_read += len(chunk.frames)
        camera = camera or chunk.camera
        if times:
            t_last = times[-1]
        t0 = time.perf_counter()
        if need_full:
            # the first window (or one after failures): a whole calibration of its frames
            full_pending.append((chunk, times))
            n = sum(len(c.frames) for c, _ in full_pending)
            if n < mcfg.window_frames:
                continue
            frames = [f for c, _ in full_pending for f in c.frames]
            ftimes = [t for _, ts in full_pending for t in ts]
            dataset = dataclasses.replace(
                full_pending[-1][0], frames=[f for f in frames if f.masks]
            )
            say(f"window {len(windows)}: calibrating {len(frames)} frames from the start")
            try:
                result, obs = calibrate_observed(
                    dataset,
                    T_cur,
                    start=None,
                    mounting=mounting if T_cur is None else None,
                    config=replace(cfg, quality=replace(cfg.quality, bootstrap_samples=0)),
                )
                why = None
            except CalibrationError as err:
                result, obs, why = None, [], str(err)
            by_stem: dict[str, list[Observation]] = {f.stem: [] for f in frames}
            for o in obs:
                by_stem.setdefault(o.frame, []).append(o)
            held = deque(
                _Held(f.stem, t, by_stem[f.stem]) for f, t in zip(frames, ftimes, strict=True)
            )
            while len(held) > mcfg.window_frames:
                held.popleft()
            row = _window_row(
                len(windows), list(held), result, why, True, {"full_s": time.perf_counter() - t0}
            )
            windows.append(row)
            if result is not None and result.verdict != "FAIL":
                T_cur, need_full, full_pending = result.T_cam_lidar, False, []
            else:  # slide on: the oldest chunk leaves, the next one completes the window
                full_pending = full_pending[1:]
            continue
        assert T_cur is not None
        new = _chunk_observations(chunk, T_cur, close)
        t_extract = time.perf_counter() - t0
        for f, t in zip(chunk.frames, times, strict=True):
            held.append(_Held(f.stem, t, new.get(f.stem, [])))
        while len(held) > mcfg.window_frames:
            held.popleft()
        del chunk  # the scans go: only the window's observations stay
        obs = [o for h in held for o in h.observations]
        t0 = time.perf_counter()
        result, why = None, None
        if len(obs) < mcfg.min_window_observations:
            why = f"{len(obs)} observations (< {mcfg.min_window_observations})"
        else:
            try:
                result = solve(obs, camera, T_cur, "default", start="given", config=warm)
            except CalibrationError as err:
                why = str(err)
        timings = {"extraction_s": t_extract, "solve_s": time.perf_counter() - t0}
        row = _window_row(len(windows), list(held), result, why, False, timings)
        windows.append(row)
        say(f"window {row.index}: t = {row.time_s:.1f} s, {row.n_observations} obs, {row.verdict}")
        if result is not None and result.verdict != "FAIL":
            T_cur = result.T_cam_lidar
    if camera is None or not windows:
        raise CalibrationError(
            f"{path}: fewer frames ({frames_read}) than one window ({mcfg.window_frames})"
        )
    return _finish(windows, reference, cfg, frames_read, t_last, t_start, camera, str(path))


def _finish(
    windows: list[WindowResult],
    reference: FloatArray | None,
    cfg: CalibrationConfig,
    frames_read: int,
    duration_s: float,
    t_start: float,
    camera: Camera,
    source: str,
) -> MonitorResult:
    good = [w for w in windows if w.T_cam_lidar is not None and w.verdict != "FAIL"]
    if reference is not None:
        T_ref = np.asarray(reference, float)
    elif good:
        T_ref = good[0].T_cam_lidar  # type: ignore[assignment]
    else:
        T_ref = np.eye(4)
    n = len(windows)
    values = np.full((n, 6), np.nan)
    sigmas = np.full((n, 6), np.nan)
    for i, w in enumerate(windows):
        if w.T_cam_lidar is not None and w.sigmas is not None:
            e = error_lidar_axes(w.T_cam_lidar, T_ref)
            values[i] = np.r_[np.degrees(e[:3]), e[3:]]
            sigmas[i] = w.sigmas
    valid = np.array([w.verdict in ("PASS", "WARN") for w in windows])
    times = np.array([w.time_s for w in windows])
    detection = detect_changes(
        times,
        values,
        sigmas,
        valid,
        cfg.monitor,
        np.zeros(6) if reference is not None else None,
        np.array([w.first_time_s for w in windows]),
    )
    return MonitorResult(
        windows,
        T_ref,
        values,
        sigmas,
        detection,
        frames_read,
        duration_s,
        time.perf_counter() - t_start,
        camera,
        source,
        reference is not None,
        cfg,
    )


__all__ = ["SKIPPED", "MonitorResult", "WindowResult", "monitor"]
