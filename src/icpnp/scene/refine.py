"""The scene stage: from the objects' result, align every scan's depth edges with its image.

One or two objects at one distance cannot separate a turn of the camera from a sideways shift;
the whole scene can: far depth edges (poles, trunks, house corners at 20-60 m) pin the rotation,
near ones the translation. Their weakness is the basin: an edge matcher started a few degrees off
locks onto the wrong edges. Here the objects' result is the start, and the object terms stay in
the problem (:class:`~icpnp.residuals.scene.JointProblem`), so the scene can only refine it.

Steps (:func:`refine_scene`):

1. per frame with an image, the scan's depth edges (:func:`icpnp.scene.edges.depth_edges`):
   ground and the objects' own points left out (their outline is the object terms' job);
2. coarse to fine (``scene.blur_px``): image edges at that blur, one table per orientation
   (:mod:`icpnp.scene.image`); a joint LM solve from the last level's answer;
3. the test that the image shows the depth edges at all: the share of depth edges matched at the
   answer against the share matched with every projection shifted (chance). A scene without
   structure (no depth edges), or one whose image edges are texture only (matched no better
   than chance), leaves the result exactly as the objects gave it, and says so.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from icpnp.camera import Camera
from icpnp.config import CalibrationConfig
from icpnp.dataset.types import Dataset, Frame
from icpnp.geometry import pose_error
from icpnp.matching import FieldStack
from icpnp.methods.lm import fine_kernel, levenberg_marquardt
from icpnp.observations import Observation
from icpnp.residuals import SilhouetteModel
from icpnp.residuals.base import n_nuisances
from icpnp.residuals.scene import JointProblem, SceneEdgeTerm
from icpnp.scene.edges import DepthEdges, depth_edges
from icpnp.scene.image import (
    N_ORIENTATIONS,
    EdgeLines,
    FrameTables,
    ImageEdges,
    TableStack,
    frame_tables,
    image_edges,
    map_shape,
    orientation_bin,
    pyramid_scale,
    stack_frames,
)
from icpnp.silhouette import ScanGeometry
from icpnp.verdict import INFO, WARN, Check

if TYPE_CHECKING:
    from icpnp.result import CalibrationResult

FloatArray = NDArray[np.float64]
A = TypeVar("A")
R = TypeVar("R")

SHIFTS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]], float)
SHIFTS /= np.linalg.norm(SHIFTS, axis=1, keepdims=True)
IMAGE_MARGIN_PX = 10.0
"""Depth edges projecting up to this far outside the image (at the objects' result) are kept:
the refinement may bring them in."""


@dataclass
class FrameEdges:
    """One frame's depth edges and what they are matched against."""

    stem: str
    edges: DepthEdges
    image: NDArray[np.uint8]
    n_found: int
    """Depth edges found before the subsample."""
    spacing_px: float
    """The image distance between neighbouring edge points of one outline (one column)."""
    n_wide: int = 0
    """Depth edges in view left out for a sampling gap wider than ``scene.max_gap_px``."""


@dataclass
class SceneOutcome:
    """What the scene stage did.

    Attributes:
        status: ``refined`` (the result moved to the joint solve's), ``no-structure`` (no depth
            edges to work with), ``no-match`` (the image's edges do not show the depth edges:
            matched no better than chance), ``no-gain`` (the joint answer matches fewer of them
            than the objects' result did), ``no-images`` (no frame has an image).
        T_cam_lidar: the joint solve's answer (the object result's when not ``refined``).
        problem: the joint problem at the finest level (for the covariance), when refined.
        frames: per frame, the depth edges used.
        support_before, support_after, chance: shares of depth edges matched at the objects'
            result, at the joint answer, and with the answer's projections shifted.
    """

    status: str
    T_cam_lidar: FloatArray
    problem: JointProblem | None = None
    frames: list[FrameEdges] = field(default_factory=list)
    support_before: float = float("nan")
    support_after: float = float("nan")
    chance: float = float("nan")
    n_edges: int = 0
    n_wide: int = 0
    """Depth edges left out for their wide sampling gaps (``scene.max_gap_px``)."""
    n_judged: int = 0
    """Depth edges the support shares are over (the sharp ones, :func:`sharp`)."""
    levels: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    converged: bool = True
    """The finest level's LM converged (else the joint result is judged not converged)."""
    T_joint: FloatArray | None = None
    """The joint solve's answer, also when it was not used (``no-match``, ``no-gain``): how far
    the scene
    would have pulled."""

    @property
    def refined(self) -> bool:
        return self.status == "refined"

    def message(self) -> str:
        """One line for the report."""
        if self.status == "no-images":
            return "scene stage: no frame has an image (objects only)"
        if self.status == "no-structure":
            wide = (
                f"; {self.n_wide} more left out for sampling gaps wider than scene.max_gap_px"
                if self.n_wide
                else ""
            )
            return (
                f"scene stage: nothing to work with ({self.n_edges} depth edges off the ground "
                f"and the objects{wide}): the result is the objects' alone"
            )
        share = (
            f"{100 * self.support_after:.0f}% of {self.n_judged} sharp depth edges (of "
            f"{self.n_edges}) on an image edge "
            f"(chance {100 * self.chance:.0f}%, {100 * self.support_before:.0f}% at the objects' "
            "result)"
        )
        if self.status == "no-match":
            return (
                f"scene stage: the image's edges do not show the scan's depth edges ({share}): "
                "the result is the objects' alone"
            )
        if self.status == "no-gain":
            return (
                "scene stage: the joint answer matches fewer sharp depth edges than the "
                f"objects' result ({share}): the result is the objects' alone"
            )
        return f"scene stage: refined with {len(self.frames)} frames' scene edges: {share}"

    def summary(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "edges": self.n_edges,
            "wide_gap_edges_left_out": self.n_wide,
            "converged": self.converged,
            "sharp_edges": self.n_judged,
            "frames": {f.stem: len(f.edges) for f in self.frames},
            "support_before": _finite(self.support_before),
            "support_after": _finite(self.support_after),
            "chance": _finite(self.chance),
            "levels": self.levels,
            "seconds": self.seconds,
        }


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def frame_edges(
    frame: Frame,
    camera: Camera,
    T_cam_lidar: FloatArray,
    cfg: CalibrationConfig,
    object_points: list[FloatArray],
    geometry: ScanGeometry | None = None,
    ground: NDArray[np.bool_] | None = None,
    rng: np.random.Generator | None = None,
) -> FrameEdges | None:
    """The depth edges of one frame's scan that the scene stage uses (None: no image)."""
    if frame.image is None:
        return None
    sc, ex = cfg.scene, cfg.extraction
    pts = frame.cloud.points
    rng = rng if rng is not None else np.random.default_rng(0)
    r = np.linalg.norm(pts, axis=1)
    use = np.isfinite(r) & (r >= ex.min_range_m) & (r <= min(ex.max_range_m, 2 * sc.max_range_m))
    if geometry is None:
        geometry = ScanGeometry.from_cloud(frame.cloud)
    if ground is None:  # over the whole sweep in range, as an extraction finds it
        from icpnp.objects.segment import remove_ground

        ground = remove_ground(pts, ex, np.random.default_rng(0), candidates=use).mask
    use &= _near_view(pts, camera, T_cam_lidar)
    fg = use & ~ground & (r <= sc.max_range_m)
    own = [p for p in object_points if len(p)]
    if own and fg.any():
        tree = cKDTree(np.concatenate(own))
        near, _ = tree.query(pts[fg], distance_upper_bound=max(sc.object_margin_m, 1e-6))
        d = np.full(len(pts), np.inf)
        d[fg] = near
        fg &= ~(d <= sc.object_margin_m)
    e = depth_edges(
        pts, geometry, use, frame.cloud.field("ring"), sc.min_jump_m, sc.min_jump_ratio, fg
    )
    n_wide = 0
    if len(e):
        R, t = T_cam_lidar[:3, :3], T_cam_lidar[:3, 3]
        uv, valid = camera.project(e.points_lidar @ R.T + t)
        m = IMAGE_MARGIN_PX
        with np.errstate(invalid="ignore"):
            inside = (
                valid
                & (uv[:, 0] > -m)
                & (uv[:, 0] < camera.width - 1 + m)
                & (uv[:, 1] > -m)
                & (uv[:, 1] < camera.height - 1 + m)
            )
        _, ok = e.normals_uv(camera, T_cam_lidar)
        narrow = (camera.fx * e.gap_rad <= sc.max_gap_px) | (e.range_m >= sc.wide_gap_min_range_m)
        n_wide = int((inside & ok & ~narrow).sum())
        e = e.subset(inside & ok & narrow)
    n_found = len(e)
    if n_found > sc.max_edges_per_frame:
        e = e.subset(np.sort(rng.choice(n_found, sc.max_edges_per_frame, replace=False)))
    spacing = float(camera.fx * geometry.azimuth_step_rad)
    return FrameEdges(frame.stem, e, frame.image, n_found, spacing, n_wide)


VIEW_MARGIN = 0.25
"""Scan points are looked at for depth edges out to this share of the image's size beyond its
border (at the objects' result): the neighbours of every edge that can come into view, without
the work of the whole sweep."""


def _near_view(pts: FloatArray, camera: Camera, T_cam_lidar: FloatArray) -> NDArray[np.bool_]:
    """(N,) the points that project within :data:`VIEW_MARGIN` of the image."""
    R, t = T_cam_lidar[:3, :3], T_cam_lidar[:3, 3]
    with np.errstate(invalid="ignore", over="ignore"):
        uv, valid = camera.project(pts @ R.T + t)
        mu, mv = VIEW_MARGIN * camera.width, VIEW_MARGIN * camera.height
        return np.asarray(
            valid
            & (uv[:, 0] > -mu)
            & (uv[:, 0] < camera.width + mu)
            & (uv[:, 1] > -mv)
            & (uv[:, 1] < camera.height + mv),
            bool,
        )


def scene_threads(cfg: CalibrationConfig) -> int:
    """The threads of the per-frame work (``scene.threads``; 0: ``OMP_NUM_THREADS`` when set,
    else the CPUs this process may use, at most 4)."""
    if cfg.scene.threads > 0:
        return int(cfg.scene.threads)
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) > 0:
        return int(env)
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(4, cpus))


