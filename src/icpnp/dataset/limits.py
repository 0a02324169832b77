"""The bounded reader layer: every reader checks what a file asks for here, before allocating.

A file's header states sizes (points, fields, pixels, uncompressed bytes, array shapes) that a
reader would trust to allocate memory; a hostile or broken file can state anything. The rules:

- a claimed size is checked against the file's own length (a record count times the record size
  must fit in the bytes that are there; a compressed stream cannot expand more than its codec
  allows) and against the camera's image size (:mod:`icpnp.dataset.images`), and in any case
  against the caps below, before anything of that size is allocated;
- numbers from text (YAML, calibration files, pickles) are parsed with :func:`as_int` and
  :func:`as_float`: the right type (``true`` is not 1), finite, in range;
- a whole dataset may decode to at most :data:`MAX_DATASET_BYTES` (:func:`charge`), so that many
  small files that each decode to a large mask cannot add up to an unbounded amount.

Every violation is a :class:`~icpnp.errors.DatasetError` naming the file and the problem.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import math
import numbers
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from icpnp.errors import DatasetError

log = logging.getLogger(__name__)

MiB = 1 << 20

MAX_SCAN_POINTS = 10_000_000
"""Points one scan may hold (about 40 times a 128-beam lidar's sweep)."""
MAX_SCAN_BYTES = 128 * MiB
"""Bytes one scan's point records may take once decoded (10M points of x y z float32 fit)."""
MAX_FIELDS = 256
"""Fields (or values per point) one scan may declare."""
MAX_FIELD_COUNT = 4096
"""Values one field of a point may hold (PCD COUNT; PCL's largest descriptors hold 1980)."""
MAX_IMAGE_SIDE = 32768
"""Largest image width or height, pixels."""
MAX_IMAGE_PIXELS = 40_000_000
"""Largest image, pixels (a 40 Mpx camera; 8K video is 33 Mpx)."""
MAX_TEXT_BYTES = 16 * MiB
"""Largest YAML, JSON or calibration text file (real ones hold a few kB)."""
MAX_INFO_BYTES = 128 * MiB
"""Largest mmdetection3d info file (.pkl)."""
MAX_DATASET_BYTES = 512 * MiB
"""What all images, masks and scans of one dataset may take decoded, together."""
MAX_YAML_DEPTH = 32
"""Deepest nesting of YAML collections (icpnp's files nest 3 levels)."""
MAX_YAML_NODES = 100_000
"""Most YAML nodes a file may expand to, aliases counted at their expanded size."""
MAX_INT_DIGITS = 30
"""Longest integer a text file may write (Python refuses more than 4300 digits on its own)."""


def file_size(path: Path, what: str = "file") -> int:
    """The size of a regular file, bytes.

    Raises:
        DatasetError: missing, not a regular file, or unreadable.
    """
    try:
        st = path.stat()
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: no such file ({what} expected)") from err
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from err
    if not path.is_file():
        raise DatasetError(f"{path}: no such file (a folder or special file is there)")
    return st.st_size


def read_bytes(path: Path, max_bytes: int, what: str = "file") -> bytes:
    """A file's bytes, refused when it is larger than ``max_bytes``.

    Raises:
        DatasetError: missing, unreadable, or larger than the cap (the file is named).
    """
    size = file_size(path, what)
    if size > max_bytes:
        raise DatasetError(
            f"{path}: {what} is {size / MiB:.1f} MiB, more than icpnp reads ({max_bytes / MiB:g} "
            "MiB)"
        )
    try:
        return path.read_bytes()
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from err


def read_text(path: Path, max_bytes: int = MAX_TEXT_BYTES, what: str = "file") -> str:
    """A UTF-8 text file (see :func:`read_bytes`); bytes that are not UTF-8 are an error."""
    blob = read_bytes(path, max_bytes, what)
    try:
        return blob.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DatasetError(
            f"{path}: cannot read the {what} (not UTF-8 at byte {err.start})"
        ) from err


def check_count(value: int, cap: int, what: str, where: object) -> int:
    """``value`` if it is in [0, cap], else a DatasetError naming ``where``."""
    if not 0 <= value <= cap:
        raise DatasetError(f"{where}: {what} {_short(value)} is outside 0..{cap:,}")
    return value


def check_fits(n_items: int, item_bytes: int, available: int, what: str, where: object) -> int:
    """``n_items * item_bytes`` when it is at most ``available`` bytes and the scan cap.

    Raises:
        DatasetError: the records would not fit in the bytes the file holds.
    """
    need = n_items * item_bytes
    if need > MAX_SCAN_BYTES:
        raise DatasetError(
            f"{where}: {what}: {n_items:,} x {item_bytes} bytes is more than a scan may take "
            f"({MAX_SCAN_BYTES // MiB} MiB)"
        )
    if need > available:
        raise DatasetError(
            f"{where}: {what}: {n_items:,} x {item_bytes} bytes = {need:,} but the file holds "
            f"{available:,} (truncated file or wrong header)"
        )
    return need


def check_image_size(width: int, height: int, where: object, what: str = "image") -> None:
    """Refuse an image size that is not positive or larger than the caps."""
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise DatasetError(
            f"{where}: {what} size {_short(width)}x{_short(height)} is not within "
            f"1..{MAX_IMAGE_SIDE} pixels a side"
        )
    if width * height > MAX_IMAGE_PIXELS:
        raise DatasetError(
            f"{where}: {what} size {width}x{height} is more than {MAX_IMAGE_PIXELS:,} pixels"
        )


def as_int(value: object, what: str, where: object, lo: int, hi: int) -> int:
    """An integer in [lo, hi] from a parsed value: an integer (not a bool), or a float that is
    a whole number. Text is not converted (a YAML file that quotes a number is wrong)."""
    if isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral):
        number = float(value)
        if math.isfinite(number) and number.is_integer():
            value = int(number)
    if _is_bool(value) or not isinstance(value, numbers.Integral):
        raise DatasetError(f"{where}: invalid {what}: {_short(value)} is not a whole number")
    if not lo <= int(value) <= hi:
        raise DatasetError(f"{where}: invalid {what}: {_short(value)} is outside {lo}..{hi}")
    return int(value)


