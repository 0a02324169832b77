"""Tests of icpnp.dataset.readers.calibanything: a tiny synthetic frame folder, then the real
samples.

The real samples (../shared/data/calibanything-ours, three frames of a distorted 1920x1200 camera
with SAM masks) are read when present and skipped when not. Beyond counts, the truck of frame 1
must line up with its lidar points under the reference extrinsic: its points form one object by
range, and depth edges of the scan trace the mask outline. Both checks break for a wrong reader
(transposed or inverted T) or a 2-degree error in yaw or pitch.
"""

from __future__ import annotations

import functools
import re
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from icpnp.camera import Camera
from icpnp.dataset.clouds.pointcloud import PointCloud, read_point_cloud, write_point_cloud
from icpnp.dataset.readers.calibanything import looks_like_calibanything, read_calibanything
from icpnp.dataset.types import Dataset
from icpnp.errors import DatasetError
from icpnp.geometry import R_from_rpy_deg, invert_T, is_rigid, make_T, transform_points

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "calibanything-ours"

K_TXT = "2000 0 319.5 0 2010 239.5 0 0 1"
T_TXT = "0 -1 0 0.1 0 0 -1 -0.2 1 0 0 0.3"


def _raises_naming(
    path: Path, problem: str = ""
) -> AbstractContextManager[pytest.ExceptionInfo[DatasetError]]:
    return pytest.raises(DatasetError, match=re.escape(str(path)) + ".*" + problem)


# --- a synthetic frame folder -------------------------------------------------------------------


def _write_frame(
    root: Path,
    d_txt: str = "-0.1 0.05 0.001 -0.002",
    image_suffix: str = ".png",
    mask_names: tuple[str, ...] = ("000", "001", "002"),
) -> Path:
    """A CalibAnything frame folder: calib.txt, calib.pcd, a 640x480 image and masks."""
    root.mkdir(parents=True)
    (root / "calib.txt").write_text(f"K: {K_TXT}\nD: {d_txt}\nT: {T_TXT}\n")
    rng = np.random.default_rng(0)
    cloud = PointCloud(
        rng.uniform(-20, 20, (300, 3)),
        {
            "intensity": rng.uniform(0, 255, 300).astype(np.float32),
            "ring": rng.integers(0, 64, 300).astype(np.uint16),
            "timestamp": 1.6e9 + rng.uniform(0, 0.1, 300),
        },
    )
    write_point_cloud(root / "calib.pcd", cloud, pcd_data="binary_compressed")
    image = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    cv2.imwrite(str(root / f"calib{image_suffix}"), image)
    (root / "masks").mkdir()
    for k, name in enumerate(mask_names):
        mask = np.zeros((480, 640), np.uint8)
        mask[10 + 20 * k : 60 + 20 * k, 30:90] = 255
        cv2.imwrite(str(root / "masks" / f"{name}.png"), mask)
    return root


def test_reads_a_synthetic_frame(tmp_path: Path) -> None:
    root = _write_frame(tmp_path / "7")
    assert looks_like_calibanything(root)
    ds = read_calibanything(root)
    assert isinstance(ds, Dataset) and ds.root == root and len(ds.frames) == 1
    frame = ds.frames[0]
    assert frame.stem == "7"
    cam = ds.camera
    assert cam.size == (640, 480) and cam.distortion_model == "plumb_bob"
    np.testing.assert_array_equal(cam.K, np.array(K_TXT.split(), float).reshape(3, 3))
    assert cam.D == (-0.1, 0.05, 0.001, -0.002, 0.0)  # 4 coefficients, k3 padded
    T = ds.T_cam_lidar_reference
    assert T is not None and T.shape == (4, 4)
    np.testing.assert_array_equal(T[:3], np.array(T_TXT.split(), float).reshape(3, 4))
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    written = read_point_cloud(root / "calib.pcd")
    np.testing.assert_array_equal(frame.cloud.points, written.points)
    assert frame.cloud.fields["ring"].dtype == np.uint16
    assert frame.image is not None and frame.image.shape == (480, 640, 3)
    np.testing.assert_array_equal(frame.image, cv2.imread(str(root / "calib.png")))
    assert list(frame.masks) == ["000", "001", "002"]
    for k, mask in enumerate(frame.masks.values()):
        assert mask.dtype == bool and mask.sum() == 50 * 60 and mask[10 + 20 * k, 30]
    assert frame.sources["lidar"] == root / "calib.pcd"
    assert frame.sources["mask:001"] == root / "masks" / "001.png"