class _Inline:
    """An executor that runs each job when it is submitted (one thread: no pool to start)."""

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def submit(self, fn: Callable[..., R], /, *args: Any) -> Future[R]:
        job: Future[R] = Future()
        try:
            job.set_result(fn(*args))
        except Exception as exc:  # re-raised by result(), as a pool's job would
            job.set_exception(exc)
        return job

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        return None

    def map(self, fn: Callable[[A], R], items: Iterable[A]) -> Iterator[R]:
        return (fn(x) for x in items)


def _weight(f: FrameEdges, camera: Camera, cfg: CalibrationConfig) -> FloatArray:
    """Independent measurements per edge point: its spacing to the next sample of its outline
    over the correlation length (at most one), times the edge points it stands for when the
    frame's edges were subsampled (so that an outline counts the same either way)."""
    thin = f.n_found / max(len(f.edges), 1)
    along_px = camera.fx * f.edges.along_rad
    return thin * np.minimum(1.0, along_px / cfg.scene.correlation_px)


def _sigma(f: FrameEdges, camera: Camera, cfg: CalibrationConfig) -> FloatArray:
    """Each edge's error: the image edge's, and the outline's place in the sampling gap
    (uniform over it)."""
    return np.hypot(cfg.scene.sigma_px, camera.fx * f.edges.gap_rad / np.sqrt(12.0))


