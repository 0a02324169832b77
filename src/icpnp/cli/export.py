"""``icpnp export``: the calibration result in the formats other tools read."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from icpnp.cli._common import app, fail
from icpnp.errors import IcpnpError
from icpnp.export import FORMATS, Frames, export_text, write_all, write_export

_FORMAT_HELP = "; ".join(f"{f.name}: {f.description}" for f in FORMATS.values())
_TF = "Frames (ros1, ros2, urdf)"


def _rig_source(result: Path) -> Path | None:
    """RESULT's rig.yaml when it is a rig (a calibrate-rig folder, or its rig.yaml)."""
    if (
        result.is_dir()
        and (result / "rig.yaml").is_file()
        and not (result / "extrinsic.yaml").is_file()
    ):
        return result / "rig.yaml"
    if result.is_file() and result.name == "rig.yaml":
        return result
    return None


def _export_rig(
    source: Path, to: str, out: Path | None, parent: str, lidar: str | None, child: str | None,
    body: bool, optical: str | None,
) -> None:  # fmt: skip
    """Every camera of a rig: one tf tree (ros1, ros2, urdf), or with --to all a folder."""
    from icpnp.export import rig_text, write_rig_all
    from icpnp.pipeline_rig import read_rig_init

    if parent != "lidar" or child is not None or optical is not None:
        fail(
            f"{source}: a rig's tf tree has the lidar at the top and names each camera's frames "
            "<camera>_optical_frame (<camera>_link with --body-frame): --parent camera, "
            "--child-frame and --optical-frame do not apply"
        )
    try:
        Ts = read_rig_init(source)
        verdicts = _rig_verdicts(source)
        _warn_if_rig_failed(source, verdicts)
        if out is None:
            typer.echo(rig_text(Ts, to, lidar or "lidar", body), nl=False)
            return
        if to == "all":
            from icpnp.export import rig_frames

            for name in Ts:  # never over the rig's own results
                sub = rig_frames(name).camera.removesuffix("_optical_frame")
                for f in FORMATS.values():
                    _check_not_source(out / sub / f.filename, source.parent / sub / f.filename)
            extras = {n: {"icpnp": {"verdict": v, "rig": str(source)}} for n, v in verdicts.items()}
            paths = write_rig_all(out, Ts, lidar or "lidar", body, extras)
        else:
            _check_not_source(out, source)
            text = rig_text(Ts, to, lidar or "lidar", body)
            from icpnp.dataset.files import atomic_write_text

            atomic_write_text(out, text)
            paths = [out]
    except IcpnpError as err:
        fail(str(err))
    except OSError as err:
        fail(f"{out}: cannot write ({err.strerror or err})")
    _say_written(paths)


def _rig_verdicts(path: Path) -> dict[str, str]:
    """camera -> its verdict in a rig.yaml (an unreadable status block: none)."""
    from icpnp.dataset.files import read_yaml

    doc = read_yaml(path)
    cams = doc.get("cameras") if isinstance(doc, dict) else None
    out = {}
    for name, entry in (cams if isinstance(cams, dict) else {}).items():
        if isinstance(entry, dict) and isinstance(entry.get("verdict"), str):
            out[str(name)] = entry["verdict"]
    return out


def _warn_if_rig_failed(path: Path, verdicts: dict[str, str]) -> None:
    failed = [n for n, v in verdicts.items() if v.upper() == "FAIL"]
    if failed:
        typer.echo(
            f"icpnp: warning: {path}: camera(s) {', '.join(failed)} failed their checks", err=True
        )


def _source(result: Path) -> Path:
    """The extrinsic YAML of RESULT (a file, or a calibration folder holding extrinsic.yaml)."""
    if result.is_dir():
        path = result / "extrinsic.yaml"
        if not path.is_file():
            fail(f"{result}: no extrinsic.yaml in this folder (give the file or a calibrate --out)")
        return path
    if not result.is_file():
        fail(f"{result}: no such file or folder")
    return result


def _read(path: Path) -> tuple[Any, dict[str, Any] | None]:
    """T_cam_lidar of the file and its ``icpnp`` status block (carried into the icpnp YAML)."""
    from icpnp.dataset.extrinsic import read_extrinsic
    from icpnp.dataset.files import read_yaml

    T = read_extrinsic(path)
    status = read_yaml(path).get("icpnp")
    return T, ({"icpnp": status} if isinstance(status, dict) else None)


def _warn_if_failed(path: Path, extra: dict[str, Any] | None) -> None:
    status = (extra or {}).get("icpnp", {})
    verdict = str(status.get("verdict", status.get("quality", ""))).lower()
    if verdict == "fail":
        typer.echo(f"icpnp: warning: {path}: this calibration failed its checks", err=True)