def test_five_coefficients_and_jpg(tmp_path: Path) -> None:
    root = _write_frame(tmp_path / "f", d_txt="-0.1 -0.04 0.0006 -0.004 0.43", image_suffix=".jpg")
    ds = read_calibanything(root)
    assert ds.camera.D == (-0.1, -0.04, 0.0006, -0.004, 0.43)
    assert ds.frames[0].sources["image"] == root / "calib.jpg"


def test_mask_names_select_and_unknown_names_list_what_exists(tmp_path: Path) -> None:
    root = _write_frame(tmp_path / "f")
    assert list(read_calibanything(root, ["002", "000"]).frames[0].masks) == ["002", "000"]
    with pytest.raises(DatasetError, match=r"no mask named 004, x; masks are 000, 001, 002"):
        read_calibanything(root, ["004", "000", "x"])


def test_looks_like(tmp_path: Path) -> None:
    assert not looks_like_calibanything(tmp_path)
    assert not looks_like_calibanything(tmp_path / "missing")
    root = _write_frame(tmp_path / "f")
    (root / "calib.pcd").unlink()
    assert not looks_like_calibanything(root)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (f"K: {K_TXT}\nD: 0 0 0 0\n", "missing line.*T"),
        (f"K: 1 2 3\nD: 0 0 0 0\nT: {T_TXT}\n", "K must hold 9"),
        (f"K: {K_TXT}\nD: 0 0 0\nT: {T_TXT}\n", "D must hold 4 or 5"),
        (f"K: {K_TXT}\nD: 0 0 0 0 0 0\nT: {T_TXT}\n", "D must hold 4 or 5"),
        (f"K: {K_TXT}\nD: 0 0 0 0\nT: {T_TXT} 1\n", "T must hold 12"),
        (f"K: {K_TXT}\nD: 0 0 0 zero\nT: {T_TXT}\n", "line 2 .D. holds a non-number"),
        (f"K: {K_TXT}\nD: 0 0 0 nan\nT: {T_TXT}\n", "finite"),
        (f"K: {K_TXT}\nD: 0 0 0 0\nT: {T_TXT}\nK: {K_TXT}\n", "repeats key K"),
        (f"K: {K_TXT}\nD 0 0 0 0\nT: {T_TXT}\n", "line 2 is not"),
        (f"K: {K_TXT}\nP: 0 0 0 0\nT: {T_TXT}\n", "line 2 is not"),
        (f"K: {K_TXT}\nD: 0 0 0 0\nT: 2 0 0 0 0 1 0 0 0 0 1 0\n", "not a rigid transform"),
        (f"K: 0 0 319.5 0 2010 239.5 0 0 1\nD: 0 0 0 0\nT: {T_TXT}\n", "intrinsic matrix"),
        (b"\xff\xfe\x00K", "cannot read"),
    ],
)
def test_bad_calib_txt_names_the_file(tmp_path: Path, text: str | bytes, problem: str) -> None:
    root = _write_frame(tmp_path / "f")
    calib = root / "calib.txt"
    if isinstance(text, bytes):
        calib.write_bytes(text)
    else:
        calib.write_text(text)
    with _raises_naming(calib, problem):
        read_calibanything(root)


def test_missing_and_bad_files_name_the_file(tmp_path: Path) -> None:
    with _raises_naming(tmp_path / "nope", "no such folder"):
        read_calibanything(tmp_path / "nope")
    root = _write_frame(tmp_path / "a")
    (root / "calib.txt").unlink()
    with _raises_naming(root / "calib.txt", "no such file"):
        read_calibanything(root)

    root = _write_frame(tmp_path / "b")
    (root / "calib.png").unlink()
    with _raises_naming(root, "no calib.* image"):
        read_calibanything(root)
    cv2.imwrite(str(root / "calib.png"), np.zeros((480, 640, 3), np.uint8))
    cv2.imwrite(str(root / "calib.jpg"), np.zeros((480, 640, 3), np.uint8))
    with _raises_naming(root, r"several images \(calib.jpg, calib.png\)"):
        read_calibanything(root)

    root = _write_frame(tmp_path / "c")
    (root / "calib.png").write_bytes(b"not a png")
    with _raises_naming(root / "calib.png", "cannot read the image"):
        read_calibanything(root)

    root = _write_frame(tmp_path / "d")
    (root / "calib.pcd").write_bytes(b"# .PCD v0.7\nFIELDS x y\nnonsense\n")
    with _raises_naming(root / "calib.pcd"):
        read_calibanything(root)


