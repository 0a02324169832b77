"""The ``icpnp`` command line.

Exit codes: 0 success; 1 the run finished but the result failed its own quality check (it is
still written, and marked); 2 bad input (one line on stderr naming the file and the problem);
130 interrupted.

Each command lives in its own module; importing them registers them on :data:`app`.
"""

from __future__ import annotations

import sys

import typer

from icpnp.cli import (  # noqa: F401  (registers the commands)
    batch,
    calibrate,
    convert,
    export,
    formats,
    label,
    monitor,
    rig,
    simulate,
)
from icpnp.cli._common import app, one_line_errors


def main() -> None:
    """Console-script entry point."""
    with one_line_errors():
        try:
            app()
        except KeyboardInterrupt:
            typer.echo("icpnp: interrupted", err=True)
            sys.exit(130)


__all__ = ["app", "main"]
