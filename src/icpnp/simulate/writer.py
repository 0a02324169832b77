"""Writing a simulated scene: ``OUT/data`` (folder layout), ``OUT/truth.yaml``, ``OUT/init.yaml``.

``truth.yaml`` holds the exact extrinsic (extrinsic schema), the scenario and seed that made it,
the object instance ids and every frame's poses; ``OUT/truth/labels/<stem>.npy`` holds the
instance id of every point of ``OUT/data/lidar/<stem>.pcd`` (0 ground, 1.. targets, 100+ trees,
200 person, 300+ other cars). ``init.yaml`` is the perturbed initial guess the scenario prescribes.
"""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from icpnp.dataset.extrinsic import write_extrinsic
from icpnp.dataset.files import atomic_write_bytes
from icpnp.dataset.readers.folder import write_folder
from icpnp.errors import DatasetError

if TYPE_CHECKING:
    from icpnp.simulate.scenario import Simulation


def write_simulation(sim: Simulation, out: str | os.PathLike[str]) -> Path:
    """Write a simulation; returns the data folder (``OUT/data``)."""
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root}: exists and is not a folder")
    data = write_folder(sim.dataset, root / "data")
    cfg = {
        k: (list(v) if isinstance(v, tuple) else v)
        for k, v in dataclasses.asdict(sim.config).items()
    }
    frames = {
        stem: {
            "T_world_lidar": sim.T_world_lidar[stem].tolist(),
            "T_world_objects": {n: T.tolist() for n, T in sim.T_world_objects[stem].items()},
        }
        for stem in sim.T_world_lidar
    }
    write_extrinsic(
        root / "truth.yaml",
        sim.T_cam_lidar_true,
        {"seed": sim.seed, "scenario": cfg, "object_ids": sim.object_ids, "frames": frames},
    )
    write_extrinsic(root / "init.yaml", sim.T_cam_lidar_init, {"note": "perturbed initial guess"})
    for stem, labels in sim.labels.items():
        buf = io.BytesIO()
        np.save(buf, labels.astype(np.int32), allow_pickle=False)
        atomic_write_bytes(root / "truth" / "labels" / f"{stem}.npy", buf.getvalue())
    return data
