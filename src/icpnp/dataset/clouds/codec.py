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

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from icpnp.errors import DatasetError

if TYPE_CHECKING:
    from icpnp.dataset.clouds.pointcloud import PointCloud

_Columns = dict[str, NDArray[Any]]


def _header_lines(
    blob: bytes, where: str, fmt: str, is_last: Callable[[str], bool], last_name: str
) -> tuple[list[str], int]:
    """Split the text header off a file: its non-empty lines and the offset of the body."""
    lines: list[str] = []
    pos = 0
    while pos < len(blob):
        newline = blob.find(b"\n", pos)
        end = len(blob) if newline < 0 else newline
        try:
            line = blob[pos:end].decode("ascii").strip()
        except UnicodeDecodeError as err:
            raise DatasetError(f"{where}: not a {fmt} file (header is not ASCII text)") from err
        pos = end + 1
        if line:
            lines.append(line)
            if is_last(line):
                return lines, min(pos, len(blob))
    raise DatasetError(f"{where}: {fmt} header has no {last_name} line")


def _parse_ascii(
    body: bytes, dtypes: list[np.dtype[Any]], n_rows: int, where: str
) -> list[NDArray[Any]]:
    """Parse whitespace-separated text holding ``n_rows`` rows of ``len(dtypes)`` values."""
    tokens = body.split()
    if len(tokens) != n_rows * len(dtypes):
        raise DatasetError(
            f"{where}: ASCII data has {len(tokens)} values, expected {n_rows} points x "
            f"{len(dtypes)} values"
        )
    table = np.array(tokens, dtype=np.bytes_).reshape(n_rows, len(dtypes))
    columns = []
    for j, dtype in enumerate(dtypes):
        try:
            if dtype.kind == "f":
                columns.append(table[:, j].astype(np.float64).astype(dtype))
            else:
                columns.append(table[:, j].astype(dtype))
        except ValueError as err:
            raise DatasetError(f"{where}: bad ASCII value in column {j + 1}: {err}") from err
    return columns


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
