"""Calibrate every recording of a manifest on Dask distributed (``icpnp batch``).

``RESULTS`` holds:

- ``recordings/<id>/``: each recording's results folder, as ``icpnp calibrate --out`` writes it
  (``extrinsic.yaml``, ``report.json``, ``config.yaml``, ``report.html``; a FAIL result never
  replaces a PASS or WARN one: it goes to ``recordings/<id>/failed/``), plus ``batch.json``:
  the recording's row of the tables (and its warnings, a bug's traceback), written atomically
  when its task ends, and ``batch.attempts``: one line per start of its task in the last batch
  that ran it (worker, pid, time), which counts the attempts;
- ``results.parquet`` and ``results.csv``: one row per recording of the manifest
  (:data:`icpnp.fleet.summary.COLUMNS`), rebuilt from the ``batch.json`` files at the end;
- ``summary.html``: each rig's extrinsic over time and a table of every recording.

Each recording is one task calling :func:`icpnp.pipeline.run_calibration` on a worker; a task
never raises for a bad recording: it ends with a row whose ``status`` is

- ``done``: the calibration ran; its ``verdict`` (PASS, WARN or FAIL) says whether to use it;
- ``bad-input``: an :class:`~icpnp.errors.IcpnpError` (what ``icpnp calibrate`` exits 2 for:
  missing or corrupt files, bad options, data that cannot give a calibration), in ``error``;
- ``error``: any other exception (a bug), its type and message in ``error``;
- ``worker-died``: the worker running it died (killed, out of memory) each time it was tried:
  Dask reschedules a task whose worker dies, ``worker_retries`` times, then gives up. On the
  local cluster no more tasks are out than there are workers, so a worker's death is charged to
  the recording it was running only.

A FAIL verdict is a ``done`` recording (the calibration ran and says not to trust it, as
``icpnp calibrate`` exits 1), not a failed one: it is kept on resume. The batch's exit code is
0 whatever its recordings' outcomes.

Resume: ``batch.json`` marks a recording as finished; a rerun skips it when its calibration
inputs (path, reader options, init, method, config, set) are the manifest row's, unless
``force`` (rerun everything) or, for a row whose status is not ``done``, ``retry_failed``.
The data files themselves are not compared: after changing a recording in place, ``force``.

With a ``scheduler`` address the tasks run on that cluster's workers: they must have icpnp
installed and see the recordings and ``RESULTS`` at the same paths (a shared file system); the
scheduler's own ``distributed.scheduler.allowed-failures`` then bounds the retries.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
import traceback
import uuid
import warnings
from collections import deque
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from icpnp import __version__
from icpnp.dataset.files import atomic_write_text, check_output_folder
from icpnp.errors import ConfigError, IcpnpError
from icpnp.fleet.manifest import Manifest, Recording
from icpnp.geometry import (
    T_BODY_OPTICAL,
    invert_T,
    left_perturb,
    quat_xyzw_from_T,
    rpy_deg_from_R,
)

log = logging.getLogger(__name__)

RECORDINGS = "recordings"
"""Subfolder of RESULTS with one results folder per recording."""
ROW_FILE = "batch.json"
"""A recording's row, in its results folder: the resume marker."""
ATTEMPTS_FILE = "batch.attempts"
"""One line per start of a recording's task in the current batch (worker, pid, time)."""
DONE, BAD_INPUT, ERROR, WORKER_DIED = "done", "bad-input", "error", "worker-died"
STATUSES = (DONE, BAD_INPUT, ERROR, WORKER_DIED)
INSTALL_HINT = 'pip install "icpnp[fleet]"'
DEFAULT_WORKERS = 2
DEFAULT_WORKER_RETRIES = 2
"""Times a recording is started again after its worker died (then: ``worker-died``)."""
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of the local cluster's worker processes: one BLAS thread each, as the workers
already share the cores (benchmarks/batch_throughput.py measures it)."""
CONNECT_TIMEOUT_S = 20.0
_RPY = ("roll", "pitch", "yaw")


def require_fleet() -> Any:
    """The ``distributed`` module (and pyarrow importable), or a ConfigError naming the extra."""
    try:
        import distributed
        import pyarrow  # noqa: F401  (the tables need it; fail before any recording runs)
    except ImportError as err:
        name = (err.name or "").split(".")[0]
        if name in ("dask", "distributed", "pyarrow"):
            what = "pyarrow" if name == "pyarrow" else "dask[distributed]"
            raise ConfigError(f"icpnp batch needs {what}: {INSTALL_HINT}") from err
        raise ConfigError(f"{name or 'dask'} is installed but cannot be imported: {err}") from err
    return distributed


# -- the task: one recording, on a worker ---------------------------------------------------


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def camera_pose(T_cam_lidar: np.ndarray) -> np.ndarray:
    """(6,) the camera's pose in the lidar frame, as a mounting is measured: the position of
    the camera (x forward, y left, z up; metres), then the roll, pitch, yaw of its body frame
    (ROS ``camera_link``: x forward, y left, z up) in degrees, fixed axes x-y-z: extrinsic.yaml's
    ``camera_link_in_lidar`` (0 0 0 for an upright camera looking along lidar +x)."""
    T_lidar_camlink = invert_T(T_cam_lidar) @ invert_T(T_BODY_OPTICAL)
    return np.r_[T_lidar_camlink[:3, 3], rpy_deg_from_R(T_lidar_camlink[:3, :3])]


def camera_pose_sigmas(T_cam_lidar: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """(6,) standard deviations of :func:`camera_pose` (metres, then degrees), from the
    estimate's (6, 6) covariance (:attr:`~icpnp.quality.covariance.Uncertainty.covariance`:
    rotation about the lidar axes in radians, then translation in lidar axes in metres),
    propagated through a central-difference Jacobian.

    The covariance's own sigmas (``sigma_rpy_deg``) are about the lidar axes: for a camera
    looking sideways its "roll" sigma is that of the camera's pitch; these are the sigmas of the
    camera's own roll, pitch and yaw, and of its position (with the lever arm of a rotation).
    """
    T = np.asarray(T_cam_lidar, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    eps = 1e-6
    columns = []
    for k in range(6):
        pose = []
        for sign in (1.0, -1.0):
            d = np.zeros(6)
            d[k] = sign * eps
            w = R @ d[:3]  # the covariance's axes -> the left perturbation of T (camera axes)
            pose.append(camera_pose(left_perturb(T, np.r_[w, R @ d[3:] + np.cross(w, t)])))
        diff = pose[0] - pose[1]
        diff[3:] = (diff[3:] + 180.0) % 360.0 - 180.0  # an angle across +-180
        columns.append(diff / (2 * eps))
    J = np.stack(columns, axis=1)
    return np.sqrt(np.maximum(np.diag(J @ np.asarray(covariance, float) @ J.T), 0.0))


def result_columns(result: Any) -> dict[str, Any]:
    """The table columns of a :class:`~icpnp.result.CalibrationResult`.

    ``translation_*_m`` / ``quat_xyzw_*``: T_cam_lidar (the lidar origin in the camera optical
    frame, and the rotation). ``camera_*``: the camera's pose in the lidar frame
    (:func:`camera_pose`) and ``sigma_camera_*`` their standard deviations
    (:func:`camera_pose_sigmas`). ``sigma_*_deg`` / ``sigma_*_m``: the estimate's own sigmas, as
    extrinsic.yaml and the report give them (rotation about the lidar axes, translation in
    lidar axes).
    """
    T = np.asarray(result.T_cam_lidar, dtype=float)
    u = result.uncertainty
    edges = [o.edge_rms_px for o in result.observations if math.isfinite(o.edge_rms_px)]
    columns: dict[str, Any] = {
        "verdict": result.verdict,
        "reasons": "; ".join(result.verdict_reasons),
        "method": result.method,
        "converged": bool(result.converged),
        "n_observations": len(result.observations),
        "mean_iou": _finite(result.mean_iou),
        "mean_edge_rms_px": float(np.mean(edges)) if edges else None,
    }
    pose_names = [f"camera_{a}_m" for a in "xyz"] + [f"camera_{a}_deg" for a in _RPY]
    for names, values in (
        ([f"translation_{a}_m" for a in "xyz"], T[:3, 3]),
        ([f"quat_xyzw_{a}" for a in "xyzw"], quat_xyzw_from_T(T)),
        (pose_names, camera_pose(T)),
        ([f"sigma_{n}" for n in pose_names], camera_pose_sigmas(T, u.covariance)),
        ([f"sigma_{a}_deg" for a in _RPY], u.sigma_rpy_deg),
        ([f"sigma_{a}_m" for a in "xyz"], u.sigma_xyz_m),
    ):
        columns |= dict(zip(names, values, strict=True))
    for stage in ("read", "extraction", "solve"):
        columns[f"{stage}_s"] = result.timings_s.get(stage)
    return {k: (float(v) if isinstance(v, np.floating) else v) for k, v in columns.items()}


def base_row(recording: Recording, status: str) -> dict[str, Any]:
    """A row's columns that come from the manifest, and its status."""
    return {
        "id": recording.id,
        "rig": recording.rig,
        "time": recording.time,
        "time_s": recording.time_s,
        "path": str(recording.path),
        "status": status,
        "icpnp_version": __version__,
    }


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):  # called outside a worker (a test, a debugger)
        return f"local:{os.getpid()}"