def as_float(value: object, what: str, where: object, limit: float = 1e12) -> float:
    """A finite number with ``|value| <= limit`` from a parsed value (int or float, not bool)."""
    if _is_bool(value) or not isinstance(value, numbers.Real):
        raise DatasetError(f"{where}: invalid {what}: {_short(value)} is not a number")
    if isinstance(value, numbers.Integral) and abs(int(value)) > limit:
        raise DatasetError(f"{where}: invalid {what}: {_short(value)} is larger than {limit:g}")
    number = float(value)
    if not (math.isfinite(number) and abs(number) <= limit):
        raise DatasetError(
            f"{where}: invalid {what}: {_short(value)} is not a finite number within ±{limit:g}"
        )
    return number


def _is_bool(value: object) -> bool:
    return isinstance(value, bool) or type(value).__name__ == "bool_"  # numpy's bool too


def _short(value: object, n: int = 40) -> str:
    """``repr(value)`` cut to ``n`` characters (a 100,000-digit number is not printed whole)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        return f"<an integer of {value.bit_length()} bits>"
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


# --- the per-dataset budget -------------------------------------------------------------------

_budget: contextvars.ContextVar[list[int] | None] = contextvars.ContextVar("budget", default=None)


@contextlib.contextmanager
def dataset_budget(max_bytes: int = MAX_DATASET_BYTES) -> Iterator[None]:
    """Within this block, :func:`charge` counts decoded bytes against ``max_bytes``."""
    token = _budget.set([max_bytes])
    try:
        yield
    finally:
        _budget.reset(token)


def charge(n_bytes: int, where: object) -> None:
    """Count ``n_bytes`` about to be decoded from ``where`` against the dataset's budget (a
    no-op outside :func:`dataset_budget`).

    Raises:
        DatasetError: the dataset would decode to more than its budget.
    """
    left = _budget.get()
    if left is None:
        return
    left[0] -= n_bytes
    if left[0] < 0:
        raise DatasetError(
            f"{where}: the dataset's images, masks and scans decode to more than "
            f"{MAX_DATASET_BYTES // MiB} MiB together; calibrate from fewer frames "
            "(--max-frames) or objects"
        )


# --- C libraries that print ----------------------------------------------------------------------


@contextlib.contextmanager
def quiet_stderr(where: object) -> Iterator[None]:
    """Capture what C libraries print on file descriptor 2 (libpng, libjpeg and OpenCV warn
    there about files a reader then refuses anyway) and log it at DEBUG level: the error that
    follows is the one line the user sees."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2 (embedded interpreters): nothing to capture
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(2000).decode("utf-8", "replace").strip()
            if text:
                log.debug("%s: %s", where, " | ".join(text.splitlines()))