def frame_bins(f: FrameEdges, camera: Camera, T_cam_lidar: FloatArray) -> set[int]:
    """The orientation bins a frame's depth edges look up at T_cam_lidar (the tables a level
    makes: a point whose normal has since turned into a neighbouring bin looks up its old
    bin's table, which holds its new bin's edges too, :func:`_table_bins`)."""
    return {int(b) for b in np.unique(orientation_bin(f.edges.normals_uv(camera, T_cam_lidar)[0]))}


def _table_bins(bins: NDArray[np.int64], made: set[int] | None) -> NDArray[np.int64]:
    """Each point's table among those ``made`` (None: all): its own bin's, else a neighbour's
    (which covers its bin as well: a table holds its bin and both neighbours' edges), else its
    own (a placeholder: no pull)."""
    if made is None or all(int(b) in made for b in np.unique(bins)):
        return bins
    have = np.zeros(N_ORIENTATIONS, bool)
    have[list(made)] = True
    out = bins.copy()
    for step in (-1, 1):
        other = (bins + step) % N_ORIENTATIONS
        swap = ~have[out] & have[other]
        out[swap] = other[swap]
    return out


def scene_terms(
    frames: list[FrameEdges],
    packed: tuple[FieldStack, EdgeLines],
    camera: Camera,
    T_cam_lidar: FloatArray,
    cfg: CalibrationConfig,
    n_observations: int,
    scale_px: float,
    level: int = 1,
    packed_bins: list[set[int] | None] | None = None,
) -> list[SceneEdgeTerm]:
    """The scene rows of every frame, orientations taken at T_cam_lidar: one term (each
    point looks up its own frame's tables), so that a solver's evaluation costs one call
    however many frames there are (empty: no frame). ``packed``: every frame's tables at this
    level and their lines (:class:`~icpnp.scene.image.TableStack`, with the bins
    :func:`frame_bins` names; ``scale_px``'s level)."""
    if not frames:
        return []
    tables, lines = packed
    tables_bins = packed_bins if packed_bins is not None else [None] * len(frames)
    orientation = [
        _table_bins(orientation_bin(f.edges.normals_uv(camera, T_cam_lidar)[0]), made)
        for f, made in zip(frames, tables_bins, strict=True)
    ]
    table = np.concatenate([N_ORIENTATIONS * i + o for i, o in enumerate(orientation)])
    frame_index = np.concatenate([np.full(len(f.edges), i, np.int64) for i, f in enumerate(frames)])
    return [
        SceneEdgeTerm(
            np.concatenate([f.edges.points_lidar for f in frames]),
            table,
            tables,
            camera,
            np.concatenate([_sigma(f, camera, cfg) for f in frames]),
            scale_px,
            np.concatenate([_weight(f, camera, cfg) for f in frames]),
            n_nuisances(n_observations),
            frame_index=frame_index,
            table_scale=level,
            lines=lines,
        )
    ]