def _note_attempt(folder: Path, worker: str) -> int:
    """Append this start to ``batch.attempts``; returns the number of starts so far (this one
    included): a task whose worker died left its line, the retry adds one."""
    folder.mkdir(parents=True, exist_ok=True)
    line = json.dumps({"worker": worker, "pid": os.getpid(), "started_utc": _now()})
    with open(folder / ATTEMPTS_FILE, "a", encoding="utf-8") as fh:
        fh.write(line + "\n")
    return len(read_attempts(folder))


def read_attempts(folder: Path) -> list[dict[str, Any]]:
    """The starts ``batch.attempts`` records (none: an empty list)."""
    try:
        lines = (folder / ATTEMPTS_FILE).read_text(encoding="utf-8").splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        try:
            doc = json.loads(line)
        except ValueError:
            continue  # a line cut by the death of its writer
        if isinstance(doc, dict):
            out.append(doc)
    return out


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class _ThreadLog(logging.Handler):
    """Collects the WARNING and ERROR records of one thread (the task's) as one-line texts, so
    that a recording's warnings land in its row instead of on the worker's terminal."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.thread = threading.get_ident()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread == self.thread:
            self.lines.append(" ".join(record.getMessage().split()))


def calibrate_recording(recording: Recording, results_dir: str, report: bool) -> dict[str, Any]:
    """The task of one recording: calibrate it into ``RESULTS/recordings/<id>/``, write its row
    to ``batch.json`` (atomically) and return the row. Never raises for a bad recording: the
    failure is the row's ``status`` and ``error``."""
    from icpnp.pipeline import results_folder, run_calibration

    t0, cpu0 = time.perf_counter(), time.process_time()
    folder = Path(results_dir) / RECORDINGS / recording.id
    worker = _worker_address()
    row = base_row(recording, DONE) | {"worker": worker, "attempts": _note_attempt(folder, worker)}
    held = _ThreadLog()
    logging.getLogger("icpnp").addHandler(held)
    try:
        # numpy's RuntimeWarnings are noise on a worker's stderr (calibrate logs them at DEBUG)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = run_calibration(
                recording.path,
                folder,
                init=recording.init,
                method=recording.method,
                mounting=recording.mounting,
                start=recording.start,
                config_path=recording.config,
                config_changes=dict(recording.config_changes),
                dataset_format=recording.format,
                read_options=recording.read_options,
                report=report,
            )
        target = results_folder(folder, result.verdict)  # where the FAIL of a rerun went
        row |= result_columns(result)
        row["results_folder"] = target.relative_to(results_dir).as_posix()
    except IcpnpError as err:
        row |= {"status": BAD_INPUT, "error": f"{type(err).__name__}: {' '.join(str(err).split())}"}
    except Exception as err:  # a bug must cost one recording, not the batch
        row |= {"status": ERROR, "error": f"{type(err).__name__}: {' '.join(str(err).split())}"}
        row["traceback"] = traceback.format_exc(limit=20)
    finally:
        logging.getLogger("icpnp").removeHandler(held)
    row |= {"total_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}
    row |= {"finished_utc": _now(), "log": held.lines}
    row["inputs"] = recording.calibration_inputs()
    atomic_write_text(folder / ROW_FILE, json.dumps(row, indent=1, default=str))
    return row


# -- the batch: plan, run on the cluster, write the tables -----------------------------------


def read_row(results_dir: Path, recording: Recording) -> dict[str, Any] | None:
    """The row in a recording's ``batch.json``, or None (absent, unreadable, not this id's)."""
    path = results_dir / RECORDINGS / recording.id / ROW_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(doc, dict) and doc.get("id") == recording.id and doc.get("status") in STATUSES
    return doc if ok else None


def needs_run(row: dict[str, Any] | None, recording: Recording, force: bool, retry: bool) -> bool:
    """The resume rule: run a recording without a row, with a row of other inputs, with
    ``force``, or with a failed row (status not ``done``) and ``retry``."""
    if row is None or force or row.get("inputs") != recording.calibration_inputs():
        return True
    return retry and row.get("status") != DONE


class BatchProgress(Protocol):
    """What a batch tells its display (the CLI's progress bar)."""

    def planned(self, to_run: int, kept: int) -> None:
        """``to_run`` recordings will run; ``kept`` finished ones are kept (resume)."""

    def finished(self, row: dict[str, Any]) -> None:
        """One recording's task ended with ``row``."""


class _NoProgress:
    def planned(self, to_run: int, kept: int) -> None:
        pass

    def finished(self, row: dict[str, Any]) -> None:
        pass


@dataclass
class BatchOutcome:
    """What a batch did.

    Attributes:
        rows: every recording's row (manifest order), as written to the tables.
        ran: ids of the recordings run by this batch; kept: ids whose earlier row was kept.
        files: what was written: ``parquet``, ``csv``, ``summary`` -> path.
    """

    rows: list[dict[str, Any]]
    ran: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)


