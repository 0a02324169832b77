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
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from icpnp.dataset.listing import listing_cache
from icpnp.dataset.masks.boxes import Box, read_boxes
from icpnp.dataset.types import Dataset, ReadOptions
from icpnp.errors import ConfigError, DatasetError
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


@dataclass
class FrameStream:
    """A recording read a window of frames at a time (:func:`stream_frames`).

    Attributes:
        path, format, options: what is read (``options.stems`` is set per chunk).
        stems: every frame the reader would read, in order (none decoded yet); with ``stride``,
            every stride-th of them. ``positions``: each one's index among all the frames the
            reader lists (its place in the recording, for a frame period).
        streamed: False when the reader cannot list its frames: the recording is read whole,
            once (``max_frames`` bounds it).

    The folders' listings, the box file and the time stamps are read once for the whole stream
    (:mod:`icpnp.dataset.listing`), not once per chunk. A chunk none of whose frames can be
    used (no mask, GrabCut refusing every box) is a dataset without frames.
    """

    path: Path
    format: str | None
    options: ReadOptions
    stems: list[str]
    streamed: bool
    _whole: Dataset | None = None
    positions: list[int] = field(default_factory=list)
    _listings: dict[tuple[object, ...], object] = field(default_factory=dict, repr=False)

    def parts(self, size: int) -> list[list[str]]:
        """The stems in chunks of ``size`` consecutive frames (the last may be shorter)."""
        if size < 1:
            raise ConfigError(f"chunk size must be at least 1, got {size}")
        return [self.stems[i : i + size] for i in range(0, len(self.stems), size)]

    def read(self, part: list[str]) -> Dataset:
        """The frames ``part`` decoded (those the reader can use; maybe none)."""
        if self._whole is not None:
            keep = set(part)
            return dataclasses.replace(
                self._whole, frames=[f for f in self._whole.frames if f.stem in keep]
            )
        from icpnp.dataset import load_dataset

        with listing_cache(self._listings):
            return load_dataset(
                self.path, self.format, dataclasses.replace(self.options, stems=tuple(part))
            )

    def chunks(self, size: int) -> Iterator[Dataset]:
        """Datasets of ``size`` consecutive frames (the last may be shorter), read one at a
        time: only one chunk's frames are decoded at once."""
        for part in self.parts(size):
            yield self.read(part)


def stream_frames(
    path: str | os.PathLike[str],
    format: str | None = None,
    options: ReadOptions | None = None,
    stride: int = 1,
) -> FrameStream:
    """A recording as a stream of frames (see :class:`FrameStream`).

    Readers that list their frames (:attr:`icpnp.dataset.Reader.stems`: the icpnp folder
    layout, KITTI raw, odometry and KITTI-360) are read a chunk at a time, so memory does not
    grow with the recording's length (but for the list of frame names); the others are read
    whole once.

    Raises:
        DatasetError: the path cannot be read, or no frame is found.
        ConfigError: ``stride`` below 1.
    """
    from icpnp.dataset import load_dataset, reader_of

    if stride < 1:
        raise ConfigError(f"stride must be at least 1, got {stride}")
    opts = options or ReadOptions()
    p = Path(path)
    reader = reader_of(p, format)
    if reader.stems is None:
        whole = load_dataset(p, format, opts)
        stems = [f.stem for f in whole.frames]
        kept = list(range(0, len(stems), stride))
        return FrameStream(p, format, opts, [stems[i] for i in kept], False, whole, kept)
    listings: dict[tuple[object, ...], object] = {}
    with listing_cache(listings):
        stems = reader.stems(p, opts)
    kept = list(opts.keep(len(stems)))[::stride]
    if not kept:
        raise DatasetError(f"{p}: no frame to read (a scan with its image or masks)")
    return FrameStream(
        p,
        reader.name,
        dataclasses.replace(opts, max_frames=None),
        [stems[i] for i in kept],
        True,
        None,
        kept,
        listings,
    )


__all__ = ["FrameStream", "choose_and_read", "stream_frames"]
