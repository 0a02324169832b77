"""The batch manifest: one row per recording to calibrate (``icpnp batch MANIFEST``).

A manifest is a YAML or CSV file (by suffix). YAML holds either a list of rows or a mapping
``{recordings: [rows], defaults: {keys}}`` whose defaults apply to every row (a row's own value
wins; ``set`` items are combined, the defaults' first). CSV has one row per line under a header of
keys; an empty cell is a key not given. Keys:

- ``path`` (required): the recording, as ``icpnp calibrate DATA`` takes it; relative paths (this
  one and every other path) resolve against the manifest's folder.
- ``id``: names the results folder ``RESULTS/recordings/<id>/`` (letters, digits, ``._-``);
  default: the path relative to the manifest's folder, ``/`` turned into ``-``.
- ``format`` and the reader options of ``icpnp calibrate``: ``camera``, ``masks``, ``boxes``
  (paths), ``box_masks`` (true/false), ``mask_id`` (ids; ``;``-separated in CSV),
  ``lidar_topic``, ``image_topic``, ``camera_info_topic``, ``mask_topic``, ``max_offset_ms``,
  ``kitti_camera``, ``max_frames``.
- ``init`` (an extrinsic YAML) or ``mounting``, ``start``, ``method``, ``config`` (a YAML) and
  ``set`` (``SECTION.KEY=VALUE`` items: a list, or one ``;``-separated text).
- ``rig``: the vehicle or rig the recording belongs to (default ``default``); the summary plots
  each rig's extrinsic over time.
- ``time``: when it was recorded, an ISO 8601 datetime (without a zone: UTC) or a number of
  seconds; every row has one, or none does (then the manifest's order is the time axis).

Everything that is the manifest's own is checked when it is read, so a batch never starts on a
bad one: unknown keys, values of the wrong type, a missing ``path``, duplicate ids, bad times,
unknown methods, starts, mountings and formats, unreadable ``config`` and ``init`` files and bad
``set`` items are a :class:`~icpnp.errors.ConfigError` (or a
:class:`~icpnp.errors.DatasetError` for a file that cannot be read) whose one line names the
manifest, the row (number and id) and the problem. The recordings' data are not read here: a
missing or corrupt recording is that recording's failure when the batch runs, not the
manifest's.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import hashlib
import io
import json
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from icpnp.dataset.files import read_yaml
from icpnp.dataset.limits import read_text
from icpnp.dataset.types import ReadOptions
from icpnp.errors import ConfigError, DatasetError, IcpnpError

DEFAULT_RIG = "default"
"""The rig of a row without ``rig``."""
ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
"""What an id may be: it names a folder on every file system."""
TimeKind = Literal["datetime", "seconds", "order"]


@dataclass(frozen=True)
class Recording:
    """One row of a manifest, resolved: what ``run_calibration`` needs, and where it belongs.

    Attributes:
        id: unique in the manifest; names ``RESULTS/recordings/<id>/``.
        path: the recording (absolute).
        row: its 1-based row number in the manifest (for messages).
        format: reader name (None: detected).
        read_options: the reader options (paths absolute).
        init: initial-guess extrinsic YAML; mounting, start, method: as ``icpnp calibrate``.
        config: configuration YAML; config_changes: dotted key -> value (the ``set`` items).
        rig: the vehicle or rig it belongs to.
        time: when it was recorded, as written (ISO 8601 text or a number); None: not given.
        time_s: the same in seconds (POSIX seconds for a datetime); None: not given.
    """

    id: str
    path: Path
    row: int
    format: str | None = None
    read_options: ReadOptions = field(default_factory=ReadOptions)
    init: Path | None = None
    mounting: str | None = None
    start: str | None = None
    method: str = "default"
    config: Path | None = None
    config_changes: Mapping[str, Any] = field(default_factory=dict)
    rig: str = DEFAULT_RIG
    time: str | None = None
    time_s: float | None = None

    def calibration_inputs(self) -> dict[str, Any]:
        """What the calibration of this row depends on, as plain JSON values (not the id, rig
        and time: they only file the result). A result whose recorded inputs differ from these
        is out of date."""
        options = {
            k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(self.read_options).items()
        }
        doc = {
            "path": str(self.path),
            "format": self.format,
            "read_options": options,
            "init": str(self.init) if self.init else None,
            "mounting": self.mounting,
            "start": self.start,
            "method": self.method,
            "config": str(self.config) if self.config else None,
            "set": dict(self.config_changes),
            # an init, config, camera or box file edited in place makes the result out of date
            "file_sha256": {
                str(p): _sha256(p)
                for p in (self.init, self.config, self.read_options.camera, self.read_options.boxes)
                if p is not None
            },
        }
        return dict(json.loads(json.dumps(doc, sort_keys=True)))


def _sha256(path: str | os.PathLike[str]) -> str | None:
    """The file's SHA-256 (None: not a readable file, e.g. a label_2 folder)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