OUTPUT_NAMES = (RECORDINGS, "results.parquet", "results.csv", "summary.html")


def check_batch_output(out_dir: str | os.PathLike[str], manifest: Manifest) -> Path:
    """Refuse, before anything runs, an ``out_dir`` that cannot be written or whose outputs
    would replace the manifest or one of its inputs (:func:`check_output_folder`)."""
    inputs: list[Path | None] = [manifest.path]
    for r in manifest.recordings:
        o = r.read_options
        inputs += [r.path, r.init, r.config, o.camera, o.masks, o.boxes]
    return check_output_folder(out_dir, OUTPUT_NAMES, inputs)


@contextmanager
def connect(
    scheduler: str | None,
    workers: int = DEFAULT_WORKERS,
    worker_retries: int = DEFAULT_WORKER_RETRIES,
    worker_env: Mapping[str, str] | None = None,
) -> Iterator[Any]:
    """A Dask ``Client``: of the scheduler at ``scheduler`` (``tcp://host:8786``), or of an
    embedded local cluster of ``workers`` single-threaded worker processes on the loopback
    interface, whose scheduler gives up on a task after ``worker_retries`` + 1 worker deaths.

    Raises:
        ConfigError: the scheduler cannot be reached, or ``workers`` < 1.
    """
    distributed = require_fleet()
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, ValueError, TypeError) as err:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({err})") from None
        with client:
            yield client
        return
    if workers < 1 or worker_retries < 0:
        raise ConfigError(f"workers must be >= 1 and retries >= 0, got {workers}, {worker_retries}")
    with _quiet("distributed"):
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",  # the embedded cluster listens on the loopback interface only
            dashboard_address="127.0.0.1:0",
            silence_logs=logging.ERROR,
            scheduler_kwargs={"allowed_failures": worker_retries, "dashboard": False},
            env=dict(WORKER_ENV if worker_env is None else worker_env),
        )
        with cluster, distributed.Client(cluster, set_as_default=False) as client:
            yield client


