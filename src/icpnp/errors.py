"""Typed errors raised by icpnp.

The library raises these and never prints or exits; the CLI maps them to one line on stderr and an
exit code (2 for bad input, see :mod:`icpnp.cli`).
"""

from __future__ import annotations


class IcpnpError(Exception):
    """Base class of every error icpnp raises on purpose."""


class DatasetError(IcpnpError):
    """A file or folder is missing, unreadable, corrupt or inconsistent (names the file)."""


class ConfigError(IcpnpError):
    """An option or configuration value is invalid (unknown key, wrong type, out of range)."""


class CalibrationError(IcpnpError):
    """The input cannot give a calibration (too few points, object out of view, degenerate
    motion)."""
