"""Masks from what users have, applied to any reader's dataset (:func:`apply_mask_sources`).

Sources (``icpnp calibrate`` flags ``--masks``, ``--mask-id``, ``--boxes``):

* a mask folder (:attr:`ReadOptions.masks`): ``<stem>.png`` (one object, named
  :data:`~icpnp.dataset.types.SINGLE_OBJECT`) or ``<stem>/<name>.png`` (several objects), stems as
  the reader names frames. Binary masks: nonzero (any channel) = object.
* instance-id masks (:attr:`ReadOptions.mask_id`): the PNGs (8 or 16 bit, one channel, or three
  equal channels) hold an instance id per pixel, 0 = background; each requested id k becomes the
  object ``id<k>`` (``<name>-id<k>`` for ``<stem>/<name>.png``). An id missing from a frame is
  normal (the object is out of view there); an id found in no frame at all is an error. The icpnp
  folder layout's own ``masks/`` read them the same way (:func:`read_mask_file`).
* 2D boxes (:attr:`ReadOptions.boxes`, formats in :mod:`icpnp.dataset.masks.boxes`): each box is
  an observation of its own (:attr:`Frame.boxes`, with the filled box as its mask; the solver
  uses its sides, :mod:`icpnp.residuals.box`); with :attr:`ReadOptions.box_masks`, each is
  turned into a mask by GrabCut inside the box on the frame's image instead. Boxes of mostly
  occluded objects, and boxes under :data:`MIN_BOX_PX` on a side, are left out (logged).

When a source is given it replaces the masks the reader found: every frame's masks become the
union of the sources' masks for its stem (one name in two sources is an error). Frames left
without a mask are dropped, with one summary log line; no frame with a mask at all is an error, so
is a mask folder without a mask image, a mask or box for a stem the dataset has no frame of, an
empty mask, or a mask whose size is not the camera's.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.images import IMAGE_SUFFIXES, read_instance_ids, read_mask
from icpnp.dataset.listing import cached_listing
from icpnp.dataset.masks.boxes import Box, box_mask, read_boxes
from icpnp.dataset.types import SINGLE_OBJECT, Dataset, Frame, ReadOptions
from icpnp.errors import ConfigError, DatasetError

log = logging.getLogger(__name__)

MASK_SUFFIXES = IMAGE_SUFFIXES
"""Image suffixes accepted as masks (lossless PNG recommended)."""

Masks = dict[str, NDArray[np.bool_]]
Sources = dict[str, Path]

MIN_BOX_PX = 4.0
"""A box narrower or lower than this says too little to be an observation (pixels)."""


def check_mask_ids(ids: tuple[int, ...]) -> None:
    """Reject instance ids that cannot be in an 8/16-bit id image (0 is the background)."""
    bad = [k for k in ids if not 0 < int(k) < 65536]
    if bad:
        raise ConfigError(f"--mask-id {bad}: instance ids are 1..65535 (0 is the background)")


def read_mask_file(
    path: Path,
    width: int,
    height: int,
    mask_id: tuple[int, ...] | None,
    name: str,
    source: str = "the camera",
) -> Masks:
    """The masks one file gives.

    Args:
        path: a mask image.
        width, height: the camera's image size, pixels (``source`` says where it came from).
        mask_id: instance ids to take (the file is an instance-id image), or None (binary).
        name: the object name of a binary mask; the prefix of ``id<k>`` names otherwise
            (:data:`SINGLE_OBJECT` = no prefix).
    Returns:
        name -> (H, W) bool mask; with ``mask_id``, only the ids present in the file (maybe none).
    """
    if mask_id is None:
        return {name: read_mask(path, width, height, source)}
    ids = read_instance_ids(path, width, height, source)
    prefix = "" if name == SINGLE_OBJECT else f"{name}-"
    out: Masks = {}
    for k in mask_id:
        m = ids == k
        if m.any():
            out[f"{prefix}id{k}"] = m
    return out


def check_ids_seen(where: Path, mask_id: tuple[int, ...], names: set[str]) -> None:
    """Raise when a requested instance id is in no mask of any frame (``names``: objects made)."""
    missing = [k for k in mask_id if not any(n == f"id{k}" or n.endswith(f"-id{k}") for n in names)]
    if missing:
        raise DatasetError(
            f"{where}: instance id(s) {', '.join(map(str, missing))} appear in no mask of any frame"
        )


@cached_listing
def mask_entries(folder: Path, required: bool = True) -> dict[str, list[tuple[str, Path]]]:
    """stem -> [(object name, file)] of a mask folder: ``<stem>.png`` is one object
    (:data:`SINGLE_OBJECT`), ``<stem>/<name>.png`` several. ``required``: a missing folder or one
    without a mask image is an error (else: no entries)."""
    if not folder.is_dir():
        if not required:
            return {}
        raise DatasetError(f"{folder}: no such mask folder")
    out: dict[str, list[tuple[str, Path]]] = {}
    others: list[str] = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith("."):
            continue
        if p.is_dir():
            files = [
                q
                for q in sorted(p.iterdir())
                if q.is_file() and q.suffix.lower() in MASK_SUFFIXES and not q.name.startswith(".")
            ]
            entries = [(q.stem, q) for q in files]
        elif p.is_file() and p.suffix.lower() in MASK_SUFFIXES:
            entries = [(SINGLE_OBJECT, p)]
        else:
            others.append(p.name)
            continue
        stem = p.name if p.is_dir() else p.stem
        if stem in out:
            raise DatasetError(
                f"{folder / stem}: both {stem}.png and a folder of masks for frame '{stem}'"
            )
        out[stem] = entries
    if not any(out.values()) and required:
        seen = f" (it holds {', '.join(others[:3])}{', ...' if len(others) > 3 else ''})"
        raise DatasetError(
            f"{folder}: no mask image <stem>.png or <stem>/<name>.png in the mask folder"
            f"{seen if others else ''}; images are {' '.join(MASK_SUFFIXES)}"
        )
    return out


def read_entry_masks(
    entries: list[tuple[str, Path]],
    width: int,
    height: int,
    mask_id: tuple[int, ...] | None,
    source: str = "the camera",
) -> tuple[Masks, Sources]:
    """The masks of one frame's entries (see :func:`mask_entries`) and the file of each."""
    masks: Masks = {}
    sources: Sources = {}
    for name, p in entries:
        for key, m in read_mask_file(p, width, height, mask_id, name, source).items():
            masks[key] = m
            sources[f"mask:{key}"] = p
    return masks, sources


