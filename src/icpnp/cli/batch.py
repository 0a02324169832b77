"""``icpnp batch``: calibrate every recording of a manifest on Dask distributed."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import app, fail, setup_logging
from icpnp.errors import IcpnpError

_RUN = "Cluster"


class _ProgressBar:
    """The batch as a whole on a rich progress bar (stderr): finished / to run, failures."""

    def __init__(self, progress: Any) -> None:
        self.progress = progress
        self.task: Any = None
        self.failed = 0
        self.fail_verdicts = 0

    def planned(self, to_run: int, kept: int) -> None:
        kept_text = f" ({kept} kept from an earlier run)" if kept else ""
        self.task = self.progress.add_task(f"calibrating{kept_text}", total=to_run, failures="")

    def finished(self, row: dict[str, Any]) -> None:
        self.failed += row.get("status") != "done"
        self.fail_verdicts += row.get("verdict") == "FAIL"
        text = f"[red]{self.failed} failed[/red]  " if self.failed else ""
        text += f"{self.fail_verdicts} FAIL" if self.fail_verdicts else ""
        self.progress.update(self.task, advance=1, failures=text)


@contextmanager
def _progress(enabled: bool) -> Iterator[Any]:
    """A progress bar on a terminal's stderr; None when disabled or stderr is no terminal."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
    )

    console = Console(stderr=True)
    if not enabled or not console.is_terminal:
        yield None
        return
    columns = (
        SpinnerColumn(),
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[failures]}"),
    )
    with Progress(*columns, console=console) as progress:
        yield _ProgressBar(progress)


@app.command()
def batch(
    manifest: Annotated[
        Path,
        typer.Argument(
            help="Manifest (.yaml or .csv): one row per recording with its path and, as "
            "needed, id, rig, time, format, reader options, init/mounting, method, config, set."
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="Results folder: recordings/<id>/, results.parquet, results.csv, summary.html.",
        ),
    ],
    workers: Annotated[
        int | None,
        typer.Option(
            min=1, help="Worker processes of the local cluster (default 2).", rich_help_panel=_RUN
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            metavar="ADDRESS",
            help="A running Dask scheduler (tcp://host:8786) instead of the local cluster; its "
            "workers need icpnp and the recordings and --out at the same paths.",
            rich_help_panel=_RUN,
        ),
    ] = None,
    worker_retries: Annotated[
        int,
        typer.Option(
            min=0,
            help="Starts of a recording again after its worker died (local cluster); then it is "
            "recorded as worker-died.",
            rich_help_panel=_RUN,
        ),
    ] = 2,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Rerun every recording, also those with a result (a FAIL still never replaces "
            "a PASS/WARN result: it goes to recordings/<id>/failed/).",
        ),
    ] = False,
    retry_failed: Annotated[
        bool,
        typer.Option(
            "--retry-failed", help="Rerun the recordings that ended bad-input, error, worker-died."
        ),
    ] = False,
    no_report: Annotated[
        bool, typer.Option("--no-report", help="Do not write each recording's report.html.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
) -> None:
    """Calibrate every recording of a manifest, in parallel on Dask distributed; rerun to
    resume (recordings with a result are skipped).

    Exit 0 when the batch ran, even if recordings failed (the table and results.csv say which);
    2 for a bad manifest or --out.

    Example: [bold]icpnp batch fleet.yaml --out fleet-results/ --workers 4[/bold]
    """
    import logging

    from icpnp.fleet.batch import (
        DEFAULT_WORKERS,
        check_batch_output,
        require_fleet,
        run_batch,
    )
    from icpnp.fleet.manifest import read_manifest

    setup_logging(logging.ERROR if quiet else logging.WARNING)
    if scheduler is not None and workers is not None:
        fail("--workers sizes the local cluster; with --scheduler the cluster's workers run it")
    try:
        require_fleet()
        recordings = read_manifest(manifest)
        check_batch_output(out, recordings)  # run_batch checks too: here, before the bar shows
        with _progress(not quiet) as progress:
            outcome = run_batch(
                recordings,
                out,
                workers=workers or DEFAULT_WORKERS,
                scheduler=scheduler,
                worker_retries=worker_retries,
                force=force,
                retry_failed=retry_failed,
                report=not no_report,
                progress=progress,
            )
    except IcpnpError as err:
        fail(str(err))
    except KeyboardInterrupt:
        fail(f"{out}: interrupted; the recordings that finished are kept (rerun to resume)", 130)
    except (OSError, TimeoutError) as err:  # the cluster went away (CommClosedError is one)
        fail(
            f"{out}: the batch stopped: {type(err).__name__}: {err}; the recordings that "
            "finished are kept (rerun to resume)",
            1,
        )
    if not quiet:
        print_outcome(outcome, out)


_MAX_LISTED = 8
_STYLE = {"PASS": "green", "WARN": "yellow", "FAIL": "red"}


def print_outcome(outcome: Any, out: Path) -> None:
    """One screen: recordings per outcome, the failures (a few), where the files are."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from icpnp.fleet.summary import status_counts

    con = Console(highlight=False)
    rows = outcome.rows
    con.print(
        f"icpnp batch: {len(rows)} recordings, {len(outcome.ran)} run now, "
        f"{len(outcome.kept)} kept from an earlier run"
    )
    t = Table()
    t.add_column("outcome")
    t.add_column("recordings", justify="right")
    for key, n in status_counts(rows).items():
        if n:
            t.add_row(f"[{_STYLE.get(key, 'bold red')}]{key}[/]", str(n))
    con.print(t)
    failed = [r for r in rows if r.get("status") != "done"]
    for r in failed[:_MAX_LISTED]:
        text = escape(f"{r['id']}: {r['status']}: {r.get('error') or ''}")
        con.print(f"  [red]x[/red] {text}", soft_wrap=True)
    if len(failed) > _MAX_LISTED:
        con.print(f"  ... and {len(failed) - _MAX_LISTED} more (results.csv lists them all)")
    files = {k: escape(str(v)) for k, v in outcome.files.items()}
    con.print(f"tables: {files['parquet']}, {files['csv']}")
    con.print(f"summary: {files['summary']}   per recording: {escape(str(out / 'recordings'))}/ID/")
