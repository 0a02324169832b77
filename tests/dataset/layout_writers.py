"""Write datasets in KITTI odometry's, KITTI-360's and SUSTechPOINTS' on-disk formats for the
reader tests, independently of the readers (the formats as the real samples in ../shared/data
have them, quirks included)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from kitti_writer import BASELINE_M, P_rect, nums, stamp_text, write_bin, write_png

from icpnp.dataset.types import Dataset
from icpnp.geometry import R_from_rpy_deg, invert_T, make_T

KITTI360_DRIVE = "2013_05_28_drive_0000_sync"
R_RECT_360 = R_from_rpy_deg([0.19, -0.01, 0.41])
KITTI360_STAMP_NS = 1369730762_904483072  # 2013-05-28 08:46:02.904483072 UTC


# --- KITTI odometry ---------------------------------------------------------------------------


def write_kitti_odometry(
    dataset: Dataset,
    T_cam2_lidar: np.ndarray,
    root: Path,
    T_world_lidar: list[np.ndarray],
    first: int = 16,
) -> Path:
    """``root/sequences/04`` (calib.txt, times.txt, image_0..3/, velodyne/) and
    ``root/poses/04.txt``; frame k of the dataset is frame ``first + k`` of the sequence (the
    pose and time files cover frames 0.. as KITTI's do)."""
    seq = root / "sequences" / "04"
    cam = dataset.camera
    # Tr maps the velodyne to rectified camera 0, which sits at -b_2 from camera 2
    Tr = make_T(np.eye(3), -BASELINE_M[2]) @ T_cam2_lidar
    lines = [f"P{k}: {nums(P_rect(cam.K, k))}" for k in range(4)] + [f"Tr: {nums(Tr[:3])}"]
    seq.mkdir(parents=True, exist_ok=True)
    (seq / "calib.txt").write_text("\n".join(lines) + "\n")
    n = first + len(dataset.frames)
    (seq / "times.txt").write_text("".join(f"{0.1041284 * i:e}\n" for i in range(n)))
    T_lidar_cam0 = invert_T(Tr)
    poses = [np.eye(4)] * first + [
        Tr @ invert_T(T_world_lidar[0]) @ T_wl @ T_lidar_cam0 for T_wl in T_world_lidar
    ]
    (root / "poses").mkdir(parents=True, exist_ok=True)
    (root / "poses" / "04.txt").write_text("".join(f"{nums(T[:3])}\n" for T in poses))
    for k, f in enumerate(dataset.frames):
        assert f.image is not None
        stem = f"{first + k:06d}"
        grey = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        for c, img in ((0, grey), (1, grey), (2, f.image), (3, f.image)):
            write_png(seq / f"image_{c}" / f"{stem}.png", img)
        write_bin(seq / "velodyne" / f"{stem}.bin", f.cloud.points, f.cloud.field("intensity"))
    return seq


# --- KITTI-360 --------------------------------------------------------------------------------


def kitti360_files(T_rect0_lidar: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> dict:
    """The calibration files' text: perspective.txt, calib_cam_to_velo.txt (camera 0 ->
    velodyne, so that R_rect_00 · inv(it) = T_rect0_lidar) and calib_cam_to_pose.txt."""
    w, h = size
    T_velo_cam0 = invert_T(invert_T(make_T(R_RECT_360, np.zeros(3))) @ T_rect0_lidar)
    R_rect_01 = R_from_rpy_deg([-0.2, 0.99, 0.69])
    baseline = 0.594
    persp = ["calib_time: 17-Feb-2016 14:23:48", "corner_dist: 0.100000"]
    for k, R_rect in ((0, R_RECT_360), (1, R_rect_01)):
        P = np.hstack([K, np.array([[-K[0, 0] * baseline * k], [0.0], [0.0]])])
        persp += [
            f"S_0{k}: 1392.000000 512.000000",
            f"K_0{k}: {' '.join(f'{v:f}' for v in K.ravel()[:8])} 0.000000",  # as shipped
            f"D_0{k}: -0.344441 0.141678 0.000414 -0.000222 -0.029608",
            f"S_rect_0{k}: {w:f} {h:f}",
            f"R_rect_0{k}: {' '.join(f'{v:f}' for v in R_rect.ravel())}",
            f"P_rect_0{k}: {' '.join(f'{v:f}' for v in P.ravel())}",
        ]
    # camera 1 = camera 0 moved by the baseline in the rectified frame, rotated by its R_rect
    T_rect0_cam0 = make_T(R_RECT_360, np.zeros(3))
    T_rect0_rect1 = make_T(np.eye(3), [baseline, 0.0, 0.0])
    T_cam0_cam1 = invert_T(T_rect0_cam0) @ T_rect0_rect1 @ make_T(R_rect_01, np.zeros(3))
    T_pose_cam0 = make_T(R_from_rpy_deg([-90.0, 0.0, -90.0]), [1.57, 0.0, -0.65])
    T_pose_cam1 = T_pose_cam0 @ T_cam0_cam1
    to_pose = "".join(
        f"image_0{k}: {' '.join(f'{v:.10f}' for v in T[:3].ravel())} \n"
        for k, T in ((0, T_pose_cam0), (1, T_pose_cam1))
    )
    return {
        "perspective.txt": "\n".join(persp) + "\n",
        "calib_cam_to_velo.txt": " ".join(f"{v:.10f}" for v in T_velo_cam0[:3].ravel()) + "\n",
        "calib_cam_to_pose.txt": to_pose,
        "baseline_m": baseline,
    }


def write_kitti360(
    dataset: Dataset, T_rect0_lidar: np.ndarray, root: Path, frame_ids: list[int], n_lines: int
) -> Path:
    """A KITTI-360 root with the dataset's frames as frames ``frame_ids`` of one drive; the
    timestamps files cover ``n_lines`` frames (the whole drive)."""
    cam = dataset.camera
    files = kitti360_files(T_rect0_lidar, cam.K, cam.size)
    (root / "calibration").mkdir(parents=True, exist_ok=True)
    for name in ("perspective.txt", "calib_cam_to_velo.txt", "calib_cam_to_pose.txt"):
        (root / "calibration" / name).write_text(files[name])
    img = root / "data_2d_raw" / KITTI360_DRIVE / "image_00"
    velo = root / "data_3d_raw" / KITTI360_DRIVE / "velodyne_points"
    for k, f in zip(frame_ids, dataset.frames, strict=True):
        assert f.image is not None
        write_png(img / "data_rect" / f"{k:010d}.png", f.image)
        write_bin(velo / "data" / f"{k:010d}.bin", f.cloud.points, f.cloud.field("intensity"))
    stamps = "".join(
        stamp_text(KITTI360_STAMP_NS + round(i * 104.45e6)) + "\n" for i in range(n_lines)
    )
    img.mkdir(parents=True, exist_ok=True)
    (img / "timestamps.txt").write_text(stamps)
    (velo / "timestamps.txt").write_text(stamps)
    return root


# --- SUSTechPOINTS ----------------------------------------------------------------------------

SUSTECH_HEADER = (
    "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
    "FIELDS x y z _ intensity _ timestamp _ ring _\nSIZE 4 4 4 1 4 1 8 1 2 1\n"
    "TYPE F F F U F U F U U U\nCOUNT 1 1 1 4 1 0 1 6 1 12\nWIDTH {n}\nHEIGHT 1\n"
    "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
)
SUSTECH_RECORD = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "timestamp", "ring", "junk"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<f8", "<u2", "<u8"],
        "offsets": [0, 4, 8, 16, 24, 32, 40],
        "itemsize": 48,
    }
)
"""The bytes as the example scene has them (not as its header says)."""


