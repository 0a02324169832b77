"""The ``icpnp`` command line.

Exit codes: 0 success; 1 the run finished but the result failed its own quality check (it is
still written, and marked); 2 bad input (one line on stderr naming the file and the problem);
130 interrupted.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from icpnp import __version__
from icpnp.errors import IcpnpError

app = typer.Typer(
    name="icpnp",
    help=(
        "Targetless lidar-camera extrinsic calibration from one ordinary object seen in two or "
        "more frames (ICPnP).\n\n"
        "Quick start:  icpnp demo --out /tmp/icpnp-demo"
    ),
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
)


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.echo(f"icpnp: error: {message}", err=True)
    raise typer.Exit(code)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"icpnp {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """icpnp: lidar-camera extrinsic calibration without a target."""


def _parse_sets(values: list[str] | None) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in values or []:
        if "=" not in item:
            _fail(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        out[key.strip().replace("-", "_")] = yaml.safe_load(raw)
    return out


@app.command()
def simulate(
    scenario: Annotated[
        str, typer.Argument(help="paper, spread, spread-16-distorted, fisheye, car, person, multi")
    ],
    out: Annotated[
        Path, typer.Argument(help="Output folder: OUT/data, OUT/truth.yaml, OUT/init.yaml")
    ],
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same scene).")] = 0,
    frames: Annotated[
        int | None, typer.Option(help="Number of frames.", rich_help_panel="Scene")
    ] = None,
    object_: Annotated[
        str | None, typer.Option("--object", help="jackal, car or person.", rich_help_panel="Scene")
    ] = None,
    lidar: Annotated[
        str | None,
        typer.Option(
            help="os1-16, vlp-16, os1-32, vlp-32c, hdl-64, os1-64, os1-128.",
            rich_help_panel="Sensors",
        ),
    ] = None,
    camera: Annotated[
        str | None,
        typer.Option(
            help="realsense, realsense-distorted, wide-rational, fisheye, kitti.",
            rich_help_panel="Sensors",
        ),
    ] = None,
    range_noise: Annotated[
        float | None, typer.Option(help="Lidar range noise, m (std).", rich_help_panel="Noise")
    ] = None,
    mask_noise: Annotated[
        float | None, typer.Option(help="Mask outline noise, px (std).", rich_help_panel="Noise")
    ] = None,
    init_rot: Annotated[
        float | None,
        typer.Option(help="Initial-guess error per Euler axis, deg.", rich_help_panel="Noise"),
    ] = None,
    init_trans: Annotated[
        float | None, typer.Option(help="Initial-guess error per axis, m.", rich_help_panel="Noise")
    ] = None,
    object_clouds: Annotated[
        bool | None,
        typer.Option(
            "--object-clouds/--no-object-clouds",
            help="Also write data/objects/ (each target's own points).",
            rich_help_panel="Scene",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="Any scenario option, key=value (repeatable).", rich_help_panel="Scene"
        ),
    ] = None,
) -> None:
    """Simulate a scene with exact ground truth, written in the icpnp folder layout.

    Example: [bold]icpnp simulate paper /tmp/sim --seed 3[/bold], then
    [bold]icpnp calibrate /tmp/sim/data --init /tmp/sim/init.yaml --out /tmp/res[/bold] and
    [bold]icpnp evaluate /tmp/res/extrinsic.yaml /tmp/sim/truth.yaml[/bold].
    """
    from icpnp.dataset.simulation import write_simulation
    from icpnp.simulate import named_scenario
    from icpnp.simulate import simulate as run_sim

    overrides = _parse_sets(set_)
    for key, value in {
        "n_frames": frames,
        "object": object_,
        "lidar": lidar,
        "camera": camera,
        "range_noise_m": range_noise,
        "mask_noise_px": mask_noise,
        "init_rot_deg": init_rot,
        "init_trans_m": init_trans,
        "object_clouds": object_clouds,
    }.items():
        if value is not None:
            overrides[key] = value
    try:
        sim = run_sim(named_scenario(scenario, **overrides), seed=seed)
        data = write_simulation(sim, out)
    except IcpnpError as err:
        _fail(str(err))
    typer.echo(
        f"wrote {len(sim.dataset.frames)} frames to {data} (truth: {out / 'truth.yaml'}, "
        f"initial guess: {out / 'init.yaml'})"
    )


@app.command()
def calibrate(
    data: Annotated[Path, typer.Argument(help="Dataset folder (camera.yaml, lidar/, masks/).")],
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
            help="default, closest or closest-affine (the paper's).", rich_help_panel="Method"
        ),
    ] = "default",
    config: Annotated[
        Path | None,
        typer.Option(
            help="Configuration YAML (sections solver, quality).", rich_help_panel="Method"
        ),
    ] = None,
    format_: Annotated[
        str | None, typer.Option("--format", help="Dataset format (detected when omitted).")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
    json_: Annotated[
        bool, typer.Option("--json", help="Print the result summary as JSON.")
    ] = False,
) -> None:
    """Calibrate T_cam_lidar (p_cam = T_cam_lidar p_lidar) from object masks and lidar scans.

    Example: [bold]icpnp calibrate DATA --init init.yaml --out results/[/bold]
    """
    import logging

    from icpnp.pipeline import run_calibration

    logging.basicConfig(
        level=logging.ERROR if quiet else logging.WARNING, format="icpnp: %(message)s"
    )
    try:
        result = run_calibration(
            data,
            out,
            init=init,
            method=method,
            mounting=mounting,
            start=start,
            config_path=config,
            dataset_format=format_,
        )
    except IcpnpError as err:
        _fail(str(err))
    if json_:
        typer.echo(
            json.dumps(
                {"out": str(out), **result.summary(), "T_cam_lidar": result.T_cam_lidar.tolist()}
            )
        )
    elif not quiet:
        _print_result(result, out)
    raise typer.Exit(0 if result.quality_ok else 1)


def _print_result(result: Any, out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    status = "[green]PASS[/green]" if result.quality_ok else "[red]FAIL[/red]"
    con.print(f"quality check: {status}   method: {result.method}   converged: {result.converged}")
    for r in result.quality_reasons:
        con.print(f"  [red]-[/red] {r}")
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
    u = result.uncertainty
    con.print(
        "sigma roll/pitch/yaw deg: "
        + " ".join(f"{v:.3f}" for v in u.sigma_rpy_deg)
        + "   sigma x/y/z m: "
        + " ".join(f"{v:.4f}" for v in u.sigma_xyz_m)
    )
    con.print(f"wrote {out / 'extrinsic.yaml'} and {out / 'report.json'}")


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
        _fail(str(err))
    if json_:
        typer.echo(json.dumps(m))
        return
    _print_metrics(m)


def _print_metrics(m: dict[str, Any]) -> None:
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


@app.command()
def demo(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Folder for the simulated data and the results.")
    ] = Path("icpnp-demo"),
    seed: Annotated[int, typer.Option(help="Random seed of the scene.")] = 0,
    method: Annotated[str, typer.Option(help="default, closest or closest-affine.")] = "default",
) -> None:
    """Simulate the paper's scenario and calibrate it end to end, printing the Table 2 errors.

    Two frames of a Jackal-sized robot 3-4 m ahead, an OS1-32-like lidar, a 640x480 camera, and
    an initial guess 45 deg off in roll, pitch and yaw and 0.5 m off on each axis.
    """
    import logging

    from icpnp.dataset.simulation import write_simulation
    from icpnp.metrics import table2_metrics
    from icpnp.pipeline import run_calibration
    from icpnp.simulate import named_scenario
    from icpnp.simulate import simulate as run_sim

    logging.basicConfig(level=logging.WARNING, format="icpnp: %(message)s")
    try:
        sim = run_sim(named_scenario("paper"), seed=seed)
        data = write_simulation(sim, out / "sim")
        typer.echo(f"simulated the paper's scenario in {data}")
        result = run_calibration(
            data, out / "result", init=out / "sim" / "init.yaml", method=method
        )
    except IcpnpError as err:
        _fail(str(err))
    _print_result(result, out / "result")
    typer.echo(
        "two frames of a 0.5 m robot determine the extrinsic only to about a degree: the sigmas "
        "above say how far to trust this run, benchmarks/table2.py measures the spread over many "
        "trials, and frames at more distances tighten it"
    )
    init_err = table2_metrics(result.T_init, sim.T_cam_lidar_true)
    typer.echo(
        f"initial guess was {init_err['rotation_deg']:.1f} deg and "
        f"{100 * init_err['translation_m']:.0f} cm off"
    )
    _print_metrics(
        table2_metrics(
            result.T_cam_lidar, sim.T_cam_lidar_true, sim.dataset.camera, _object_points(sim)
        )
    )
    raise typer.Exit(0 if result.quality_ok else 1)


def _object_points(sim: Any) -> Any:
    import numpy as np

    return np.concatenate(
        [sim.object_points(f.stem, n) for f in sim.dataset.frames for n in f.masks]
    )


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("icpnp: interrupted", err=True)
        sys.exit(130)
