"""Dataset readers and writers: on-disk layouts -> :class:`Dataset` (camera + frames).

Readers are registered by name in :data:`READERS`; :func:`load_dataset` picks one by ``format`` or
by asking each reader whether it recognises the path.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from icpnp.dataset.calibanything import looks_like_calibanything, read_calibanything
from icpnp.dataset.folder import looks_like_folder_layout, read_folder, write_folder
from icpnp.dataset.types import SINGLE_OBJECT, Dataset, Frame, ReadOptions
from icpnp.errors import DatasetError


@dataclass(frozen=True)
class Reader:
    """A dataset format: a name, a detector and a read function."""

    name: str
    detect: Callable[[Path], bool]
    read: Callable[[Path, ReadOptions], Dataset]
    description: str


READERS: dict[str, Reader] = {
    "folder": Reader(
        "folder",
        looks_like_folder_layout,
        lambda p, o: read_folder(p, o),
        "camera.yaml + lidar/ + masks/ (+ images/, objects/): the icpnp layout",
    ),
    "calibanything": Reader(
        "calibanything",
        looks_like_calibanything,
        lambda p, o: read_calibanything(p),
        "one CalibAnything frame folder: calib.txt (K, D, T) + calib.pcd + calib.jpg|png + masks/",
    ),
}
"""Registered formats, by the name ``--format`` accepts."""


def load_dataset(
    path: str | os.PathLike[str], format: str | None = None, options: ReadOptions | None = None
) -> Dataset:
    """Read a dataset.

    Args:
        path: a dataset folder (or file, for formats that are files).
        format: one of :data:`READERS`; detected from the path when None.
        options: reader options (topics, mask sources, camera override); defaults when None.
    Raises:
        DatasetError: unknown format, unrecognised layout, or a bad file (named in the message).
    """
    p = Path(path)
    opts = options or ReadOptions()
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder")
    if format is not None:
        if format not in READERS:
            raise DatasetError(
                f"unknown dataset format {format!r}; choose one of {', '.join(READERS)}"
            )
        return READERS[format].read(p, opts)
    for reader in READERS.values():
        if reader.detect(p):
            return reader.read(p, opts)
    if p.is_dir() and any((p / n).exists() for n in ("camera.yaml", "lidar", "masks")):
        # an incomplete icpnp layout: let the reader name what is missing
        return read_folder(p, opts)
    raise DatasetError(
        f"{p}: not a recognised dataset (the icpnp layout needs camera.yaml and lidar/ and "
        "masks/ folders)"
    )


__all__ = [
    "READERS",
    "SINGLE_OBJECT",
    "Dataset",
    "Frame",
    "ReadOptions",
    "Reader",
    "load_dataset",
    "write_folder",
]