def read_mask_folder(
    folder: Path,
    width: int,
    height: int,
    mask_id: tuple[int, ...] | None,
    only: set[str] | None = None,
) -> dict[str, tuple[Masks, Sources]]:
    """Masks of a ``--masks`` folder (see the module docstring), by frame stem; ``only``: of
    these frames only (the others are not decoded)."""
    if mask_id is not None:
        check_mask_ids(mask_id)
    out: dict[str, tuple[Masks, Sources]] = {}
    for stem, entries in mask_entries(folder).items():
        if only is None or stem in only:
            out[stem] = read_entry_masks(entries, width, height, mask_id)
    if mask_id is not None and only is None:  # (a window of frames may lack an id)
        check_ids_seen(folder, mask_id, {n for masks, _ in out.values() for n in masks})
    return out


def _source_stems(options: ReadOptions, stems: list[str]) -> list[tuple[Path, set[str]]]:
    out = []
    if options.masks is not None:
        out.append((Path(options.masks), set(mask_entries(Path(options.masks)))))
    if options.boxes is not None:
        out.append((Path(options.boxes), set(read_boxes(options.boxes, stems))))
    return out


def select_frames(stems: list[str], options: ReadOptions) -> list[str]:
    """The frames a reader reads: all ``stems``, or those the mask sources cover when given
    (a reader of long recordings then decodes only those), and of those only
    ``options.stems`` when given.

    Raises:
        DatasetError: a mask source names a stem that is not among ``stems``.
    """
    sources = _source_stems(options, stems)
    for where, covered in sources:
        _unknown_stems(where, covered, stems)
    if sources:
        wanted = set().union(*(s for _, s in sources))
        stems = [s for s in stems if s in wanted]
    if options.stems is not None:
        only = set(options.stems)
        stems = [s for s in stems if s in only]
    return list(stems)


