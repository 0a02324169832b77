"""``icpnp convert``: any dataset (a bag, a KITTI drive, ...) -> the icpnp folder layout."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import (
    app,
    fail,
    input_options,
    setup_logging,
)
from icpnp.errors import IcpnpError


@app.command()
@input_options
def convert(
    src: Annotated[
        Path,
        typer.Argument(help="Dataset: ROS bag, KITTI drive/object folder, icpnp folder, ..."),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="New (or empty) folder: camera.yaml, lidar/, images/, masks/."
        ),
    ],
    dataset_format: str | None = None,
    read_options: Any = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
) -> None:
    """Write a dataset in the icpnp folder layout, e.g. to segment its images before calibrating.

    Writes camera.yaml, lidar/<stem>.pcd, images/<stem>.png and masks/ when the source has any.

    Bag frames are named by the scan's header stamp in ns (19 digits).

    Segment images/<stem>.png into masks/<stem>.png (nonzero = object), then calibrate the folder.

    Example: [bold]icpnp convert run.bag --out data/ --max-frames 20[/bold]
    """
    import logging

    from icpnp.dataset import load_dataset, write_folder

    setup_logging(logging.ERROR if quiet else logging.INFO)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        fail(f"{out}: exists and is not an empty folder; choose a new or empty one")
    opts = read_options  # ReadOptions, from @input_options
    try:
        dataset = load_dataset(src, dataset_format, opts)
        # readers of long recordings keep max_frames themselves; keeping again is a no-op there
        dataset = dataclasses.replace(
            dataset, frames=[dataset.frames[i] for i in opts.keep(len(dataset.frames))]
        )
        write_folder(dataset, out)
        if dataset.T_cam_lidar_reference is not None:
            from icpnp.dataset.extrinsic import write_extrinsic

            write_extrinsic(
                out / "reference.yaml",
                dataset.T_cam_lidar_reference,
                {"note": f"the extrinsic {src} carries (not used by calibrate)"},
            )
    except IcpnpError as err:
        fail(str(err))
    if not quiet:
        typer.echo(_summary(dataset, out))


def _summary(dataset: Any, out: Path) -> str:
    frames = dataset.frames
    n_images = sum(f.image is not None for f in frames)
    n_masked = sum(bool(f.masks) for f in frames)
    text = (
        f"wrote {len(frames)} frames to {out}: camera.yaml, lidar/ ({len(frames)} scans), "
        f"images/ ({n_images}), masks/ ({n_masked} frames)"
    )
    if dataset.T_cam_lidar_reference is not None:
        text += ", reference.yaml"
    if n_masked < len(frames):
        text += (
            f"\nnext: segment {out / 'images'}/<stem>.png into {out / 'masks'}/<stem>.png "
            f"(nonzero = the object), then: icpnp calibrate {out} --out RESULTS"
        )
    return text
