"""Lidar scans on disk: read and write PCD, PLY, KITTI ``.bin`` and ``.npy`` point clouds.

:func:`read_point_cloud` and :func:`write_point_cloud` pick the format from the file suffix
(case-insensitive):

* ``.pcd``: PCL's format (v0.6 and v0.7 headers), ``DATA ascii``, ``binary`` or
  ``binary_compressed`` (LZF, see :mod:`icpnp.dataset.lzf`), any field order and scalar types.
* ``.ply``: the ``vertex`` element of ascii, binary little- or big-endian files.
* ``.bin``: KITTI velodyne scans, float32 records ``x y z intensity``.
* ``.npy``: a float array (N, >=3) or a structured array with fields ``x y z ...``.

Readers return x y z as float64 metres and keep every other per-point scalar field with its own
dtype; points with a non-finite coordinate are dropped (and counted in an INFO log). Writers
store x y z as float32 (lidar precision) except ``.npy``, which is lossless, and replace the
target file atomically. Every problem with a file raises :class:`~icpnp.errors.DatasetError`
naming the file.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
import secrets
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset import lzf
from icpnp.errors import DatasetError

__all__ = ["SUPPORTED_SUFFIXES", "PointCloud", "read_point_cloud", "write_point_cloud"]

logger = logging.getLogger(__name__)

SUPPORTED_SUFFIXES = (".pcd", ".ply", ".bin", ".npy")
"""File suffixes :func:`read_point_cloud` and :func:`write_point_cloud` understand."""

_PCD_DATA_KINDS = ("ascii", "binary", "binary_compressed")
_PCD_KEYS = frozenset(
    {"VERSION", "FIELDS", "COLUMNS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT"}
    | {"VIEWPOINT", "POINTS", "DATA"}
)
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_NAMES = {  # numpy type code -> the classic PLY names every reader knows
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
    "i4": "int", "u4": "uint", "f4": "float", "f8": "double",
}  # fmt: skip
_PLY_FORMATS: dict[str, Literal["<", ">", "="]] = {
    "ascii": "=",
    "binary_little_endian": "<",
    "binary_big_endian": ">",
}

_Columns = dict[str, NDArray[Any]]


@dataclasses.dataclass
class PointCloud:
    """Points of one scan in the sensor frame.

    Attributes:
        points: (N, 3) float64, x y z in metres, in the sensor (lidar) frame.
        fields: Extra per-point fields by name, each (N,) with its native dtype kept
            (e.g. ``intensity`` float32, ``ring`` uint16, ``timestamp`` float64 seconds).
            Names are non-empty, contain no whitespace and are not ``x``, ``y`` or ``z``.

    Raises:
        ValueError: ``points`` is not (N, 3) or a field is not (N,) or badly named.
    """

    points: NDArray[np.float64]
    fields: dict[str, NDArray[Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {points.shape}")
        self.points = points
        checked: dict[str, NDArray[Any]] = {}
        for name, values in self.fields.items():
            if not isinstance(name, str) or name in ("", "x", "y", "z") or len(name.split()) != 1:
                raise ValueError(f"bad field name {name!r}: non-empty, no whitespace, not x/y/z")
            array = np.asarray(values)
            if array.shape != (len(points),):
                raise ValueError(
                    f"field {name!r} has shape {array.shape}, expected ({len(points)},)"
                )
            checked[name] = array
        self.fields = checked

    def __len__(self) -> int:
        """Number of points N."""
        return len(self.points)

    def select(self, index: NDArray[np.bool_] | NDArray[np.intp]) -> PointCloud:
        """A new cloud with the chosen points and the same rows of every field.

        Args:
            index: (N,) bool mask, or integer indices into the N points.

        Returns:
            The subset (copies, not views).
        """
        rows = np.asarray(index)
        return PointCloud(self.points[rows], {k: v[rows] for k, v in self.fields.items()})

    def field(self, name: str) -> NDArray[Any] | None:
        """The (N,) field ``name``, or None if the cloud has no such field."""
        return self.fields.get(name)


def read_point_cloud(path: str | os.PathLike[str]) -> PointCloud:
    """Read a point cloud file; the format is chosen by suffix (see :data:`SUPPORTED_SUFFIXES`).

    Args:
        path: A ``.pcd``, ``.ply``, ``.bin`` (KITTI) or ``.npy`` file.

    Returns:
        The cloud: x y z float64 metres, other scalar fields with their stored dtype. Points with
        a NaN or infinite coordinate are dropped; the result may be empty.

    Raises:
        DatasetError: Unknown suffix, missing file, unreadable, truncated or corrupt content,
            or no x y z fields. The message names the file.
    """
    file = Path(path)
    reader = _READERS.get(file.suffix.lower())
    if reader is None:
        raise DatasetError(f"{file}: {_suffix_problem(file)}")
    if not file.exists():
        raise DatasetError(f"{file}: no such file")
    if not file.is_file():
        raise DatasetError(f"{file}: is a directory, not a point cloud file")
    try:
        blob = file.read_bytes()
    except OSError as err:
        raise DatasetError(f"{file}: cannot read: {err.strerror or err}") from err
    columns = reader(blob, str(file))
    for axis in "xyz":
        if axis not in columns:
            raise DatasetError(f"{file}: no {axis} field (have: {' '.join(columns) or 'none'})")
    points = np.column_stack([columns.pop(axis) for axis in "xyz"]).astype(np.float64)
    cloud = PointCloud(points, columns)
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(cloud.points).all(axis=1))
    if not finite.all():
        n_bad = int(np.count_nonzero(~finite))
        logger.info(
            "%s: dropped %d of %d points with non-finite coordinates", file, n_bad, len(cloud)
        )
        cloud = cloud.select(finite)
    return cloud


def write_point_cloud(
    path: str | os.PathLike[str], cloud: PointCloud, *, pcd_data: str = "binary"
) -> None:
    """Write a point cloud file; the format is chosen by suffix (see :data:`SUPPORTED_SUFFIXES`).

    x y z are stored as float32 in ``.pcd``, ``.ply`` and ``.bin`` and as float64 in ``.npy``.
    ``.bin`` keeps only ``intensity`` (zeros if the cloud has none). The data go to a temporary
    file in the same folder that then replaces ``path``, so a failure leaves no partial file.

    Args:
        path: The file to create or replace.
        cloud: The points and fields to store.
        pcd_data: ``DATA`` kind of ``.pcd`` files: ``"ascii"``, ``"binary"`` or
            ``"binary_compressed"`` (ignored for other formats).

    Raises:
        ValueError: ``pcd_data`` is not one of the three kinds.
        DatasetError: Unknown suffix, missing folder, write failure, or a field the format
            cannot store (e.g. a 64-bit integer in PLY). The message names the file.
    """
    if pcd_data not in _PCD_DATA_KINDS:
        raise ValueError(f"pcd_data must be one of {', '.join(_PCD_DATA_KINDS)}, got {pcd_data!r}")
    file = Path(path)
    suffix = file.suffix.lower()
    if suffix == ".pcd":
        blob = _encode_pcd(cloud, pcd_data, str(file))
    elif suffix == ".ply":
        blob = _encode_ply(cloud, "binary_little_endian", str(file))
    elif suffix == ".bin":
        blob = _encode_bin(cloud, str(file))
    elif suffix == ".npy":
        blob = _encode_npy(cloud)
    else:
        raise DatasetError(f"{file}: {_suffix_problem(file)}")
    _atomic_write(file, blob)


def _suffix_problem(file: Path) -> str:
    return (
        f"unsupported point cloud suffix {file.suffix or '(none)'!r} "
        f"(supported: {', '.join(SUPPORTED_SUFFIXES)})"
    )


def _atomic_write(file: Path, blob: bytes) -> None:
    """Write ``blob`` to a temporary sibling of ``file`` and rename it into place."""
    if not file.parent.is_dir():
        raise DatasetError(f"{file}: folder {file.parent} does not exist")
    tmp = file.with_name(f".{file.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        # os.open with mode 0o666 lets the umask decide the permissions, as open() would.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(blob)
            os.replace(tmp, file)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError as err:
        raise DatasetError(f"{file}: cannot write: {err.strerror or err}") from err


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


# --- PCD ------------------------------------------------------------------------------------


@dataclasses.dataclass
class _PcdLayout:
    names: list[str]
    dtypes: list[np.dtype[Any]]
    counts: list[int]
    n_points: int
    data: str


def _parse_pcd_header(lines: list[str], where: str) -> _PcdLayout:
    """Check the header entries of a PCD file and derive the record layout."""
    entries: dict[str, list[str]] = {}
    for line in lines:
        if line.startswith("#"):
            continue
        key, *values = line.split()
        if key not in _PCD_KEYS:
            raise DatasetError(f"{where}: not a PCD header line: {line[:40]!r}")
        entries["FIELDS" if key == "COLUMNS" else key] = values

    def ints(key: str) -> list[int]:
        try:
            values = [int(v) for v in entries[key]]
        except ValueError as err:
            raise DatasetError(f"{where}: bad PCD {key} line: {' '.join(entries[key])}") from err
        if any(v < 0 for v in values):
            raise DatasetError(f"{where}: negative value in PCD {key} line")
        return values

    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in entries:
            raise DatasetError(f"{where}: PCD header has no {key} line")
    names, sizes, types = entries["FIELDS"], ints("SIZE"), [t.upper() for t in entries["TYPE"]]
    counts = ints("COUNT") if "COUNT" in entries else [1] * len(names)
    if 0 in counts:
        raise DatasetError(f"{where}: PCD COUNT values must be at least 1")
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise DatasetError(f"{where}: PCD FIELDS, SIZE, TYPE and COUNT differ in length")
    dtypes = []
    for name, kind, size in zip(names, types, sizes, strict=True):
        if kind not in ("I", "U", "F") or size not in (1, 2, 4, 8) or (kind == "F" and size < 4):
            raise DatasetError(f"{where}: PCD field {name!r} has bad TYPE {kind} SIZE {size}")
        dtypes.append(np.dtype(f"<{kind.lower() if kind != 'F' else 'f'}{size}"))
    width = ints("WIDTH")[0] if entries.get("WIDTH") else None
    height = ints("HEIGHT")[0] if entries.get("HEIGHT") else 1
    n_points = ints("POINTS")[0] if entries.get("POINTS") else None
    if n_points is None:
        if width is None:
            raise DatasetError(f"{where}: PCD header has neither POINTS nor WIDTH")
        n_points = width * height
    elif width is not None and width * height != n_points:
        raise DatasetError(f"{where}: PCD WIDTH {width} x HEIGHT {height} != POINTS {n_points}")
    data = entries["DATA"][0].lower() if entries["DATA"] else ""
    if data not in _PCD_DATA_KINDS:
        raise DatasetError(f"{where}: unknown PCD DATA kind {data!r}")
    return _PcdLayout(names, dtypes, counts, n_points, data)


def _read_pcd(blob: bytes, where: str) -> _Columns:
    lines, start = _header_lines(blob, where, "PCD", lambda s: s.split()[0] == "DATA", "DATA")
    layout = _parse_pcd_header(lines, where)
    body = memoryview(blob)[start:]
    if layout.data == "ascii":
        flat = [dt for dt, c in zip(layout.dtypes, layout.counts, strict=True) for _ in range(c)]
        values = _parse_ascii(bytes(body), flat, layout.n_points, where)
        raw, first = [], 0
        for count in layout.counts:
            raw.append(np.stack(values[first : first + count], axis=1))
            first += count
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
        if name in columns:
            raise DatasetError(f"{where}: PCD field {name!r} appears twice")
        columns[name] = np.array(column.reshape(-1), dtype=column.dtype.newbyteorder("="))
    return columns


def _pcd_record_bytes(layout: _PcdLayout) -> int:
    return sum(dt.itemsize * c for dt, c in zip(layout.dtypes, layout.counts, strict=True))


def _pcd_binary(body: memoryview, layout: _PcdLayout, where: str) -> list[NDArray[Any]]:
    """Row-major packed records -> one (N, COUNT) array per field."""
    record = _pcd_record_bytes(layout)
    need = record * layout.n_points
    if len(body) < need:
        raise DatasetError(
            f"{where}: binary data has {len(body)} bytes, expected {layout.n_points} points x "
            f"{record} bytes = {need} (truncated file?)"
        )
    if len(body) > need:
        logger.warning("%s: ignoring %d bytes after the PCD binary data", where, len(body) - need)
    formats = [(dt, (c,)) for dt, c in zip(layout.dtypes, layout.counts, strict=True)]
    names = [f"f{i}" for i in range(len(formats))]
    table = np.frombuffer(
        body, dtype=np.dtype({"names": names, "formats": formats}), count=layout.n_points
    )
    return [table[n].reshape(layout.n_points, c) for n, c in zip(names, layout.counts, strict=True)]


def _pcd_compressed(body: memoryview, layout: _PcdLayout, where: str) -> list[NDArray[Any]]:
    """LZF-compressed column-major data -> one (N, COUNT) array per field."""
    if len(body) < 8:
        raise DatasetError(f"{where}: binary_compressed data has no size words (truncated file?)")
    compressed_size, uncompressed_size = struct.unpack_from("<II", body)
    if compressed_size > len(body) - 8:
        raise DatasetError(
            f"{where}: compressed size {compressed_size} is larger than the {len(body) - 8} "
            "bytes left in the file (truncated or corrupt)"
        )
    need = _pcd_record_bytes(layout) * layout.n_points
    if uncompressed_size != need:
        raise DatasetError(
            f"{where}: uncompressed size {uncompressed_size} does not match POINTS "
            f"{layout.n_points} x {_pcd_record_bytes(layout)} bytes = {need}"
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


def _pack_records(columns: list[tuple[str, NDArray[Any]]]) -> NDArray[Any]:
    """A packed structured array with one field per column (column dtypes are kept)."""
    n = len(columns[0][1])
    table = np.empty(n, dtype=[(name, values.dtype) for name, values in columns])
    for name, values in columns:
        table[name] = values
    return table


# --- PLY ------------------------------------------------------------------------------------


@dataclasses.dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]]  # (name, numpy type code "f4"...), or (name, "list")


def _parse_ply_header(lines: list[str], where: str) -> tuple[str, list[_PlyElement]]:
    if not lines or lines[0] != "ply":
        raise DatasetError(f"{where}: not a PLY file (no 'ply' magic line)")
    fmt, elements = "", []
    for line in lines[1:-1]:
        words = line.split()
        try:
            if words[0] == "format" and words[1] in _PLY_FORMATS:
                fmt = words[1]
            elif words[0] == "element" and int(words[2]) >= 0:
                elements.append(_PlyElement(words[1], int(words[2]), []))
            elif words[0] == "property" and words[1] == "list":
                elements[-1].properties.append((words[4], "list"))
            elif words[0] == "property":
                elements[-1].properties.append((words[2], _PLY_TYPES[words[1]]))
            elif words[0] not in ("comment", "obj_info"):
                raise ValueError(line)
        except (IndexError, KeyError, ValueError) as err:
            raise DatasetError(f"{where}: bad PLY header line {line[:40]!r}") from err
    if not fmt:
        raise DatasetError(f"{where}: PLY header has no supported format line")
    return fmt, elements


def _read_ply(blob: bytes, where: str) -> _Columns:
    lines, start = _header_lines(blob, where, "PLY", lambda s: s == "end_header", "end_header")
    fmt, elements = _parse_ply_header(lines, where)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise DatasetError(f"{where}: PLY file has no vertex element")
    before, vertex = elements[: names.index("vertex")], elements[names.index("vertex")]
    if any(t == "list" for _, t in vertex.properties):
        raise DatasetError(f"{where}: PLY vertex element with list properties is unsupported")
    prop_names = [name for name, _ in vertex.properties]
    if fmt == "ascii":
        rows = [line for line in blob[start:].splitlines() if line.strip()]
        skip = sum(e.count for e in before)
        if len(rows) < skip + vertex.count:
            raise DatasetError(
                f"{where}: PLY data has {len(rows)} lines, expected at least "
                f"{skip + vertex.count} (truncated file?)"
            )
        dtypes = [np.dtype(t) for _, t in vertex.properties]
        values = _parse_ascii(
            b"\n".join(rows[skip : skip + vertex.count]), dtypes, vertex.count, where
        )
        return dict(zip(prop_names, values, strict=True))
    endian = _PLY_FORMATS[fmt]
    offset = start
    for element in before:
        if any(t == "list" for _, t in element.properties):
            raise DatasetError(
                f"{where}: binary PLY with list element {element.name!r} before the vertex "
                "element is unsupported"
            )
        offset += element.count * sum(np.dtype(t).itemsize for _, t in element.properties)
    dtype = np.dtype([(name, endian + t) for name, t in vertex.properties])
    need = dtype.itemsize * vertex.count
    if len(blob) - offset < need:
        raise DatasetError(
            f"{where}: PLY vertex data has {max(len(blob) - offset, 0)} bytes, expected "
            f"{need} (truncated file?)"
        )
    table = np.frombuffer(blob, dtype, vertex.count, offset)
    return {name: table[name].astype(table.dtype[name].newbyteorder("=")) for name in prop_names}


def _encode_ply(cloud: PointCloud, fmt: str, where: str) -> bytes:
    """PLY bytes in ``fmt`` (``ascii``, ``binary_little_endian`` or ``binary_big_endian``)."""
    columns = _storable_columns(cloud, where, "PLY")
    lines = ["ply", f"format {fmt} 1.0", "comment written by icpnp", f"element vertex {len(cloud)}"]
    lines += [f"property {_PLY_NAMES[v.dtype.str[1:]]} {name}" for name, v in columns]
    header = ("\n".join([*lines, "end_header"]) + "\n").encode("ascii")
    if fmt == "ascii":
        return header + _format_ascii([values for _, values in columns])
    endian = _PLY_FORMATS[fmt]
    columns = [(name, values.astype(values.dtype.newbyteorder(endian))) for name, values in columns]
    return header + _pack_records(columns).tobytes()


# --- KITTI .bin and .npy --------------------------------------------------------------------


def _read_bin(blob: bytes, where: str) -> _Columns:
    if len(blob) % 16:
        raise DatasetError(
            f"{where}: size {len(blob)} bytes is not a multiple of 16 (KITTI records are "
            "4 float32 x y z intensity)"
        )
    table = np.frombuffer(blob, "<f4").reshape(-1, 4)
    return {
        name: table[:, i].astype(np.float32) for i, name in enumerate(("x", "y", "z", "intensity"))
    }


def _encode_bin(cloud: PointCloud, where: str) -> bytes:
    dropped = [name for name in cloud.fields if name != "intensity"]
    if dropped:
        logger.warning("%s: KITTI .bin stores only intensity; not writing %s", where, dropped)
    intensity = cloud.field("intensity")
    table = np.zeros((len(cloud), 4), dtype="<f4")
    table[:, :3] = cloud.points
    if intensity is not None:
        table[:, 3] = intensity
    return table.tobytes()


def _read_npy(blob: bytes, where: str) -> _Columns:
    try:
        array = np.load(io.BytesIO(blob), allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise DatasetError(f"{where}: not a readable .npy array: {err}") from err
    if not isinstance(array, np.ndarray):
        raise DatasetError(f"{where}: holds an .npz archive, not one .npy array")
    if array.dtype.names is not None:
        table = array.reshape(-1)
        columns: _Columns = {}
        for name in array.dtype.names:
            if table.dtype[name].shape or table.dtype[name].kind not in "biuf":
                logger.debug("%s: skipping non-scalar field %r", where, name)
                continue
            columns[name] = np.array(table[name], dtype=table.dtype[name].newbyteorder("="))
        return columns
    if array.ndim != 2 or array.shape[1] < 3 or array.dtype.kind not in "iuf":
        raise DatasetError(
            f"{where}: expected a numeric (N, >=3) array or a structured array, got "
            f"{array.dtype} {array.shape}"
        )
    names = ["x", "y", "z", "intensity"] + [f"field{i}" for i in range(4, array.shape[1])]
    return {name: np.array(array[:, i]) for i, name in enumerate(names[: array.shape[1]])}


def _encode_npy(cloud: PointCloud) -> bytes:
    columns = [(axis, cloud.points[:, i]) for i, axis in enumerate("xyz")]
    buffer = io.BytesIO()
    np.save(buffer, _pack_records(columns + list(cloud.fields.items())), allow_pickle=False)
    return buffer.getvalue()


_READERS: dict[str, Callable[[bytes, str], _Columns]] = {
    ".pcd": _read_pcd,
    ".ply": _read_ply,
    ".bin": _read_bin,
    ".npy": _read_npy,
}
