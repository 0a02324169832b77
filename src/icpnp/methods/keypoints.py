"""The paper's keypoint method (Sec. 3.2, eq. 4): match image features of the projected object
footprint with those of the observed mask, lift them to 3D, solve PnP, repeat.

Each iteration, for every observation:

1. render the object's lidar footprint under the current T_cam_lidar (eq. 4), every return drawn
   as the cell of the scan grid it samples (half a column and half a beam gap on each side, at its
   range): at the true extrinsic this covers the mask (area within a few percent) rather than an
   inflated band around the rings. The canvas follows the footprint beyond the image borders:
   keypoints match wherever it lands, it need not overlap the mask;
2. optionally map it onto the mask with the paper's eq. (5) pre-alignment
   (:func:`icpnp.matching.affine_premap`), so that descriptors compare shapes seen alike;
3. detect keypoints on the footprint and on the mask, both blurred alike. A binary silhouette has
   no texture: the features are its contour corners, and as its corners look alike up to their
   orientation, they are described upright (no rotation invariance);
4. match them (Lowe's ratio test, mutual best matches), keep the matches one 2D affine map
   explains (RANSAC), and lift each footprint keypoint to 3D: its viewing ray at the depth of the
   nearest projected lidar point, back in the lidar frame;

then one PnP on the pairs of all observations gives the next estimate. Far from the answer a
coarse detector (ASIFT: SIFT on simulated affine tilts of the image) finds matches where the
footprint is seen rotated and foreshortened; once a step moves the object's image by only a few
pixels, upright SIFT takes over. A keypoint is only as exact as the lidar's sampling of the outline
(a few pixels), so from then on each PnP pools the pairs of every iteration since, and the loop
stops when a step moves the image by less than ``keypoints.tol_px``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpnp.camera import Camera
from icpnp.config import KeypointConfig
from icpnp.errors import ConfigError
from icpnp.footprint import ROI_PAD_PX, Footprint, render_footprint
from icpnp.geometry import invert_T, transform_points
from icpnp.matching import affine_premap
from icpnp.methods.closest import closest_cost
from icpnp.methods.pnp import PnPResult, solve_pnp
from icpnp.methods.trace import MethodTrace
from icpnp.observations import Observation

FloatArray = NDArray[np.float64]
Features = tuple[FloatArray, NDArray | None]
"""Keypoints (K, 2), image pixels (u, v), and their descriptors (K, D) (None when K = 0)."""

DETECTORS = ("sift", "asift", "orb")
LIFTS = ("ray", "nearest")
ASIFT_MAX_TILT = 2
"""ASIFT's tilts: sqrt(2)^k for k <= this (views up to 60 deg off-axis; 5 in the ASIFT paper
costs 2.4x the time and found no more starts on the simulator)."""


def _detector(name: str) -> tuple[cv2.Feature2D, int]:
    """The OpenCV feature detector and its descriptor norm."""
    if name == "sift":
        return cv2.SIFT.create(), cv2.NORM_L2
    if name == "asift":
        return cv2.AffineFeature.create(cv2.SIFT.create(), ASIFT_MAX_TILT), cv2.NORM_L2
    if name == "orb":
        return cv2.ORB.create(nfeatures=500, edgeThreshold=15, patchSize=15), cv2.NORM_HAMMING
    raise ConfigError(f"unknown keypoint detector {name!r}; choose one of {', '.join(DETECTORS)}")


def detect(image: NDArray[np.float32], detector: str, blur_px: float, upright: bool) -> Features:
    """Keypoints and descriptors of an image in [0, 1] (a mask, a footprint).

    Args:
        detector: ``sift``, ``asift`` or ``orb``. blur_px: Gaussian sigma applied first.
        upright: describe every keypoint at orientation 0 (not for asift, whose simulated
            views carry their own orientations).
    """
    img = cv2.GaussianBlur(image, (0, 0), blur_px) if blur_px > 0 else image
    u8 = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    det, _ = _detector(detector)
    if upright and detector != "asift":
        found: dict[tuple[float, float, float], cv2.KeyPoint] = {}
        for k in det.detect(u8, None):  # one keypoint per place and scale, not per orientation
            found.setdefault((round(k.pt[0], 2), round(k.pt[1], 2), round(k.size, 2)), k)
        for k in found.values():
            k.angle = 0.0
        kps, desc = det.compute(u8, list(found.values())) if found else ((), None)
    else:
        kps, desc = det.detectAndCompute(u8, None)
    if desc is None or not kps:
        return np.zeros((0, 2)), None
    return np.array([k.pt for k in kps], dtype=float), desc


def detect_in_roi(
    image: NDArray[np.float32],
    cfg: KeypointConfig,
    detector: str,
    origin_uv: tuple[int, int] = (0, 0),
) -> Features:
    """:func:`detect` on the crop around an image's nonzero pixels; keypoints in image pixels
    (``origin_uv``: the image pixel of the array's (0, 0))."""
    vv, uu = np.nonzero(image)
    if len(uu) == 0:
        return np.zeros((0, 2)), None
    h, w = image.shape
    u0, v0 = max(int(uu.min()) - ROI_PAD_PX, 0), max(int(vv.min()) - ROI_PAD_PX, 0)
    u1, v1 = min(int(uu.max()) + ROI_PAD_PX + 1, w), min(int(vv.max()) + ROI_PAD_PX + 1, h)
    uv, desc = detect(image[v0:v1, u0:u1], detector, cfg.blur_px, cfg.upright)
    return uv + np.array([u0 + origin_uv[0], v0 + origin_uv[1]], dtype=float), desc


def match_descriptors(
    desc_a: NDArray | None, desc_b: NDArray | None, norm: int, ratio: float, cross_check: bool
) -> NDArray[np.int64]:
    """Index pairs (M, 2) into a and b: Lowe's ratio test, optionally mutual best matches only."""
    if desc_a is None or desc_b is None or len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    bf = cv2.BFMatcher(norm)
    pairs = [
        (m[0].queryIdx, m[0].trainIdx)
        for m in bf.knnMatch(desc_a, desc_b, k=2)
        if len(m) == 2 and m[0].distance < ratio * m[1].distance
    ]
    out = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    if cross_check and len(out):
        back = np.array([m.trainIdx for m in bf.match(desc_b, desc_a)], dtype=np.int64)
        out = out[back[out[:, 1]] == out[:, 0]]
    return out


def observed_image(
    obs: Observation, images: Mapping[str, NDArray[np.uint8]] | None = None
) -> NDArray[np.float32]:
    """What the footprint is matched with: the mask, or the camera image inside the mask when
    ``images`` holds one for the observation (BGR or grey, keyed by its label ``frame/object``)."""
    mask = obs.mask.astype(np.float32)
    img = None if images is None else images.get(obs.label)
    if img is None:
        return mask
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return np.asarray(grey, dtype=np.float32) / np.float32(255.0) * mask


def _premap_matrix(fp: Footprint, mask: NDArray[np.bool_]) -> FloatArray | None:
    """The eq. (5) map of the footprint's pixel set onto the mask's, as a (2, 3) affine matrix
    of image pixels (eq. 5 is affine: fitted exactly on a sample of its action)."""
    vv, uu = np.nonzero(fp.image > 0)
    if len(uu) < 10:
        return None
    src = np.stack([uu + fp.origin_uv[0], vv + fp.origin_uv[1]], axis=1).astype(float)
    src = src[:: max(len(uu) // 2000, 1)]
    mv, mu = np.nonzero(mask)
    dst = affine_premap(src, np.stack([mu, mv], axis=1).astype(float))
    A, *_ = np.linalg.lstsq(np.c_[src, np.ones(len(src))], dst, rcond=None)
    return np.asarray(A.T, dtype=float)


def lift_keypoints(
    uv_px: FloatArray,
    footprint: Footprint,
    obs: Observation,
    camera: Camera,
    T_cam_lidar: FloatArray,
    mode: str,
    max_distance_px: float,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """3D points (K, 3), lidar frame, of footprint keypoints (K, 2), and which could be lifted.

    ``ray``: the keypoint's viewing ray at the depth of the nearest projected point (it then
    projects exactly onto the keypoint under T_cam_lidar); ``nearest``: that lidar point itself
    (off by up to half a cell). Keypoints farther than ``max_distance_px`` from every projected
    point are not lifted.
    """
    if mode not in LIFTS:
        raise ConfigError(f"unknown keypoint lift {mode!r}; choose one of {', '.join(LIFTS)}")
    if len(uv_px) == 0 or len(footprint.uv_px) == 0:
        return np.zeros((len(uv_px), 3)), np.zeros(len(uv_px), dtype=bool)
    dist, j = cKDTree(footprint.uv_px).query(uv_px)
    ok = dist <= max_distance_px
    if mode == "nearest":
        return obs.points_lidar[footprint.index[j]], ok
    rays = camera.unproject(uv_px)
    ok &= np.isfinite(rays).all(axis=1) & (rays[:, 2] > 1e-6)
    rays[~ok] = (0.0, 0.0, 1.0)
    p_cam = rays * (footprint.depth_m[j] / rays[:, 2])[:, None]
    return transform_points(invert_T(T_cam_lidar), p_cam), ok


@dataclass
class Matches:
    """One observation's keypoint matches under the current estimate.

    Attributes:
        footprint: the rendered footprint.
        uv_footprint_px: (M, 2) matched footprint keypoints, where the footprint was rendered.
        uv_observed_px: (M, 2) their matches in the mask (or image).
        points_lidar: (M, 3) the footprint keypoints lifted to 3D, lidar frame.
        inliers: (M,) bool, the matches one 2D affine map explains (RANSAC).
    """

    footprint: Footprint
    uv_footprint_px: FloatArray
    uv_observed_px: FloatArray
    points_lidar: FloatArray
    inliers: NDArray[np.bool_]


def match_observation(
    obs: Observation,
    camera: Camera,
    T_cam_lidar: FloatArray,
    cfg: KeypointConfig,
    detector: str,
    observed: Features,
) -> Matches:
    """Render, detect, match and lift one observation's keypoints under T_cam_lidar;
    ``observed`` holds the features of its mask (or image) from the same detector."""
    fp = render_footprint(obs, camera, T_cam_lidar, cfg.shading)
    A = _premap_matrix(fp, obs.mask) if cfg.affine_premap else None
    if A is None:
        uv_fp, desc_fp = detect_in_roi(fp.image, cfg, detector, fp.origin_uv)
    else:  # drawn where eq. (5) puts it in the image, then mapped back
        M = A.copy()
        M[:, 2] += A[:, :2] @ np.array(fp.origin_uv, dtype=float)
        img = cv2.warpAffine(fp.image, M, (camera.width, camera.height), flags=cv2.INTER_LINEAR)
        uv_fp, desc_fp = detect_in_roi(np.asarray(img, dtype=np.float32), cfg, detector)
    norm = _detector(detector)[1]
    pairs = match_descriptors(desc_fp, observed[1], norm, cfg.ratio, cfg.cross_check)
    uv_a = uv_fp[pairs[:, 0]]
    if A is not None and len(uv_a):
        uv_a = (uv_a - A[:, 2]) @ np.linalg.inv(A[:, :2]).T
    # a keypoint of the footprint lies within a few cells of some return
    cell_px = np.sqrt(max(float((fp.image > 0).sum()), 1.0) / max(len(fp.uv_px), 1))
    P, ok = lift_keypoints(uv_a, fp, obs, camera, T_cam_lidar, cfg.lift, 4.0 * cell_px)
    uv_a, uv_b, P = uv_a[ok], observed[0][pairs[ok, 1]], P[ok]
    inliers = np.zeros(len(P), dtype=bool)
    if len(P) >= 3:
        _, inl = cv2.estimateAffine2D(
            uv_a.astype(np.float32),
            uv_b.astype(np.float32),
            method=cv2.RANSAC,
            ransacReprojThreshold=cfg.ransac_px,
            maxIters=2000,
            confidence=0.999,
        )
        if inl is not None:
            inliers = inl.reshape(-1).astype(bool)
    return Matches(fp, uv_a, uv_b, P, inliers)


@dataclass
class KeypointPairs:
    """The 2D-3D pairs of one iteration over all observations.

    Attributes:
        points_lidar: (N, 3) lifted footprint keypoints, lidar frame.
        uv_px: (N, 2) their matched keypoints in the masks (or images), pixels.
        matches: observation label -> its number of pairs.
    """

    points_lidar: FloatArray
    uv_px: FloatArray
    matches: dict[str, int]


def keypoint_pairs(
    observations: Sequence[Observation],
    camera: Camera,
    T_cam_lidar: FloatArray,
    cfg: KeypointConfig,
    detector: str,
    observed: Mapping[str, Features],
) -> KeypointPairs:
    """The inlier matches of every observation with at least ``min_inliers`` of them
    (see :func:`match_observation`; ``observed`` by observation label)."""
    P, uv, counts = [np.zeros((0, 3))], [np.zeros((0, 2))], {}
    for o in observations:
        m = match_observation(o, camera, T_cam_lidar, cfg, detector, observed[o.label])
        keep = m.inliers & (m.inliers.sum() >= cfg.min_inliers)
        P.append(m.points_lidar[keep])
        uv.append(m.uv_observed_px[keep])
        counts[o.label] = int(keep.sum())
    return KeypointPairs(np.concatenate(P), np.concatenate(uv), counts)


def image_motion_px(
    observations: Sequence[Observation], camera: Camera, T_a: FloatArray, T_b: FloatArray
) -> float:
    """Median distance (pixels) by which the object points' projections move from T_a to T_b
    (inf when no point projects under both)."""
    moves = []
    for o in observations:
        p = o.points_lidar[:: max(len(o.points_lidar) // 300, 1)]
        uv_a, ok_a = camera.project(transform_points(T_a, p))
        uv_b, ok_b = camera.project(transform_points(T_b, p))
        ok = ok_a & ok_b
        moves.append(np.linalg.norm(uv_a[ok] - uv_b[ok], axis=1))
    d = np.concatenate(moves) if moves else np.zeros(0)
    return float(np.median(d)) if len(d) else float("inf")


def solve_keypoints(
    observations: Sequence[Observation],
    camera: Camera,
    T0: FloatArray,
    cfg: KeypointConfig,
    images: Mapping[str, NDArray[np.uint8]] | None = None,
) -> MethodTrace:
    """The keypoint method from T0: the estimate T_cam_lidar (4, 4) and its iterations.

    Args:
        observations: the objects' points and masks. camera: their camera.
        T0: (4, 4) the initial T_cam_lidar (the paper's TR_0).
        cfg: the keypoint method's section.
        images: optional camera images by observation label: match the footprints with the
            images inside the masks instead of the bare masks.
    Returns:
        The trace; not converged, with the reason in ``message``, when the footprints and masks
        share too few keypoint matches (under T0: the footprints look unlike the masks, or the
        start is too far off) or PnP fails.
    """
    obs = list(observations)
    features = _feature_cache(obs, cfg, images)
    T = np.asarray(T0, dtype=float).copy()
    trace = MethodTrace(T)
    pool: list[KeypointPairs] = []
    settled = cfg.coarse_detector in ("", cfg.detector)
    for it in range(1, cfg.max_iterations + 1):
        detector = cfg.detector if settled else cfg.coarse_detector
        pairs = keypoint_pairs(obs, camera, T, cfg, detector, features(detector))
        n = len(pairs.points_lidar)
        if n < cfg.min_matches:
            trace.message = _too_few(it, n, cfg)
            break
        pool.append(pairs)
        res = _pnp_step(pool, camera, T, cfg)
        motion = image_motion_px(obs, camera, T, res.T_cam_lidar) if res.ok else float("inf")
        trace.history.append(_record(it, closest_cost(obs, camera, T), pool, res, motion, settled))
        trace.iterations = it
        if not res.ok or res.inliers.sum() < cfg.min_matches:
            trace.message = f"PnP failed ({int(res.inliers.sum())} inliers of {n} pairs)"
            break
        T = res.T_cam_lidar
        if settled and motion < cfg.tol_px:
            trace.converged = True
            break
        if motion > cfg.pool_px or not settled:
            # pool afresh: after a big step, or from the switch to the fine detector on
            pool, settled = [], settled or motion <= cfg.pool_px
    else:
        trace.message = f"no convergence in {cfg.max_iterations} iterations"
    trace.T_cam_lidar = T
    return trace


def _feature_cache(
    obs: list[Observation], cfg: KeypointConfig, images: Mapping[str, NDArray[np.uint8]] | None
) -> Callable[[str], dict[str, Features]]:
    """detector -> the features of every observation's mask (or image), computed once."""
    cache: dict[str, dict[str, Features]] = {}

    def features(detector: str) -> dict[str, Features]:
        if detector not in cache:
            cache[detector] = {
                o.label: detect_in_roi(observed_image(o, images), cfg, detector) for o in obs
            }
        return cache[detector]

    return features


def _too_few(iteration: int, n: int, cfg: KeypointConfig) -> str:
    """Why the method stopped with too few matches."""
    if iteration == 1:
        return (
            f"only {n} keypoint matches between the projected footprints and the masks under "
            f"the initial guess (at least {cfg.min_matches} needed): the footprints look unlike "
            "the masks, or the initial guess is too far off"
        )
    return f"only {n} keypoint matches at iteration {iteration}"


def _record(
    it: int, cost_px: float, pool: list[KeypointPairs], res: PnPResult, step_px: float, fine: bool
) -> dict[str, float]:
    """One iteration's entry of the trace."""
    return {
        "iteration": float(it),
        "cost_px": cost_px,
        "pairs": float(len(pool[-1].points_lidar)),
        "pooled": float(sum(len(p.points_lidar) for p in pool)),
        "inliers": float(res.inliers.sum()),
        "step_px": step_px,
        "fine": float(fine),
    }


def _pnp_step(
    pool: list[KeypointPairs], camera: Camera, T: FloatArray, cfg: KeypointConfig
) -> PnPResult:
    """PnP (``cfg.pnp``) on the pooled pairs, from T."""
    P = np.concatenate([p.points_lidar for p in pool])
    uv = np.concatenate([p.uv_px for p in pool])
    return solve_pnp(P, uv, camera, T, cfg.pnp, cfg.pnp_ransac_px)
