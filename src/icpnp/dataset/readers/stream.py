"""Long recordings with bounded memory: choose the useful observations from the box file, then
decode only their frames.

Every reader of a drive (KITTI raw, odometry, KITTI-360) decodes each frame it keeps: about
4.8 MB for a KITTI frame (a 120k-point scan with its fields, the image, the masks), so a drive
of thousands of frames does not fit. Readers already read only the frames a mask source covers;
:func:`choose_and_read` first picks, from the boxes' rectangles alone (no image, no scan),
the observations worth calibrating with (:func:`icpnp.selection.choose_observations`: whole in
view, big enough, varied in distance and image position), then reads the dataset with a box
file of just those, so at most ``n_max`` frames are ever decoded.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path

from icpnp.dataset.masks.boxes import Box, read_boxes
from icpnp.dataset.types import Dataset, ReadOptions
from icpnp.errors import ConfigError
from icpnp.selection import Rect, Selection, choose_observations


def choose_and_read(
    path: str | os.PathLike[str],
    options: ReadOptions,
    n_max: int,
    image_size: tuple[int, int],
    format: str | None = None,
    allow_cut: bool = False,
) -> tuple[Dataset, Selection]:
    """Read only the frames of the ``n_max`` most useful boxed observations.

    Args:
        path: the recording (any reader's layout).
        options: reader options; ``options.boxes`` (an icpnp box JSON or text file, or a KITTI
            label_2 folder) is required: the choice is made from its rectangles.
        n_max: most observations to keep.
        image_size: (width, height) of the camera's images, pixels (the border test).
        format: a reader name, or None to detect it.
        allow_cut: keep observations cut by the image border as candidates.
    Returns:
        The dataset of the chosen observations (boxes turned into masks by the reader's box
        path) and the selection with a reason for every observation. A chosen box that gives
        no mask is left out with that reason and the choice is made again without it (at most
        :data:`MAX_ROUNDS` reads), so the observations kept are those with masks.
    Raises:
        ConfigError: no box file, or ``n_max`` below 1.
        DatasetError: from the box file or the reader.
    """
    if options.boxes is None:
        raise ConfigError("choosing observations needs a box file (ReadOptions.boxes)")
    if n_max < 1:
        raise ConfigError(f"n_max must be at least 1, got {n_max}")
    boxes = read_boxes(options.boxes)
    rects = [
        Rect(stem, b.name, (b.box_px[0], b.box_px[1], b.box_px[2], b.box_px[3]))
        for stem, bs in boxes.items()
        for b in bs
    ]
    refused: dict[tuple[str, str], str] = {}
    dataset: Dataset | None = None
    for _ in range(MAX_ROUNDS):
        dataset = None  # the last round's frames go before the next are read
        pool = [r for r in rects if (r.stem, r.name) not in refused]
        chosen = choose_observations(pool, image_size[0], image_size[1], n_max, allow_cut=allow_cut)
        dataset = _read_chosen(path, options, format, boxes, set(chosen.kept))
        got = {(f.stem, n) for f in dataset.frames for n in f.masks}
        missing = [k for k in chosen.kept if k not in got]
        refused.update({k: "left out: its box gave no mask (GrabCut refused it)" for k in missing})
        if not missing or len(pool) - len(missing) <= len(got):
            break  # every choice has its mask, or no candidate is left to replace them
    kept = [k for k in chosen.kept if k not in refused]
    assert dataset is not None
    return dataset, Selection(kept, {**chosen.reasons, **refused})


MAX_ROUNDS = 10
"""Rounds of choosing again when boxes of the chosen observations give no mask (GrabCut refuses
a grey car on grey pavement): each round reads at most ``n_max`` frames, one dataset at a time."""


def _read_chosen(
    path: str | os.PathLike[str],
    options: ReadOptions,
    format: str | None,
    boxes: dict[str, list[Box]],
    keep: set[tuple[str, str]],
) -> Dataset:
    """The dataset read with a box file of only the ``keep`` observations."""
    from icpnp.dataset import load_dataset

    subset = {
        stem: [{"name": b.name, "box_px": list(b.box_px)} for b in bs if (stem, b.name) in keep]
        for stem, bs in boxes.items()
    }
    subset = {k: v for k, v in subset.items() if v}
    with tempfile.TemporaryDirectory(prefix="icpnp-boxes-") as tmp:
        file = Path(tmp) / "chosen_boxes.json"
        file.write_text(json.dumps(subset))
        return load_dataset(path, format, dataclasses.replace(options, boxes=file))


__all__ = ["choose_and_read"]
