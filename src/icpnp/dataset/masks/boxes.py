"""2D boxes from detectors and labels, and their masks by GrabCut inside the box.

Most users have boxes, not masks. A box is an observation of its own (its sides are where the
object's outline has its extremes: :class:`icpnp.observations.BoxSides`,
:mod:`icpnp.residuals.box`); on request (``--box-masks``) it is turned into a mask by GrabCut
instead. Box formats read by :func:`read_boxes`:

* icpnp JSON: ``{"<stem>": [{"name": "car", "box_px": [x_min, y_min, x_max, y_max]}, ...]}``;
  optional keys per box: ``class`` (text), ``truncated`` (true/false: the object is cut by the
  image border), ``occluded`` (``none``, ``partly``, ``mostly``), ``score`` (a detector's
  confidence) and ``note`` (ignored);
* COCO-style JSON (:func:`read_boxes_coco`): a dataset (``images``, ``annotations``,
  ``categories``) or a detector's results list (``image_id``, ``category_id``, ``bbox``,
  ``score``), objects named ``<category>-<k>``;
* icpnp text: one box a line, ``<stem> <name> <x_min> <y_min> <x_max> <y_max>`` (blank lines
  and lines starting with ``#`` are ignored);
* a KITTI ``label_2`` folder: ``<stem>.txt`` with KITTI's 15 (or 16, with a score) fields a line;
  ``DontCare`` lines are skipped and objects are named ``<Type>-<k>`` (``Pedestrian-0``, ``Car-1``:
  the k-th object of that type in the file), with KITTI's truncation and occlusion. KITTI
  object labels carry no track id: the same name in two frames is not known to be the same
  object. Only their left and right sides were drawn in the image (:data:`KITTI_SIDES_DRAWN`).

Readers of datasets with labels (KITTI object, mmdetection3d info files) give their boxes
themselves (:attr:`icpnp.dataset.types.Frame.boxes`).

Box coordinates are pixels with pixel centres at integers (OpenCV's and KITTI's convention); a
box covers every pixel it touches. A box becomes a mask by :func:`box_mask`: ``cv2.grabCut``
initialised with the box as the probable-foreground rectangle (the pixels around it, definite
background, give the background colour model), a few iterations, then the largest connected
component. Boxes too small for GrabCut, masks that fill too little of their box or do not span
it (a box is tight around its object), give no mask (the caller logs why): a filled rectangle or
a torso would be a wrong silhouette.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.files import read_json
from icpnp.dataset.limits import read_text
from icpnp.dataset.listing import cached_listing
from icpnp.errors import DatasetError

BOX_TOLERANCE_PX = 2.0
"""How far a box may reach beyond the image before it is an error (it is clipped), pixels."""
MIN_BOX_SIDE_PX = 10
"""Boxes with a side shorter than this give no mask (GrabCut has too few pixels to model)."""
GRABCUT_ITERATIONS = 5
"""GrabCut iterations per box."""
GRABCUT_MARGIN = 0.25
"""Background band around the box given to GrabCut, as a fraction of the box's larger side."""
MIN_FILL = 0.05
"""A GrabCut mask covering less than this fraction of its box counts as "no object found"."""
MIN_EXTENT = 0.8
"""A box is tight around its object, so the mask must span at least this fraction of the box's
width and of its height; a shorter mask means GrabCut took part of the object for background
(dark trousers before a dark background: the mask would be a torso) and is refused."""

MAX_BOXES = 64
"""Most boxes one frame may have (each costs a GrabCut: the time stays bounded)."""

log = logging.getLogger(__name__)

KITTI_DONT_CARE = "DontCare"
"""KITTI label type of regions without labels (never turned into masks)."""


@dataclass(frozen=True)
class Box:
    """One 2D box of one object in one frame.

    Attributes:
        name: the object's name (the mask's key in :attr:`Frame.masks`).
        box_px: (x_min, y_min, x_max, y_max), pixels.
        source: the file it was read from (for messages).
        kind: the object's class when the file gives one (``car``, ``Pedestrian``, ...).
        truncated: the object is cut by the image border (None: not said).
        occluded: ``none``, ``partly`` or ``mostly`` (None: not said).
        score: a detector's confidence (None: not given).
        sides_drawn: (left, top, right, bottom): which sides its source drew on the object's
            outline in the image (a detector's or an annotator's box: all). KITTI's labels
            draw left and right in the image, but their top and bottom are its 3D box
            projected (KITTI devkit); nuScenes' 2D boxes are the hull of a projected 3D box
            (no side). A side not drawn lies outside the outline by an unknown margin, is not
            evidence of the outline's extreme, and was made with the dataset's calibration.
    """

    name: str
    box_px: tuple[float, float, float, float]
    source: Path
    kind: str | None = None
    truncated: bool | None = None
    occluded: str | None = None
    score: float | None = None
    sides_drawn: tuple[bool, bool, bool, bool] = (True, True, True, True)


