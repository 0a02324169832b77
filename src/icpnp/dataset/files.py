"""Small file helpers shared by the readers and writers."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from icpnp.dataset.limits import (
    MAX_INT_DIGITS,
    MAX_YAML_DEPTH,
    MAX_YAML_NODES,
    read_text,
)
from icpnp.errors import DatasetError


def _file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give: 0o666 less the umask (mkstemp's own
    0o600 would make results unreadable to the rest of a team or a ROS launch user)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write a file through a temporary sibling and rename it into place.

    A failure half-way (full disk, Ctrl-C) never leaves a truncated file where a good one was.
    The file gets the usual permissions (0o666 less the umask).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, _file_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """Parse a YAML file with bounds: at most :data:`~icpnp.dataset.limits.MAX_TEXT_BYTES`,
    collections nested at most :data:`~icpnp.dataset.limits.MAX_YAML_DEPTH` deep, aliases
    expanding to at most :data:`~icpnp.dataset.limits.MAX_YAML_NODES` nodes, integers of at
    most :data:`~icpnp.dataset.limits.MAX_INT_DIGITS` digits.

    The bounds are checked on the parser's event stream, which is read without recursion,
    before anything is built: a file nested 100,000 levels deep or a billion-laughs file of
    anchors is refused in milliseconds instead of exhausting the stack or the memory (PyYAML's
    composer recurses per level; aliases share objects that numpy then copies out in full).

    Raises:
        DatasetError: missing, unreadable, too large, too deep, too many nodes, or not valid
            YAML (the file is named).
    """
    path = Path(path)
    text = read_text(path, what="YAML file")
    try:
        check_yaml_bounds(yaml.parse(text, Loader=_BoundedLoader), path)
        return yaml.load(text, Loader=_BoundedLoader)  # a SafeLoader subclass
    except yaml.YAMLError as err:
        raise DatasetError(f"{path}: not valid YAML ({_first_line(err)})") from err
    except (ValueError, OverflowError) as err:  # e.g. a timestamp like 2001-02-30
        raise DatasetError(f"{path}: not valid YAML ({_first_line(err)})") from err


def check_yaml_bounds(events: Iterable[Any], where: object) -> None:
    """Walk YAML parser events; refuse nesting deeper than MAX_YAML_DEPTH and more than
    MAX_YAML_NODES nodes once aliases are expanded (each alias counts its anchor's size)."""
    expanded = 0
    open_: list[tuple[str | None, int]] = []  # (anchor, expanded count at its start)
    sizes: dict[str, int] = {}
    for event in events:
        if isinstance(event, yaml.CollectionStartEvent):
            open_.append((event.anchor, expanded))
            expanded += 1
            if len(open_) > MAX_YAML_DEPTH:
                raise DatasetError(f"{where}: YAML nested deeper than {MAX_YAML_DEPTH} levels")
        elif isinstance(event, yaml.CollectionEndEvent) and open_:
            anchor, start = open_.pop()
            if anchor is not None:
                sizes[anchor] = expanded - start
        elif isinstance(event, yaml.AliasEvent):
            expanded += sizes.get(event.anchor or "", 1)
        elif isinstance(event, yaml.ScalarEvent):
            expanded += 1
            if event.anchor is not None:
                sizes[event.anchor] = 1
        if expanded > MAX_YAML_NODES:
            raise DatasetError(
                f"{where}: YAML expands to more than {MAX_YAML_NODES:,} nodes (aliases counted "
                "in full)"
            )


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a JSON file of at most MAX_TEXT_BYTES; nesting too deep for the decoder, numbers
    of too many digits and malformed text are a DatasetError naming the file."""
    import json

    path = Path(path)
    text = read_text(path, what="JSON file")
    try:
        return json.loads(text)
    except RecursionError as err:  # the C decoder unwinds cleanly at the recursion limit
        raise DatasetError(f"{path}: JSON nested too deep") from err
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: not valid JSON (line {err.lineno}: {err.msg})") from err
    except ValueError as err:  # an integer of more than 4300 digits
        raise DatasetError(f"{path}: not valid JSON ({_first_line(err)})") from err


def _first_line(err: BaseException) -> str:
    """The error's message on one line (a YAML error's problem and where it is)."""
    problem, mark = getattr(err, "problem", None), getattr(err, "problem_mark", None)
    if problem:
        text = f"{problem} at line {mark.line + 1}" if mark is not None else str(problem)
    else:
        text = str(err).strip()
    line = text.splitlines()[0].strip() if text else type(err).__name__
    return line if len(line) <= 160 else line[:157] + "..."


def _int_constructor(loader: Any, node: Any) -> Any:
    if len(str(node.value)) > MAX_INT_DIGITS:
        raise yaml.constructor.ConstructorError(
            None, None, f"an integer of {len(str(node.value))} digits", node.start_mark
        )
    return yaml.SafeLoader.construct_yaml_int(loader, node)


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader whose integers are at most MAX_INT_DIGITS long."""


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _int_constructor)


def check_output_folder(
    out_dir: str | os.PathLike[str],
    names: Iterable[str],
    inputs: Iterable[str | os.PathLike[str] | None] = (),
) -> Path:
    """Check, without writing anything, that ``out_dir`` can become a results folder.

    Done before any input is read, so that a run that could never write its results fails at
    once (not after a whole calibration).

    Args:
        out_dir: the folder to write (it may not exist yet).
        names: the files and folders that will be written in it.
        inputs: files and folders the run reads; none of them may be replaced by an output.
    Raises:
        DatasetError: ``out_dir`` is a file, lies under a file, is not writable, or an output
            would replace an input (the path is named).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: --out must be a folder, and this is an existing file")
    existing = out
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise DatasetError(f"{out}: cannot create the results folder ({existing} is a file)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DatasetError(f"{out}: cannot write the results folder ({existing} is not writable)")
    taken = {os.path.realpath(out / name): out / name for name in names}
    for given in inputs:
        if given is None:
            continue
        clash = taken.get(os.path.realpath(given))
        if clash is not None:
            raise DatasetError(f"{clash}: --out would replace the input {given} with a result")
    return out