def masks_from_boxes(
    frame: Frame, boxes: list[Box], width: int, height: int
) -> tuple[Masks, Sources, list[str]]:
    """GrabCut masks of a frame's boxes, the files they came from and why some gave none.

    Raises:
        DatasetError: the frame has no image, its image is not ``width`` x ``height``, or a
            box lies outside the image.
    """
    if not boxes:
        return {}, {}, []
    if frame.image is None:
        raise DatasetError(
            f"{boxes[0].source}: frame '{frame.stem}' has no image; boxes become masks by GrabCut "
            "on the image"
        )
    if frame.image.shape[:2] != (height, width):
        raise DatasetError(
            f"{frame.sources.get('image', boxes[0].source)}: image is {frame.image.shape[1]}x"
            f"{frame.image.shape[0]} but the camera is {width}x{height}"
        )
    masks: Masks = {}
    sources: Sources = {}
    skipped: list[str] = []
    for box in boxes:
        try:
            mask, why = box_mask(frame.image, box)
        except DatasetError as err:  # a box outside the image: the image may be the wrong one
            image = frame.sources.get("image")
            raise DatasetError(f"{err} ({image})" if image else str(err)) from err
        if mask is None:
            skipped.append(f"{frame.stem}/{box.name}: {why}")
            continue
        masks[box.name] = mask
        sources[f"box:{box.name}"] = box.source
    return masks, sources, skipped


def box_observations(
    frame: Frame, boxes: list[Box], width: int, height: int
) -> tuple[Masks, Sources, dict[str, Box], list[str]]:
    """A frame's boxes as box observations: the filled boxes as masks, the files they came
    from, the boxes kept, and why some were left out.

    Raises:
        DatasetError: a box lies outside the image.
    """
    from icpnp.dataset.masks.boxes import box_pixels
    from icpnp.observations import BoxSides

    masks: Masks = {}
    sources: Sources = {}
    kept: dict[str, Box] = {}
    skipped: list[str] = []
    for box in boxes:
        box_pixels(box, width, height)  # raises for a box outside the image
        x0, y0, x1, y1 = box.box_px
        if min(x1 - x0, y1 - y0) < MIN_BOX_PX:
            skipped.append(f"{frame.stem}/{box.name}: box under {MIN_BOX_PX:g} px on a side")
            continue
        if box.occluded == "mostly":
            skipped.append(f"{frame.stem}/{box.name}: mostly occluded (its sides are not its own)")
            continue
        masks[box.name] = BoxSides.from_box(box.box_px, width, height).mask(width, height)
        sources[f"box:{box.name}"] = box.source
        kept[box.name] = box
    return masks, sources, kept, skipped


def _boxes_of(
    frame: Frame, boxes: list[Box], width: int, height: int, grabcut: bool
) -> tuple[Masks, Sources, dict[str, Box], list[str]]:
    """A frame's boxes as box observations (:func:`box_observations`), or with ``grabcut``
    as GrabCut masks (:func:`masks_from_boxes`; no box observation then)."""
    if grabcut:
        masks, sources, why = masks_from_boxes(frame, boxes, width, height)
        return masks, sources, {}, why
    return box_observations(frame, boxes, width, height)


def _log_left_out(where: object, what: str, skipped: list[str], grabcut: bool) -> None:
    """One warning line for the boxes that gave no observation (or no GrabCut mask)."""
    if skipped:
        verdict = "gave no mask" if grabcut else "left out"
        log.warning("%s: %d %s %s: %s", where, len(skipped), what, verdict, "; ".join(skipped))


def _merge(stem: str, into: tuple[Masks, Sources], more: tuple[Masks, Sources]) -> None:
    clash = sorted(set(into[0]) & set(more[0]))
    if clash:
        where = more[1].get(f"box:{clash[0]}") or more[1].get(f"mask:{clash[0]}")
        raise DatasetError(
            f"{where}: frame '{stem}': object '{clash[0]}' has both a mask and a box"
        )
    into[0].update(more[0])
    into[1].update(more[1])


def _unknown_stems(where: Path, stems: set[str], known: list[str]) -> None:
    unknown = sorted(stems - set(known))
    if unknown:
        shown = ", ".join(unknown[:5]) + (", ..." if len(unknown) > 5 else "")
        frames = f"{known[0]} .. {known[-1]}" if known else "none"
        raise DatasetError(f"{where}: no frame named {shown} in the dataset (its frames: {frames})")


