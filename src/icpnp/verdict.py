"""Findings and the verdict they add up to (no numpy, no I/O: every layer may report findings).

A :class:`Check` is one finding: a stable code for scripts, a level and a message for people that
says what was seen, in numbers, and what to do. Levels: ``fail`` makes the verdict FAIL (do not
use the extrinsic), ``warn`` makes it WARN (usable within the stated uncertainty), ``info`` notes
something that does not limit the result (a dropped observation, points found again). The
verdict is :func:`verdict_of` the checks, and nothing else.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal

Level = Literal["fail", "warn", "info"]
FAIL: Literal["fail"] = "fail"
WARN: Literal["warn"] = "warn"
INFO: Literal["info"] = "info"
Verdict = Literal["PASS", "WARN", "FAIL"]


@dataclass(frozen=True)
class Check:
    """One finding: a stable code (for scripts), a level and the message for people."""

    code: str
    level: Level
    message: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Check:
        return cls(str(d["code"]), d["level"], str(d["message"]))


def verdict_of(checks: Iterable[Check]) -> Verdict:
    """FAIL if any check failed, WARN if any warned, else PASS."""
    levels = {c.level for c in checks}
    return "FAIL" if FAIL in levels else "WARN" if WARN in levels else "PASS"
