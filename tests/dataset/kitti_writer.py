"""Write datasets in KITTI's on-disk formats (raw drives, the object benchmark) for the tests.

Written independently of the readers, in KITTI's exact syntax: ``key: %e %e ...`` calibration
lines (the devkit's printf format), float32 ``x y z reflectance`` velodyne records, PNG images
(grey for cameras 0 and 1) and ``YYYY-MM-DD hh:mm:ss.fffffffff`` timestamps.

The rig: rectified camera 0 is rotated by ``R_RECT_00`` from camera 0; camera k sits at
``BASELINE_M[k]`` in the rectified frame (``P_rect_0k = K [I | b_k]``). Velodyne -> camera 0 is
chosen so that camera 2's extrinsic is the given T_cam_lidar.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from icpnp.dataset.types import Dataset
from icpnp.geometry import R_from_rpy_deg, invert_T, make_T

R_RECT_00 = R_from_rpy_deg([0.4, -0.3, 0.25])
BASELINE_M = {
    0: np.zeros(3),
    1: np.array([-0.537, 0.0, 0.0]),
    2: np.array([0.06, -0.0003, 0.0027]),
    3: np.array([-0.473, 0.003, 0.0032]),
}
KITTI_STAMP_BASE_S = 1317042145  # 2011-09-26 13:02:25 UTC


def kitti_stem(k: int) -> str:
    return f"{k:010d}"


def nums(values: np.ndarray) -> str:
    return " ".join(f"{v:e}" for v in np.ravel(values))


def T_cam_k_lidar(T_cam2_lidar: np.ndarray, k: int) -> np.ndarray:
    """Camera k's extrinsic in the rig whose camera 2 has ``T_cam2_lidar``."""
    return make_T(np.eye(3), BASELINE_M[k] - BASELINE_M[2]) @ T_cam2_lidar


def velo_to_cam0(T_cam2_lidar: np.ndarray) -> np.ndarray:
    """[R|T]_velo_to_cam such that [I | b_2] R_rect_00 [R|T] = T_cam2_lidar."""
    return (
        invert_T(make_T(R_RECT_00, np.zeros(3)))
        @ make_T(np.eye(3), -BASELINE_M[2])
        @ (T_cam2_lidar)
    )


def P_rect(K: np.ndarray, k: int) -> np.ndarray:
    return K @ np.hstack([np.eye(3), BASELINE_M[k][:, None]])


def cam_to_cam_text(K: np.ndarray, width: int, height: int) -> str:
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for k in range(4):
        lines += [
            f"S_{k:02d}: {nums([1392.0, 512.0])}",
            f"K_{k:02d}: {nums(K)}",
            f"D_{k:02d}: {nums([-0.37, 0.2, 0.002, 0.001, -0.07])}",
            f"R_{k:02d}: {nums(np.eye(3))}",
            f"T_{k:02d}: {nums(BASELINE_M[k])}",
            f"S_rect_{k:02d}: {nums([width, height])}",
            f"R_rect_{k:02d}: {nums(R_RECT_00 if k == 0 else np.eye(3))}",
            f"P_rect_{k:02d}: {nums(P_rect(K, k))}",
        ]
    return "\n".join(lines) + "\n"


def velo_to_cam_text(T_cam2_lidar: np.ndarray) -> str:
    T = velo_to_cam0(T_cam2_lidar)
    return (
        "calib_time: 15-Mar-2012 11:37:16\n"
        f"R: {nums(T[:3, :3])}\nT: {nums(T[:3, 3])}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"
    )


def stamp_text(ns: int) -> str:
    import datetime

    s, frac = divmod(ns, 1_000_000_000)
    day = datetime.datetime.fromtimestamp(s, datetime.timezone.utc)
    return day.strftime("%Y-%m-%d %H:%M:%S") + f".{frac:09d}"