@dataclass(frozen=True)
class Manifest:
    """A read and checked manifest.

    Attributes:
        path: the manifest file.
        recordings: its rows, in order.
        time_kind: ``datetime`` or ``seconds`` (the rows' times), or ``order`` (none has one).
    """

    path: Path
    recordings: tuple[Recording, ...]
    time_kind: TimeKind


# -- value parsers: native YAML values, or the text of a CSV cell ---------------------------


def _text(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise ValueError(f"expected text, got {_shown(value)}")
    text = str(value).strip()
    if not text:
        raise ValueError("is empty")
    return text


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _int(value: Any) -> int:
    if isinstance(value, str) and re.fullmatch(r"\s*[-+]?\d{1,12}\s*", value):
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"expected a whole number, got {_shown(value)}")
    return value


def _count(value: Any) -> int:
    n = _int(value)
    if n < 1:
        raise ValueError(f"must be at least 1, got {n}")
    return n


def _positive(value: Any) -> float:
    try:
        x = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"expected a number > 0, got {_shown(value)}")
    return x


_TRUE, _FALSE = ("true", "yes", "1", "on"), ("false", "no", "0", "off")


def _flag(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE or text in _FALSE:
        return text in _TRUE
    raise ValueError(f"expected true or false, got {_shown(value)}")


def _items(value: Any) -> list[Any]:
    """A list, or the ``;``-separated items of a text (a CSV cell)."""
    if isinstance(value, str):
        return [part.strip() for part in value.split(";") if part.strip()]
    return list(value) if isinstance(value, list) else [value]


def _ids(value: Any) -> tuple[int, ...]:
    return tuple(_int(v) for v in _items(value))


_EXPONENT_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _sets(value: Any) -> dict[str, Any]:
    """``SECTION.KEY=VALUE`` items -> {dotted key: value}, values read as YAML (as ``--set``)."""
    out: dict[str, Any] = {}
    for item in _items(value):
        if not isinstance(item, str) or "=" not in item:
            raise ValueError(f"expected SECTION.KEY=VALUE items, got {_shown(item)}")
        key, raw = (part.strip() for part in item.split("=", 1))
        try:
            parsed = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ValueError(f"{key}: cannot parse {raw!r}") from None
        if isinstance(parsed, str) and _EXPONENT_NUMBER.fullmatch(parsed.strip()):
            parsed = float(parsed)  # YAML 1.1 reads 1e-3 (no dot) as text
        out[key.replace("-", "_")] = parsed
    return out


def _time(value: Any) -> tuple[str, float, TimeKind]:
    """(as written, seconds, kind) of a time: a datetime (YAML reads unquoted ISO 8601 as one),
    ISO 8601 text, or a number of seconds. A datetime without a zone is UTC."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ValueError(f"expected a finite number of seconds, got {value!r}")
        return repr(value), float(value), "seconds"
    if isinstance(value, str):
        text = value.strip()
        try:
            return text, float(text), "seconds"
        except ValueError:
            pass
        try:
            # Python 3.10's fromisoformat knows no 'Z'
            value = dt.datetime.fromisoformat(re.sub(r"[zZ]$", "+00:00", text))
        except ValueError:
            raise ValueError(
                f"expected an ISO 8601 datetime (2024-05-01T14:30:00Z) or seconds, got {text!r}"
            ) from None
    if isinstance(value, dt.date) and not isinstance(value, dt.datetime):
        value = dt.datetime(value.year, value.month, value.day)
    if not isinstance(value, dt.datetime):
        raise ValueError(f"expected an ISO 8601 datetime or seconds, got {_shown(value)}")
    if value.tzinfo is None:
        value = value.replace(tzinfo=dt.timezone.utc)
    return value.isoformat(), value.timestamp(), "datetime"


_PARSERS: dict[str, Callable[[Any], Any]] = {
    "id": _text,
    "path": _text,
    "format": _text,
    "camera": _text,
    "masks": _text,
    "boxes": _text,
    "box_masks": _flag,
    "mask_id": _ids,
    "lidar_topic": _text,
    "image_topic": _text,
    "camera_info_topic": _text,
    "mask_topic": _text,
    "max_offset_ms": _positive,
    "kitti_camera": _text,
    "max_frames": _count,
    "init": _text,
    "mounting": _text,
    "start": _text,
    "method": _text,
    "config": _text,
    "set": _sets,
    "rig": _text,
    "time": _time,
}
"""Every key a row may have, and how its value is read."""
_TEXT_OPTIONS = ("lidar_topic", "image_topic", "camera_info_topic", "mask_topic", "kitti_camera")
_NOT_DEFAULTS = ("id", "path")


def _where(manifest: Path, number: int | None, row: Mapping[str, Any]) -> str:
    if number is None:
        return f"{manifest}: defaults"
    name = row.get("id")
    shown = f" (id {str(name).strip()!r})" if isinstance(name, (str, int)) and name != "" else ""
    return f"{manifest}: row {number}{shown}"


def _parse_row(raw: Any, where: str) -> dict[str, Any]:
    """A row's keys checked and their values read (unknown keys and bad values refused)."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping of keys, got {_shown(raw)}")
    unknown = sorted(str(k) for k in raw if k not in _PARSERS)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (a row takes {', '.join(_PARSERS)})"
        )
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if value is None or (isinstance(value, str) and not value.strip()):
            continue  # an empty CSV cell or YAML null: not given
        try:
            out[key] = _PARSERS[key](value)
        except ValueError as err:
            raise ConfigError(f"{where}: {key}: {err}") from None
    return out