@contextmanager
def _quiet(name: str) -> Iterator[None]:
    """Only errors from logger ``name`` while it runs: the embedded scheduler's and nannies'
    INFO/WARNING lines (workers starting, closing) are no news to someone running a batch."""
    logger = logging.getLogger(name)
    saved = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(saved)


def _lost_row(recording: Recording, folder: Path, err: BaseException) -> dict[str, Any]:
    """The row of a task that ended without its own: its workers died (KilledWorker) or Dask
    failed it otherwise. The attempts file says how often and where it was started."""
    from distributed import KilledWorker

    starts = read_attempts(folder)
    died = isinstance(err, KilledWorker)
    row = base_row(recording, WORKER_DIED if died else ERROR)
    row |= {
        "error": f"{type(err).__name__}: {' '.join(str(err).split())}",
        "worker": starts[-1].get("worker") if starts else None,
        "attempts": len(starts),
        "finished_utc": _now(),
        "inputs": recording.calibration_inputs(),
    }
    try:
        atomic_write_text(folder / ROW_FILE, json.dumps(row, indent=1, default=str))
    except OSError as write_err:
        log.error("%s was not written (%s)", folder / ROW_FILE, write_err)
    return row


def _filed(row: dict[str, Any], recording: Recording) -> dict[str, Any]:
    """``row`` filed under the manifest's id, rig, time and path (a kept row's may have been
    edited in the manifest since: they do not change the calibration)."""
    return row | {k: v for k, v in base_row(recording, "").items() if k in _FILING}


