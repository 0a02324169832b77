"""What the simulator's labels make possible: observations without extraction, and scoring an
extraction against the truth."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from icpnp.config import CalibrationConfig
from icpnp.dataset.types import Dataset
from icpnp.observations import BoxSides, Observation, make_observation
from icpnp.silhouette import ScanGeometry
from icpnp.simulate.scenario import Simulation


def truth_observations(
    sim: Simulation, config: CalibrationConfig | None = None
) -> list[Observation]:
    """One observation per (frame, mask) built from the simulator's own object labels."""
    cfg = config or CalibrationConfig()
    out = []
    for f in sim.dataset.frames:
        geometry = ScanGeometry.from_cloud(f.cloud)
        for name, mask in f.masks.items():
            c = f.cloud.select(sim.labels[f.stem] == sim.object_ids[name])
            out.append(
                make_observation(
                    f.stem,
                    name,
                    c.points,
                    mask,
                    sim.dataset.camera,
                    geometry,
                    ring=c.field("ring"),
                    bottom_edges=cfg.objective.bottom_edges,
                )
            )
    return out


def truth_box(mask: NDArray[np.bool_]) -> tuple[float, float, float, float]:
    """The tight box of a mask: x_min, y_min, x_max, y_max at its outer pixel edges."""
    ys, xs = np.nonzero(mask)
    return (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)


def truth_box_observations(
    sim: Simulation,
    config: CalibrationConfig | None = None,
    noise_px: float = 0.0,
    seed: int = 0,
    boxes: set[tuple[str, str]] | None = None,
) -> list[Observation]:
    """The simulator's objects observed by 2D boxes: each mask's tight box, each side moved by
    N(0, ``noise_px``) (a detector's error; a side on the image border stays there, as a
    detector's box of an object the border cuts), the filled box as its mask; ``boxes`` picks the
    (frame, object) pairs observed by a box (None: all), the others keep their masks."""
    cfg = config or CalibrationConfig()
    rng = np.random.default_rng(seed)
    cam = sim.dataset.camera
    out = []
    for f in sim.dataset.frames:
        geometry = ScanGeometry.from_cloud(f.cloud)
        for name, mask in f.masks.items():
            c = f.cloud.select(sim.labels[f.stem] == sim.object_ids[name])
            sides = None
            if boxes is None or (f.stem, name) in boxes:
                tight = np.asarray(truth_box(mask))
                # a detector's box of an object cut by the image border ends at the border
                edge = np.array([-0.5, -0.5, cam.width - 0.5, cam.height - 0.5])
                cut = np.abs(tight - edge) < 0.5
                x0, y0, x1, y1 = np.where(cut, tight, tight + rng.normal(0.0, noise_px, 4))
                sides = BoxSides.from_box(
                    (x0, y0, x1, y1), cam.width, cam.height, cfg.objective.box_bottom
                )
                if not (x1 > x0 + 1 and y1 > y0 + 1) or sides.n_known == 0:
                    continue
            out.append(
                make_observation(
                    f.stem,
                    name,
                    c.points,
                    mask if sides is None else sides.mask(cam.width, cam.height),
                    cam,
                    geometry,
                    ring=c.field("ring"),
                    bottom_edges=cfg.objective.bottom_edges or bool(sides and sides.known[3]),
                    box=sides,
                )
            )
    return out


def object_precision_recall(
    sim: Simulation, indices: dict[tuple[str, str], NDArray[np.int64]]
) -> dict[tuple[str, str], tuple[float, float]]:
    """Per (frame, object): precision and recall of found object points against the labels.

    A mask left without points has no precision (NaN) and recall 0.
    """
    out: dict[tuple[str, str], tuple[float, float]] = {}
    for f in sim.dataset.frames:
        for name in f.masks:
            truth = sim.labels[f.stem] == sim.object_ids[name]
            idx = indices.get((f.stem, name))
            if idx is None or len(idx) == 0:
                out[(f.stem, name)] = (float("nan"), 0.0)
                continue
            got = np.zeros(len(truth), bool)
            got[idx] = True
            tp = float((got & truth).sum())
            out[(f.stem, name)] = (tp / got.sum(), tp / max(truth.sum(), 1))
    return out


def mean_precision_recall(pr: dict[tuple[str, str], tuple[float, float]]) -> tuple[float, float]:
    """Mean precision over masks with points, mean recall over all masks."""
    p = [v[0] for v in pr.values() if np.isfinite(v[0])]
    r = [v[1] for v in pr.values()]
    return (float(np.mean(p)) if p else float("nan")), float(np.mean(r))


def texture_only(dataset: Dataset) -> Dataset:
    """The dataset with every image replaced by diagonal stripes over the whole frame and the
    masked targets' pixels bright: image edges that are no depth edge of the scan (the scene
    stage's hardest distractor; its result must not move)."""
    frames = []
    for f in dataset.frames:
        if f.image is None:
            frames.append(f)
            continue
        h, w = f.image.shape[:2]
        v, u = np.mgrid[0:h, 0:w]
        stripes = (((u + 0.6 * v) // 9) % 2 * 120 + 60).astype(np.uint8)
        img = np.repeat(stripes[..., None], 3, axis=2)
        for m in f.masks.values():
            img[m] = 230
        frames.append(dataclasses.replace(f, image=img))
    return dataclasses.replace(dataset, frames=frames)