def test_bad_masks_name_the_file(tmp_path: Path) -> None:
    root = _write_frame(tmp_path / "a")
    cv2.imwrite(str(root / "masks" / "001.png"), np.zeros((480, 640), np.uint8))
    with _raises_naming(root / "masks" / "001.png", "empty"):
        read_calibanything(root)
    assert list(read_calibanything(root, ["000"]).frames[0].masks) == ["000"]
    cv2.imwrite(str(root / "masks" / "001.png"), np.full((240, 320), 255, np.uint8))
    with _raises_naming(root / "masks" / "001.png", "mask is 320x240 but calib.png says 640x480"):
        read_calibanything(root)
    (root / "masks" / "001.png").write_bytes(b"junk")
    with _raises_naming(root / "masks" / "001.png", "cannot read the mask"):
        read_calibanything(root)

    root = _write_frame(tmp_path / "b", mask_names=())
    with _raises_naming(root / "masks", "no mask PNG"):
        read_calibanything(root)


# --- the real samples ---------------------------------------------------------------------------


def _frame_dir(n: int) -> Path:
    folder = DATA / str(n)
    if not (folder / "calib.txt").is_file():
        pytest.skip(f"{folder} is not present (real samples live in ../shared/data)")
    return folder


@functools.lru_cache(maxsize=4)
def _truck_frame() -> Dataset:
    return read_calibanything(_frame_dir(1), ["004", "003"])


@pytest.mark.parametrize(
    ("n", "n_points", "n_masks", "image_name", "n_coeffs"),
    [
        (1, 101_340, 68, "calib.jpg", 4),
        (2, 98_805, 95, "calib.jpg", 4),
        (3, 85_546, 98, "calib.png", 5),
    ],
)
def test_real_frames(n: int, n_points: int, n_masks: int, image_name: str, n_coeffs: int) -> None:
    folder = _frame_dir(n)
    assert looks_like_calibanything(folder)
    ds = read_calibanything(folder)
    frame = ds.frames[0]
    assert frame.stem == str(n) and frame.sources["image"] == folder / image_name
    # the samples hold no NaN point, so nothing is dropped
    assert len(frame.cloud) == n_points
    assert set(frame.cloud.fields) == {"intensity", "ring", "timestamp"}
    assert frame.cloud.fields["ring"].dtype == np.uint16
    assert frame.cloud.fields["timestamp"].dtype == np.float64
    assert frame.image is not None and frame.image.shape == (1200, 1920, 3)
    assert ds.camera.size == (1920, 1200) and ds.camera.distortion_model == "plumb_bob"
    lines = dict(line.split(":", 1) for line in (folder / "calib.txt").read_text().splitlines())
    d_file = [float(x) for x in lines["D"].split()]
    assert len(d_file) == n_coeffs
    assert tuple(d_file + [0.0] * (5 - n_coeffs)) == ds.camera.D
    np.testing.assert_array_equal(ds.camera.K.ravel(), [float(x) for x in lines["K"].split()])
    T = ds.T_cam_lidar_reference
    assert T is not None and is_rigid(T, tol=1e-3)
    np.testing.assert_array_equal(T[:3].ravel(), [float(x) for x in lines["T"].split()])
    assert len(frame.masks) == n_masks
    assert list(frame.masks) == [f"{k:03d}" for k in range(n_masks)]
    assert all(
        m.shape == (1200, 1920) and m.dtype == bool and m.any() for m in frame.masks.values()
    )