def _derived_id(path_text: str, base: Path) -> str:
    """The default id: the path relative to the manifest's folder, ``/`` turned into ``-``."""
    p = Path(path_text)
    try:
        rel = (base / p).resolve().relative_to(base.resolve()) if not p.is_absolute() else p
    except ValueError:
        rel = p
    parts = [part for part in rel.parts if part not in ("/", "..", ".")] or [rel.name]
    text = re.sub(r"[^A-Za-z0-9._-]+", "_", "-".join(parts)).strip("._-")
    return text[:128] or "recording"


def _resolve(text: str | None, base: Path) -> Path | None:
    if text is None:
        return None
    p = Path(text).expanduser()
    return p if p.is_absolute() else base / p


def _recording(values: dict[str, Any], number: int, base: Path, where: str) -> Recording:
    if "path" not in values:
        raise ConfigError(f"{where}: no path (every recording needs the path of its data)")
    rid = values.get("id") or _derived_id(values["path"], base)
    if not ID_PATTERN.fullmatch(rid) or rid in (".", ".."):
        raise ConfigError(
            f"{where}: id {rid!r} cannot name a folder: use letters, digits and ._- "
            "(at most 128, starting with a letter or digit)"
        )
    texts: dict[str, Any] = {k: values[k] for k in _TEXT_OPTIONS if k in values}
    options = ReadOptions(
        camera=_resolve(values.get("camera"), base),
        masks=_resolve(values.get("masks"), base),
        boxes=_resolve(values.get("boxes"), base),
        **texts,
        box_masks=values.get("box_masks", False),
        mask_id=values.get("mask_id") or None,
        max_offset_ms=values.get("max_offset_ms", 5.0),
        max_frames=values.get("max_frames"),
    )
    text, seconds, _ = values.get("time", (None, None, "order"))
    return Recording(
        id=rid,
        path=_resolve(values["path"], base) or base,
        row=number,
        format=values.get("format"),
        read_options=options,
        init=_resolve(values.get("init"), base),
        mounting=values.get("mounting"),
        start=values.get("start"),
        method=values.get("method", "default"),
        config=_resolve(values.get("config"), base),
        config_changes=values.get("set", {}),
        rig=values.get("rig", DEFAULT_RIG),
        time=text,
        time_s=seconds,
    )


def _check_settings(rec: Recording, where: str, configs: dict[str, None]) -> None:
    """Refuse what ``run_calibration`` would refuse before reading any data: an unknown format,
    method, start or mounting, both init and mounting, a bad config file or ``set`` item, an
    unreadable init file. ``configs`` remembers the (config, set) pairs already checked."""
    from icpnp.calibrate import STARTS
    from icpnp.dataset import READERS
    from icpnp.dataset.extrinsic import read_extrinsic
    from icpnp.methods import METHODS
    from icpnp.methods.initialization import mounting_rotation
    from icpnp.pipeline import run_config

    if rec.format is not None and rec.format not in READERS:
        raise ConfigError(f"{where}: format: unknown {rec.format!r} (see 'icpnp formats')")
    if rec.method not in METHODS:
        raise ConfigError(f"{where}: method: unknown {rec.method!r}; choose {', '.join(METHODS)}")
    if rec.start is not None and rec.start not in STARTS:
        raise ConfigError(f"{where}: start: unknown {rec.start!r}; choose {', '.join(STARTS)}")
    if rec.init is not None and rec.mounting is not None:
        raise ConfigError(f"{where}: give either init or mounting, not both")
    try:
        if rec.mounting is not None and rec.mounting != "all":
            mounting_rotation(rec.mounting)
        key = json.dumps([str(rec.config), dict(rec.config_changes)], sort_keys=True, default=str)
        if key not in configs:
            run_config(rec.config, dict(rec.config_changes))
            configs[key] = None
        if rec.init is not None:
            read_extrinsic(rec.init)
    except IcpnpError as err:
        text = re.sub(r"^--set ", "set ", str(err))
        raise type(err)(f"{where}: {text}") from None