def image_circle(camera: Camera) -> NDArray[np.bool_] | None:
    """(H, W) the pixels that see the scene, for a lens whose image does not fill the frame (a
    fisheye's circle: its rim is no scene edge); None when every pixel does."""
    if camera.distortion_model == "none":
        return None
    rays = camera.unproject(camera.pixel_grid())
    valid = np.isfinite(rays).all(axis=1).reshape(camera.height, camera.width)
    return None if valid.all() else valid


def sharp(terms: list[SceneEdgeTerm], match_px: float) -> list[NDArray[np.bool_]]:
    """Per term, its sharp depth edges: those whose own error (:func:`_sigma`: the image edge's
    and the lidar's sampling gap) is within ``match_px``, for which "matched within match_px"
    is a test at all. A 16-beam lidar's top edges (2 deg between beams: 25 px on a KITTI
    camera) are not; its left and right edges (0.2 deg between columns) are."""
    return [t.sigma_px <= match_px for t in terms]


def support(
    terms: list[SceneEdgeTerm],
    T_cam_lidar: FloatArray,
    match_px: float,
    shift_px: float = 0.0,
    only: list[NDArray[np.bool_]] | None = None,
) -> float:
    """Share of the terms' depth edges (``only`` those, per term) within ``match_px`` of an
    image edge of their orientation at T_cam_lidar; with ``shift_px``, the mean share over
    eight shifted projections."""
    hits, total = 0.0, 0
    T = np.asarray(T_cam_lidar, float)
    for k, t in enumerate(terms):
        keep = np.ones(len(t.points_lidar), bool) if only is None else only[k]
        uv, valid = t.camera.project(t.points_lidar[keep] @ T[:3, :3].T + T[:3, 3])
        uv, tab = uv[valid], t.table[keep][valid]
        total += int(keep.sum())
        if not len(uv):
            continue
        shifts = SHIFTS * shift_px if shift_px > 0 else np.zeros((1, 2))
        for s in shifts:
            d, _ = t.lookup(uv + s, tab)
            hits += float((np.abs(d) <= match_px).sum()) / len(shifts)
    return hits / max(total, 1)


