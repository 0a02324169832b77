"""What the simulator's labels make possible: observations without extraction, and scoring an
extraction against the truth."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpnp.config import CalibrationConfig
from icpnp.observations import Observation, make_observation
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