def _rows_of_yaml(path: Path) -> tuple[list[Any], dict[str, Any]]:
    doc = read_yaml(path)
    if isinstance(doc, list):
        return doc, {}
    if isinstance(doc, dict) and "recordings" in doc:
        unknown = sorted(str(k) for k in doc if k not in ("recordings", "defaults"))
        if unknown:
            raise ConfigError(
                f"{path}: unknown key {unknown[0]!r} (a manifest holds recordings and defaults)"
            )
        rows, defaults = doc["recordings"], doc.get("defaults") or {}
        if not isinstance(rows, list):
            raise ConfigError(f"{path}: recordings: expected a list of rows")
        if not isinstance(defaults, dict):
            raise ConfigError(f"{path}: defaults: expected a mapping of keys")
        return rows, defaults
    raise ConfigError(
        f"{path}: expected a list of recordings, or a mapping with 'recordings' (and 'defaults')"
    )


def _rows_of_csv(path: Path) -> list[Any]:
    text = read_text(path, what="CSV manifest").removeprefix("\ufeff")  # a spreadsheet's BOM
    try:
        table = list(csv.reader(io.StringIO(text)))
    except csv.Error as err:
        raise DatasetError(f"{path}: not valid CSV ({err})") from None
    table = [line for line in table if any(cell.strip() for cell in line)]
    if not table:
        return []
    header = [h.strip() for h in table[0]]
    unknown = [h for h in header if h not in _PARSERS]
    if unknown:
        raise ConfigError(f"{path}: unknown column {unknown[0]!r} (columns: {', '.join(_PARSERS)})")
    if len(set(header)) != len(header):
        twice = next(h for h in header if header.count(h) > 1)
        raise ConfigError(f"{path}: column {twice!r} appears twice")
    rows = []
    for number, line in enumerate(table[1:], start=1):
        if len(line) > len(header):
            raise ConfigError(
                f"{path}: row {number}: {len(line)} cells under a header of {len(header)}"
            )
        line += [""] * (len(header) - len(line))  # a short row: its missing cells are not given
        rows.append(dict(zip(header, line, strict=True)))
    return rows


def read_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Read and check a manifest (YAML or CSV, by suffix; see the module docstring).

    Raises:
        ConfigError: a bad row (named by number and id) or a bad manifest as a whole.
        DatasetError: the manifest, or a row's config or init file, cannot be read.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        raw_rows, raw_defaults = _rows_of_yaml(path)
    elif suffix == ".csv":
        raw_rows, raw_defaults = _rows_of_csv(path), {}
    else:
        raise ConfigError(f"{path}: a manifest is a .yaml, .yml or .csv file")
    if not raw_rows:
        raise ConfigError(f"{path}: no recordings")
    base = path.resolve().parent
    defaults = _parse_row(raw_defaults, _where(path, None, {}))
    fixed = [k for k in _NOT_DEFAULTS if k in defaults]
    if fixed:
        raise ConfigError(f"{path}: defaults: {fixed[0]} is each row's own")
    recordings: list[Recording] = []
    seen: dict[str, int] = {}
    kinds: set[TimeKind] = set()
    configs: dict[str, None] = {}
    for number, raw in enumerate(raw_rows, start=1):
        where = _where(path, number, raw if isinstance(raw, dict) else {})
        own = _parse_row(raw, where)
        values = {**defaults, **own}
        if "set" in defaults and "set" in own:
            values["set"] = {**defaults["set"], **own["set"]}
        rec = _recording(values, number, base, where)
        where = _where(path, number, {"id": rec.id})
        if rec.id in seen:
            raise ConfigError(
                f"{where}: id {rec.id!r} is also row {seen[rec.id]}'s (the id names the results "
                "folder: give each recording its own)"
            )
        seen[rec.id] = number
        kinds.add(values["time"][2] if "time" in values else "order")
        if len(kinds) > 1:
            raise ConfigError(f"{where}: time: {_mixed_times(kinds)}")
        _check_settings(rec, where, configs)
        recordings.append(rec)
    return Manifest(path, tuple(recordings), next(iter(kinds)))


def _mixed_times(kinds: set[TimeKind]) -> str:
    if "order" in kinds:
        return "given for some rows and not others: give every row a time, or none"
    return "datetimes and numbers of seconds mixed: use one kind for every row"
