"""2D matching against an object mask: the paper's Closest operators and a signed distance field.

A :class:`MaskField` is built once per mask and answers, for any projected pixel, without building
a search structure per iteration:

- the closest mask pixel (the paper's ``Closest()``, Sec. 3.3), from an exact Euclidean distance
  transform's nearest-pixel label table;
- the signed distance to the mask outline and its gradient (negative inside), bilinear, used by the
  default method's silhouette terms.

:func:`affine_premap` is the paper's eq. (5): centroids, dominant axes, two scales and a rotation
mapping the projected pixel set onto the mask pixel set, before the closest look-up (eq. 6).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from icpnp.errors import CalibrationError

FloatArray = NDArray[np.float64]

ISOTROPY_RATIO = 1.3
"""Eq. (5) guard: below this ratio of principal variances a set's dominant axis is undefined."""
CUT_MARGIN_PX = 3.0
"""Outline within this distance of where the mask meets the image border is not trusted."""


@dataclass
class MaskField:
    """Distance-transform look-up tables of one binary mask.

    Attributes:
        mask: (H, W) bool, True on the object.
        sdf_px: (H, W) float32 signed distance to the outline, pixels: < 0 inside, > 0 outside,
            0 on the outline, which lies half-way between an object pixel centre and a background
            pixel centre.
        pixels_uv: (M, 2) float64 the mask pixels.
        centroid_uv: (2,) mask centroid; area_px: number of mask pixels.
        cut: (H, W) bool, True within :data:`CUT_MARGIN_PX` of a mask pixel on the image border:
            there the object may continue out of the image, so the outline is not its outline.
    """

    mask: NDArray[np.bool_]
    sdf_px: NDArray[np.float32]
    pixels_uv: FloatArray
    centroid_uv: FloatArray
    area_px: int
    cut: NDArray[np.bool_]

    @classmethod
    def from_mask(cls, mask: NDArray[np.bool_]) -> MaskField:
        """Build the tables (exact L2 distance transforms, ~ 2 ms each for 640x480)."""
        m = np.ascontiguousarray(mask, dtype=bool)
        if m.ndim != 2 or not m.any():
            raise CalibrationError("mask is empty")
        if m.all():
            raise CalibrationError("mask covers the whole image: no outline to match")
        # exact Euclidean distances (OpenCV's precise mask: Felzenszwalb's algorithm, 6x faster
        # than scipy's at 640x480; the same up to float32 rounding, 1.5e-5 px) of the pixels
        # outside to the nearest mask pixel, and of those inside to the nearest outside
        d_out = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        d_in = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        sdf = np.where(m, -(d_in - 0.5), d_out - 0.5).astype(np.float32)
        vv, uu = np.nonzero(m)
        pixels = np.stack([uu, vv], axis=1).astype(float)
        on_border = np.zeros_like(m)
        on_border[[0, -1], :] = m[[0, -1], :]
        on_border[:, [0, -1]] |= m[:, [0, -1]]
        if on_border.any():
            d_cut = cv2.distanceTransform(
                (~on_border).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
            )
            cut = d_cut <= CUT_MARGIN_PX
        else:
            cut = np.zeros_like(m)
        return cls(m, sdf, pixels, pixels.mean(axis=0), len(pixels), cut)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.mask.shape[0]), int(self.mask.shape[1]))

    def _clamp(self, uv: FloatArray) -> FloatArray:
        h, w = self.mask.shape
        return np.stack([np.clip(uv[:, 0], 0.0, w - 1.0), np.clip(uv[:, 1], 0.0, h - 1.0)], axis=1)

    @cached_property
    def nearest_uv(self) -> NDArray[np.int32]:
        """(H, W, 2) int32 (u, v) of the closest mask pixel of every pixel (itself inside),
        from an exact Euclidean distance transform's indices (OpenCV's label output is not
        exact: ~5% of pixels get a neighbour up to 1 px farther). Made on first use: only the
        paper's Closest methods ask for it, and it is 8 bytes a pixel."""
        _, idx = distance_transform_edt(~self.mask, return_indices=True)
        return np.stack([idx[1], idx[0]], axis=-1).astype(np.int32)

    def closest_pixel(self, uv_px: FloatArray) -> FloatArray:
        """Closest mask pixel (N, 2) of each pixel (N, 2); pixels off the image use the border."""
        c = np.rint(self._clamp(uv_px)).astype(np.int64)
        return self.nearest_uv[c[:, 1], c[:, 0]].astype(float)

    def is_cut(self, uv_px: FloatArray) -> NDArray[np.bool_]:
        """True where the mask cannot say whether a pixel is on the object.

        That is within :data:`CUT_MARGIN_PX` of where the mask meets the image border, and
        anywhere beyond an image side the mask touches (the object may continue out there).
        """
        h, w = self.mask.shape
        c = np.rint(self._clamp(uv_px)).astype(np.int64)
        out = self.cut[c[:, 1], c[:, 0]].copy()
        m = self.mask
        with np.errstate(invalid="ignore"):
            beyond = (
                ((uv_px[:, 0] < -0.5) & m[:, 0].any())
                | ((uv_px[:, 0] > w - 0.5) & m[:, -1].any())
                | ((uv_px[:, 1] < -0.5) & m[0, :].any())
                | ((uv_px[:, 1] > h - 0.5) & m[-1, :].any())
            )
        return out | beyond

    def signed_distance(self, uv_px: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Signed distance (N,) to the outline and its gradient (N, 2): bilinear in the table, and
        the exact derivative of that interpolant.

        Off the image the field is continued by the distance to the image border (so that points
        far outside are still pulled in along a sensible direction).
        """
        c = self._clamp(uv_px)
        h, w = self.mask.shape
        u0 = np.clip(np.floor(c[:, 0]).astype(np.int64), 0, w - 2)
        v0 = np.clip(np.floor(c[:, 1]).astype(np.int64), 0, h - 2)
        a = (c[:, 0] - u0)[:, None]
        b = (c[:, 1] - v0)[:, None]

        img = self.sdf_px
        i00 = img[v0, u0].astype(float)
        i01 = img[v0, u0 + 1].astype(float)
        i10 = img[v0 + 1, u0].astype(float)
        i11 = img[v0 + 1, u0 + 1].astype(float)
        aa, bb = a[:, 0], b[:, 0]
        d = (1 - bb) * ((1 - aa) * i00 + aa * i01) + bb * ((1 - aa) * i10 + aa * i11)
        # the exact derivative of the bilinear interpolant (consistent with d for the solver)
        g = np.stack(
            [(1 - bb) * (i01 - i00) + bb * (i11 - i10), (1 - aa) * (i10 - i00) + aa * (i11 - i01)],
            axis=1,
        )
        off = uv_px - c
        off_n = np.linalg.norm(off, axis=1)
        outside = off_n > 0
        if outside.any():
            d = d.copy()
            g = g.copy()
            d[outside] += off_n[outside]
            g[outside] = off[outside] / off_n[outside, None]
        return d, g

    def outline_uv(self, step_px: float = 2.0) -> FloatArray:
        """Points (K, 2) along the mask outline(s), about ``step_px`` apart."""
        contours, _ = cv2.findContours(
            self.mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE
        )
        pts = [c.reshape(-1, 2).astype(float) for c in contours if len(c) >= 1]
        if not pts:
            return np.zeros((0, 2))
        allp = np.concatenate(pts)
        allp = allp[~self.is_cut(allp)]  # the image border is not the object's outline
        stride = max(round(step_px), 1)
        return allp[::stride]


def principal_axes(uv: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centroid (2,), axes (2, 2) as columns (dominant first) and variances (2,) of a pixel set."""
    c = uv.mean(axis=0)
    cov = np.cov((uv - c).T) if len(uv) > 2 else np.eye(2)
    evals, evecs = np.linalg.eigh(cov)
    order = np.argsort(evals)[::-1]
    return c, evecs[:, order], np.maximum(evals[order], 1e-9)


def affine_premap(uv_proj: FloatArray, uv_mask: FloatArray) -> FloatArray:
    """The paper's eq. (5): map projected pixels onto the mask pixel set's pose and extent.

    Both sets are reduced to their centroid, dominant and perpendicular axes; the projected set is
    rotated by the angle between the dominant axes (taken in (-90, 90] degrees, since an axis has no
    sign) and scaled along the two axes so that its spread matches the mask's.

    Args:
        uv_proj: (N, 2) projected object points, pixels.
        uv_mask: (M, 2) mask pixels.
    Returns:
        (N, 2) mapped pixels, to be matched with :meth:`MaskField.closest_pixel` (eq. 6).
    """
    c0, E0, var0 = principal_axes(uv_proj)
    c1, E1, var1 = principal_axes(uv_mask)
    if min(var0[0] / var0[1], var1[0] / var1[1]) < ISOTROPY_RATIO:
        # a nearly round set has no dominant axis: its direction is noise, do not rotate by it
        E1 = E0
    # choose E1's axis signs to make the rotation E1 @ E0.T the smallest one
    if np.dot(E0[:, 0], E1[:, 0]) < 0:
        E1 = E1 * np.array([-1.0, 1.0])
    if np.linalg.det(E1) * np.linalg.det(E0) < 0:
        E1 = E1 * np.array([1.0, -1.0])
    scales = np.sqrt(var1 / var0)
    local = (uv_proj - c0) @ E0  # coordinates along the projected set's axes
    return c1 + (local * scales) @ E1.T


@dataclass(frozen=True)
class FieldStack:
    """The signed distance and cut tables of several masks, packed end to end in flat arrays, so
    that points of many observations are looked up in one vectorised gather instead of one call
    per mask (the look-up is the default objective's inner loop).

    Gives the same values as each :class:`MaskField`'s :meth:`~MaskField.signed_distance` and
    :meth:`~MaskField.is_cut` (tested).

    Attributes:
        sdf: (sum H_i W_i,) float32, every table's rows one after the other.
        cut: (sum H_i W_i,) bool, the same for the cut tables.
        offset: (n,) where table i starts. width, height: (n,) its size, pixels.
        touches: (n, 4) bool: mask i reaches the left, right, top, bottom image column/row.
    """

    sdf: NDArray[np.float32]
    cut: NDArray[np.bool_]
    offset: NDArray[np.int64]
    width: NDArray[np.int64]
    height: NDArray[np.int64]
    touches: NDArray[np.bool_]

    @classmethod
    def from_fields(cls, fields: list[MaskField]) -> FieldStack:
        """Pack the tables of ``fields`` (one copy of each, ~5 bytes per pixel)."""
        if not fields:
            z = np.zeros(0, np.int64)
            return cls(np.zeros(0, np.float32), np.zeros(0, bool), z, z, z, np.zeros((0, 4), bool))
        h = np.array([f.mask.shape[0] for f in fields], np.int64)
        w = np.array([f.mask.shape[1] for f in fields], np.int64)
        offset = np.r_[0, np.cumsum(h * w)[:-1]].astype(np.int64)
        touches = np.array(
            [
                [f.mask[:, 0].any(), f.mask[:, -1].any(), f.mask[0, :].any(), f.mask[-1, :].any()]
                for f in fields
            ],
            dtype=bool,
        )
        sdf = np.concatenate([f.sdf_px.ravel() for f in fields])
        cut = np.concatenate([f.cut.ravel() for f in fields])
        return cls(sdf, cut, offset, w, h, touches)

    def lookup(
        self, uv_px: FloatArray, index: NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Signed distance (N,), its gradient (N, 2) and the cut flag (N,) of pixels (N, 2), each
        in the table of its own mask ``index`` (N,); as :meth:`MaskField.signed_distance` and
        :meth:`MaskField.is_cut` of that mask (finite pixels only)."""
        w, h, off = self.width[index], self.height[index], self.offset[index]
        u = np.minimum(np.maximum(uv_px[:, 0], 0.0), w - 1.0)
        v = np.minimum(np.maximum(uv_px[:, 1], 0.0), h - 1.0)
        u0 = np.minimum(u.astype(np.int64), w - 2)  # u >= 0: truncation is floor
        v0 = np.minimum(v.astype(np.int64), h - 2)
        a, b = u - u0, v - v0
        base = off + v0 * w + u0
        t = self.sdf
        i00, i01 = t[base].astype(float), t[base + 1].astype(float)
        i10, i11 = t[base + w].astype(float), t[base + w + 1].astype(float)
        top, bottom = i00 + a * (i01 - i00), i10 + a * (i11 - i10)
        d = top + b * (bottom - top)
        g = np.empty((len(d), 2))
        g[:, 0] = (1 - b) * (i01 - i00) + b * (i11 - i10)
        g[:, 1] = bottom - top
        du, dv = uv_px[:, 0] - u, uv_px[:, 1] - v
        off_n = np.hypot(du, dv)
        outside = off_n > 0
        if outside.any():
            # off the image: continued by the distance to the border, pulled straight back in
            d = d + off_n
            g[outside, 0] = du[outside] / off_n[outside]
            g[outside, 1] = dv[outside] / off_n[outside]
        cut = self.cut[off + np.rint(v).astype(np.int64) * w + np.rint(u).astype(np.int64)]
        if outside.any():
            tch = self.touches[index]
            beyond = (
                ((uv_px[:, 0] < -0.5) & tch[:, 0])
                | ((uv_px[:, 0] > w - 0.5) & tch[:, 1])
                | ((uv_px[:, 1] < -0.5) & tch[:, 2])
                | ((uv_px[:, 1] > h - 0.5) & tch[:, 3])
            )
            cut = cut | beyond
        return d, g, cut
