"""``icpnp label``: 2D masks to 3D point labels (LDLS label diffusion, or the plain lookup).

Writes into OUT, per frame ``<stem>``:

- ``<stem>.pcd`` (or ``.ply``): the whole scan with its fields and an int32 ``label`` field
  (0 = background / out of view, k = the k-th object of ``labels.json``);
- ``<stem>.labels.npy``: the same labels, (N,) int32, in the scan's point order;
- ``<stem>.png``: the labelled points over the camera image (background grey, objects coloured,
  mask outlines thin);

and ``labels.json``: the label names, the extrinsic, the parameters and the points per label of
every frame. Everything is computed before the first file is written, so bad input leaves OUT as
it was.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import (
    app,
    fail,
    input_options,
    parse_sets,
)
from icpnp.errors import IcpnpError

LABEL_METHODS = ("ldls", "lookup")
CLOUD_FORMATS = ("pcd", "ply")


@app.command()
@input_options
def label(
    data: Annotated[
        Path,
        typer.Argument(
            help="Dataset: icpnp folder, KITTI drive/object folder, ROS bag, CalibAnything frame."
        ),
    ],
    extrinsic: Annotated[
        Path,
        typer.Option(
            "--extrinsic",
            "-e",
            help=(
                "Extrinsic YAML, a 'calibrate' results folder holding extrinsic.yaml, or "
                "'reference' for the dataset's own (KITTI, CalibAnything, mmdet3d)."
            ),
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Output folder (clouds, labels, overlays).")
    ],
    objects: Annotated[
        list[str] | None,
        typer.Option(
            "--objects",
            help="Mask names to label (repeatable or comma-separated; default: every mask).",
        ),
    ] = None,
    method: Annotated[
        str, typer.Option(help="ldls (label diffusion) or lookup (pixel under each point).")
    ] = "ldls",
    cloud_format: Annotated[
        str, typer.Option("--cloud-format", help="pcd or ply, for the labelled clouds.")
    ] = "pcd",
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="LDLS option key=value (n_neighbors, distance_scale_m, pixel_kernel_px, "
            "pixel_weight, self_weight, max_iterations, tolerance, patience, outlier_removal).",
        ),
    ] = None,
    dataset_format: str | None = None,
    read_options: Any = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
) -> None:
    """Label every frame's lidar points from its 2D masks through a calibrated extrinsic.

    Example: [bold]icpnp label DATA --extrinsic results/ --out labels/[/bold]
    (results/ from [bold]icpnp calibrate[/bold]), or on a CalibAnything frame:
    [bold]icpnp label frame1 -e reference -o out --objects 003,004[/bold]
    """
    from icpnp.dataset import load_dataset
    from icpnp.dataset.extrinsic import read_extrinsic
    from icpnp.dataset.files import atomic_write_text
    from icpnp.label import LabelConfig

    if method not in LABEL_METHODS:
        fail(f"unknown --method {method!r}; choose ldls or lookup")
    if cloud_format not in CLOUD_FORMATS:
        fail(f"unknown --cloud-format {cloud_format!r}; choose pcd or ply")
    try:
        config = LabelConfig.from_dict(parse_sets(set_), where="--set label")
        use_reference = str(extrinsic) == "reference" and not extrinsic.exists()
        T_cam_lidar = None if use_reference else read_extrinsic(_extrinsic_file(extrinsic))
        dataset = load_dataset(
            data,
            dataset_format,
            read_options,
        )
        if T_cam_lidar is None:
            if dataset.T_cam_lidar_reference is None:
                fail(f"{data}: this dataset carries no reference extrinsic; give --extrinsic FILE")
            T_cam_lidar = dataset.T_cam_lidar_reference
        names = _object_names(dataset, objects)
        runs = [
            _label_frame(f, dataset.camera, T_cam_lidar, names, method, config)
            for f in dataset.frames
        ]
        _write(out, dataset, runs, cloud_format, names)
        summary = _summary(extrinsic, T_cam_lidar, method, config, names, dataset, runs)
        atomic_write_text(out / "labels.json", json.dumps(summary, indent=2) + "\n")
    except IcpnpError as err:
        fail(str(err))
    if not quiet:
        _print(summary, out)


def _extrinsic_file(path: Path) -> Path:
    """The extrinsic YAML itself, or ``extrinsic.yaml`` in a results folder."""
    from icpnp.errors import DatasetError

    if path.is_dir():
        inner = path / "extrinsic.yaml"
        if not inner.is_file():
            raise DatasetError(f"{path}: a folder without extrinsic.yaml (give the YAML file)")
        return inner
    return path


def _object_names(dataset: Any, objects: list[str] | None) -> list[str]:
    from icpnp.errors import DatasetError

    known = dataset.object_names()
    chosen = [n.strip() for item in objects or [] for n in item.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in known]
    if unknown:
        shown = ", ".join(known[:20]) + (" ..." if len(known) > 20 else "")
        raise DatasetError(f"no mask named {', '.join(unknown)} in the dataset (masks: {shown})")
    names = list(dict.fromkeys(chosen)) if chosen else list(known)
    if "background" in names:
        raise DatasetError(
            "an object is named 'background', the name of label 0: rename its mask "
            "(or leave it out with --objects)"
        )
    return names


def _label_frame(
    frame: Any, camera: Any, T_cam_lidar: Any, names: list[str], method: str, config: Any
) -> Any:
    """Label one frame; an object without a mask in this frame keeps its label id, no points."""
    import numpy as np

    from icpnp.errors import DatasetError
    from icpnp.label import diffuse_labels, lookup_labels

    empty = np.zeros((camera.height, camera.width), bool)
    frame_masks = {n: frame.masks.get(n, empty) for n in names}
    try:
        if method == "lookup":
            return lookup_labels(frame.cloud.points, camera, T_cam_lidar, frame_masks)
        return diffuse_labels(frame.cloud.points, camera, T_cam_lidar, frame_masks, config)
    except DatasetError as err:
        raise DatasetError(f"frame {frame.stem}: {err}") from err


def _file_stem(stem: str) -> str:
    return stem.replace("/", "_").replace("\\", "_") or "frame"


def _write(out: Path, dataset: Any, runs: list[Any], cloud_format: str, names: list[str]) -> None:
    """Per frame: the labelled cloud, the labels .npy and the overlay PNG (atomic writes)."""
    import cv2
    import numpy as np

    from icpnp.dataset.clouds.pointcloud import PointCloud, write_point_cloud
    from icpnp.dataset.files import atomic_write_bytes
    from icpnp.errors import DatasetError
    from icpnp.label import draw_labels

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DatasetError(f"{out}: cannot create the folder ({err.strerror or err})") from err
    for frame, lab in zip(dataset.frames, runs, strict=True):
        stem = _file_stem(frame.stem)
        cloud = PointCloud(frame.cloud.points, {**frame.cloud.fields, "label": lab.labels})
        write_point_cloud(out / f"{stem}.{cloud_format}", cloud)
        buf = io.BytesIO()
        np.save(buf, lab.labels, allow_pickle=False)
        atomic_write_bytes(out / f"{stem}.labels.npy", buf.getvalue())
        picture = draw_labels(lab, dataset.camera, frame.image, frame.masks)
        ok, png = cv2.imencode(".png", picture)
        if not ok:
            raise DatasetError(f"{out / stem}.png: PNG encoding failed")
        atomic_write_bytes(out / f"{stem}.png", png.tobytes())


def _summary(
    extrinsic: Path,
    T_cam_lidar: Any,
    method: str,
    config: Any,
    names: list[str],
    dataset: Any,
    runs: list[Any],
) -> dict[str, Any]:
    frames = []
    totals = dict.fromkeys(["background", *names], 0)
    for frame, lab in zip(dataset.frames, runs, strict=True):
        counts = lab.counts()
        for key, n in counts.items():
            totals[key] += n
        frames.append(
            {
                "stem": frame.stem,
                "files": _file_stem(frame.stem),
                "points": len(frame.cloud),
                "in_view": int(lab.in_view.sum()),
                "points_per_label": counts,
                "iterations": lab.iterations,
                "converged": lab.converged,
                "seconds": round(lab.timings_s.get("total", 0.0), 4),
            }
        )
    return {
        "method": method,
        "extrinsic": str(extrinsic),
        "T_cam_lidar": [[float(v) for v in row] for row in T_cam_lidar],
        "labels": {"0": "background", **{str(k): n for k, n in enumerate(names, start=1)}},
        "config": dataclasses.asdict(config) if method == "ldls" else {},
        "points_per_label": totals,
        "frames": frames,
    }


def _print(summary: dict[str, Any], out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    names = [n for k, n in summary["labels"].items() if k != "0"]
    wide = len(names) > 6  # one column per object only for a few objects
    t = Table(title=f"points per label ({summary['method']})")
    for c in ("frame", "in view", *(["labelled"] if wide else names), "iterations", "s"):
        t.add_column(c)
    for f in summary["frames"]:
        per = f["points_per_label"]
        cells = [str(sum(per[n] for n in names))] if wide else [str(per[n]) for n in names]
        t.add_row(f["stem"], str(f["in_view"]), *cells, str(f["iterations"]), f"{f['seconds']:.2f}")
    con = Console()
    con.print(t)
    con.print(f"wrote {len(summary['frames'])} frame(s) to {out} (summary: {out / 'labels.json'})")
