"""The fleet commands' tables: the same rows as Parquet (pyarrow) and as CSV, with a fixed
schema of (column, kind) pairs, kinds ``str``, ``float``, ``int``, ``bool``."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from icpnp.dataset.files import atomic_write_bytes, atomic_write_text

Columns = Sequence[tuple[str, str]]


def cell(value: Any, kind: str) -> Any:
    """A row's value as its column's kind; None for what is missing or not finite."""
    if value is None or value == "":
        return None
    if kind == "float":
        x = float(value)
        return x if math.isfinite(x) else None
    if kind == "int":
        return int(value)
    if kind == "bool":
        return bool(value)
    return str(value)


def kinds_of(row: dict[str, Any]) -> list[tuple[str, str]]:
    """The columns of a row, each's kind from its value's type (bool, int, float, else str)."""
    out = []
    for name, value in row.items():
        kind = (
            "bool"
            if isinstance(value, bool)
            else "int"
            if isinstance(value, int)
            else "float"
            if isinstance(value, float)
            else "str"
        )
        out.append((name, kind))
    return out


def parquet_bytes(rows: Sequence[dict[str, Any]], columns: Columns) -> bytes:
    """The rows as a Parquet file with the schema of ``columns``: an empty or all-missing
    column keeps its type."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"str": pa.string(), "float": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}
    table = pa.table(
        {
            name: pa.array([cell(r.get(name), kind) for r in rows], type=types[kind])
            for name, kind in columns
        }
    )
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return bytes(sink.getvalue().to_pybytes())


def csv_text(rows: Sequence[dict[str, Any]], columns: Columns) -> str:
    """The rows as CSV: a header, floats at full precision, missing values empty, booleans
    true/false."""

    def text(value: Any) -> str:
        if value is None:
            return ""
        if isinstance(value, bool):
            return "true" if value else "false"
        return repr(value) if isinstance(value, float) else str(value)

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([name for name, _ in columns])
    for row in rows:
        writer.writerow([text(cell(row.get(name), kind)) for name, kind in columns])
    return buf.getvalue()


def write_tables(base: Path, rows: Sequence[dict[str, Any]], columns: Columns) -> list[Path]:
    """``base``.parquet and ``base``.csv, each written atomically."""
    parquet, csv_path = base.with_suffix(".parquet"), base.with_suffix(".csv")
    atomic_write_bytes(parquet, parquet_bytes(rows, columns))
    atomic_write_text(csv_path, csv_text(rows, columns))
    return [parquet, csv_path]


__all__ = ["cell", "csv_text", "kinds_of", "parquet_bytes", "write_tables"]
