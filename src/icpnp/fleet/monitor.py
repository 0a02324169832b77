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
from pathlib import Path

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
from icpnp.dataset.types import Dataset, Frame, ReadOptions
from icpnp.errors import CalibrationError, ConfigError, DatasetError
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
        index: the window's number; ``first_stem`` .. ``last_stem``: its frames, ``n_frames``
            of them.
        time_s: its last frame's time from the recording's first frame, seconds;
            ``first_time_s``: its first frame's.
        n_observations: the observations it was solved with.
        verdict: PASS / WARN / FAIL, or :data:`SKIPPED`; ``reasons``: why (FAIL, WARN, SKIPPED).
        T_cam_lidar: (4, 4) its estimate (None when skipped).
        sigmas: (6,) sigmas on the covariance's axes (roll, pitch, yaw deg; x, y, z m).
        full: calibrated from the start (the first window, or one after
            ``monitor.reacquire_after_windows`` failed windows) rather than warm from the
            previous window.
        timings_s: finding the objects of its new frames and solving it.
    """

    index: int
    first_stem: str
    last_stem: str
    n_frames: int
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
        reference_given: ``T_reference`` was given (else: the first good window's; the
            identity when no window was good).
        skipped: why frames were not used (a chunk that could not be read, a frame without a
            time), at most :data:`MAX_SKIPPED_KEPT` of them; ``n_skipped``: how many in all.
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
    skipped: list[str] = field(default_factory=list)
    n_skipped: int = 0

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


MAX_SKIPPED_KEPT = 100
"""Reasons for skipped frames a monitor result keeps (their count is kept in full)."""


@dataclass
class _Clock:
    """Frame times from the recording's first frame: the timestamps, or (with ``period_s``) the
    frame's place in the recording times ``period_s``. Whether timestamps are used is decided
    at the first frame: without ``period_s`` and without a timestamp there, a clear error at
    once; a later frame without one is skipped (None) rather than ending the run."""

    period_s: float | None
    t0_ns: int | None = None
    started: bool = False

    def time_of(self, frame: Frame, position: int, where: object) -> float | None:
        if self.period_s is not None:
            return position * self.period_s
        if frame.timestamp_ns is None:
            if not self.started:
                raise ConfigError(
                    f"{where}: frame '{frame.stem}' has no timestamp; give the frame period "
                    "(--frame-period-s)"
                )
            return None
        if self.t0_ns is None:
            self.t0_ns = frame.timestamp_ns
        self.started = True
        return (frame.timestamp_ns - self.t0_ns) * 1e-9


@dataclass
class _Skips:
    """Why frames were not used, the first :data:`MAX_SKIPPED_KEPT` reasons and the count."""

    reasons: list[str] = field(default_factory=list)
    count: int = 0

    def add(self, reason: str) -> None:
        log.warning("%s", reason)
        self.count += 1
        if len(self.reasons) < MAX_SKIPPED_KEPT:
            self.reasons.append(reason)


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
    first, last, n = held[0].stem, held[-1].stem, len(held)
    t_first, t_last = held[0].time_s, held[-1].time_s
    if result is None:
        return WindowResult(
            index, first, last, n, t_last, t_first, n_obs, SKIPPED, [why or ""], None, None,
            full, timings,
        )  # fmt: skip
    u = result.uncertainty
    sig = np.r_[u.sigma_rpy_deg, u.sigma_xyz_m] if u is not None else np.full(6, np.nan)
    return WindowResult(
        index,
        first,
        last,
        n,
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
            "%s: this reader cannot list its frames, so the recording is read whole (memory "
            "grows with it: split a long bag, or write its frames in the icpnp folder layout)",
            path,
        )
    held: deque[_Held] = deque()
    windows: list[WindowResult] = []
    T_cur = None if T_init is None else np.asarray(T_init, float)
    full_pending: list[tuple[Frame, float]] = []  # frames (with scans) for a whole calibration
    need_full, failed_in_row = True, 0
    clock = _Clock(frame_period_s)
    skips = _Skips()
    camera: Camera | None = None
    frames_read, t_last = 0, 0.0
    place = dict(zip(stream.stems, stream.positions, strict=True))
    for part in stream.parts(mcfg.every_frames):
        t0 = time.perf_counter()
        try:
            chunk = stream.read(part)
        except DatasetError as err:  # one bad file does not end hours of monitoring
            skips.add(f"{err}; frames {part[0]}..{part[-1]} skipped")
            continue
        camera = camera or chunk.camera
        chunk, times = _timed(chunk, clock, place, skips, mcfg.frame_observations)
        frames_read += len(chunk.frames)
        if times:
            t_last = times[-1]
        if need_full:
            # the first window (or one after failures): a whole calibration of its frames
            full_pending = (full_pending + list(zip(chunk.frames, times, strict=True)))[
                -mcfg.window_frames :
            ]
            del chunk
            if len(full_pending) < mcfg.window_frames:
                continue
            row, result, held = _full_window(
                len(windows), full_pending, T_cur, mounting, cfg, camera, stream.path, say
            )
            row.timings_s["full_s"] = time.perf_counter() - t0
            windows.append(row)
            if result is not None and result.verdict != "FAIL":
                T_cur, need_full, full_pending, failed_in_row = result.T_cam_lidar, False, [], 0
            # else: slide on, the next chunk completes the window with its newest frames
            continue
        assert T_cur is not None
        new = _chunk_observations(chunk, T_cur, close)
        t_extract = time.perf_counter() - t0
        held.extend(
            [
                _Held(f.stem, t, new.get(f.stem, []))
                for f, t in zip(chunk.frames, times, strict=True)
            ]
        )
        while len(held) > mcfg.window_frames:
            held.popleft()
        del chunk  # the scans go: only the window's observations stay
        if not held:
            continue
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
            T_cur, failed_in_row = result.T_cam_lidar, 0
        elif why is None or (result is None and len(obs) >= mcfg.min_window_observations):
            failed_in_row += 1  # a FAIL or a failed solve (not a window short of objects)
            if failed_in_row >= mcfg.reacquire_after_windows:
                log.warning(
                    "%s: %d windows in a row failed by t = %.1f s; calibrating from the start "
                    "again",
                    path,
                    failed_in_row,
                    row.time_s,
                )
                need_full, held = True, deque()
    if camera is None or not windows:
        reason = f" ({skips.reasons[0]})" if skips.reasons else ""
        raise CalibrationError(
            f"{path}: fewer usable frames ({frames_read}) than one window "
            f"({mcfg.window_frames}){reason}"
        )
    return _finish(windows, reference, cfg, frames_read, t_last, t_start, camera, str(path), skips)


def _timed(
    chunk: Dataset, clock: _Clock, place: dict[str, int], skips: _Skips, n_objects: int
) -> tuple[Dataset, list[float]]:
    """The chunk's frames that have a time, each with at most ``n_objects`` masks, and their
    times (a function of its own: no frame outlives it in the caller's locals)."""
    timed = []
    for f in chunk.frames:
        t = clock.time_of(f, place[f.stem], chunk.root)
        if t is None:
            skips.add(f"{chunk.root}: frame '{f.stem}' has no timestamp; skipped")
        else:
            timed.append((f, t))
    kept = dataclasses.replace(chunk, frames=[f for f, _ in timed])
    return choose_frame_objects(kept, n_objects), [t for _, t in timed]


def _full_window(
    index: int,
    frames: list[tuple[Frame, float]],
    T_cur: FloatArray | None,
    mounting: str | None,
    cfg: CalibrationConfig,
    camera: Camera,
    root: Path,
    say: Callable[[str], None],
) -> tuple[WindowResult, CalibrationResult | None, deque[_Held]]:
    """A whole calibration of a window's frames (from ``T_cur`` or the mounting, far starts
    included): its row, its result (None when it failed) and the window's held observations."""
    say(f"window {index}: calibrating {len(frames)} frames from the start")
    with_masks = [f for f, _ in frames if f.masks]
    result, why = None, None
    obs: list[Observation] = []
    if not with_masks:
        why = "no frame of the window has a mask"
    else:
        dataset = Dataset(camera, with_masks, root)
        try:
            result, obs = calibrate_observed(
                dataset,
                T_cur,
                start=None,
                mounting=mounting if T_cur is None else None,
                config=replace(cfg, quality=replace(cfg.quality, bootstrap_samples=0)),
            )
        except CalibrationError as err:
            why = str(err)
        del dataset
    by_stem: dict[str, list[Observation]] = {f.stem: [] for f, _ in frames}
    for o in obs:
        by_stem.setdefault(o.frame, []).append(o)
    held = deque(_Held(f.stem, t, by_stem[f.stem]) for f, t in frames)
    return _window_row(index, list(held), result, why, True, {}), result, held


def _finish(
    windows: list[WindowResult],
    reference: FloatArray | None,
    cfg: CalibrationConfig,
    frames_read: int,
    duration_s: float,
    t_start: float,
    camera: Camera,
    source: str,
    skips: _Skips,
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
        skips.reasons,
        skips.count,
    )


__all__ = ["SKIPPED", "MonitorResult", "WindowResult", "monitor"]
