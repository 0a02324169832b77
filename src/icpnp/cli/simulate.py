"""``icpnp simulate`` and ``icpnp demo``: scenes with exact ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import app, fail, parse_sets, setup_logging
from icpnp.cli.calibrate import print_metrics, print_result
from icpnp.errors import IcpnpError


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
    from icpnp.simulate import named_scenario
    from icpnp.simulate import simulate as run_sim
    from icpnp.simulate.writer import write_simulation

    overrides = parse_sets(set_)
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
        fail(str(err))
    typer.echo(
        f"wrote {len(sim.dataset.frames)} frames to {data} (truth: {out / 'truth.yaml'}, "
        f"initial guess: {out / 'init.yaml'})"
    )


@app.command()
def demo(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Folder for the simulated data and the results.")
    ] = Path("icpnp-demo"),
    seed: Annotated[int, typer.Option(help="Random seed of the scene.")] = 0,
    method: Annotated[
        str, typer.Option(help="default, closest, closest-affine or keypoints.")
    ] = "default",
    paper: Annotated[
        bool,
        typer.Option(
            "--paper", help="The paper's two-frame scenario instead (and what limits it)."
        ),
    ] = False,
) -> None:
    """Simulate a recording and calibrate it end to end from the raw scans, printing the errors
    against the truth and writing the report (OUT/result/report.html).

    Default: a Jackal-sized robot seen in 6 frames at 2-8 m across the view (the recording to
    make for a calibration you can trust), an OS1-32-like lidar, a 640x480 camera, and an
    initial guess 45 deg off in roll, pitch and yaw and 0.5 m off on each axis. With --paper:
    the paper's scenario, 2 frames at 3-4 m, which determine the extrinsic only to about a degree.
    """
    import logging

    from icpnp.metrics import table2_metrics
    from icpnp.pipeline import run_calibration
    from icpnp.simulate import named_scenario
    from icpnp.simulate import simulate as run_sim
    from icpnp.simulate.writer import write_simulation

    setup_logging(logging.WARNING)
    scenario = "paper" if paper else "demo"
    try:
        sim = run_sim(named_scenario(scenario), seed=seed)
        data = write_simulation(sim, out / "sim")
        what = "the paper's scenario (2 frames at 3-4 m)" if paper else "6 frames at 2-8 m"
        typer.echo(f"simulated {what} in {data}")
        result = run_calibration(
            data, out / "result", init=out / "sim" / "init.yaml", method=method
        )
    except IcpnpError as err:
        fail(str(err))
    print_result(result, out / "result")
    report = out / "result" / "report.html"
    if report.is_file():
        typer.echo(f"report: {report} (open it in a browser)")
    if paper:
        typer.echo(
            "two frames of a 0.5 m robot at one distance determine the extrinsic only to about "
            "a degree: a turn of the camera and a sideways shift move the object's image alike. "
            "The sigmas above say how far to trust this run; 'icpnp demo' (6 frames at 2-8 m) "
            "shows what frames at several distances give"
        )
    init_err = table2_metrics(result.T_init, sim.T_cam_lidar_true)
    typer.echo(
        f"initial guess was {init_err['rotation_deg']:.1f} deg and "
        f"{100 * init_err['translation_m']:.0f} cm off"
    )
    print_metrics(
        table2_metrics(
            result.T_cam_lidar, sim.T_cam_lidar_true, sim.dataset.camera, _object_points(sim)
        )
    )
    raise typer.Exit(1 if result.verdict == "FAIL" else 0)


def _object_points(sim: Any) -> Any:
    import numpy as np

    return np.concatenate(
        [sim.object_points(f.stem, n) for f in sim.dataset.frames for n in f.masks]
    )


@app.command("simulate-drive")
def simulate_drive(
    out: Annotated[
        Path,
        typer.Argument(
            help="Output folder: the icpnp layout with times.txt, truth.yaml and init.yaml."
        ),
    ],
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same street).")] = 0,
    duration: Annotated[float, typer.Option(help="Length of the drive, s.")] = 60.0,
    period: Annotated[float, typer.Option(help="Seconds between frames.")] = 1.0,
    knock_time: Annotated[
        float | None, typer.Option(help="When the camera is knocked, s (default: never).")
    ] = None,
    knock_rpy: Annotated[
        tuple[float, float, float],
        typer.Option(help="The knock's roll, pitch, yaw in lidar axes, deg."),
    ] = (0.0, 1.0, 0.0),
    images: Annotated[bool, typer.Option(help="Also render the camera images.")] = False,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", metavar="KEY=VALUE", help="Any drive setting (lidar=os1-32, n_moving=4...)."
        ),
    ] = None,
) -> None:
    """Simulate a long drive (a street of parked and moving cars) to try [bold]icpnp
    monitor[/bold] on, optionally with the camera knocked on its mount at a given time.

    Example: [bold]icpnp simulate-drive /tmp/drive --knock-time 30 && icpnp monitor /tmp/drive
    --init /tmp/drive/init.yaml --out /tmp/monitor[/bold]
    """
    from icpnp.dataset.extrinsic import write_extrinsic
    from icpnp.dataset.files import check_output_folder
    from icpnp.errors import DatasetError
    from icpnp.geometry import perturb_T_cam_lidar
    from icpnp.simulate.drive import drive_config, drive_truth, write_drive

    setup_logging(30)
    try:
        values: dict[str, Any] = {"duration_s": duration, "frame_period_s": period}
        values |= {"images": images}
        if knock_time is not None:
            values |= {"knock_time_s": knock_time, "knock_rpy_deg": tuple(knock_rpy)}
        for key, value in (parse_sets(set_) or {}).items():
            values[key.removeprefix("drive.")] = value
        cfg = drive_config(values)
        check_output_folder(out, ("lidar", "masks", "images", "times.txt", "truth.yaml"))
        if out.is_dir() and any(out.iterdir()):
            raise DatasetError(
                f"{out}: the folder is not empty; a drive is written into a new or empty folder "
                "(frames of another drive would mix with it)"
            )
        root = write_drive(cfg, seed, out)
        truth = drive_truth(cfg, seed)
        # a previous calibration: the truth 1 deg / 3 cm off on each axis
        T_init = perturb_T_cam_lidar(truth.T_cam_lidar_before, (1.0, -1.0, 1.0), (0.03,) * 3)
        write_extrinsic(root / "init.yaml", T_init)
    except IcpnpError as err:
        fail(str(err))
    typer.echo(f"wrote {cfg.n_frames} frames to {root} (truth in {root / 'truth.yaml'})")
