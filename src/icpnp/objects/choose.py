"""The final choice of each mask's cluster, from every cue (issue #11: association in clutter).

:func:`icpnp.objects.associate.associate` matches clusters to masks from what a rotation
preserves (bearings, solid angles, shapes): it works from any initial error, but among 10-30
clusters in view several fit a mask's bearing within a few degrees. This module decides with
the finer cues:

1. **Projection** (:mod:`icpnp.objects.overlap`). Under each extrinsic hypothesis (the initial
   guess, and the rotation the bearings fixed with the guess's camera centre) every cluster
   near a mask's bearing is projected; the hypothesis whose best clusters cover their masks
   best is used when it is *confident* (the median mask's best overlap at least
   ``min_overlap``): then each mask takes its best-covering cluster (one cluster per mask in a
   frame), plus the fragments at the same depth that lie inside it (a roof cut from its car).
   With no confident hypothesis (a guess far off and bearings that fix no rotation) the
   bearing association stands.
2. **Ambiguity.** A second cluster at another depth that covers the mask nearly as well
   (``ambiguity_ratio`` of the best) makes the choice ambiguous: the track decides if it can,
   else the observation is dropped with the reason. Never another object's points.
3. **Tracks** (:mod:`icpnp.objects.tracks`): with the scans aligned on the static scene, a
   static object's clusters (a parked car passed by a driving ego vehicle) must lie at one
   place; observations off it are dropped with the distance, and an ambiguous one takes the
   option on the track. A moving object's motion between frames is not assumed smooth
   (frames of a calibration recording may be seconds apart), so it gets no track check and
   its ambiguous observations are dropped.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from icpnp.camera import Camera
from icpnp.config import ExtractionConfig
from icpnp.geometry import invert_T, make_T, transform_points
from icpnp.objects.associate import Association, Candidate, MaskSummary
from icpnp.objects.overlap import NO_OVERLAP, MaskTarget, Overlap, dot_radius_px, overlap
from icpnp.objects.tracks import TrackPoint, fit_track, off_track

FloatArray = NDArray[np.float64]

SEARCH_DEG = 12.0
"""Clusters farther than this (plus the mask's angular radius) from a mask's bearing under a
hypothesis are not projected: they cannot cover it."""
FRAGMENT_INSIDE = 0.8
"""A cluster joins another as its fragment when this share of its points falls inside the
mask..."""
FRAGMENT_DEPTH_M = 1.5
"""...at a median depth within this of the chosen cluster's (a fragment, not an occluder)."""
MOVED = 0.5
"""A cluster of which more than this share moved between scans is a moving object."""


@dataclass
class Choice:
    """The decision for every mask: the cluster (None: dropped), and what was said."""

    chosen: list[Candidate | None]
    notes: list[str] = field(default_factory=list)
    hypothesis: str = "bearings"
    """Which cue decided: ``initial guess``, ``bearings`` (projection under the rotation the
    bearings fixed) or ``bearings only`` (no projection was confident)."""
    overlaps: list[float] = field(default_factory=list)
    settled: set[int] = field(default_factory=set)
    """Masks dropped for good (ambiguous, too few returns, off their track): a calibration
    must not find them points again (:func:`icpnp.objects.refine_with_extrinsic`)."""


@dataclass
class MaskView:
    """A mask with its summary, for projection (its :class:`MaskTarget` made on first use)."""

    summary: MaskSummary
    mask: NDArray[np.bool_]
    radius_px: int = 3
    coarse: bool = False
    """Overlaps by bounding boxes (the coarse stage of a segmentation's hypotheses)."""
    _target: MaskTarget | None = None

    @property
    def target(self) -> MaskTarget:
        if self._target is None:
            box = self.summary.is_box or self.coarse
            self._target = MaskTarget.of(self.mask, self.radius_px, box)
        return self._target


def hypotheses(
    guesses: Sequence[FloatArray],
    R_bearings: FloatArray | None,
    centre_lidar: FloatArray | None = None,
    alternatives: Sequence[FloatArray] = (),
) -> list[tuple[str, FloatArray]]:
    """The extrinsics to project under: each guess; the bearings' rotation placed at the
    camera centre the bearings fitted (``centre_lidar``), else at the guess's camera centre
    and at the lidar origin; and the next-best bearing associations' rotations at the guess's
    centre."""
    out = [("initial guess", np.asarray(G, float)) for G in guesses]
    if R_bearings is None:
        return out
    centres = [] if centre_lidar is None else [np.asarray(centre_lidar, float)]
    if guesses:
        centres.append(invert_T(np.asarray(guesses[0], float))[:3, 3])
    centres.append(np.zeros(3))
    for c in centres[:2]:
        out.append(("bearings", make_T(R_bearings, -R_bearings @ c)))
    for R in alternatives:
        out.append(("bearings", make_T(R, -R @ centres[-2 if len(centres) > 1 else -1])))
    return out


def _table(
    masks: list[MaskView],
    candidates: dict[str, list[Candidate]],
    camera: Camera,
    T: FloatArray,
    points: dict[str, FloatArray],
    spacing_rad: float,
) -> list[list[tuple[Overlap, Candidate]]]:
    """Overlap of every nearby cluster with every mask under T, best first."""
    R = T[:3, :3]
    out = []
    # every cluster's bearing in the camera, once per frame (the same numbers as one by one)
    frames = {m.summary.frame for m in masks}
    turned = {
        f: np.array([c.bearing for c in cs]) @ R.T
        for f, cs in candidates.items()
        if len(cs) and f in frames
    }
    for m in masks:
        s = m.summary
        rows = []
        near = candidates.get(s.frame, [])
        if near:
            ang = np.degrees(np.arccos(np.clip(turned[s.frame] @ s.bearing, -1.0, 1.0)))
        for k, c in enumerate(near):
            if ang[k] > SEARCH_DEG + s.radius_deg:
                continue
            ov = overlap(points[s.frame][c.index], m.target, camera, T)
            if ov.score > 0:
                rows.append((ov, c))
        out.append(sorted(_unions(rows), key=lambda r: -r[0].score))
    return out


def _unions(rows: list[tuple[Overlap, Candidate]]) -> list[tuple[Overlap, Candidate]]:
    """Each cluster joined by the fragments inside the mask at its depth (a dark car returns
    from its lights, plate and wheels only: several small clusters), scored as one."""
    out = []
    for ov0, c0 in rows:
        parts = [(ov0, c0)] + [
            (ov, c)
            for ov, c in rows
            if c is not c0
            and ov.inside >= FRAGMENT_INSIDE
            and abs(ov.depth_m - ov0.depth_m) <= FRAGMENT_DEPTH_M
        ]
        if len(parts) == 1:
            out.append((ov0, c0))
            continue
        n = np.array([len(c.index) for _, c in parts], float)
        inside = float((np.array([o.inside for o, _ in parts]) * n).sum() / n.sum())
        coverage = min(1.0, sum(o.coverage for o, _ in parts))
        out.append((Overlap(inside, coverage, ov0.depth_m), _joined([c for _, c in parts])))
    return out


def _joined(parts: list[Candidate]) -> Candidate:
    """One candidate of several clusters (labelled by the first)."""
    index = np.unique(np.concatenate([c.index for c in parts]))
    n = np.array([len(c.index) for c in parts], float)
    centroid = (np.array([c.centroid for c in parts]) * n[:, None]).sum(0) / n.sum()
    dirs = [c.directions for c in parts if c.directions is not None]
    return replace(
        parts[0],
        index=index,
        centroid=centroid,
        bearing=centroid / np.linalg.norm(centroid),
        solid_angle_sr=sum(c.solid_angle_sr for c in parts),
        moved_fraction=float((np.array([c.moved_fraction for c in parts]) * n).sum() / n.sum()),
        directions=np.concatenate(dirs) if dirs else None,
        parts=tuple(sorted({lab for c in parts for lab in c.labels})),
    )


SEGMENT_MIN_OVERLAP = 0.4
"""A segment is an object's only when a cluster covers it at least this well (and a
segmentation's hypothesis is confident only when its two best covered segments do, on
average): well above what a wrong cluster gets by chance."""
SEGMENT_CHANCE_OVERLAP = 0.2
"""Among a segmentation's candidates, an overlap up to this is what a wrong cluster gets by
chance (CalibAnything frame 1 under its reference: the vehicles 0.71-0.77, the next 0.49, the
rest 0.16 or less): a hypothesis is judged by what its overlaps have beyond it."""
POLISHED = 3
"""How many hypotheses other than the guesses (the best by their mean overlap as they are)
are polished."""
POLISH_STEPS_DEG = (4.0, 2.0, 1.0, 0.5)
"""Rotation steps of :func:`_polish`, coarse to fine."""
POLISH_EVALUATIONS = 60
"""Most turns :func:`_polish` tries on one hypothesis."""
POLISH_GAIN = 1e-4
"""A turn is taken when it raises the mean overlap by more than this."""


CLOSE_POLISH_STEPS_DEG = (1.0, 0.5)
"""The steps of :func:`_polish` when the guess is close (``extraction.close_guess``)."""


Parts = Callable[[FloatArray], Iterator[tuple[NDArray[np.int64], FloatArray]]]
"""Under an extrinsic, each frame's masks (their indices) with their overlaps, frame by frame
(the masks of a frame share its clusters, so a frame is the unit of judging)."""


def _whole(parts: Parts, T: FloatArray, n: int) -> FloatArray:
    """Every mask's overlap under T."""
    q = np.zeros(n)
    for idx, scores in parts(T):
        q[idx] = scores
    return q


def _judge(parts: Parts, T: FloatArray, best_q: FloatArray, floor: float) -> FloatArray | None:
    """Every mask's overlap under T, or None as soon as the frames judged show that T cannot
    be taken over ``best_q`` (see :func:`_polish`): a mask that had ``floor`` falls below it,
    or the mean cannot pass the best's even if every mask left overlaps fully (overlaps are at
    most 1). The rest of the frames are then not projected: most turns tried are refused."""
    n = len(best_q)
    need = n * (float(best_q.mean()) + POLISH_GAIN) - 1e-9  # below this: surely not taken
    guarded = best_q >= floor
    q = np.zeros(n)
    total, left = 0.0, n
    for idx, scores in parts(T):
        q[idx] = scores
        if np.any(scores[guarded[idx]] < floor):
            return None
        total += float(scores.sum())
        left -= len(idx)
        if total + left < need:
            return None
    return q


def _polish(
    T: FloatArray,
    parts: Parts,
    n_masks: int,
    floor: float,
    steps_deg: Sequence[float] = POLISH_STEPS_DEG,
) -> FloatArray:
    """Turn a hypothesis about the camera's own axes, keeping its centre, while the mean
    overlap grows without losing a mask (coordinate ascent, 4 to 0.5 degree steps; ``parts``
    gives each frame's masks' overlaps: a turn is taken when it raises the mean and leaves
    every mask that had ``floor`` or more at ``floor`` or more, so that it never gives up one
    mask's cluster to raise the others'). A guess that is a few degrees off (KITTI-360's
    nominal axes: 5 deg of pitch, the camera 0.8 m ahead of the lidar) projects the objects
    50-90 px from their masks; a few steps bring them onto them. A hypothesis under which no
    cluster overlaps any mask is left as it is."""
    from scipy.spatial.transform import Rotation

    best_T, best_q = T, _whole(parts, T, n_masks)
    if n_masks == 0 or best_q.mean() <= 0.0:
        return T
    centre = invert_T(T)[:3, 3]
    spent = 1
    for step in steps_deg:
        turns = [
            Rotation.from_rotvec(np.radians(step) * sign * np.eye(3)[axis]).as_matrix()
            for axis, sign in itertools.product(range(3), (1.0, -1.0))
        ]
        improved = True
        while improved and spent < POLISH_EVALUATIONS:
            improved = False
            for turn in turns:
                R = turn @ best_T[:3, :3]
                cand = make_T(R, -R @ centre)
                q = _judge(parts, cand, best_q, floor)
                spent += 1
                if q is None:
                    continue
                kept = bool(np.all(q[best_q >= floor] >= floor))
                if kept and q.mean() > best_q.mean() + POLISH_GAIN:
                    best_T, best_q, improved = cand, q, True
                    break
    return best_T


def _key(T: FloatArray) -> bytes:
    """An extrinsic's identity for the memory of overlaps (rounded far below any polish step:
    the ascent's turns come back to extrinsics judged before, the undoing of the last turn
    taken, two half steps where a whole one was tried)."""
    return (np.round(T, 9) + 0.0).tobytes()  # + 0.0: no -0.0


def _as_boxes(masks: list[MaskView], on: bool) -> None:
    """Judge overlaps by bounding boxes (``on``: a coarse stage whose score falls off slowly
    with the offset, and is cheap) or by the masks themselves."""
    for m in masks:
        if m.coarse != on:
            m.coarse, m._target = on, None


def _assign(masks: list[MaskView], table: list[list[tuple[Overlap, Candidate]]]) -> list[int]:
    """Per frame, one distinct cluster per mask maximising the total overlap: the row of
    ``table[i]`` each mask i takes (-1: none)."""
    pick = [-1] * len(masks)
    frames: dict[str, list[int]] = {}
    for i, m in enumerate(masks):
        frames.setdefault(m.summary.frame, []).append(i)
    for idx in frames.values():
        labels = sorted({c.label for i in idx for _, c in table[i]})
        if not labels:
            continue
        col = {lab: k for k, lab in enumerate(labels)}
        cost = np.zeros((len(idx), len(labels)))
        for r, i in enumerate(idx):
            for ov, c in table[i]:
                cost[r, col[c.label]] = -ov.score
        rows, cols = linear_sum_assignment(cost)
        for r, k in zip(rows, cols, strict=True):
            i = idx[r]
            if cost[r, k] < 0:
                pick[i] = next(j for j, (_, c) in enumerate(table[i]) if c.label == labels[k])
    return pick


def choose(
    masks: list[MaskView],
    candidates: dict[str, list[Candidate]],
    association: Association | None,
    guesses: Sequence[FloatArray],
    camera: Camera,
    points: dict[str, FloatArray],
    poses: dict[str, FloatArray | None],
    times_s: dict[str, float],
    cfg: ExtractionConfig,
    spacing_rad: float = float(np.radians(0.4)),
    segmentation: bool = False,
) -> Choice:
    """Decide each mask's cluster (see the module docstring).

    Args:
        masks: every (frame, object) mask to find, with its summary.
        candidates: frame -> its clusters.
        association: the bearing association (None: there was nothing to associate).
        guesses: initial extrinsics T_cam_lidar (4, 4); empty = none (``--mounting all``).
        camera: the camera.
        points: frame -> its whole scan (N, 3), lidar frame, metres.
        poses: frame -> T_ref_lidar (4, 4), the scan's pose in the first scan's frame (None:
            unknown; no track check for it).
        times_s: frame -> acquisition time, seconds.
        cfg: ``min_overlap``, ``ambiguity_ratio``, ``track_tolerance_m``.
        spacing_rad: the lidar's sample spacing (disc size of a projected return).
        segmentation: the masks are a full-image segmentation's candidates
            (:mod:`icpnp.objects.segments`): most are no object the lidar sees, so a
            hypothesis is judged by its best-covered quarter of the masks, not the median
            mask, and without a confident hypothesis no mask is matched by bearings alone.
    """
    radius = dot_radius_px(camera, spacing_rad)
    for m in masks:
        m.radius_px, m._target = radius, None
    base: list[Candidate | None] = (
        list(association.choice) if association is not None else [None] * len(masks)
    )
    out = Choice(base, hypothesis="bearings only", overlaps=[float("nan")] * len(masks))
    R_b = association.R_cam_lidar if association is not None else None
    best: tuple[float, str, list[list[tuple[Overlap, Candidate]]]] | None = None
    centre = association.centre_lidar if association is not None else None

    groups: dict[str, list[int]] = {}
    for i, m in enumerate(masks):
        groups.setdefault(m.summary.frame, []).append(i)
    by_frame = [(np.array(idx, np.int64), [masks[i] for i in idx]) for idx in groups.values()]
    # each frame's overlaps under an extrinsic, computed once: the ranking, the polish's start
    # and its end, and the turns it comes back to ask for extrinsics already judged
    judged: dict[tuple[bytes, int, bool], tuple[list[list[tuple[Overlap, Candidate]]], FloatArray]]
    judged = {}

    def frame_table(
        T: FloatArray, g: int
    ) -> tuple[list[list[tuple[Overlap, Candidate]]], FloatArray]:
        """Frame g's masks' overlap rows (best first) and their assigned scores under T."""
        key = (_key(T), g, masks[0].coarse)
        if key not in judged:
            views = by_frame[g][1]
            table = _table(views, candidates, camera, T, points, spacing_rad)
            pick = _assign(views, table)
            scores = np.array([table[k][j][0].score if j >= 0 else 0.0 for k, j in enumerate(pick)])
            judged[key] = (table, scores)
        return judged[key]

    def evaluate(T: FloatArray) -> tuple[float, float, list[list[tuple[Overlap, Candidate]]]]:
        table: list[list[tuple[Overlap, Candidate]]] = [[] for _ in masks]
        scores = np.zeros(len(masks))
        for g, (idx, _) in enumerate(by_frame):
            rows, sc = frame_table(T, g)
            for k, i in enumerate(idx):
                table[i] = rows[k]
            scores[idx] = sc
        if not len(scores):
            return 0.0, 0.0, table
        if segmentation:  # most candidates are no object: judged by its two best covered
            top = np.sort(scores)[::-1][:2]
            return float(np.mean(top)), float(np.mean(top)), table
        return float(np.mean(scores)), float(np.median(scores)), table

    def overlaps(T: FloatArray) -> Iterator[tuple[NDArray[np.int64], FloatArray]]:
        for g, (idx, _) in enumerate(by_frame):  # frame by frame (the assignment is per frame)
            scores = frame_table(T, g)[1]
            if segmentation:  # what lies above the overlap a stray cluster gets by chance
                scores = np.maximum(scores - SEGMENT_CHANCE_OVERLAP, 0.0)
            yield idx, scores

    alternatives = association.alternatives if association is not None else []
    starts = hypotheses(guesses, R_b, centre, alternatives)
    # the guesses polished, and of the others the most promising few as they are
    given = [(name, T) for name, T in starts if name == "initial guess"]
    others = [(name, T) for name, T in starts if name != "initial guess"]
    close = cfg.close_guess and bool(given)
    if close:  # a warm start: the guess alone, polished with the fine steps
        others = []
    ranked = sorted(((evaluate(T)[0], name, T) for name, T in others), key=lambda r: -r[0])
    steps = CLOSE_POLISH_STEPS_DEG if close else POLISH_STEPS_DEG
    for name, T0 in given + [(name, T) for _, name, T in ranked[:POLISHED]]:
        if segmentation:
            # no fixed set of masks to keep covered: any turn that raises what the overlaps
            # have beyond chance is taken; coarse to fine (each return drawn as a wide disc
            # first), so that a guess some degrees off finds the objects
            _as_boxes(masks, True)
            T = _polish(T0, overlaps, len(masks), np.inf)
            _as_boxes(masks, False)
            T = _polish(T, overlaps, len(masks), np.inf)
        else:
            T = _polish(T0, overlaps, len(masks), cfg.min_overlap, steps)
        _, quality, table = evaluate(T)
        if best is None or quality > best[0]:
            best = (quality, name, table)
    floor = SEGMENT_MIN_OVERLAP if segmentation else cfg.min_overlap
    if best is None or best[0] < floor:
        if segmentation:
            out.chosen = [None] * len(masks)
            out.notes.append(
                "no extrinsic hypothesis projects clusters onto the segments (the two best "
                f"covered {best[0] if best else 0.0:.2f} < {floor:.2f}): no "
                "segment is matched (bearings alone cannot tell objects from the rest of a "
                "segmentation); give a closer initial guess"
            )
            return out
        if best is not None:
            out.notes.append(
                f"no extrinsic hypothesis projects the clusters onto their masks (median best "
                f"overlap {best[0]:.2f} < {cfg.min_overlap:.2f}): clusters chosen by their "
                "bearings and sizes only"
            )
        return _tracks(_sparse(out, masks, cfg), masks, poses, times_s, cfg)
    _, name, table = best
    out.hypothesis = name
    pick = _assign(masks, table)
    ambiguous: dict[int, list[Candidate]] = {}
    for i, m in enumerate(masks):
        s = m.summary
        if pick[i] < 0 or table[i][pick[i]][0].score < floor:
            top = table[i][0][0].score if table[i] else 0.0
            out.chosen[i] = None
            out.notes.append(
                f"{s.frame}/{s.name}: no cluster covers the mask under the {name} (best overlap "
                f"{top:.2f} < {floor:.2f})"
            )
            continue
        ov, c = table[i][pick[i]]
        taken = {
            lab
            for k in range(len(masks))
            if k != i and pick[k] >= 0 and masks[k].summary.frame == s.frame
            for lab in table[k][pick[k]][1].labels
        }
        chosen = c
        rivals = [
            (o, d)
            for o, d in table[i]
            if not (set(d.labels) & (taken | set(c.labels)))
            and abs(o.depth_m - ov.depth_m) > FRAGMENT_DEPTH_M
            and o.score >= cfg.ambiguity_ratio * ov.score
        ]
        out.chosen[i], out.overlaps[i] = chosen, ov.score
        if base[i] is not None and base[i].label not in c.labels:  # type: ignore[union-attr]
            out.notes.append(
                f"{s.frame}/{s.name}: the projection under the {name} chose another cluster "
                f"than the bearings (overlap {ov.score:.2f})"
            )
        if rivals:
            o2, d2 = rivals[0]
            ambiguous[i] = [chosen, d2]
            out.notes.append(
                f"{s.frame}/{s.name}: ambiguous: clusters at {ov.depth_m:.1f} m and "
                f"{o2.depth_m:.1f} m cover the mask alike (overlap {ov.score:.2f} vs "
                f"{o2.score:.2f})"
            )
    return _tracks(_sparse(out, masks, cfg), masks, poses, times_s, cfg, ambiguous)


def _sparse(out: Choice, masks: list[MaskView], cfg: ExtractionConfig) -> Choice:
    """Drop objects whose lidar returns cover too little of their mask's solid angle: black
    paint and glass return nothing (KITTI raw's black car: 28-39% of its mask; grey, white and
    silver cars 60-125%), so its scan lines end inside the object and the lidar silhouette is
    not the outline the mask draws. Masks cut by the border are not judged (the lidar sees
    past the border)."""
    for i, m in enumerate(masks):
        c, s = out.chosen[i], m.summary
        if c is None or s.cut or s.solid_angle_sr <= 0:
            continue
        ratio = c.solid_angle_sr / s.solid_angle_sr
        if ratio < cfg.min_return_ratio:
            out.chosen[i] = None
            out.settled.add(i)
            out.notes.append(
                f"{s.frame}/{s.name}: its lidar returns cover {ratio:.0%} of the mask's solid "
                f"angle (< {cfg.min_return_ratio:.0%}; dark paint or glass returns nothing, so "
                "the lidar does not sample its outline)"
            )
    return out


def _position(c: Candidate, pose: FloatArray) -> FloatArray:
    return transform_points(pose, c.centroid[None])[0]


def _tracks(
    out: Choice,
    masks: list[MaskView],
    poses: dict[str, FloatArray | None],
    times_s: dict[str, float],
    cfg: ExtractionConfig,
    ambiguous: dict[int, list[Candidate]] | None = None,
) -> Choice:
    """Resolve ambiguous masks by their object's track, drop the rest of them, and drop
    observations off their track."""
    ambiguous = ambiguous or {}
    names = sorted({m.summary.name for m in masks})
    for name in names:
        idx = [i for i, m in enumerate(masks) if m.summary.name == name]
        known = [i for i in idx if poses.get(masks[i].summary.frame) is not None]
        sure = [i for i in known if out.chosen[i] is not None and i not in ambiguous]
        static = all(out.chosen[i].moved_fraction <= MOVED for i in sure)  # type: ignore[union-attr]
        track = [
            TrackPoint(
                i,
                times_s[masks[i].summary.frame],
                _position(out.chosen[i], poses[masks[i].summary.frame]),  # type: ignore[arg-type]
            )
            for i in sure
        ]
        for i in [i for i in idx if i in ambiguous]:
            pick = _by_track(i, ambiguous[i], track, masks, poses, times_s, static, cfg)
            out.chosen[i] = pick if static else None
            if out.chosen[i] is None:
                out.settled.add(i)
            why = "the track decided" if out.chosen[i] is not None else "observation dropped"
            out.notes.append(f"{masks[i].summary.frame}/{name}: ambiguous; {why}")
        if not static:
            # a moving object's motion between frames is not known to be smooth (a robot
            # driven around between frames taken seconds apart): no track to hold it to
            continue
        bad, doubt = off_track(track, static, cfg.track_tolerance_m)
        spread_m = max(bad.values(), default=0.0)
        for key, d in bad.items():
            out.chosen[key] = None
            out.settled.add(key)
            where = f"{masks[key].summary.frame}/{name}"
            if doubt:
                out.notes.append(
                    f"{where}: the frames of this static object put it up to {spread_m:.1f} m "
                    f"apart (tolerance {cfg.track_tolerance_m:.1f} m) and which cluster is wrong "
                    "cannot be told"
                )
            else:
                out.notes.append(
                    f"{where}: the chosen cluster is {d:.1f} m off its track "
                    f"({'static' if static else 'moving'}, tolerance "
                    f"{cfg.track_tolerance_m:.1f} m)"
                )
    return out


def _by_track(
    i: int,
    options: list[Candidate],
    track: list[TrackPoint],
    masks: list[MaskView],
    poses: dict[str, FloatArray | None],
    times_s: dict[str, float],
    static: bool,
    cfg: ExtractionConfig,
) -> Candidate | None:
    """The option that lies on the object's track (the others' positions) by a clear margin."""
    frame = masks[i].summary.frame
    pose = poses.get(frame)
    if pose is None or len(track) < (1 if static else 2):
        return None
    p0, v = fit_track(track, static)
    want = p0 + times_s[frame] * v
    d = [float(np.linalg.norm(_position(c, pose) - want)) for c in options]
    k = int(np.argmin(d))
    others = [x for j, x in enumerate(d) if j != k]
    if d[k] <= cfg.track_tolerance_m and all(d[k] < 0.5 * x for x in others):
        return options[k]
    return None


__all__ = ["NO_OVERLAP", "Choice", "MaskView", "choose", "hypotheses"]
