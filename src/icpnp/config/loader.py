"""Validated configuration sections: the one loader of every config in icpnp.

A section is a frozen dataclass whose fields carry their own rules in their type hints:

- ``Literal["huber", "cauchy"]``: one of these choices;
- ``Annotated[float, Range(gt=0)]``: a number in a range (floats must also be finite);
- ``Annotated[str, OneOf(names)]``: one of a set of names known only at run time (presets);
- ``bool``, ``int``, ``float``, ``str``, fixed-length tuples and ``tuple[float, ...]`` (any
  length from one).

The rules are checked when a section is built, whether from a YAML mapping
(:func:`load_section`) or in code (``SolverConfig(max_iterations=0)`` raises too), so a bad value
never reaches a solver. Every error is one line naming the key and what it accepts:
``objective.fine_loss: 'cauhcy' is not one of huber, cauchy``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, get_args, get_origin

from icpnp.errors import ConfigError

S = TypeVar("S", bound="Section")


def _number_or_text(text: str) -> float | str:
    """``text`` as a number when it spells one (``1e-3``, ``2``, ``nan``), else unchanged."""
    try:
        return float(text) if len(text) < 64 else text
    except ValueError:
        return text


@dataclass(frozen=True)
class Range:
    """Bounds of a number: ``gt``/``ge`` below, ``lt``/``le`` above (None: unbounded)."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None

    def check(self, value: float) -> str | None:
        """What is wrong with ``value``, or None."""
        if self.gt is not None and not value > self.gt:
            return f"must be > {self.gt:g}"
        if self.ge is not None and not value >= self.ge:
            return f"must be >= {self.ge:g}"
        if self.lt is not None and not value < self.lt:
            return f"must be < {self.lt:g}"
        if self.le is not None and not value <= self.le:
            return f"must be <= {self.le:g}"
        return None

    def describe(self) -> str:
        parts = [
            f"{op} {v:g}"
            for op, v in ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le))
            if v is not None
        ]
        return " and ".join(parts)


@dataclass(frozen=True)
class OneOf:
    """A text value that must be one of ``names`` (presets known when the class is defined)."""

    names: tuple[str, ...]


POSITIVE = Range(gt=0)
NON_NEGATIVE = Range(ge=0)
FRACTION = Range(ge=0, le=1)
AT_LEAST_ONE = Range(ge=1)


