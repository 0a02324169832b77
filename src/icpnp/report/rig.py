"""The rig report: every camera's verdict and extrinsic on one page, and a top view of the rig.

:func:`rig_picture` draws the lidar and each camera's horizontal frustum seen from above
(lidar x up the page, y to the left); the rig's results solid, in the colour of their verdict,
each camera's own result (camera by camera) thin grey, and the source's reference dashed when
it carries one. :func:`write_rig_report` writes ``OUTDIR/report.html`` (self-contained) and
``OUTDIR/rig.png``; each camera's full report is ``OUTDIR/<camera>/report.html``.
"""

from __future__ import annotations

import base64
import datetime as dt
import os
from html import escape
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp import __version__
from icpnp.camera import Camera
from icpnp.dataset.files import atomic_write_bytes, atomic_write_text
from icpnp.dataset.types import Dataset
from icpnp.geometry import invert_T, pose_error, quat_xyzw_from_T
from icpnp.report.style import CSS
from icpnp.rig import RigResult

FloatArray = NDArray[np.float64]

RIG_PICTURE = "rig.png"
PICTURE_PX = 720
MAX_MOUNT_M = 3.0
"""Camera centres farther than this from the lidar do not set the picture's scale."""
_BGR = {"PASS": (61, 128, 21), "WARN": (9, 83, 180), "FAIL": (28, 28, 185)}


