"""``icpnp calibrate`` and ``icpnp evaluate``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import (
    app,
    fail,
    input_options,
    parse_sets,
    progress_display,
    setup_logging,
)
from icpnp.errors import CalibrationError, IcpnpError


@app.command()
@input_options
def calibrate(
    data: Annotated[
        Path,
        typer.Argument(
            help="Dataset: icpnp folder, KITTI drive/object folder, ROS bag, CalibAnything frame."
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Results folder (extrinsic.yaml, report.json).")
    ],
    init: Annotated[
        Path | None, typer.Option(help="Initial guess (extrinsic YAML).", rich_help_panel="Start")
    ] = None,
    mounting: Annotated[
        str | None,
        typer.Option(
            help=(
                "Without --init: +x-z (default: camera looks along lidar +x), any code like "
                "-y-z, front/back/left/right, or 'all'."
            ),
            rich_help_panel="Start",
        ),
    ] = None,
    start: Annotated[
        str | None,
        typer.Option(
            help="auto (object-bearing hypotheses) or given (start exactly from --init).",
            rich_help_panel="Start",
        ),
    ] = None,
    method: Annotated[
        str,
        typer.Option(
            help="default, or the paper's closest, closest-affine, keypoints.",
            rich_help_panel="Method",
        ),
    ] = "default",
    config: Annotated[
        Path | None,
        typer.Option(
            help=(
                "Configuration YAML: any of the sections solver, start, objective, default, "
                "closest, keypoints, quality, extraction, rig, scene (a run's config.yaml lists "
                "them all)."
            ),
            rich_help_panel="Method",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="SECTION.KEY=VALUE",
            help="Change one configuration value (repeatable), e.g. objective.fine_loss=huber.",
            rich_help_panel="Method",
        ),
    ] = None,
    scene: Annotated[
        str | None,
        typer.Option(
            help=(
                "Scene refinement after the objects: auto (where frames have images), on (and "
                "an error without images), off (objects only). Same as --set scene.mode=..."
            ),
            rich_help_panel="Method",
        ),
    ] = None,
    dataset_format: str | None = None,
    read_options: Any = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
    json_: Annotated[
        bool, typer.Option("--json", help="Print the result summary as JSON.")
    ] = False,
    no_report: Annotated[
        bool, typer.Option("--no-report", help="Do not write OUTDIR/report.html and pictures/.")
    ] = False,
    rerun: Annotated[
        bool,
        typer.Option(
            "--rerun", help='Also write OUTDIR/recording.rrd (pip install "icpnp\\[viz]").'
        ),
    ] = False,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Let a FAIL result replace a PASS/WARN result in OUTDIR (else: OUTDIR/failed/).",
        ),
    ] = False,
) -> None:
    """Calibrate T_cam_lidar (p_cam = T_cam_lidar p_lidar) from object masks and lidar scans.

    Example: [bold]icpnp calibrate DATA --init init.yaml --out results/[/bold]
    """
    import logging

    from icpnp.pipeline import results_folder, run_calibration

    setup_logging(logging.ERROR if quiet else logging.WARNING)
    changes = parse_sets(set_)
    if scene is not None:
        if scene not in ("auto", "on", "off"):
            fail(f"--scene: {scene!r} is not one of auto, on, off")
        changes["scene.mode"] = scene
    try:
        with progress_display(not (quiet or json_)) as progress:
            result = run_calibration(
                data,
                out,
                init=init,
                method=method,
                mounting=mounting,
                start=start,
                config_path=config,
                config_changes=changes,
                dataset_format=dataset_format,
                read_options=read_options,
                report=not no_report,
                rerun=rerun,
                progress=progress,
                force=force,
            )
    except CalibrationError as err:  # about the data as a whole: name the dataset
        text = str(err)
        fail(text if text.startswith(str(data)) else f"{data}: {text}")
    except IcpnpError as err:
        fail(str(err))
    folder = results_folder(out, result.verdict, force)  # where the run wrote (OUT/failed?)
    if json_:
        typer.echo(
            json.dumps(
                {"out": str(folder), **result.summary(), "T_cam_lidar": result.T_cam_lidar.tolist()}
            )
        )
    elif not quiet:
        print_result(result, folder)
    raise typer.Exit(1 if result.verdict == "FAIL" else 0)


_VERDICT_STYLE = {"PASS": "bold green", "WARN": "bold yellow", "FAIL": "bold red"}
_VERDICT_TEXT = {
    "PASS": "use it",
    "WARN": "usable within the sigmas below; follow the advice to tighten it",
    "FAIL": "do not use this extrinsic",
}


def print_result(result: Any, out: Path) -> None:
    """The verdict, its reasons, the extrinsic and its uncertainty, per-observation residuals."""
    from rich.console import Console
    from rich.table import Table

    from icpnp.geometry import quat_xyzw_from_T

    con = Console()
    v = result.verdict
    con.print(
        f"[{_VERDICT_STYLE[v]}]{v}[/]: {_VERDICT_TEXT[v]}   (method {result.method}, "
        f"{result.iterations} iterations, converged: {result.converged})"
    )
    for r in result.quality_reasons:
        con.print(f"  [red]x[/red] {r}")
    for w in result.warnings:
        con.print(f"  [yellow]![/yellow] {w}")
    t = Table(title="per observation", show_lines=False)
    for c in ("frame/object", "points", "IoU", "edge rms px", "edge rms / expected", "inside"):
        t.add_column(c)
    for o in result.observations:
        t.add_row(
            f"{o.frame}/{o.object}",
            str(o.n_points),
            f"{o.iou:.2f}",
            f"{o.edge_rms_px:.2f}",
            f"{o.edge_rms_ratio:.2f}",
            f"{100 * o.inside_fraction:.0f}%",
        )
    con.print(t)
    T = result.T_cam_lidar
    con.print(
        "T_cam_lidar (p_cam = R p_lidar + t): t = "
        + " ".join(f"{x:+.4f}" for x in T[:3, 3])
        + " m, quat_xyzw = "
        + " ".join(f"{x:+.5f}" for x in quat_xyzw_from_T(T))
    )
    u = result.uncertainty
    corr = u.strongest_correlation
    con.print(
        "sigma roll/pitch/yaw: "
        + " ".join(f"{v:.3f}" for v in u.sigma_rpy_deg)
        + " deg   x/y/z: "
        + " ".join(f"{100 * v:.2f}" for v in u.sigma_xyz_m)
        + f" cm   strongest correlation {corr['between'][0]}-{corr['between'][1]} "
        f"{corr['coefficient']:+.2f}"
    )
    boot = getattr(u, "bootstrap", None)
    if boot:
        con.print(
            f"bootstrap over {boot['observations']} observations ({boot['samples']} resamples): "
            "sigma "
            + " ".join(f"{v:.3f}" for v in boot["sigma_rpy_deg"])
            + " deg, "
            + " ".join(f"{100 * v:.2f}" for v in boot["sigma_xyz_m"])
            + " cm"
        )
    wrote = [out / "extrinsic.yaml", out / "report.json"]
    if (out / "report.html").is_file():
        wrote.append(out / "report.html")
    con.print("wrote " + ", ".join(str(p) for p in wrote))


@app.command()
def evaluate(
    result: Annotated[
        Path, typer.Argument(help="Estimated extrinsic YAML (e.g. OUTDIR/extrinsic.yaml).")
    ],
    truth: Annotated[
        Path, typer.Argument(help="Reference extrinsic YAML (e.g. the simulator's truth.yaml).")
    ],
    data: Annotated[
        Path | None,
        typer.Option(help="Dataset whose camera and lidar points give the pixel error."),
    ] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Compare an extrinsic with a reference: the paper's Table 2 metrics.

    Example: [bold]icpnp evaluate results/extrinsic.yaml sim/truth.yaml --data sim/data[/bold]
    """
    from icpnp.dataset import load_dataset
    from icpnp.dataset.extrinsic import read_extrinsic
    from icpnp.metrics import table2_metrics

    try:
        T_est, T_true = read_extrinsic(result), read_extrinsic(truth)
        camera, pts = None, None
        if data is not None:
            import numpy as np

            ds = load_dataset(data)
            camera = ds.camera
            pts = np.concatenate([f.cloud.points for f in ds.frames])
        m = table2_metrics(T_est, T_true, camera, pts)
    except IcpnpError as err:
        fail(str(err))
    if json_:
        typer.echo(json.dumps(m))
        return
    print_metrics(m)


def print_metrics(m: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="error of the estimate (lidar axes: x forward, y left, z up)")
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_row("translation error (norm)", f"{100 * m['translation_m']:.2f} cm")
    for ax, v in zip("xyz", m["translation_xyz_m"], strict=True):
        t.add_row(f"  along lidar {ax}", f"{100 * v:+.2f} cm")
    t.add_row("  along the optical axis", f"{100 * m['translation_cam_m'][2]:+.2f} cm")
    t.add_row("rotation error (angle)", f"{m['rotation_deg']:.3f} deg")
    for ax, v in zip(("roll", "pitch", "yaw"), m["rpy_deg"], strict=True):
        t.add_row(f"  {ax}", f"{v:+.3f} deg")
    if "mean_pixel_error_px" in m:
        t.add_row("mean pixel error", f"{m['mean_pixel_error_px']:.2f} px")
    Console().print(t)