def _frames(
    parent: str, parent_frame: str | None, child_frame: str | None, body: bool, optical: str | None
) -> Frames:
    if optical is not None and not body:
        fail("--optical-frame names the optical frame below the body frame: add --body-frame")
    camera_default = "camera_link" if body else "camera_optical_frame"
    if parent == "lidar":
        lidar, camera = parent_frame or "lidar", child_frame or camera_default
    elif parent == "camera":
        camera, lidar = parent_frame or camera_default, child_frame or "lidar"
    else:
        fail(f"--parent must be lidar or camera, got {parent!r}")
    try:
        if body:
            optical = optical or "camera_optical_frame"
            return Frames(lidar=lidar, camera=optical, body=camera, parent=parent)
        return Frames(lidar=lidar, camera=camera, parent=parent)
    except IcpnpError as err:
        fail(str(err))


def _say_written(paths: list[Path]) -> None:
    for path in paths:
        typer.echo(f"wrote {path}")


def _check_not_source(out: Path, source: Path) -> None:
    if out.exists() and source.exists() and out.resolve() == source.resolve():
        fail(f"{out}: is the input RESULT (or one of its results); write the export elsewhere")


@app.command()
def export(
    result: Annotated[
        Path,
        typer.Argument(
            help="Extrinsic YAML (OUTDIR/extrinsic.yaml) or the OUTDIR itself; a rig's "
            "rig.yaml or calibrate-rig OUTDIR exports every camera."
        ),
    ],
    to: Annotated[str, typer.Option("--to", help=f"Format, or 'all'. {_FORMAT_HELP}.")],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="Output file (a folder for --to all); stdout when omitted."
        ),
    ] = None,
    parent: Annotated[
        str,
        typer.Option(
            help="Sensor at the top of the tf tree: lidar or camera.", rich_help_panel=_TF
        ),
    ] = "lidar",
    parent_frame: Annotated[
        str | None,
        typer.Option(
            help="Parent frame id (default: lidar; with --parent camera the camera's frame).",
            rich_help_panel=_TF,
        ),
    ] = None,
    child_frame: Annotated[
        str | None,
        typer.Option(
            help="Child frame id (default: camera_optical_frame, or camera_link with "
            "--body-frame; with --parent camera: lidar).",
            rich_help_panel=_TF,
        ),
    ] = None,
    body_frame: Annotated[
        bool,
        typer.Option(
            "--body-frame",
            help="Attach the camera body frame (x forward, y left, z up) to the lidar, and the "
            "optical frame below it by the fixed REP 103 rotation (a second transform).",
            rich_help_panel=_TF,
        ),
    ] = False,
    optical_frame: Annotated[
        str | None,
        typer.Option(
            help="Optical frame id below the body frame (default: camera_optical_frame).",
            rich_help_panel=_TF,
        ),
    ] = None,
) -> None:
    """Write the extrinsic for ROS (static_transform_publisher), URDF, KITTI or OpenCV.

    Each file states its convention. A ROS or URDF transform PARENT -> CHILD is
    the pose of the child in the parent: it maps child coordinates to parent ones.
    With the lidar as parent it is T_lidar_cam, the inverse of T_cam_lidar
    (p_cam = T_cam_lidar p_lidar).

    Example: [bold]icpnp export results/ --to ros2 --body-frame[/bold], or
    [bold]icpnp export results/extrinsic.yaml --to all --out results/export[/bold]
    """
    if to != "all" and to not in FORMATS:
        fail(f"unknown format {to!r}; choose from {', '.join(FORMATS)} or all")
    if to == "all" and out is None:
        fail("--to all writes one file per format: give the folder with --out")
    rig = _rig_source(result)
    if rig is not None:
        _export_rig(rig, to, out, parent, parent_frame, child_frame, body_frame, optical_frame)
        return
    frames = _frames(parent, parent_frame, child_frame, body_frame, optical_frame)
    source = _source(result)
    try:
        T, extra = _read(source)
        _warn_if_failed(source, extra)
        if out is None:
            typer.echo(export_text(T, to, frames, extra), nl=False)
            return
        if to == "all":
            for name in (f.filename for f in FORMATS.values()):
                _check_not_source(out / name, source)
            paths = write_all(out, T, frames, extra)
        else:
            _check_not_source(out, source)
            paths = [write_export(out, T, to, frames, extra)]
    except IcpnpError as err:
        fail(str(err))
    except OSError as err:
        fail(f"{out}: cannot write ({err.strerror or err})")
    _say_written(paths)