def _box(values: object, name: str, source: Path, where: str) -> Box:
    seq = values if isinstance(values, list | tuple) else None
    try:
        if seq is None or any(isinstance(v, bool) for v in seq):
            raise TypeError("not a list of numbers")
        coords = tuple(float(v) for v in seq)
    except (TypeError, ValueError, OverflowError) as err:
        raise DatasetError(f"{source}: {where}: box_px must be 4 numbers") from err
    if len(coords) != 4 or not np.all(np.isfinite(coords)):
        raise DatasetError(f"{source}: {where}: box_px must be 4 finite numbers, got {values!r}")
    x0, y0, x1, y1 = coords
    if not (x1 > x0 and y1 > y0):
        raise DatasetError(
            f"{source}: {where}: box_px {list(coords)} needs x_min < x_max and y_min < y_max"
        )
    if not name or len(name.split()) != 1 or "/" in name or "\\" in name:
        raise DatasetError(f"{source}: {where}: bad object name {name!r} (no spaces or slashes)")
    return Box(name, (x0, y0, x1, y1), source)


OPTIONAL_KEYS = ("class", "truncated", "occluded", "score", "note")
OCCLUSION = ("none", "partly", "mostly")


def _json_box(entry: dict[str, object], source: Path, where: str) -> Box:
    """One entry of an icpnp JSON box file, its optional keys checked."""
    extra = set(entry) - {"name", "box_px", *OPTIONAL_KEYS}
    if "name" not in entry or "box_px" not in entry or extra:
        unknown = f" (unknown: {', '.join(sorted(map(str, extra)))})" if extra else ""
        raise DatasetError(
            f"{source}: {where}: expected {{'name': ..., 'box_px': [4]}} and optionally "
            f"{', '.join(OPTIONAL_KEYS)}{unknown}"
        )
    box = _box(entry["box_px"], str(entry["name"]), source, where)
    kind, truncated = entry.get("class"), entry.get("truncated")
    occluded, score = entry.get("occluded"), entry.get("score")
    if kind is not None and not isinstance(kind, str):
        raise DatasetError(f"{source}: {where}: class must be text, got {kind!r}")
    if truncated is not None and not isinstance(truncated, bool):
        raise DatasetError(f"{source}: {where}: truncated must be true or false")
    if occluded is not None and occluded not in OCCLUSION:
        raise DatasetError(f"{source}: {where}: occluded must be one of {', '.join(OCCLUSION)}")
    if score is not None and (
        isinstance(score, bool) or not isinstance(score, (int, float)) or not np.isfinite(score)
    ):
        raise DatasetError(f"{source}: {where}: score must be a number")
    return Box(
        box.name,
        box.box_px,
        source,
        kind,
        truncated,
        occluded,
        None if score is None else float(score),
    )


def _add(out: dict[str, list[Box]], stem: str, box: Box, where: str) -> None:
    boxes = out.setdefault(stem, [])
    if len(boxes) >= MAX_BOXES:
        raise DatasetError(f"{box.source}: {where}: frame '{stem}' has more than {MAX_BOXES} boxes")
    if any(b.name == box.name for b in boxes):
        raise DatasetError(f"{box.source}: {where}: frame '{stem}' has two boxes named {box.name}")
    boxes.append(box)


COCO_MIN_SCORE = 0.5
"""Detections of a COCO-style results file below this score are left out."""


