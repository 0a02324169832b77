"""``icpnp calibrate-rig``: one lidar and several cameras in one run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import (
    BoxMasksOpt,
    FormatOpt,
    MaxFramesOpt,
    MaxOffsetOpt,
    app,
    fail,
    parse_sets,
    progress_display,
    setup_logging,
)
from icpnp.errors import CalibrationError, IcpnpError

_RIG = "Rig"


def _mountings(values: list[str] | None) -> dict[str, str]:
    out = {}
    for v in values or []:
        name, sep, code = v.partition("=")
        if not sep or not name or not code:
            fail(f"--mounting {v!r}: expected CAMERA=CODE, e.g. front=+x-z or left=left")
        out[name] = code
    return out


@app.command("calibrate-rig")
def calibrate_rig_command(
    data: Annotated[
        Path,
        typer.Argument(
            help="A source with several cameras: KITTI raw/odometry/KITTI-360, SUSTech scene, "
            "mmdetection3d nuScenes pkl, ROS bag."
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Results folder (rig.yaml, report.html, <camera>/)."),
    ] = None,
    cameras: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated cameras (default: every camera of the source; "
            "'icpnp calibrate-rig DATA --list' names them).",
            rich_help_panel=_RIG,
        ),
    ] = None,
    list_: Annotated[
        bool,
        typer.Option("--list", help="Print the source's cameras and stop.", rich_help_panel=_RIG),
    ] = False,
    links: Annotated[
        str | None,
        typer.Option(
            help="Known camera-to-camera extrinsics: a links YAML (or an earlier rig.yaml), or "
            "'dataset' for the source's own stereo calibration (KITTI). Without: every camera "
            "alone.",
            rich_help_panel=_RIG,
        ),
    ] = None,
    init: Annotated[
        Path | None,
        typer.Option(help="Initial guesses: an earlier rig.yaml.", rich_help_panel="Start"),
    ] = None,
    mounting: Annotated[
        list[str] | None,
        typer.Option(
            metavar="CAMERA=CODE",
            help="A camera's mounting without --init (repeatable), e.g. left=left, back=-x-z.",
            rich_help_panel="Start",
        ),
    ] = None,
    start: Annotated[
        str | None,
        typer.Option(help="auto or given (as for calibrate).", rich_help_panel="Start"),
    ] = None,
    method: Annotated[
        str, typer.Option(help="default, closest, closest-affine, keypoints.")
    ] = "default",
    config: Annotated[Path | None, typer.Option(help="Configuration YAML.")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", metavar="SECTION.KEY=VALUE", help="Change one configuration value."),
    ] = None,
    format_: FormatOpt = None,
    masks: Annotated[
        Path | None,
        typer.Option(
            help="Folder with one masks folder per camera (masks/<camera>/<stem>.png).",
            rich_help_panel="Input",
        ),
    ] = None,
    boxes: Annotated[
        Path | None,
        typer.Option(
            help="Folder with one box file per camera (boxes/<camera>.json or .txt, or a "
            "label_2 folder boxes/<camera>/).",
            rich_help_panel="Input",
        ),
    ] = None,
    box_masks: BoxMasksOpt = False,
    lidar_topic: Annotated[
        str | None, typer.Option(help="Bag PointCloud2 topic.", rich_help_panel="Input")
    ] = None,
    max_offset_ms: MaxOffsetOpt = 5.0,
    max_frames: MaxFramesOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
    json_: Annotated[bool, typer.Option("--json", help="Print the rig summary as JSON.")] = False,
    no_report: Annotated[
        bool, typer.Option("--no-report", help="Do not write the reports and pictures.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Let a FAIL rig replace a PASS/WARN rig in OUTDIR.")
    ] = False,
) -> None:
    """Calibrate every camera of a rig to its lidar; known camera-to-camera extrinsics
    (--links) tie them in one joint solve.

    Example: [bold]icpnp calibrate-rig DRIVE --links dataset --boxes boxes/ --out rig/[/bold]
    """
    import logging

    from icpnp.dataset import list_cameras
    from icpnp.dataset.types import ReadOptions
    from icpnp.pipeline_rig import run_rig_calibration

    setup_logging(logging.ERROR if quiet else logging.WARNING)
    opts = ReadOptions(
        box_masks=box_masks,
        lidar_topic=lidar_topic,
        max_offset_ms=max_offset_ms,
        max_frames=max_frames,
    )
    try:
        if list_:
            for name in list_cameras(data, format_, opts):
                typer.echo(name)
            return
        if out is None:
            fail("--out: the results folder is needed (only --list runs without it)")
        chosen = [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None
        with progress_display(not (quiet or json_)) as progress:
            rig, folder = run_rig_calibration(
                data,
                out,
                cameras=chosen,
                links=links,
                init=init,
                method=method,
                mounting=_mountings(mounting),
                start=start,
                config_path=config,
                config_changes=parse_sets(set_),
                dataset_format=format_,
                read_options=opts,
                masks=masks,
                boxes=boxes,
                report=not no_report,
                progress=progress,
                force=force,
            )
    except CalibrationError as err:
        text = str(err)
        fail(text if text.startswith(str(data)) else f"{data}: {text}")
    except IcpnpError as err:
        fail(str(err))
    if json_:
        typer.echo(json.dumps({"out": str(folder), **rig.summary()}))
    elif not quiet:
        print_rig(rig, folder)
    raise typer.Exit(1 if rig.verdict == "FAIL" else 0)


def print_rig(rig: Any, out: Path) -> None:
    """Per camera: verdict, position in the lidar frame, sigmas, the first reason."""
    from rich.console import Console
    from rich.table import Table

    from icpnp.geometry import invert_T

    con = Console()
    t = Table(title=f"rig: {rig.verdict}")
    for c in ("camera", "verdict", "position in lidar m", "sigma deg / cm", "why"):
        t.add_column(c)
    for name, r in rig.cameras.items():
        pos = invert_T(r.T_cam_lidar)[:3, 3]
        u = r.uncertainty
        t.add_row(
            name,
            r.verdict,
            " ".join(f"{v:+.3f}" for v in pos),
            f"{max(u.sigma_rpy_deg):.3f} / {100 * max(u.sigma_xyz_m):.1f}",
            (r.verdict_reasons or [""])[0][:90],
        )
    for name, why in rig.errors.items():
        t.add_row(name, "none", "", "", why[:90])
    con.print(t)
    for e in rig.link_errors():
        con.print(
            f"link {e['link']}: result departs {e['rotation_deg']:.3f} deg / "
            f"{100 * e['translation_m']:.2f} cm ({e['sigmas']:.1f} sigmas)"
        )
    con.print(f"wrote {out / 'rig.yaml'} and one folder per camera")