_FILING = ("id", "rig", "time", "time_s", "path")


def _run_tasks(
    client: Any,
    pending: list[Recording],
    out: Path,
    report: bool,
    progress: BatchProgress,
    in_flight: int | None,
) -> dict[str, dict[str, Any]]:
    """Run one task per recording and collect the rows as the tasks end.

    ``in_flight``: at most this many tasks are submitted at a time (None: all at once). Dask
    hands a task to a worker as soon as it is submitted and, when a worker dies, counts the
    death against every task the worker held; with no more tasks out than worker threads, a
    worker holds only the recording it runs, so a death is blamed on that recording alone.
    """
    from distributed import as_completed

    queue = deque(pending)
    futures: dict[Any, Recording] = {}

    def submit_next() -> Any:
        rec = queue.popleft()
        key = f"icpnp-calibrate-{rec.id}-{uuid.uuid4().hex[:8]}"
        fut = client.submit(
            calibrate_recording, rec, str(out), report, key=key, pure=False, retries=0
        )
        futures[fut] = rec
        return fut

    first = [submit_next() for _ in range(min(len(queue), in_flight or len(queue)))]
    running = as_completed(first, loop=client.loop)
    rows: dict[str, dict[str, Any]] = {}
    for fut in running:
        rec = futures.pop(fut)
        if queue:
            running.add(submit_next())
        if fut.status == "finished":
            row = fut.result()
        else:
            try:
                err = fut.exception()
            except Exception as cancelled:  # a cancelled future raises its CancelledError
                err = cancelled
            row = _lost_row(rec, out / RECORDINGS / rec.id, err)
        rows[rec.id] = row
        progress.finished(row)
        fut.release()
    return rows


def run_batch(
    manifest: Manifest,
    out_dir: str | os.PathLike[str],
    *,
    workers: int = DEFAULT_WORKERS,
    scheduler: str | None = None,
    worker_retries: int = DEFAULT_WORKER_RETRIES,
    worker_env: Mapping[str, str] | None = None,
    force: bool = False,
    retry_failed: bool = False,
    report: bool = True,
    progress: BatchProgress | None = None,
) -> BatchOutcome:
    """Calibrate the manifest's recordings that need it, then write the tables and summary.

    Args:
        manifest: the recordings (:func:`~icpnp.fleet.manifest.read_manifest`).
        out_dir: RESULTS (checked before anything runs).
        workers: worker processes of the local cluster (not with ``scheduler``).
        scheduler: address of a running Dask scheduler; None: a local cluster.
        worker_retries: restarts of a recording after its worker died (local cluster).
        worker_env: environment of the local workers (None: :data:`WORKER_ENV`).
        force: rerun every recording; retry_failed: rerun those whose status is not done.
        report: write each recording's report.html (the slowest part of a small run).
        progress: told the plan and each finished row.

    Raises:
        ConfigError: no dask/pyarrow (names the extra), an unreachable scheduler.
        DatasetError: ``out_dir`` cannot be written, or would replace an input.
    """
    from icpnp.fleet.summary import write_outputs

    require_fleet()
    # absolute: the workers of a cluster have their own working directories
    out = check_batch_output(out_dir, manifest).resolve()
    shown = progress or _NoProgress()
    earlier = {r.id: read_row(out, r) for r in manifest.recordings}
    pending = [r for r in manifest.recordings if needs_run(earlier[r.id], r, force, retry_failed)]
    shown.planned(len(pending), len(manifest.recordings) - len(pending))
    rows: dict[str, dict[str, Any]] = {}
    if pending:
        with connect(scheduler, workers, worker_retries, worker_env) as client:
            out.mkdir(parents=True, exist_ok=True)  # (not before: an unreachable scheduler)
            for rec in pending:
                folder = out / RECORDINGS / rec.id
                (folder / ATTEMPTS_FILE).unlink(missing_ok=True)  # a fresh count of starts
                # a rerun replaces the row first: if it is cut off, the next run redoes it
                # rather than keep a done row over a half-rewritten folder
                (folder / ROW_FILE).unlink(missing_ok=True)
            in_flight = None if scheduler else workers  # a cluster of our own: one each
            rows = _run_tasks(client, pending, out, report, shown, in_flight)
    final = [_filed(rows.get(r.id) or earlier[r.id] or {}, r) for r in manifest.recordings]
    files = write_outputs(out, manifest, final)
    ran = [r.id for r in pending]
    return BatchOutcome(final, ran, [r.id for r in manifest.recordings if r.id not in ran], files)