def _coco_entries(
    data: object, path: Path
) -> tuple[list[Any], dict[Any, str] | None, dict[Any, str]]:
    """(annotations, image id -> stem (None: a results list), category id -> name) of a COCO
    dict or results list."""
    if isinstance(data, list):
        return data, None, {}
    assert isinstance(data, dict)
    images, categories = data.get("images", []), data.get("categories", [])
    if not isinstance(data["annotations"], list) or not isinstance(images, list):
        raise DatasetError(f"{path}: COCO 'annotations' and 'images' must be lists")
    if not isinstance(categories, list):
        raise DatasetError(f"{path}: COCO 'categories' must be a list")
    stems: dict[Any, str] = {}
    for k, im in enumerate(images):
        if not isinstance(im, dict) or "id" not in im or not isinstance(im.get("file_name"), str):
            raise DatasetError(f"{path}: images[{k}] needs an id and a file_name")
        stems[im["id"]] = Path(im["file_name"]).name.split(".")[0]
    names: dict[Any, str] = {}
    for k, cat in enumerate(categories):
        if not isinstance(cat, dict) or "id" not in cat or not isinstance(cat.get("name"), str):
            raise DatasetError(f"{path}: categories[{k}] needs an id and a name")
        names[cat["id"]] = cat["name"].replace(" ", "_")
    return data["annotations"], stems, names


def read_boxes_coco(path: Path, data: object) -> dict[str, list[Box]]:
    """Boxes of a COCO-style file: a dataset (``images``, ``annotations``, ``categories``) or a
    detector's results list (``[{"image_id", "category_id", "bbox", "score"}, ...]``).

    ``bbox`` is ``[x, y, width, height]`` with pixel edges at integers (COCO's convention: a
    pixel centre is at +0.5), read as ``box_px = [x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5]``.
    A frame's stem is its image's ``file_name`` without folder and extension, or the
    ``image_id`` itself in a results list (an integer id matches the frame stem of the same
    number: ``8`` is ``000008``). Crowd regions (``iscrowd``) and detections scored under
    :data:`COCO_MIN_SCORE` are left out; objects are named ``<category>-<k>`` per frame.
    """
    entries, stems, names = _coco_entries(data, path)
    out: dict[str, list[Box]] = {}
    counts: dict[tuple[str, str], int] = {}
    low = 0
    for k, ann in enumerate(entries):
        where = f"annotation {k}"
        if not isinstance(ann, dict) or "image_id" not in ann or "bbox" not in ann:
            raise DatasetError(f"{path}: {where}: expected an image_id and a bbox")
        image_id, bbox, score = ann["image_id"], ann["bbox"], ann.get("score")
        if ann.get("iscrowd"):
            continue
        if score is not None:
            if isinstance(score, bool) or not isinstance(score, (int, float)):
                raise DatasetError(f"{path}: {where}: score must be a number")
            if not score >= COCO_MIN_SCORE:
                low += 1
                continue
        if stems is not None:
            if image_id not in stems:
                raise DatasetError(f"{path}: {where}: image_id {image_id!r} is not in 'images'")
            stem = stems[image_id]
        elif isinstance(image_id, (str, int)) and not isinstance(image_id, bool):
            stem = Path(str(image_id)).name.split(".")[0]
        else:
            raise DatasetError(f"{path}: {where}: image_id must be text or an integer")
        seq = bbox if isinstance(bbox, list) and len(bbox) == 4 else None
        if seq is None or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in seq):
            raise DatasetError(f"{path}: {where}: bbox must be [x, y, width, height]")
        x, y, w, h = (float(v) for v in seq)
        kind = names.get(ann.get("category_id"), str(ann.get("category_id", "object")))
        kind = kind.replace(" ", "_").replace("/", "_") or "object"
        n = counts.get((stem, kind), 0)
        counts[(stem, kind)] = n + 1
        box = _box([x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5], f"{kind}-{n}", path, where)
        _add(
            out,
            stem,
            Box(box.name, box.box_px, path, kind, score=None if score is None else float(score)),
            where,
        )
    if low:
        log.info("%s: %d detection(s) under score %.2f left out", path, low, COCO_MIN_SCORE)
    return out


def _is_coco(data: object) -> bool:
    if isinstance(data, dict):
        return "annotations" in data
    return isinstance(data, list) and all(isinstance(a, dict) and "bbox" in a for a in data)


def read_boxes_json(path: Path) -> dict[str, list[Box]]:
    """Boxes of an icpnp JSON box file (see the module docstring) or a COCO-style file
    (:func:`read_boxes_coco`), by frame stem."""
    data = read_json(path)
    if _is_coco(data):
        return read_boxes_coco(path, data)
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected an object {{'<stem>': [boxes]}} at the top")
    out: dict[str, list[Box]] = {}
    for stem, entries in data.items():
        if not isinstance(entries, list):
            raise DatasetError(f"{path}: frame '{stem}': expected a list of boxes")
        for k, entry in enumerate(entries):
            where = f"frame '{stem}' box {k}"
            if not isinstance(entry, dict):
                raise DatasetError(f"{path}: {where}: expected {{'name': ..., 'box_px': [4]}}")
            _add(out, str(stem), _json_box(entry, path, where), where)
    return out