def _frustum_lidar(camera: Camera, T_cam_lidar: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(centre (3,), the left and right edge rays (2, 3)) of the camera's horizontal view, in
    lidar axes."""
    T_lidar_cam = invert_T(T_cam_lidar)
    cy = (camera.height - 1) / 2.0
    uv = np.array([[0.0, cy], [camera.width - 1.0, cy]])
    rays = camera.unproject(uv)  # unit rays in the optical frame (fisheye: beyond 90 deg too)
    return T_lidar_cam[:3, 3], rays @ T_lidar_cam[:3, :3].T


def rig_picture(
    rig: RigResult, datasets: dict[str, Dataset], size_px: int = PICTURE_PX
) -> NDArray[np.uint8]:
    """(H, W, 3) BGR top view of the rig (see the module docstring)."""
    entries = []
    for name, ds in datasets.items():
        poses = []
        if ds.T_cam_lidar_reference is not None:
            poses.append(("reference", ds.T_cam_lidar_reference))
        if name in rig.own:
            poses.append(("own", rig.own[name].T_cam_lidar))
        if name in rig.cameras:
            poses.append((rig.cameras[name].verdict, rig.cameras[name].T_cam_lidar))
        entries.append((name, ds.camera, poses))
    centres = [_frustum_lidar(c, T)[0][:2] for _, c, ps in entries for _, T in ps]
    # cameras sit within a few metres of the lidar: a failed result farther off is drawn
    # (cut at the border) but does not shrink the picture
    reach = max([float(np.abs(c).max()) for c in centres if np.abs(c).max() < MAX_MOUNT_M] + [0.3])
    length_m = 2.5 * reach  # frustums long enough to read, the offsets still visible
    scale = 0.45 * size_px / (reach + length_m)
    img = np.full((size_px, size_px, 3), 255, np.uint8)
    o = np.array([size_px / 2.0, size_px / 2.0])

    def px(p: FloatArray) -> tuple[int, int]:  # lidar x up, y left
        return round(float(o[0] - scale * p[1])), round(float(o[1] - scale * p[0]))

    for r in np.arange(1, 6) * (1.0 if length_m > 1.5 else 0.25):  # range rings
        cv2.circle(img, px(np.zeros(3)), int(scale * r), (232, 232, 232), 1, cv2.LINE_AA)
    for axis, colour, label in ((0, (40, 40, 200), "x"), (1, (40, 160, 40), "y")):
        tip = np.zeros(3)
        tip[axis] = 0.6 * reach
        cv2.arrowedLine(img, px(np.zeros(3)), px(tip), colour, 2, cv2.LINE_AA, tipLength=0.2)
        cv2.putText(img, label, px(tip * 1.15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1)
    cv2.circle(img, px(np.zeros(3)), 6, (30, 30, 30), -1, cv2.LINE_AA)
    for name, camera, poses in entries:
        for kind, T in poses:
            c, rays = _frustum_lidar(camera, T)
            ends = [c + length_m * r / max(np.linalg.norm(r[:2]), 1e-6) for r in rays]
            pts = np.array([px(c), px(ends[0]), px(ends[1])], np.int32)
            if kind == "reference":
                for a, b in ((0, 1), (0, 2), (1, 2)):
                    _dashed(img, pts[a], pts[b], (150, 150, 150))
            elif kind == "own":
                cv2.polylines(img, [pts], True, (185, 185, 185), 1, cv2.LINE_AA)
            else:
                cv2.polylines(img, [pts], True, _BGR.get(kind, (0, 0, 0)), 2, cv2.LINE_AA)
                mid = (pts[1] + pts[2]) / 2
                at = (int(mid[0]) - 4 * len(name), int(mid[1]))
                font = cv2.FONT_HERSHEY_SIMPLEX
                cv2.putText(img, name, at, font, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    bar_m = float(10 ** np.floor(np.log10(length_m)))
    y = size_px - 20
    cv2.line(img, (20, y), (20 + int(scale * bar_m), y), (0, 0, 0), 2)
    cv2.putText(img, f"{bar_m:g} m", (20, y - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    return img


def _dashed(img: NDArray[np.uint8], a: Any, b: Any, colour: tuple[int, int, int]) -> None:
    n = max(int(np.hypot(*(np.asarray(b) - np.asarray(a))) / 8), 1)
    for k in range(0, n, 2):
        p = np.asarray(a) + (np.asarray(b) - np.asarray(a)) * k / n
        q = np.asarray(a) + (np.asarray(b) - np.asarray(a)) * min(k + 1, n) / n
        cv2.line(img, tuple(int(v) for v in p), tuple(int(v) for v in q), colour, 1, cv2.LINE_AA)


def _row(name: str, rig: RigResult, ds: Dataset, folder: str) -> str:
    r, own = rig.cameras.get(name), rig.own.get(name)
    if r is None:
        why = rig.errors.get(name, "no result")
        return (
            f"<tr><td>{escape(name)}</td><td class=FAIL>none</td>"
            f"<td colspan=4>{escape(why)}</td></tr>"
        )
    pos = invert_T(r.T_cam_lidar)[:3, 3]
    s = r.uncertainty
    ref = ""
    if ds.T_cam_lidar_reference is not None:
        e = pose_error(r.T_cam_lidar, ds.T_cam_lidar_reference)
        ref = f"{e.rotation_deg:.2f}° / {100 * e.translation_m:.1f} cm"
    alone = ""
    if own is not None and own is not r:
        d = pose_error(own.T_cam_lidar, r.T_cam_lidar)
        alone = f"{own.verdict}, {d.rotation_deg:.2f}° / {100 * d.translation_m:.1f} cm away"
    return (
        f"<tr><td><a href='{escape(folder)}/report.html'>{escape(name)}</a></td>"
        f"<td class={escape(r.verdict)}><b>{escape(r.verdict)}</b></td>"
        f"<td>{' '.join(f'{v:+.3f}' for v in pos)}</td>"
        f"<td>{' '.join(f'{v:.3f}' for v in s.sigma_rpy_deg)}° · "
        f"{' '.join(f'{100 * v:.1f}' for v in s.sigma_xyz_m)} cm</td>"
        f"<td>{escape(alone)}</td><td>{escape(ref)}</td></tr>"
    )


def render_rig(
    rig: RigResult, datasets: dict[str, Dataset], picture_png: bytes, inputs: dict[str, Any],
    folders: dict[str, str],
) -> str:  # fmt: skip
    """The rig report's HTML."""
    data = escape(str(inputs.get("data", "")))
    rows = "".join(_row(n, rig, datasets[n], folders[n]) for n in datasets)
    reasons = "".join(
        f'<li class="{"fail" if x in r.quality_reasons else "warn"}"><b>{escape(n)}</b>: '
        f"{escape(x)}</li>"
        for n, r in rig.cameras.items()
        for x in r.verdict_reasons
    )
    why = f"<h3>Why not PASS</h3><ul class=reasons>{reasons}</ul>" if reasons else ""
    links = "".join(
        f"<tr><td>{escape(e['link'])}</td><td>{e['rotation_deg']:.3f}°</td>"
        f"<td>{100 * e['translation_m']:.2f} cm</td><td>{e['sigmas']:.1f}</td></tr>"
        for e in rig.link_errors()
    )
    link_card = (
        "<section class=card><h2>Known camera-to-camera links</h2><p class=sub>how far the "
        "rig's result is from each link (the joint solve holds them as priors)</p><table>"
        "<tr><th>link</th><th>rotation</th><th>translation</th><th>link sigmas</th></tr>"
        f"{links}</table></section>"
        if links
        else "<section class=card><h2>Known camera-to-camera links</h2><p>none: every camera "
        "was calibrated on its own (they share only the lidar)</p></section>"
    )
    pic = base64.b64encode(picture_png).decode()
    quats = "".join(
        f"<tr><td>{escape(n)}</td><td>{' '.join(f'{v:+.5f}' for v in r.T_cam_lidar[:3, 3])}</td>"
        f"<td>{' '.join(f'{v:+.6f}' for v in quat_xyzw_from_T(r.T_cam_lidar))}</td></tr>"
        for n, r in rig.cameras.items()
    )
    verdict = escape(rig.verdict)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>icpnp rig {verdict} · {data}</title><style>{CSS}</style></head><body>
<header><div class="brand">icpnp <span>rig report</span></div>
<div class="meta">{data} · {len(datasets)} cameras ·
{escape(dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"))} · icpnp {__version__}</div>
</header><main>
<section class="verdict {verdict}"><div class="badge">{verdict}</div><div class="vtext">
<div class="vhead">the worst camera's verdict; each camera has its own below</div></div></section>
<section class=card><h2>Cameras</h2><table>
<tr><th>camera</th><th>verdict</th><th>position in lidar (m)</th><th>sigma roll pitch yaw ·
x y z</th><th>alone (camera by camera)</th><th>vs the source's reference</th></tr>
{rows}</table>{why}</section>
<div class="grid"><section class=card><h2>Top view</h2><p class=sub>lidar x up, y left;
solid: the rig's result (colour = verdict), grey: each camera alone, dashed: the source's
reference</p><img alt="top view of the rig" style="max-width:100%"
src="data:image/png;base64,{pic}"></section>
{link_card}</div>
<section class=card><h2>T_cam_lidar of every camera</h2><p class=sub>p_cam = R p_lidar + t;
each camera's extrinsic.yaml has every form</p><table><tr><th>camera</th><th>t (m)</th>
<th>quat_xyzw</th></tr>{quats}</table></section>
</main><footer>Written by icpnp {__version__} next to rig.yaml; each camera's full report is in
its folder.</footer></body></html>
"""


def write_rig_report(
    out_dir: str | os.PathLike[str],
    rig: RigResult,
    datasets: dict[str, Dataset],
    inputs: dict[str, Any],
    folders: dict[str, str],
) -> dict[str, Path]:
    """Write ``OUTDIR/rig.png`` and ``OUTDIR/report.html``; ``folders``: camera -> its results
    subfolder. Returns name -> path."""
    out = Path(out_dir)
    ok, png = cv2.imencode(".png", rig_picture(rig, datasets))
    if not ok:
        raise ValueError("the rig picture could not be encoded")
    atomic_write_bytes(out / RIG_PICTURE, png.tobytes())
    atomic_write_text(
        out / "report.html", render_rig(rig, datasets, png.tobytes(), inputs, folders)
    )
    return {"picture": out / RIG_PICTURE, "report": out / "report.html"}