@pytest.mark.parametrize("n", [1, 3])
def test_real_camera_projects_like_opencv(n: int) -> None:
    """The reader's K and D (4 padded / 5 coefficients) give OpenCV's k1 k2 p1 p2 k3 projection."""
    folder = _frame_dir(n)
    ds = read_calibanything(folder, ["000"])
    p_cam = transform_points(ds.T_cam_lidar_reference, ds.frames[0].cloud.points)
    uv, valid = ds.camera.project(p_cam)
    valid &= ds.camera.in_image(uv)
    assert valid.sum() > 10_000
    lines = dict(line.split(":", 1) for line in (folder / "calib.txt").read_text().splitlines())
    K = np.array(lines["K"].split(), float).reshape(3, 3)
    D = np.array(lines["D"].split(), float)
    expected, _ = cv2.projectPoints(p_cam[valid].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(uv[valid], expected[:, 0], atol=1e-6)


def test_real_unknown_mask_name() -> None:
    folder = _frame_dir(1)
    with _raises_naming(folder / "masks", "no mask named 999; masks are 000, 001, .*, 067$"):
        read_calibanything(folder, ["004", "999"])


# --- the truck of frame 1 under the reference extrinsic, and under wrong ones -------------------


@dataclass(frozen=True)
class Alignment:
    """How well a lidar scan agrees with one mask under a camera model and an extrinsic."""

    n_inside: int
    """Points projecting inside the (eroded) mask."""
    median_range_m: float
    iqr_over_median: float
    """Interquartile range of the inside points' ranges over their median range."""
    within_2m: float
    """Fraction of the inside points within 2 m of the median range."""
    n_edges: int
    """Scan-line depth jumps whose nearer point projects inside the (slightly dilated) mask."""
    edge_median_px: float
    """Median distance of those nearer points to the mask outline, pixels."""

    def coherent(self) -> bool:
        """The thresholds of the tests (measured with the reference: see the test below)."""
        return (
            self.n_inside >= 450
            and self.iqr_over_median <= 0.04
            and self.within_2m >= 0.85
            and self.n_edges >= 15
            and self.edge_median_px <= 10.0
        )


def _scanline_jumps(cloud: PointCloud) -> np.ndarray:
    """Nearer point (indices) of every depth jump between azimuth neighbours of one ring.

    A jump is > 1 m and > 10 % of the nearer range (a surface seen at a grazing angle, like the
    truck's side, steps by > 1 m between neighbours at 30 m without being an edge).
    """
    pts = cloud.points
    ranges = np.linalg.norm(pts, axis=1)
    ring = cloud.fields["ring"]
    azimuth = np.arctan2(pts[:, 1], pts[:, 0])
    order = np.lexsort((azimuth, ring))
    a, b = order[:-1], order[1:]
    neighbours = (ring[a] == ring[b]) & (azimuth[b] - azimuth[a] < np.radians(0.5))
    a, b = a[neighbours], b[neighbours]
    nearer = np.where(ranges[a] < ranges[b], a, b)
    step = np.abs(ranges[a] - ranges[b])
    return nearer[(step > 1.0) & (step > 0.1 * ranges[nearer])]


def _pixels_in(mask: np.ndarray, camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """Indices of points whose projection's nearest pixel is True in ``mask``."""
    uv, valid = camera.project(points_cam)
    valid &= camera.in_image(uv)
    idx = np.nonzero(valid)[0]
    ij = np.rint(uv[idx]).astype(int)
    return idx[mask[ij[:, 1], ij[:, 0]]]


def _alignment(
    camera: Camera, T_cam_lidar: np.ndarray, cloud: PointCloud, mask: np.ndarray
) -> Alignment:
    p_cam = transform_points(T_cam_lidar, cloud.points)
    ranges = np.linalg.norm(cloud.points, axis=1)
    m8 = mask.astype(np.uint8)
    eroded = cv2.erode(m8, np.ones((7, 7), np.uint8)).astype(bool)
    r = ranges[_pixels_in(eroded, camera, p_cam)]
    med = float(np.median(r))
    q1, q3 = np.percentile(r, [25, 75])
    outline = np.zeros_like(m8)
    contours, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(outline, contours, -1, 1, 1)
    dist_px = cv2.distanceTransform(1 - outline, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    near = _scanline_jumps(cloud)
    dilated = cv2.dilate(m8, np.ones((11, 11), np.uint8)).astype(bool)
    at = near[_pixels_in(dilated, camera, p_cam[near])]
    uv, _ = camera.project(p_cam[at])
    ij = np.rint(uv).astype(int)
    d = dist_px[ij[:, 1], ij[:, 0]]
    return Alignment(
        len(r),
        med,
        float((q3 - q1) / med),
        float(np.mean(np.abs(r - med) < 2.0)),
        len(d),
        float(np.median(d)) if len(d) else float("inf"),
    )


def _rotated(T: np.ndarray, axis: int, deg: float) -> np.ndarray:
    rpy = np.zeros(3)
    rpy[axis] = deg
    return T @ make_T(R_from_rpy_deg(rpy), np.zeros(3))


def test_truck_lines_up_with_the_reference_extrinsic() -> None:
    ds = _truck_frame()
    frame, cam, T = ds.frames[0], ds.camera, ds.T_cam_lidar_reference
    assert T is not None
    ref = _alignment(cam, T, frame.cloud, frame.masks["004"])
    print(f"\ntruck, reference: {ref}")
    # measured: 628 points, median 29.6 m, IQR/median 0.027, 90 % within 2 m; 25 edges, 7.0 px
    assert ref.coherent(), ref
    assert 28.0 < ref.median_range_m < 31.0


@pytest.mark.parametrize(
    ("name", "axis", "deg"),
    [("yaw +2", 2, 2.0), ("yaw -2", 2, -2.0), ("pitch -2", 1, -2.0)],
)
def test_truck_misaligns_with_a_perturbed_extrinsic(name: str, axis: int, deg: float) -> None:
    """(a) the inside points spread over background and (b) the depth edges leave the outline."""
    ds = _truck_frame()
    frame, cam, T = ds.frames[0], ds.camera, ds.T_cam_lidar_reference
    assert T is not None
    mask = frame.masks["004"]
    ref = _alignment(cam, T, frame.cloud, mask)
    bad = _alignment(cam, _rotated(T, axis, deg), frame.cloud, mask)
    print(f"\ntruck, {name} deg: {bad}")
    assert not bad.coherent()
    # measured within 2 m: 0.75 / 0.73 / 0.69 (reference 0.90); IQR 2.1 / 12.0 / 1.5 m (0.79)
    assert bad.within_2m < ref.within_2m - 0.1
    assert bad.iqr_over_median > 1.5 * ref.iqr_over_median
    # measured median edge distance 17.5 / 28.9 / 18.0 px (reference 7.0)
    assert bad.edge_median_px > 2.0 * ref.edge_median_px


def test_truck_other_wrong_models_fail_the_check() -> None:
    """A wrong pitch the other way hides half the truck; misread T's lose it altogether."""
    ds = _truck_frame()
    frame, cam, T = ds.frames[0], ds.camera, ds.T_cam_lidar_reference
    assert T is not None
    mask = frame.masks["004"]
    ref = _alignment(cam, T, frame.cloud, mask)
    pitch_up = _alignment(cam, _rotated(T, 1, 2.0), frame.cloud, mask)
    print(f"\ntruck, pitch +2 deg: {pitch_up}")
    # measured: 319 inside points (reference 628), 11 edges (25)
    assert not pitch_up.coherent() and pitch_up.n_inside < 0.6 * ref.n_inside
    T_col_major = make_T(T[:3, :3].T, T[:3, 3])
    for name, wrong in (("inverted T", invert_T(T)), ("T read column-major", T_col_major)):
        misread = _alignment(cam, wrong, frame.cloud, mask)
        print(f"truck, {name}: {misread}")
        assert not misread.coherent()


def test_truck_is_blind_to_the_distortion() -> None:
    """The truck sits near the image centre, where the distortion moves it by ~0.5 px only.

    Not a defect of the check: dropping the distortion must not change it (which also shows that
    the two checks above are about the extrinsic). The model itself is checked against OpenCV.
    """
    ds = _truck_frame()
    frame, cam, T = ds.frames[0], ds.camera, ds.T_cam_lidar_reference
    assert T is not None
    mask = frame.masks["004"]
    no_dist = Camera(cam.width, cam.height, cam.K, "none")
    ref = _alignment(cam, T, frame.cloud, mask)
    pinhole = _alignment(no_dist, T, frame.cloud, mask)
    print(f"\ntruck, distortion dropped: {pinhole}")
    assert pinhole.coherent()
    assert abs(pinhole.n_inside - ref.n_inside) < 0.05 * ref.n_inside
    p_cam = transform_points(
        T, frame.cloud.points[_pixels_in(mask, cam, transform_points(T, frame.cloud.points))]
    )
    shift = np.linalg.norm(cam.project(p_cam)[0] - no_dist.project(p_cam)[0], axis=1)
    assert np.median(shift) < 1.5