def read_boxes_text(path: Path) -> dict[str, list[Box]]:
    """Boxes of an icpnp text box file (``stem name x_min y_min x_max y_max`` a line)."""
    text = read_text(path, what="box file")
    out: dict[str, list[Box]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        where = f"line {lineno}"
        if len(parts) != 6:
            raise DatasetError(
                f"{path}: {where}: expected 'stem name x_min y_min x_max y_max', got {line!r}"
            )
        _add(out, parts[0], _box(parts[2:], parts[1], path, where), where)
    return out


def read_label_2_file(path: Path) -> list[Box]:
    """The boxes of one KITTI ``label_2`` file (DontCare skipped), named ``<Type>-<k>``."""
    text = read_text(path, what="label file")
    boxes: list[Box] = []
    counts: dict[str, int] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise DatasetError(
                f"{path}: line {lineno}: a KITTI label has 15 or 16 fields, got {len(parts)}"
            )
        kind = parts[0]
        if kind == KITTI_DONT_CARE:
            continue
        k = counts.get(kind, 0)
        counts[kind] = k + 1
        if len(boxes) >= MAX_BOXES:
            raise DatasetError(f"{path}: line {lineno}: more than {MAX_BOXES} labelled objects")
        box = _box(parts[4:8], f"{kind}-{k}", path, f"line {lineno}")
        truncated, occluded, score = _kitti_attributes(parts, path, lineno)
        boxes.append(
            Box(box.name, box.box_px, path, kind, truncated, occluded, score, KITTI_SIDES_DRAWN)
        )
    return boxes


KITTI_SIDES_DRAWN = (True, False, True, False)
"""Which sides of a KITTI label box were drawn in the image: its annotators labelled 3D boxes
in the point clouds, then the left/right boundaries in the images; top and bottom are the 3D
box projected with KITTI's own calibration (devkit_object readme)."""
KITTI_OCCLUSION = {0: "none", 1: "partly", 2: "mostly"}
"""KITTI's occlusion levels (3 is "unknown", read as not said)."""


def _kitti_attributes(
    parts: list[str], path: Path, lineno: int
) -> tuple[bool, str | None, float | None]:
    """(truncated, occluded, score) of a label line: KITTI's truncation is a fraction of the
    object outside the image (0..1), its occlusion 0 (none) .. 2 (mostly), 3 (unknown)."""
    try:
        truncation, level = float(parts[1]), int(parts[2])
        score = float(parts[15]) if len(parts) == 16 else None
    except ValueError as err:
        raise DatasetError(
            f"{path}: line {lineno}: truncated, occluded (and score) must be numbers"
        ) from err
    if not (0.0 <= truncation <= 1.0) or level not in (0, 1, 2, 3):
        raise DatasetError(
            f"{path}: line {lineno}: truncated must be in 0..1 and occluded one of 0, 1, 2, 3"
        )
    if score is not None and not np.isfinite(score):
        raise DatasetError(f"{path}: line {lineno}: the score is not finite")
    return truncation > 0.0, KITTI_OCCLUSION.get(level), score


def read_label_2_folder(folder: Path) -> dict[str, list[Box]]:
    """Boxes of a KITTI ``label_2`` folder (``<stem>.txt``), by frame stem."""
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix == ".txt")
    if not files:
        raise DatasetError(f"{folder}: no KITTI label file (<stem>.txt) in the box folder")
    return {p.stem: read_label_2_file(p) for p in files}


@cached_listing
def read_boxes(
    path: str | os.PathLike[str], stems: list[str] | None = None
) -> dict[str, list[Box]]:
    """Read 2D boxes: a JSON file (``.json``: icpnp's or COCO-style), a text file, or a KITTI
    ``label_2`` folder.

    Args:
        path: the file or folder.
        stems: the dataset's frame stems; a numeric stem of the file that is not one of them
            is matched to the one stem of the same number (``8`` to ``000008``).
    Returns:
        frame stem -> its boxes (in file order).
    Raises:
        DatasetError: missing or malformed file (named, with the line or entry), or a box file
            without any box.
    """
    p = Path(path)
    if p.is_dir():
        return read_label_2_folder(p)
    if not p.is_file():
        raise DatasetError(f"{p}: no such box file or label_2 folder")
    boxes = read_boxes_json(p) if p.suffix.lower() == ".json" else read_boxes_text(p)
    if not any(boxes.values()):
        raise DatasetError(f"{p}: the box file holds no box")
    return boxes if stems is None else _numbered(boxes, stems)


