"""Internal PCD codec of :mod:`icpnp.dataset.clouds.pointcloud`; not public API.

PCL's format (v0.6 and v0.7 headers), ``DATA ascii``, ``binary`` or ``binary_compressed`` (LZF,
see :mod:`icpnp.dataset.clouds.lzf`), any field order and scalar types. Read and write clouds with
:func:`~icpnp.dataset.clouds.pointcloud.read_point_cloud` and
:func:`~icpnp.dataset.clouds.pointcloud.write_point_cloud`.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.clouds import lzf
from icpnp.dataset.clouds.codec import (
    _ascii_dtype,
    _Columns,
    _format_ascii,
    _header_lines,
    _pack_records,
    _parse_ascii,
    _storable_columns,
)
from icpnp.dataset.limits import (
    MAX_FIELD_COUNT,
    MAX_FIELDS,
    MAX_SCAN_POINTS,
    check_count,
    check_fits,
)
from icpnp.errors import DatasetError

if TYPE_CHECKING:
    from icpnp.dataset.clouds.pointcloud import PointCloud

# Log under the public module's name, as before this codec was split out of it, so logging
# configuration and filters on ``icpnp.dataset.clouds.pointcloud`` still cover PCD messages.
logger = logging.getLogger("icpnp.dataset.clouds.pointcloud")

_PCD_DATA_KINDS = ("ascii", "binary", "binary_compressed")
_PCD_KEYS = frozenset(
    {"VERSION", "FIELDS", "COLUMNS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT"}
    | {"VIEWPOINT", "POINTS", "DATA"}
)


@dataclasses.dataclass
class _PcdLayout:
    names: list[str]
    dtypes: list[np.dtype[Any]]
    counts: list[int]
    n_points: int
    data: str


def _parse_pcd_header(lines: list[str], where: str) -> _PcdLayout:
    """Check the header entries of a PCD file and derive the record layout.

    Every number is range-checked (:mod:`icpnp.dataset.limits`) and field names must be unique
    (``_`` padding aside) before any record is read.
    """
    entries: dict[str, list[str]] = {}
    for line in lines:
        if line.startswith("#"):
            continue
        key, *values = line.split()
        if key not in _PCD_KEYS:
            raise DatasetError(f"{where}: not a PCD header line: {line[:40]!r}")
        entries["FIELDS" if key == "COLUMNS" else key] = values

    def ints(key: str, cap: int) -> list[int]:
        if len(entries[key]) > MAX_FIELDS:
            raise DatasetError(f"{where}: PCD {key} line has more than {MAX_FIELDS} values")
        try:
            values = [int(v) for v in entries[key]]
        except ValueError as err:
            line = " ".join(entries[key])[:80]
            raise DatasetError(f"{where}: bad PCD {key} line: {line}") from err
        for v in values:
            check_count(v, cap, f"PCD {key}", where)
        return values

    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in entries:
            raise DatasetError(f"{where}: PCD header has no {key} line")
    names, sizes = entries["FIELDS"], ints("SIZE", 8)
    types = [t.upper() for t in entries["TYPE"]]
    counts = ints("COUNT", MAX_FIELD_COUNT) if "COUNT" in entries else [1] * len(names)
    if 0 in counts:
        raise DatasetError(f"{where}: PCD COUNT values must be at least 1")
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise DatasetError(f"{where}: PCD FIELDS, SIZE, TYPE and COUNT differ in length")
    repeated = sorted({n for n in names if n != "_" and names.count(n) > 1})
    if repeated:
        raise DatasetError(f"{where}: PCD field {repeated[0]!r} appears twice")
    dtypes = []
    for name, kind, size in zip(names, types, sizes, strict=True):
        if kind not in ("I", "U", "F") or size not in (1, 2, 4, 8) or (kind == "F" and size < 4):
            raise DatasetError(f"{where}: PCD field {name!r} has bad TYPE {kind} SIZE {size}")
        dtypes.append(np.dtype(f"<{kind.lower() if kind != 'F' else 'f'}{size}"))
    width = ints("WIDTH", MAX_SCAN_POINTS)[0] if entries.get("WIDTH") else None
    height = ints("HEIGHT", MAX_SCAN_POINTS)[0] if entries.get("HEIGHT") else 1
    n_points = ints("POINTS", MAX_SCAN_POINTS)[0] if entries.get("POINTS") else None
    if n_points is None:
        if width is None:
            raise DatasetError(f"{where}: PCD header has neither POINTS nor WIDTH")
        n_points = check_count(width * height, MAX_SCAN_POINTS, "PCD WIDTH x HEIGHT", where)
    elif width is not None and width * height != n_points:
        raise DatasetError(f"{where}: PCD WIDTH {width} x HEIGHT {height} != POINTS {n_points}")
    data = entries["DATA"][0].lower() if entries["DATA"] else ""
    if data not in _PCD_DATA_KINDS:
        raise DatasetError(f"{where}: unknown PCD DATA kind {data[:20]!r}")
    return _PcdLayout(names, dtypes, counts, n_points, data)


def _read_pcd(blob: bytes, where: str) -> _Columns:
    lines, start = _header_lines(blob, where, "PCD", lambda s: s.split()[0] == "DATA", "DATA")
    layout = _parse_pcd_header(lines, where)
    body = memoryview(blob)[start:]
    if layout.data == "ascii":
        table = _parse_ascii(
            bytes(body), _ascii_dtype(layout.dtypes, layout.counts), layout.n_points, where
        )
        raw = [table[f"f{i}"].reshape(layout.n_points, c) for i, c in enumerate(layout.counts)]
    elif layout.data == "binary":
        raw = _pcd_binary(body, layout, where)
    else:
        raw = _pcd_compressed(body, layout, where)
    columns: _Columns = {}
    for name, count, column in zip(layout.names, layout.counts, raw, strict=True):
        if name == "_":
            continue
        if count != 1:
            logger.debug("%s: skipping PCD field %r with COUNT %d", where, name, count)
            continue
        columns[name] = np.array(column.reshape(-1), dtype=column.dtype.newbyteorder("="))
    return columns


def _pcd_record_bytes(layout: _PcdLayout) -> int:
    return sum(dt.itemsize * c for dt, c in zip(layout.dtypes, layout.counts, strict=True))


def _pcd_binary(body: memoryview, layout: _PcdLayout, where: str) -> list[NDArray[Any]]:
    """Row-major packed records -> one (N, COUNT) array per field."""
    record = _pcd_record_bytes(layout)
    need = check_fits(layout.n_points, record, len(body), "PCD binary data", where)
    if len(body) > need:
        logger.warning("%s: ignoring %d bytes after the PCD binary data", where, len(body) - need)
    formats = [(dt, (c,)) for dt, c in zip(layout.dtypes, layout.counts, strict=True)]
    names = [f"f{i}" for i in range(len(formats))]
    table = np.frombuffer(
        body, dtype=np.dtype({"names": names, "formats": formats}), count=layout.n_points
    )
    return [table[n].reshape(layout.n_points, c) for n, c in zip(names, layout.counts, strict=True)]


def _pcd_compressed(body: memoryview, layout: _PcdLayout, where: str) -> list[NDArray[Any]]:
    """LZF-compressed column-major data -> one (N, COUNT) array per field.

    The sizes PCL stores in front of the stream are checked before decoding: the compressed
    size against the bytes left, the uncompressed size against POINTS x record, the scan cap
    and what LZF can expand to (:data:`~icpnp.dataset.clouds.lzf.MAX_RATIO`).
    """
    if len(body) < 8:
        raise DatasetError(f"{where}: binary_compressed data has no size words (truncated file?)")
    compressed_size, uncompressed_size = struct.unpack_from("<II", body)
    if compressed_size > len(body) - 8:
        raise DatasetError(
            f"{where}: compressed size {compressed_size} is larger than the {len(body) - 8} "
            "bytes left in the file (truncated or corrupt)"
        )
    record = _pcd_record_bytes(layout)
    need = check_fits(
        layout.n_points,
        record,
        lzf.MAX_RATIO * compressed_size,
        f"PCD binary_compressed data (LZF expands at most {lzf.MAX_RATIO}x)",
        where,
    )
    if uncompressed_size != need:
        raise DatasetError(
            f"{where}: uncompressed size {uncompressed_size} does not match POINTS "
            f"{layout.n_points} x {record} bytes = {need}"
        )
    try:
        data = lzf.decompress(body[8 : 8 + compressed_size], uncompressed_size)
    except ValueError as err:
        raise DatasetError(f"{where}: corrupt LZF data: {err}") from err
    arrays, offset = [], 0
    for dtype, count in zip(layout.dtypes, layout.counts, strict=True):
        n_values = count * layout.n_points
        arrays.append(np.frombuffer(data, dtype, n_values, offset).reshape(layout.n_points, count))
        offset += n_values * dtype.itemsize
    return arrays


def _encode_pcd(cloud: PointCloud, data: str, where: str) -> bytes:
    columns = _storable_columns(cloud, where, "PCD")
    dtypes = [values.dtype for _, values in columns]
    header = "\n".join([
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(name for name, _ in columns),
        "SIZE " + " ".join(str(dt.itemsize) for dt in dtypes),
        "TYPE " + " ".join(dt.kind.upper() for dt in dtypes),
        "COUNT " + " ".join("1" for _ in dtypes),
        f"WIDTH {len(cloud)}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(cloud)}",
        f"DATA {data}",
        "",
    ])  # fmt: skip
    if data == "ascii":
        body = _format_ascii([values for _, values in columns])
    elif data == "binary":
        body = _pack_records(columns).tobytes()
    else:
        raw = b"".join(values.tobytes() for _, values in columns)
        packed = lzf.compress(raw)
        body = struct.pack("<II", len(packed), len(raw)) + packed
    return header.encode("ascii") + body