def write_sustech_pcd(
    path: Path, points: np.ndarray, intensity: np.ndarray, time_s: np.ndarray, ring: np.ndarray
) -> None:
    """A sweep with the example scene's header, its true 48-byte record, leftover bytes after
    the ring and the file stretched with zeros to 4096 + 48 N bytes (as the old PCL writer)."""
    table = np.zeros(len(points), SUSTECH_RECORD)
    table["x"], table["y"], table["z"] = points.T.astype(np.float32)
    table["intensity"], table["timestamp"], table["ring"] = intensity, time_s, ring
    table["junk"] = 0x7F3A_1C00_D2E8
    head = SUSTECH_HEADER.format(n=len(points)).encode()
    body = head + table.tobytes()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(body + bytes(4096 + 48 * len(points) - len(body)))


def sustech_label(boxes: list[dict]) -> str:
    """A label file: ``{psr: {position, scale, rotation}, obj_type, obj_id}`` per box."""
    out = []
    for b in boxes:
        xyz = [{a: float(v) for a, v in zip("xyz", b[k], strict=True)} for k in ("c", "s", "r")]
        out.append(
            {
                "psr": {"position": xyz[0], "scale": xyz[1], "rotation": xyz[2]},
                "obj_type": b["type"],
                "obj_id": b["id"],
            }
        )
    return json.dumps(out)


def write_sustech(
    dataset: Dataset, T_cam_lidar: np.ndarray, root: Path, cam: str = "front"
) -> Path:
    """A scene folder of the dataset's frames (stems 000965, 000970, ...) for one camera."""
    K = dataset.camera.K
    (root / "calib" / "camera").mkdir(parents=True, exist_ok=True)
    (root / "calib" / "camera" / f"{cam}.json").write_text(
        json.dumps({"extrinsic": T_cam_lidar.ravel().tolist(), "intrinsic": K.ravel().tolist()})
    )
    for k, f in enumerate(dataset.frames):
        assert f.image is not None
        stem = f"{965 + 5 * k:06d}"
        p = f.cloud.points
        az = np.arctan2(p[:, 1], p[:, 0])
        t = 1820.302 + 0.099 * np.mod(np.pi / 2 - az, 2 * np.pi) / (2 * np.pi) + 0.5 * k
        ring = f.cloud.field("ring")
        ring = np.zeros(len(p), np.uint16) if ring is None else ring
        write_sustech_pcd(root / "lidar" / f"{stem}.pcd", p, f.cloud.fields["intensity"], t, ring)
        (root / "camera" / cam).mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(root / "camera" / cam / f"{stem}.jpg"), f.image)
        (root / "label").mkdir(parents=True, exist_ok=True)
        box = {"c": p.mean(axis=0), "s": [4.5, 1.8, 1.6], "r": [0.0, 0.0, 0.3]}
        (root / "label" / f"{stem}.json").write_text(
            sustech_label([{**box, "type": "Car", "id": "7"}])
        )
    return root