def write_bin(path: Path, points: np.ndarray, intensity: np.ndarray | None) -> None:
    table = np.zeros((len(points), 4), "<f4")
    table[:, :3] = points
    if intensity is not None:
        table[:, 3] = intensity
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(table.tobytes())


def write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def write_kitti_raw(
    dataset: Dataset, T_cam2_lidar: np.ndarray, date_dir: Path, calib_in_drive: bool = False
) -> Path:
    """A raw drive ``date_dir/2011_09_26_drive_0001_sync`` of the dataset's frames (stems
    0000000000, ...); the dataset's camera is image_02 (and image_03; grey image_00/01)."""
    drive = date_dir / "2011_09_26_drive_0001_sync"
    calib_dir = drive if calib_in_drive else date_dir
    cam = dataset.camera
    calib_dir.mkdir(parents=True, exist_ok=True)
    (calib_dir / "calib_cam_to_cam.txt").write_text(cam_to_cam_text(cam.K, cam.width, cam.height))
    (calib_dir / "calib_velo_to_cam.txt").write_text(velo_to_cam_text(T_cam2_lidar))
    stamps = []
    for k, f in enumerate(dataset.frames):
        assert f.image is not None
        stem = kitti_stem(k)
        grey = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        for c, img in ((0, grey), (1, grey), (2, f.image), (3, f.image)):
            write_png(drive / f"image_{c:02d}" / "data" / f"{stem}.png", img)
        write_bin(
            drive / "velodyne_points" / "data" / f"{stem}.bin",
            f.cloud.points,
            f.cloud.field("intensity"),
        )
        stamps.append(stamp_text(KITTI_STAMP_BASE_S * 10**9 + (f.timestamp_ns or 0)))
    for sub in ("image_00", "image_01", "image_02", "image_03", "velodyne_points"):
        (drive / sub / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return drive


def object_calib_text(K: np.ndarray, T_cam2_lidar: np.ndarray) -> str:
    T = velo_to_cam0(T_cam2_lidar)
    imu = make_T(np.eye(3), [-0.81, 0.32, -0.8])
    lines = [f"P{k}: {nums(P_rect(K, k))}" for k in range(4)]
    lines += [
        f"R0_rect: {nums(R_RECT_00)}",
        f"Tr_velo_to_cam: {nums(T[:3, :])}",
        f"Tr_imu_to_velo: {nums(imu[:3, :])}",
    ]
    return "\n".join(lines) + "\n\n"


def label_line(kind: str, box: tuple[float, float, float, float]) -> str:
    x0, y0, x1, y1 = box
    return (
        f"{kind} 0.00 0 -0.20 {x0:.2f} {y0:.2f} {x1:.2f} {y1:.2f} "
        "1.89 0.48 1.20 1.84 1.47 8.41 0.01"
    )


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


def write_kitti_object(
    dataset: Dataset, T_cam2_lidar: np.ndarray, root: Path, stems: list[str] | None = None
) -> Path:
    """A KITTI object folder (velodyne/, image_2/, image_3/, calib/, label_2/) of the frames;
    label_2 holds each mask's bounding box as a ``Car`` (plus a DontCare line)."""
    cam = dataset.camera
    calib = object_calib_text(cam.K, T_cam2_lidar)
    for k, f in enumerate(dataset.frames):
        assert f.image is not None
        stem = stems[k] if stems else f"{k:06d}"
        write_bin(root / "velodyne" / f"{stem}.bin", f.cloud.points, f.cloud.field("intensity"))
        write_png(root / "image_2" / f"{stem}.png", f.image)
        write_png(root / "image_3" / f"{stem}.png", f.image)
        (root / "calib").mkdir(parents=True, exist_ok=True)
        (root / "calib" / f"{stem}.txt").write_text(calib)
        lines = [label_line("Car", mask_box(m)) for m in f.masks.values()]
        lines.append(
            "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10"
        )
        (root / "label_2").mkdir(parents=True, exist_ok=True)
        (root / "label_2" / f"{stem}.txt").write_text("\n".join(lines) + "\n")
    return root
