"""The hand-drawn 2D box fixtures in tests/fixtures/boxes (see the README there).

The files are read with plain ``json``: they carry keys (``class``, ``truncated``, ``occluded``,
``note``) that icpnp's box reader does not take yet. Checked: the structure, the conventions
(inclusive pixel indices, x_min < x_max, y_min < y_max), the names (unique in a frame, one
class per name, a name in one frame only where the frames are separate scenes) and, when
``../shared/data`` is present, that every frame's image exists and each box lies inside it,
touching the border exactly when it is marked truncated.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from icpnp.dataset.images import image_size_of
from icpnp.dataset.masks.boxes import read_boxes_json
from icpnp.errors import DatasetError

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "boxes"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

CLASSES = {"car", "van", "truck", "bus", "pedestrian", "cyclist", "trailer"}
OCCLUSION = {"none", "partly", "mostly"}
REQUIRED = {"name", "box_px", "class", "truncated", "occluded"}
OPTIONAL = {"note"}


@dataclass(frozen=True)
class BoxSet:
    """One fixture file: where its images are (``{stem}`` is the frame key) and whether its
    frames are consecutive (the same name is then the same physical object); ``empty_ok``: one
    camera of a rig may see nothing worth a box (its file says so with an empty list)."""

    images: str
    consecutive: bool
    empty_ok: bool = False


_RAW = "kitti-raw-0926-0009/2011_09_26/2011_09_26_drive_0009_sync"
_ODO = "kitti-odometry-04/sequences/04"
_K360 = "kitti360-seq3000/data_2d_raw/2013_05_28_drive_0000_sync/image_00/data_rect"

SETS: dict[str, BoxSet] = {
    "kitti-raw-0926-0009-image_02.json": BoxSet(f"{_RAW}/image_02/data/{{stem}}.png", True),
    "kitti-raw-0926-0009-image_00.json": BoxSet(f"{_RAW}/image_00/data/{{stem}}.png", True),
    "kitti-odometry-04-image_2.json": BoxSet(f"{_ODO}/image_2/{{stem}}.png", True),
    "kitti-odometry-04-image_0.json": BoxSet(f"{_ODO}/image_0/{{stem}}.png", True),
    "kitti360-seq3000-image_00.json": BoxSet(f"{_K360}/{{stem}}.png", False),
    "kitti-object-image_2.json": BoxSet("kitti-object/training/image_2/{stem}.png", False),
    "sustech-3cam-front.json": BoxSet("sustech-3cam/camera/front/{stem}.jpg", True),
    "sustech-3cam-left.json": BoxSet("sustech-3cam/camera/left/{stem}.jpg", True),
    "sustech-3cam-right.json": BoxSet("sustech-3cam/camera/right/{stem}.jpg", True),
    "calibanything-ours.json": BoxSet("calibanything-ours/{stem}/calib.jpg", False),
    **{
        f"nuscenes-{cam}.json": BoxSet("mmdet3d-demo/nuscenes/{stem}.jpg", False, True)
        for cam in (
            "CAM_FRONT",
            "CAM_FRONT_LEFT",
            "CAM_FRONT_RIGHT",
            "CAM_BACK",
            "CAM_BACK_LEFT",
            "CAM_BACK_RIGHT",
        )
    },
}


def _load(fname: str) -> dict[str, list[dict[str, Any]]]:
    data = json.loads((FIXTURES / fname).read_text())
    assert isinstance(data, dict), f"{fname}: expected an object {{stem: [boxes]}}"
    return data


def _boxes(fname: str) -> list[tuple[str, dict[str, Any]]]:
    return [(stem, box) for stem, boxes in _load(fname).items() for box in boxes]


def test_every_fixture_file_is_listed() -> None:
    on_disk = {p.name for p in FIXTURES.glob("*.json")}
    assert on_disk == set(SETS), f"unlisted: {on_disk - set(SETS)}, missing: {set(SETS) - on_disk}"


@pytest.mark.parametrize("fname", sorted(SETS))
def test_structure_and_conventions(fname: str) -> None:
    data = _load(fname)
    assert data and (SETS[fname].empty_ok or any(data.values())), f"{fname}: no box"
    for stem, boxes in data.items():
        assert isinstance(boxes, list), f"{fname} {stem}: expected a list of boxes"
        for box in boxes:
            where = f"{fname} {stem} {box.get('name')!r}"
            assert isinstance(box, dict), where
            assert REQUIRED <= set(box) <= REQUIRED | OPTIONAL, f"{where}: keys {sorted(box)}"
            name = box["name"]
            assert isinstance(name, str) and name and len(name.split()) == 1, where
            assert "/" not in name and "\\" not in name, where
            coords = box["box_px"]
            assert isinstance(coords, list) and len(coords) == 4, where
            assert all(type(v) is int for v in coords), f"{where}: integer pixel indices"
            x0, y0, x1, y1 = coords
            assert 0 <= x0 < x1 and 0 <= y0 < y1, f"{where}: box_px {coords}"
            assert box["class"] in CLASSES, f"{where}: class {box['class']!r}"
            assert isinstance(box["truncated"], bool), where
            assert box["occluded"] in OCCLUSION, f"{where}: occluded {box['occluded']!r}"
            assert isinstance(box.get("note", ""), str), where


@pytest.mark.parametrize("fname", sorted(SETS))
def test_names(fname: str) -> None:
    frames_of: dict[str, set[str]] = {}
    class_of: dict[str, str] = {}
    for stem, boxes in _load(fname).items():
        names = [b["name"] for b in boxes]
        assert len(names) == len(set(names)), f"{fname} {stem}: a name used twice: {names}"
        for b in boxes:
            frames_of.setdefault(b["name"], set()).add(stem)
            assert class_of.setdefault(b["name"], b["class"]) == b["class"], (
                f"{fname}: {b['name']} changes class between frames"
            )
    if not SETS[fname].consecutive:  # separate scenes: a shared name would claim one object
        shared = {n: sorted(s) for n, s in frames_of.items() if len(s) > 1}
        assert not shared, f"{fname}: names in several frames of separate scenes: {shared}"


@pytest.mark.parametrize("fname", sorted(SETS))
def test_readable_by_icpnp_with_every_key(fname: str) -> None:
    """icpnp reads the fixtures as they are, optional keys included (class, truncated,
    occluded, note)."""
    read = read_boxes_json(FIXTURES / fname)
    raw = _load(fname)
    assert sum(map(len, read.values())) == sum(map(len, raw.values()))
    for stem, boxes in raw.items():
        by_name = {b.name: b for b in read.get(stem, [])}
        for b in boxes:
            got = by_name[b["name"]]
            assert got.kind == b["class"] and got.truncated == b["truncated"]
            assert got.occluded == b["occluded"]


def test_box_json_rejects_unknown_and_bad_optional_keys(tmp_path: Path) -> None:
    for entry, needle in (
        ({"name": "a", "box_px": [0, 0, 5, 5], "colour": "red"}, "unknown: colour"),
        ({"name": "a", "box_px": [0, 0, 5, 5], "truncated": "yes"}, "truncated must be"),
        ({"name": "a", "box_px": [0, 0, 5, 5], "occluded": "half"}, "occluded must be"),
        ({"name": "a", "box_px": [0, 0, 5, 5], "score": "high"}, "score must be"),
    ):
        path = tmp_path / "b.json"
        path.write_text(json.dumps({"f": [entry]}))
        with pytest.raises(DatasetError, match=needle):
            read_boxes_json(path)


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not present")
@pytest.mark.parametrize("fname", sorted(SETS))
def test_boxes_inside_their_images(fname: str) -> None:
    pattern = SETS[fname].images
    if not (DATA / pattern.split("/")[0]).is_dir():
        pytest.skip(f"{pattern.split('/')[0]} is not in ../shared/data")
    sizes: dict[str, tuple[int, int]] = {}
    for stem in _load(fname):
        image = DATA / pattern.format(stem=stem)
        assert image.is_file(), f"{fname}: frame {stem} has no image {image}"
        sizes[stem] = image_size_of(image)
    for stem, box in _boxes(fname):
        width, height = sizes[stem]
        x0, y0, x1, y1 = box["box_px"]
        where = f"{fname} {stem} {box['name']} {box['box_px']} in {width}x{height}"
        assert x1 <= width - 1 and y1 <= height - 1, f"{where}: outside the image"
        at_border = x0 == 0 or y0 == 0 or x1 == width - 1 or y1 == height - 1
        assert at_border == box["truncated"], f"{where}: truncated={box['truncated']}"