def apply_mask_sources(dataset: Dataset, options: ReadOptions) -> Dataset:
    """The dataset with the masks of ``options.masks`` and ``options.boxes`` (unchanged when
    neither is given; a warning is logged if it then has no mask at all). See the module
    docstring for the rules.

    Raises:
        DatasetError: a bad mask or box file (named), an unknown stem, or no frame with a mask.
    """
    if options.masks is None and options.boxes is None:
        if any(f.boxes and not f.masks for f in dataset.frames):
            return _reader_boxes(dataset, options)
        if dataset.frames and not any(f.masks for f in dataset.frames):
            log.warning(
                "%s: no frame has an object mask; give --masks (mask PNGs) or --boxes (2D boxes)",
                dataset.root,
            )
        return dataset
    cam = dataset.camera
    stems = [f.stem for f in dataset.frames]
    per_stem: dict[str, tuple[Masks, Sources]] = {s: ({}, {}) for s in stems}
    only = set(options.stems) if options.stems is not None else None  # a window of frames
    if options.masks is not None:
        folder = read_mask_folder(Path(options.masks), cam.width, cam.height, options.mask_id, only)
        _unknown_stems(Path(options.masks), set(folder), stems)
        for stem, entry in folder.items():
            _merge(stem, per_stem[stem], entry)
    skipped: list[str] = []
    kept_boxes: dict[str, dict[str, Box]] = {}
    if options.boxes is not None:
        boxes = read_boxes(options.boxes, stems)
        if only is not None:
            boxes = {s: b for s, b in boxes.items() if s in only}
        _unknown_stems(Path(options.boxes), set(boxes), stems)
        for f in dataset.frames:
            masks, sources, kept_boxes[f.stem], why = _boxes_of(
                f, boxes.get(f.stem, []), cam.width, cam.height, options.box_masks
            )
            _merge(f.stem, per_stem[f.stem], (masks, sources))
            skipped += why
    _log_left_out(options.boxes, "box(es)", skipped, options.box_masks)
    return _with_masks(dataset, per_stem, options, kept_boxes)


def _reader_boxes(dataset: Dataset, options: ReadOptions) -> Dataset:
    """The dataset with the boxes its reader found (KITTI ``label_2``, mmdet3d instances) made
    observations (or GrabCut masks with ``box_masks``) in the frames that have no mask."""
    cam = dataset.camera
    per_stem: dict[str, tuple[Masks, Sources]] = {}
    kept_boxes: dict[str, dict[str, Box]] = {}
    skipped: list[str] = []
    for f in dataset.frames:
        given = list(f.boxes.values())
        if f.masks or not given:
            per_stem[f.stem] = (dict(f.masks), {})
            kept_boxes[f.stem] = {}
            continue
        masks, sources, kept_boxes[f.stem], why = _boxes_of(
            f, given, cam.width, cam.height, options.box_masks
        )
        per_stem[f.stem] = (masks, sources)
        skipped += why
    _log_left_out(dataset.root, "label box(es)", skipped, options.box_masks)
    return _with_masks(dataset, per_stem, options, kept_boxes, keep_sources=True)


def _with_masks(
    dataset: Dataset,
    per_stem: dict[str, tuple[Masks, Sources]],
    options: ReadOptions,
    boxes: dict[str, dict[str, Box]] | None = None,
    keep_sources: bool = False,
) -> Dataset:
    frames, dropped = [], []
    for f in dataset.frames:
        masks, sources = per_stem[f.stem]
        if not masks:
            dropped.append(f.stem)
            continue
        kept_sources = {
            k: v
            for k, v in f.sources.items()
            if keep_sources or not k.startswith(("mask:", "box:"))
        }
        frames.append(
            dataclasses.replace(
                f,
                masks=masks,
                boxes=(boxes or {}).get(f.stem, {}),
                object_clouds={k: v for k, v in f.object_clouds.items() if k in masks},
                sources=kept_sources | sources,
            )
        )
    given = " and ".join(str(p) for p in (options.masks, options.boxes) if p is not None)
    given = given or f"{dataset.root}'s label boxes"
    if options.stems is not None:  # a window of a long recording: it may have no usable frame
        log.debug("%s: %d of %d frames without a mask", given, len(dropped), len(dataset.frames))
        return dataclasses.replace(dataset, frames=frames)
    if not frames:
        raise DatasetError(f"{given}: no frame of the dataset gets a mask")
    if dropped:
        shown = ", ".join(dropped[:5]) + (", ..." if len(dropped) > 5 else "")
        log.warning(
            "%s: %d of %d frames have no mask and are dropped (%s)",
            given,
            len(dropped),
            len(dataset.frames),
            shown,
        )
    return dataclasses.replace(dataset, frames=frames)
