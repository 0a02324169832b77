"""Internal helpers shared by the point cloud codecs; not public API.

Used by :mod:`icpnp.dataset.clouds.pcd`, :mod:`icpnp.dataset.clouds.ply` and the KITTI ``.bin`` /
``.npy`` code in :mod:`icpnp.dataset.clouds.pointcloud`: splitting a text header off a file,
parsing and formatting ASCII rows, converting a
:class:`~icpnp.dataset.clouds.pointcloud.PointCloud` to columns PCD/PLY can store, and packing
columns into records. Read and write clouds with
:func:`~icpnp.dataset.clouds.pointcloud.read_point_cloud` and
:func:`~icpnp.dataset.clouds.pointcloud.write_point_cloud`.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.limits import MAX_SCAN_BYTES, check_fits
from icpnp.errors import DatasetError

if TYPE_CHECKING:
    from icpnp.dataset.clouds.pointcloud import PointCloud

_Columns = dict[str, NDArray[Any]]


MAX_HEADER_BYTES = 1 << 20
"""A PCD or PLY text header must end within this many bytes (real ones take a few hundred)."""


def _header_lines(
    blob: bytes, where: str, fmt: str, is_last: Callable[[str], bool], last_name: str
) -> tuple[list[str], int]:
    """Split the text header off a file: its non-empty lines and the offset of the body.

    Only the first :data:`MAX_HEADER_BYTES` are searched, so a file of newlines without the
    closing line costs a bounded list, not one entry per line of the whole file.
    """
    lines: list[str] = []
    pos = 0
    stop = min(len(blob), MAX_HEADER_BYTES)
    while pos < stop:
        newline = blob.find(b"\n", pos, stop)
        end = stop if newline < 0 else newline
        try:
            line = blob[pos:end].decode("ascii").strip()
        except UnicodeDecodeError as err:
            raise DatasetError(f"{where}: not a {fmt} file (header is not ASCII text)") from err
        pos = end + 1
        if line:
            lines.append(line)
            if is_last(line):
                return lines, min(pos, len(blob))
    within = f" in its first {MAX_HEADER_BYTES // 1024} KiB" if len(blob) > stop else ""
    raise DatasetError(f"{where}: {fmt} header has no {last_name} line{within}")


def _parse_ascii(
    body: bytes, dtype: np.dtype[Any], n_rows: int, where: str, skip_rows: int = 0
) -> NDArray[Any]:
    """Parse whitespace-separated text, one record of ``dtype`` a line, ``n_rows`` lines.

    The count is checked against the text's length before parsing (each value takes at least
    one character and a separator), then numpy's C parser reads the values straight into
    ``dtype``: integers exactly and range-checked (a uint16 field holding 99999999 or -5 is an
    error, not an overflow), floats correctly rounded, memory a small multiple of the result.
    Lines after the ``n_rows`` records (another PLY element) are not read.
    """
    n_values = n_rows * _values_per_record(dtype)
    if 2 * n_values > len(body) + 1:
        raise DatasetError(
            f"{where}: ASCII data of {len(body):,} bytes cannot hold {n_rows:,} points x "
            f"{_values_per_record(dtype)} values (truncated file or wrong header)"
        )
    check_fits(n_rows, dtype.itemsize, MAX_SCAN_BYTES, "ASCII data", where)
    if n_rows == 0:
        return np.zeros(0, dtype)
    try:
        table = np.loadtxt(
            io.BytesIO(body),
            dtype=dtype,
            comments=None,
            skiprows=skip_rows,
            max_rows=n_rows,
            ndmin=1,
            encoding="latin-1",
        )
    except ValueError as err:
        raise DatasetError(f"{where}: bad ASCII data: {_loadtxt_problem(err)}") from err
    if len(table) != n_rows:
        raise DatasetError(
            f"{where}: ASCII data has {len(table):,} points, expected {n_rows:,} (truncated file?)"
        )
    return table


def _values_per_record(dtype: np.dtype[Any]) -> int:
    fields: dict[str, Any] = dict(dtype.fields or {})
    return sum(int(np.prod(fields[n][0].shape, dtype=np.int64)) for n in dtype.names or ()) or 1


def _loadtxt_problem(err: ValueError) -> str:
    """numpy's message on one line, long values cut (it quotes the whole offending text)."""
    text = " ".join(str(err).split())
    text = re.sub(r"'([^']{24})[^']+'", lambda m: repr(m.group(1) + "..."), text)
    text = text.split("; use `usecols`")[0]
    return text if len(text) <= 200 else text[:197] + "..."


def _ascii_dtype(dtypes: list[np.dtype[Any]], counts: list[int]) -> np.dtype[Any]:
    """A packed structured dtype, one field per column (COUNT > 1: a subarray)."""
    return np.dtype([
        (f"f{i}", dt, (c,)) if c != 1 else (f"f{i}", dt)
        for i, (dt, c) in enumerate(zip(dtypes, counts, strict=True))
    ])  # fmt: skip


def _format_ascii(columns: list[NDArray[Any]]) -> bytes:
    """Rows of space-separated values; floats with enough digits to round-trip exactly."""
    texts: list[list[str]] = []
    for column in columns:
        if column.dtype.kind == "f":
            fmt = "%.9g" if column.dtype.itemsize <= 4 else "%.17g"
            texts.append([fmt % v for v in column.tolist()])
        else:
            texts.append([str(v) for v in column.tolist()])
    return "".join(" ".join(row) + "\n" for row in zip(*texts, strict=True)).encode("ascii")


def _storable_columns(cloud: PointCloud, where: str, fmt: str) -> list[tuple[str, NDArray[Any]]]:
    """x y z as float32 then every field, in dtypes PCD/PLY can store (bool -> uint8, f2 -> f4)."""
    columns = [(axis, cloud.points[:, i].astype(np.float32)) for i, axis in enumerate("xyz")]
    for name, values in cloud.fields.items():
        if values.dtype.kind == "b":
            values = values.astype(np.uint8)
        elif values.dtype == np.float16:
            values = values.astype(np.float32)
        storable = values.dtype.kind in "iuf" and values.dtype.itemsize in (1, 2, 4, 8)
        if not storable or (
            fmt == "PLY" and values.dtype.kind in "iu" and values.dtype.itemsize == 8
        ):
            raise DatasetError(
                f"{where}: {fmt} cannot store field {name!r} of dtype {values.dtype}"
            )
        columns.append((name, values.astype(values.dtype.newbyteorder("<"))))
    return columns


def _pack_records(columns: list[tuple[str, NDArray[Any]]]) -> NDArray[Any]:
    """A packed structured array with one field per column (column dtypes are kept)."""
    n = len(columns[0][1])
    table = np.empty(n, dtype=[(name, values.dtype) for name, values in columns])
    for name, values in columns:
        table[name] = values
    return table