def _type_name(tp: Any) -> str:
    return {bool: "true/false", int: "an integer", float: "a number", str: "text"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _coerce(tp: Any, value: Any, where: str) -> Any:
    """``value`` converted to the field type ``tp``, or a ConfigError naming ``where``."""
    meta: tuple[Any, ...] = ()
    if get_origin(tp) is typing.Annotated:
        tp, *rest = get_args(tp)
        meta = tuple(rest)
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping of options, got {value!r}")
        return load_section(tp, value, where)  # type: ignore[type-var]
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices or isinstance(value, bool) != isinstance(choices[0], bool):
            names = ", ".join("'' (empty)" if c == "" else str(c) for c in choices)
            raise ConfigError(f"{where}: {value!r} is not one of {names}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(get_args(tp)):
            return None
        return _coerce(args[0] if len(args) == 1 else Any, value, where)
    if origin is tuple:
        items = get_args(tp)
        if len(items) == 2 and items[1] is Ellipsis:  # tuple[float, ...]: one or more
            if not isinstance(value, (list, tuple)) or not value:
                raise ConfigError(f"{where}: expected a list of numbers, got {value!r}")
            items = (items[0],) * len(value)
        if not isinstance(value, (list, tuple)) or len(value) != len(items):
            raise ConfigError(f"{where}: expected a list of {len(items)} numbers, got {value!r}")
        out = tuple(
            _coerce(a, v, f"{where}[{i}]")
            for i, (a, v) in enumerate(zip(items, value, strict=True))
        )
        return _apply_meta(out, meta, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp in (int, float):
        if isinstance(value, str):
            value = _number_or_text(value)  # YAML 1.1 (PyYAML) reads 1e-3 (no dot) as text
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        if tp is int:
            if not float(value).is_integer():
                raise ConfigError(f"{where}: expected an integer, got {value!r}")
            value = int(value)
        return _apply_meta(tp(value), meta, where)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected text, got {value!r}")
        return _apply_meta(value, meta, where)
    return value


def _apply_meta(value: Any, meta: tuple[Any, ...], where: str) -> Any:
    for m in meta:
        if isinstance(m, Range):
            for v in value if isinstance(value, tuple) else (value,):
                problem = m.check(v)
                if problem:
                    raise ConfigError(f"{where}: {problem}, got {value!r}")
        elif isinstance(m, OneOf) and value not in m.names:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(m.names)}")
    return value


@dataclass(frozen=True)
class Section:
    """Base of every configuration section: fields are checked against their type hints when the
    section is built (see the module docstring). Subclasses add cross-field rules in
    :meth:`problems`."""

    def __post_init__(self) -> None:
        where = type(self).__name__
        hints = typing.get_type_hints(type(self), include_extras=True)
        for f in dataclasses.fields(self):
            value = _coerce(hints[f.name], getattr(self, f.name), f"{where}.{f.name}")
            object.__setattr__(self, f.name, value)
        for problem in self.problems():
            raise ConfigError(f"{where}.{problem}")

    def problems(self) -> list[str]:
        """Cross-field rules broken, each ``"<field>: <what is wrong>"``; none by default."""
        return []

    def to_dict(self) -> dict[str, Any]:
        """Plain Python (tuples as lists): what a run writes as its resolved configuration."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls: type[S], values: Mapping[str, Any] | None, where: str = "") -> S:
        """A section from a mapping: see :func:`load_section`."""
        return load_section(cls, values or {}, where or _default_where(cls))


def _default_where(cls: type) -> str:
    return "config" if cls.__name__ == "CalibrationConfig" else cls.__name__


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def load_section(cls: type[S], values: Mapping[str, Any], where: str) -> S:
    """Build a section from a mapping (a YAML document): unknown keys, wrong types, values out
    of range and misspelt choices are a :class:`ConfigError` of one line naming the key.

    Args:
        cls: the section class. values: key -> value (nested sections as mappings).
        where: the prefix that names the keys in errors (``config``, a file's path, ...).
    """
    if not isinstance(values, Mapping):
        raise ConfigError(
            f"{where or 'config'}: expected a mapping of options, got {type(values).__name__}"
        )
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(map(str, values)) - set(names))
    if unknown:
        raise ConfigError(
            f"{_key(where, unknown[0])}: unknown option; {cls.__name__} has {', '.join(names)}"
        )
    hints = typing.get_type_hints(cls, include_extras=True)
    kwargs = {k: _coerce(hints[k], v, _key(where, k)) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:  # a cross-field rule: name it as the file's key
        msg, prefix = str(err), f"{cls.__name__}."
        raise ConfigError(
            _key(where, msg[len(prefix) :]) if msg.startswith(prefix) else msg
        ) from None


def _key(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def load_file_section(cls: type[S], values: object, path: str) -> S:
    """:func:`load_section` of a file's document: errors read ``PATH: key.sub: problem``."""
    try:
        if not isinstance(values, Mapping):
            raise ConfigError(f"expected a mapping of options, got {type(values).__name__}")
        return load_section(cls, values, "")
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def override(section: S, changes: Mapping[str, Any]) -> S:
    """A copy of ``section`` with ``changes`` applied, validated like a loaded file.

    ``changes`` maps field names, or dotted paths into nested sections
    (``{"objective.fine_loss": "huber"}``), or nested mappings, to values.
    """
    nested: dict[str, Any] = {}
    for key, value in changes.items():
        head, _, rest = str(key).partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        elif isinstance(value, Mapping):
            nested.setdefault(head, {}).update(value)
        else:
            nested[head] = value
    where = _default_where(type(section))
    names = {f.name for f in dataclasses.fields(section)}
    unknown = sorted(set(nested) - names)
    if unknown:
        raise ConfigError(
            f"{where}.{unknown[0]}: unknown option; {type(section).__name__} has "
            f"{', '.join(sorted(names))}"
        )
    current = {f.name: getattr(section, f.name) for f in dataclasses.fields(section)}
    for key, value in nested.items():
        sub = current[key]
        if isinstance(sub, Section) and isinstance(value, Mapping):
            try:
                current[key] = override(sub, value)
            except ConfigError as err:
                raise ConfigError(f"{where}.{key}.{str(err).split('.', 1)[1]}") from err
        else:
            current[key] = value
    values = {k: (v.to_dict() if isinstance(v, Section) else v) for k, v in current.items()}
    return load_section(type(section), values, where)


def describe_field(cls: type, name: str) -> str:
    """What a field accepts, in words (for help texts)."""
    hint = typing.get_type_hints(cls, include_extras=True)[name]
    meta: list[Any] = []
    if get_origin(hint) is typing.Annotated:
        hint, *meta = get_args(hint)
    if get_origin(hint) is Literal:
        return "one of " + ", ".join(map(str, get_args(hint)))
    text = _type_name(hint)
    ranges = [m.describe() for m in meta if isinstance(m, Range)]
    names = [", ".join(m.names) for m in meta if isinstance(m, OneOf)]
    return (
        text
        + (f" {' and '.join(ranges)}" if ranges else "")
        + (f" (one of {names[0]})" if names else "")
    )


__all__ = [
    "AT_LEAST_ONE",
    "FRACTION",
    "NON_NEGATIVE",
    "POSITIVE",
    "OneOf",
    "Range",
    "Section",
    "describe_field",
    "load_file_section",
    "load_section",
    "override",
]