def refine_scene(
    dataset: Dataset,
    observations: list[Observation],
    T_objects: FloatArray,
    cfg: CalibrationConfig,
    mask_dilation_px: float = 0.0,
    geometries: dict[str, tuple[ScanGeometry, NDArray[np.bool_]]] | None = None,
    object_points: dict[str, list[FloatArray]] | None = None,
) -> SceneOutcome:
    """The scene stage from the objects' result ``T_objects`` (see the module docstring).

    ``geometries``: per frame stem, the scan's geometry and ground mask when an extraction
    computed them; ``object_points``: per stem, the object points to leave out (default: the
    observations' own points)."""
    t0 = time.perf_counter()
    camera = dataset.camera
    T0 = np.asarray(T_objects, float)
    if object_points is None:
        object_points = {}
        for o in observations:
            object_points.setdefault(o.frame, []).append(o.points_lidar)
    geometries = geometries or {}
    with_image = [f for f in dataset.frames if f.image is not None]
    if not with_image:
        return SceneOutcome("no-images", T0, seconds=time.perf_counter() - t0)
    sc = cfg.scene
    valid = image_circle(camera)
    threads = scene_threads(cfg)
    with ThreadPoolExecutor(threads) if threads > 1 else _Inline() as pool:

        def edges_of(k: int) -> FrameEdges | None:
            f = with_image[k]
            geo, ground = geometries.get(f.stem, (None, None))
            own = object_points.get(f.stem, [])
            # a generator per frame: the subsample does not depend on the threads' order
            rng = np.random.default_rng([0, k])
            return frame_edges(f, camera, T0, cfg, own, geo, ground, rng)

        found = list(pool.map(edges_of, range(len(with_image))))
        frames = [fe for fe in found if fe is not None and len(fe.edges)]
        n_edges = sum(len(f.edges) for f in frames)
        n_wide = sum(f.n_wide for f in frames)
        if n_edges < sc.min_matched:
            return SceneOutcome(
                "no-structure",
                T0,
                frames=frames,
                n_edges=n_edges,
                n_wide=n_wide,
                seconds=time.perf_counter() - t0,
            )
        bins = [frame_bins(f, camera, T0) for f in frames]

        def level(blur: float) -> tuple[TableStack, list[Future[FrameTables]]]:
            k = pyramid_scale(blur)
            stack = TableStack([map_shape(f.image.shape, k) for f in frames], list(bins))
            jobs = [
                pool.submit(frame_tables, f.image, blur, stack, i, valid, k)
                for i, f in enumerate(frames)
            ]
            return stack, jobs

        model = SilhouetteModel(observations, camera, cfg.objective)
        robust = fine_kernel(cfg.objective)
        T = T0.copy()
        problem: JointProblem | None = None
        terms: list[SceneEdgeTerm] = []
        levels: list[dict[str, Any]] = []
        converged = True
        # every level's tables are asked for at once (made in order, coarse first), so that the
        # threads make the next ones while a level is solved
        pending: list[tuple[TableStack, list[Future[FrameTables]]] | None] = (
            [level(b) for b in sc.blur_px] if threads > 1 else [None] * len(sc.blur_px)
        )
        try:
            for i, blur in enumerate(sc.blur_px):
                stack, jobs = pending[i] or level(blur)
                pending[i] = None  # the stack lives on in this level's terms only
                per_frame = [job.result() for job in jobs]
                scale = 2.0 * blur + 1.0
                packed = stack.finish(per_frame)
                terms = scene_terms(
                    frames,
                    packed,
                    camera,
                    T,
                    cfg,
                    len(observations),
                    scale,
                    pyramid_scale(blur),
                    list(bins),
                )
                problem = JointProblem(model.problem(T, mask_dilation_px=mask_dilation_px), terms)
                # the finest level may take twice as many: its convergence is the result's
                finest = i == len(sc.blur_px) - 1
                lm = levenberg_marquardt(
                    problem,
                    T,
                    robust,
                    sc.iterations * (2 if finest else 1),
                    cfg.solver,
                )
                T = lm.T_cam_lidar
                converged = bool(lm.converged)
                levels.append(
                    {
                        "blur_px": blur,
                        "iterations": lm.iterations,
                        "evaluations": lm.evaluations,
                        "converged": converged,
                        "edge_density": _density([p.edges for p in per_frame]),
                    }
                )
        except BaseException:
            # the levels still queued are of no use now: drop them, not wait for them
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    # the finest level's tables judge the match (the same ones for the objects' result), on
    # the sharp edges (all of them when none is)
    only: list[NDArray[np.bool_]] | None = sharp(terms, sc.match_px)
    n_judged = sum(int(o.sum()) for o in only or [])
    if n_judged < sc.min_matched:
        only, n_judged = None, n_edges
    before = support(terms, T0, sc.match_px, only=only)
    after = support(terms, T, sc.match_px, only=only)
    chance = support(terms, T, sc.match_px, sc.chance_shift_px, only=only)
    out = SceneOutcome(
        "refined",
        T,
        problem=problem,
        frames=frames,
        support_before=before,
        support_after=after,
        chance=chance,
        n_edges=n_edges,
        n_wide=n_wide,
        n_judged=n_judged,
        levels=levels,
        converged=converged,
        T_joint=T,
    )
    out.status = gate(before, after, chance, n_judged, cfg)
    if out.status != "refined":
        out.T_cam_lidar, out.problem = T0, None
    out.seconds = time.perf_counter() - t0
    return out


