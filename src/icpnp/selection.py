"""Choosing the useful observations of a long recording (issue #11: a KITTI-360 drive has
thousands of frames).

An observation helps a calibration when the whole object is in view (a mask cut by the image
border hides part of the outline, and most of a passed car's lidar points then lie outside the
image), when it is big enough in the image to place its outline to a pixel, and when it adds
what the others lack: another distance (the apparent size, for one object) or another part of
the image. :func:`choose_observations` keeps the first two rules as filters and then picks
greedily the observation farthest from those already kept in (log apparent size, image x,
image y), starting from the largest. Every decision comes with its reason.

Only the mask's (or box's) rectangle is used, so the choice can be made before a single scan is
decoded (:func:`icpnp.dataset.readers.stream.choose_and_read`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

BORDER_PX = 2
"""A rectangle within this of an image side is cut by the border."""
MIN_SIDE_PX = 24.0
"""Shorter side below this: too small to place the outline to a pixel (the quality checks'
``min_mask_height_px``)."""


@dataclass(frozen=True)
class Rect:
    """One observation's mask (or box) rectangle, pixels, inclusive.

    Attributes:
        stem: the frame.
        name: the object.
        box_px: (x_min, y_min, x_max, y_max).
    """

    stem: str
    name: str
    box_px: tuple[float, float, float, float]


@dataclass(frozen=True)
class Selection:
    """The chosen observations and why each observation was kept or left out."""

    kept: list[tuple[str, str]]
    reasons: dict[tuple[str, str], str]

    def stems(self) -> list[str]:
        """The frames that hold a kept observation, in order of first appearance."""
        return list(dict.fromkeys(s for s, _ in self.kept))


def rect_of_mask(stem: str, name: str, mask: NDArray[np.bool_]) -> Rect:
    """The rectangle of a (H, W) bool mask."""
    ys, xs = np.nonzero(mask)
    return Rect(stem, name, (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())))


def choose_observations(
    rects: list[Rect],
    width: int,
    height: int,
    n_max: int,
    *,
    allow_cut: bool = False,
    min_side_px: float = MIN_SIDE_PX,
) -> Selection:
    """Pick at most ``n_max`` useful observations (see the module docstring).

    Args:
        rects: every candidate observation.
        width, height: the image size, pixels.
        n_max: how many to keep (at least 1).
        allow_cut: keep observations cut by the image border as candidates.
        min_side_px: smallest shorter side kept.
    """
    reasons: dict[tuple[str, str], str] = {}
    pool = []
    for r in rects:
        x0, y0, x1, y1 = r.box_px
        key = (r.stem, r.name)
        cut = x0 <= BORDER_PX or y0 <= BORDER_PX or x1 >= width - 1 - BORDER_PX
        cut = cut or y1 >= height - 1 - BORDER_PX
        side = min(x1 - x0 + 1, y1 - y0 + 1)
        if cut and not allow_cut:
            reasons[key] = "left out: cut by the image border (part of the outline unseen)"
        elif side < min_side_px:
            reasons[key] = f"left out: {side:.0f} px on its shorter side (< {min_side_px:.0f})"
        else:
            pool.append(r)
    if not pool:
        return Selection([], reasons)
    feats = np.array([_features(r, width, height) for r in pool])
    first = int(np.argmax(feats[:, 0]))
    kept = [first]
    reasons[(pool[first].stem, pool[first].name)] = "kept: the largest in the image (nearest)"
    dist = np.linalg.norm(feats - feats[first], axis=1)
    while len(kept) < min(n_max, len(pool)):
        k = int(np.argmax(dist))
        if dist[k] <= 1e-9:
            break
        kept.append(k)
        r = pool[k]
        reasons[(r.stem, r.name)] = (
            f"kept: {_differs(feats[k], feats[kept[:-1]])} (distance {dist[k]:.2f} to the "
            "nearest kept)"
        )
        dist = np.minimum(dist, np.linalg.norm(feats - feats[k], axis=1))
    for i, r in enumerate(pool):
        if i not in kept:
            nearest = int(np.argmin(np.linalg.norm(feats[kept] - feats[i], axis=1)))
            other = pool[kept[nearest]]
            reasons[(r.stem, r.name)] = (
                f"left out: like {other.stem}/{other.name} in size and image position "
                f"({n_max} kept)"
            )
    chosen = sorted(kept, key=lambda i: (pool[i].stem, pool[i].name))
    return Selection([(pool[i].stem, pool[i].name) for i in chosen], reasons)


def _features(r: Rect, width: int, height: int) -> FloatArray:
    """(log size, x, y): the log of the rectangle's diagonal (a distance proxy: apparent size
    halves when the distance doubles) and its centre as fractions of the image."""
    x0, y0, x1, y1 = r.box_px
    diag = float(np.hypot(x1 - x0 + 1, y1 - y0 + 1))
    return np.array([np.log(diag), 0.5 * (x0 + x1) / width, 0.5 * (y0 + y1) / height])


FloatArray = NDArray[np.float64]


def _differs(f: FloatArray, kept: FloatArray) -> str:
    """What sets an observation apart from the kept ones: its distance or its position."""
    d = np.abs(kept - f)
    nearest = d[np.argmin(np.linalg.norm(d, axis=1))]
    return (
        "another distance" if nearest[0] >= max(nearest[1], nearest[2]) else "another image region"
    )


__all__ = ["Rect", "Selection", "choose_observations", "rect_of_mask"]
