"""Internal PLY codec of :mod:`icpnp.dataset.clouds.pointcloud`; not public API.

Reads the ``vertex`` element of ascii, binary little- or big-endian files and writes that element
alone. Read and write clouds with :func:`~icpnp.dataset.clouds.pointcloud.read_point_cloud` and
:func:`~icpnp.dataset.clouds.pointcloud.write_point_cloud`.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Literal

import numpy as np

from icpnp.dataset.clouds.codec import (
    _ascii_dtype,
    _Columns,
    _format_ascii,
    _header_lines,
    _pack_records,
    _parse_ascii,
    _storable_columns,
)
from icpnp.dataset.limits import MAX_FIELDS, check_count, check_fits
from icpnp.errors import DatasetError

if TYPE_CHECKING:
    from icpnp.dataset.clouds.pointcloud import PointCloud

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


MAX_ELEMENT_COUNT = 1 << 40
"""Largest count a PLY element may declare (the file's length bounds what is read)."""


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
            elif words[0] == "element" and len(words) == 3:
                count = check_count(int(words[2]), MAX_ELEMENT_COUNT, "PLY element count", where)
                elements.append(_PlyElement(words[1], count, []))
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
    for element in elements:
        names = [name for name, _ in element.properties]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise DatasetError(
                f"{where}: PLY element {element.name!r} has property {repeated[0]!r} twice"
            )
        if len(names) > MAX_FIELDS:
            raise DatasetError(
                f"{where}: PLY element {element.name!r} has more than {MAX_FIELDS} properties"
            )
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
    if not vertex.properties:
        raise DatasetError(f"{where}: PLY vertex element has no property")
    prop_names = [name for name, _ in vertex.properties]
    if fmt == "ascii":
        # other elements' lines before the vertex lines are skipped (PLY puts vertices first)
        dtype = _ascii_dtype([np.dtype(t) for _, t in vertex.properties], [1] * len(prop_names))
        skip = sum(e.count for e in before)
        table = _parse_ascii(blob[start:], dtype, vertex.count, where, skip_rows=skip)
        return {name: table[f"f{i}"] for i, name in enumerate(prop_names)}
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
    check_fits(vertex.count, dtype.itemsize, max(len(blob) - offset, 0), "PLY vertex data", where)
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