def scene_alone(
    dataset: Dataset,
    observations: list[Observation],
    T_start: FloatArray,
    cfg: CalibrationConfig,
) -> FloatArray:
    """The scene rows alone (no object rows, no gate), solved coarse to fine from T_start as the
    stage's levels solve them: where the scene's own minimum lies (a diagnostic; the
    observations' points are left out of the depth edges, as in the stage)."""
    T = np.asarray(T_start, float).copy()
    own: dict[str, list[FloatArray]] = {}
    for o in observations:
        own.setdefault(o.frame, []).append(o.points_lidar)
    frames = [
        fe
        for f in dataset.frames
        if (fe := frame_edges(f, dataset.camera, T, cfg, own.get(f.stem, []))) is not None
        and len(fe.edges)
    ]
    if not frames:
        return T
    levels = cfg.scene.blur_px
    for i, blur in enumerate(levels):
        k = pyramid_scale(blur)
        packed = stack_frames([image_edges(f.image, blur, scale=k) for f in frames])
        terms = scene_terms(
            frames, packed, dataset.camera, T, cfg, len(observations), 2 * blur + 1, k
        )
        lm = levenberg_marquardt(
            JointProblem(None, terms),
            T,
            fine_kernel(cfg.objective),
            cfg.scene.iterations * (2 if i == len(levels) - 1 else 1),
            cfg.solver,
        )
        T = lm.T_cam_lidar
    return T


def gate(before: float, after: float, chance: float, n_judged: int, cfg: CalibrationConfig) -> str:
    """Whether the joint answer is used: ``no-match`` when its share of sharp depth edges on
    an image edge (``after``) beats ``chance`` by less than ``scene.min_support`` or by fewer
    than ``scene.min_matched`` edges (of ``n_judged``); ``no-gain`` when it matches fewer than
    the objects' result did (``before``: the scene found no better alignment, and moved
    anyway); else ``refined``."""
    sc = cfg.scene
    if after - chance < sc.min_support or (after - chance) * n_judged < sc.min_matched:
        return "no-match"
    if after < before:
        return "no-gain"
    return "refined"


def _density(per_frame: list[ImageEdges]) -> float:
    return float(np.mean([e.density for e in per_frame])) if per_frame else 0.0


AXES = ("roll", "pitch", "yaw", "x", "y", "z")


def agreement(
    objects: CalibrationResult, scene: CalibrationResult, max_sigma: float
) -> list[Check]:
    """WARN when the scene result and the objects-only result it started from differ by more
    than ``max_sigma`` of their combined sigmas on some axis (lidar axes, as the sigmas are),
    naming both results; else an info line with the largest departure."""
    e = pose_error(scene.T_cam_lidar, objects.T_cam_lidar)
    diff = np.r_[e.rpy_deg, e.translation_xyz_m]
    so = np.r_[objects.uncertainty.sigma_rpy_deg, objects.uncertainty.sigma_xyz_m]
    ss = np.r_[scene.uncertainty.sigma_rpy_deg, scene.uncertainty.sigma_xyz_m]
    z = np.abs(diff) / np.maximum(np.hypot(so, ss), 1e-12)
    k = int(np.argmax(z))

    def show(r: CalibrationResult) -> str:
        T = r.T_cam_lidar
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
        return (
            "rpy "
            + " ".join(f"{v:+.3f}" for v in rpy)
            + " deg, t "
            + " ".join(f"{v:+.4f}" for v in T[:3, 3])
            + " m"
        )

    unit = "deg" if k < 3 else "cm"
    size = diff[k] if k < 3 else 100 * diff[k]
    what = (
        f"the scene result and the objects-only result differ by {size:+.2f} {unit} in "
        f"{AXES[k]} ({z[k]:.1f} sigma; {e.rotation_deg:.2f} deg, {100 * e.translation_m:.1f} cm "
        "in all)"
    )
    if z[k] > max_sigma:
        return [
            Check(
                "scene-agreement",
                WARN,
                f"{what}: scene {show(scene)}; objects only {show(objects)}. One of them is "
                "off: check the masks and the scene overlay before using it",
            )
        ]
    return [Check("scene-agreement", INFO, what)]