def _numbered(boxes: dict[str, list[Box]], stems: list[str]) -> dict[str, list[Box]]:
    """The boxes with numeric stems not in ``stems`` renamed to the stem of the same number."""
    by_number: dict[int, list[str]] = {}
    for s in stems:
        if s.isdigit():
            by_number.setdefault(int(s), []).append(s)
    out: dict[str, list[Box]] = {}
    for stem, given in boxes.items():
        match = by_number.get(int(stem), []) if stem.isdigit() and stem not in stems else []
        key = match[0] if len(match) == 1 else stem
        out.setdefault(key, []).extend(given)
    return out


def box_pixels(box: Box, width: int, height: int) -> tuple[int, int, int, int]:
    """The pixel rectangle (x0, y0, x1, y1), inclusive, a box covers in a ``width`` x ``height``
    image (clipped to it).

    Raises:
        DatasetError: the box reaches more than :data:`BOX_TOLERANCE_PX` beyond the image.
    """
    x_min, y_min, x_max, y_max = box.box_px
    tol = BOX_TOLERANCE_PX
    if x_min < -tol or y_min < -tol or x_max > width - 1 + tol or y_max > height - 1 + tol:
        raise DatasetError(
            f"{box.source}: box '{box.name}' {list(box.box_px)} lies outside the "
            f"{width}x{height} image"
        )
    x0, y0 = max(int(np.floor(x_min)), 0), max(int(np.floor(y_min)), 0)
    x1, y1 = min(int(np.ceil(x_max)), width - 1), min(int(np.ceil(y_max)), height - 1)
    return x0, y0, x1, y1


def box_mask(
    image_bgr: NDArray[np.uint8], box: Box, iterations: int = GRABCUT_ITERATIONS
) -> tuple[NDArray[np.bool_] | None, str]:
    """The object's mask inside a box, by GrabCut (see the module docstring).

    Args:
        image_bgr: (H, W, 3) uint8 image the box is drawn on.
        box: the object's box (checked against the image size).
        iterations: GrabCut iterations.
    Returns:
        ((H, W) bool mask, "") or (None, why no mask was made) for boxes too small or too flat,
        boxes that leave no background around them, or when GrabCut finds no object.
    Raises:
        DatasetError: the box lies outside the image.
    """
    height, width = image_bgr.shape[:2]
    x0, y0, x1, y1 = box_pixels(box, width, height)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    if min(bw, bh) < MIN_BOX_SIDE_PX:
        return None, f"box is {bw}x{bh} px, smaller than {MIN_BOX_SIDE_PX} px on a side"
    margin = int(np.ceil(GRABCUT_MARGIN * max(bw, bh)))
    X0, Y0 = max(x0 - margin, 0), max(y0 - margin, 0)
    X1, Y1 = min(x1 + margin, width - 1), min(y1 + margin, height - 1)
    if (x0, y0, x1, y1) == (X0, Y0, X1, Y1):
        return None, "box covers the whole image: no background for GrabCut"
    roi = np.ascontiguousarray(image_bgr[Y0 : Y1 + 1, X0 : X1 + 1])
    labels = np.zeros(roi.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(0)  # GrabCut's k-means start is random: same input, same mask
    try:
        cv2.grabCut(
            roi, labels, (x0 - X0, y0 - Y0, bw, bh), bgd, fgd, iterations, cv2.GC_INIT_WITH_RECT
        )
    except cv2.error as err:
        return None, f"GrabCut failed ({str(err).strip().splitlines()[-1]})"
    fg = largest_component((labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD))
    if fg.sum() < MIN_FILL * bw * bh:
        return None, f"GrabCut found no object (under {MIN_FILL:.0%} of the box)"
    ys, xs = np.nonzero(fg)
    span_x, span_y = (np.ptp(xs) + 1) / bw, (np.ptp(ys) + 1) / bh
    if min(span_x, span_y) < MIN_EXTENT:
        return None, (
            f"GrabCut's mask spans only {span_x:.0%} x {span_y:.0%} of the box (a box is tight "
            "around its object: part of it was taken for background)"
        )
    mask = np.zeros((height, width), bool)
    mask[Y0 : Y1 + 1, X0 : X1 + 1] = fg
    return mask, ""


def largest_component(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The largest 8-connected component of a bool mask (all False when the mask is empty)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return np.asarray(labels == k, dtype=bool)
