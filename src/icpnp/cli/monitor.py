"""``icpnp monitor``: the extrinsic over a long recording, and when it changed."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import app, fail, input_options, parse_sets, progress_display, setup_logging
from icpnp.errors import IcpnpError


@app.command()
@input_options
def monitor(
    data: Annotated[
        Path,
        typer.Argument(
            help="A long recording: icpnp folder, KITTI raw/odometry/360 drive (read a chunk "
            "at a time); a bag or another layout is read whole."
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="Output folder (monitor.html, monitor.parquet/.csv, .json)."
        ),
    ],
    init: Annotated[
        Path | None,
        typer.Option(
            help="Initial guess of the first window (extrinsic YAML).", show_default=False
        ),
    ] = None,
    mounting: Annotated[
        str | None, typer.Option(help="Without --init: the mounting code (default +x-z).")
    ] = None,
    reference: Annotated[
        Path | None,
        typer.Option(
            help="Measure changes from this extrinsic (the last good calibration) instead of "
            "the first windows'."
        ),
    ] = None,
    window: Annotated[
        int | None, typer.Option(help="Frames per window (monitor.window_frames, default 10).")
    ] = None,
    every: Annotated[
        int | None, typer.Option(help="A window every this many frames (default 5).")
    ] = None,
    stride: Annotated[
        int | None, typer.Option(help="Use every this-many-th frame (default 1).")
    ] = None,
    frame_period_s: Annotated[
        float | None,
        typer.Option(help="Seconds between frames, for recordings without timestamps."),
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="Configuration YAML (any section; monitor: ...).")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", metavar="SECTION.KEY=VALUE", help="Change one configuration value."),
    ] = None,
    fail_on_change: Annotated[
        bool, typer.Option("--fail-on-change", help="Exit 1 when a change is detected.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
    dataset_format: str | None = None,
    read_options: Any = None,
) -> None:
    """Calibrate sliding windows over a recording and flag when the extrinsic changed.

    Example: [bold]icpnp monitor DRIVE --init init.yaml --out monitor/[/bold]
    """
    import logging

    setup_logging(logging.ERROR if quiet else logging.WARNING)
    try:
        from icpnp.dataset.extrinsic import read_extrinsic
        from icpnp.dataset.files import check_output_folder
        from icpnp.fleet.monitor import monitor as run_monitor
        from icpnp.fleet.monitor_files import MONITOR_FILES, write_monitor
        from icpnp.pipeline import run_config

        given = (data, init, reference, config, read_options.camera, read_options.masks)
        check_output_folder(out, MONITOR_FILES, (*given, read_options.boxes))
        _require_pyarrow()
        changes = dict(parse_sets(set_) or {})
        for key, value in (("window_frames", window), ("every_frames", every), ("stride", stride)):
            if value is not None:
                changes[f"monitor.{key}"] = value
        cfg = run_config(config, changes)
        T_init = read_extrinsic(init) if init is not None else None
        T_ref = read_extrinsic(reference) if reference is not None else None
        with progress_display(not quiet) as progress:
            result = run_monitor(
                data,
                format=dataset_format,
                options=read_options,
                T_init=T_init,
                mounting=mounting,
                reference=T_ref,
                config=cfg,
                frame_period_s=frame_period_s,
                progress=progress,
            )
        written = write_monitor(out, result)
    except IcpnpError as err:
        fail(str(err))
    if not quiet:
        from rich.console import Console

        console = Console()
        counts: dict[str, int] = {}
        for w in result.windows:
            counts[w.verdict] = counts.get(w.verdict, 0) + 1
        console.print(
            f"{len(result.windows)} windows over {result.duration_s:.1f} s of recording "
            f"({', '.join(f'{v} {k}' for k, v in sorted(counts.items()))}), "
            f"{result.realtime_factor:.1f}x real time"
        )
        if result.detection.changes:
            for c in result.detection.changes:
                console.print(f"[bold yellow]change[/bold yellow]: {c.describe()}")
        else:
            console.print("[green]no change detected[/green]")
        console.print(f"wrote {written['html']} and {written['parquet'].name}/.csv")
    raise typer.Exit(1 if fail_on_change and result.detection.changes else 0)


def _require_pyarrow() -> None:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        from icpnp.errors import ConfigError

        raise ConfigError(
            'icpnp monitor writes Parquet tables with pyarrow: pip install "icpnp[fleet]"'
        ) from None
