"""The one image and mask reader (icpnp.dataset.images): header sizes, lossy masks, 16 bits."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from icpnp.dataset.images import (
    image_size,
    read_image,
    read_instance_ids,
    read_mask,
    to_uint8,
)
from icpnp.errors import DatasetError


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".bmp"])
@pytest.mark.parametrize(("w", "h"), [(1, 1), (37, 501), (1242, 375)])
def test_header_size_matches_the_decoded_size(tmp_path: Path, suffix: str, w: int, h: int) -> None:
    path = tmp_path / f"a{suffix}"
    cv2.imwrite(str(path), np.full((h, w, 3), 90, np.uint8))
    assert image_size(path) == (w, h)
    assert read_image(path).shape == (h, w, 3)


def test_progressive_jpeg_and_tiff_sizes_from_their_headers(tmp_path: Path) -> None:
    img = np.random.default_rng(0).integers(0, 255, (40, 64, 3), dtype=np.uint8)
    prog = tmp_path / "p.jpg"
    cv2.imwrite(str(prog), img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert image_size(prog) == (64, 40)
    tif = tmp_path / "t.tiff"
    cv2.imwrite(str(tif), img)
    assert image_size(tif) == (64, 40)  # from the first image file directory
    assert read_image(tif, (64, 40)).shape == (40, 64, 3)


def _png_header_only(path: Path, w: int, h: int) -> None:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    crc = struct.pack(">I", zlib.crc32(chunk) & 0xFFFFFFFF)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + crc)


def test_a_huge_declared_size_is_refused_from_the_header(tmp_path: Path) -> None:
    path = tmp_path / "m.png"
    _png_header_only(path, 100_000, 100_000)
    with pytest.raises(DatasetError, match=r"m\.png: mask is 100000x100000 but the camera says"):
        read_mask(path, 640, 480)


def test_jpeg_masks_are_thresholded_at_half_range(tmp_path: Path) -> None:
    """A 0/255 mask saved as JPEG: '!= 0' widens the outline by the ringing; half range not."""
    mask = np.zeros((120, 160), np.uint8)
    cv2.rectangle(mask, (40, 30), (110, 90), 255, -1)
    cv2.circle(mask, (120, 40), 15, 255, -1)
    path = tmp_path / "m.jpg"
    cv2.imwrite(str(path), mask, [cv2.IMWRITE_JPEG_QUALITY, 60])
    truth = mask > 0
    got = read_mask(path, 160, 120)
    naive = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) != 0
    assert (got ^ truth).sum() < 0.25 * (naive ^ truth).sum()
    assert (got ^ truth).sum() / truth.sum() < 0.02


def test_png_masks_keep_every_nonzero_value(tmp_path: Path) -> None:
    mask = np.zeros((20, 30), np.uint8)
    mask[5:9, 4:12] = 1  # label images often use 1 for the object
    path = tmp_path / "m.png"
    cv2.imwrite(str(path), mask)
    assert np.array_equal(read_mask(path, 30, 20), mask > 0)


def test_instance_ids_cannot_come_from_jpeg(tmp_path: Path) -> None:
    path = tmp_path / "ids.jpg"
    cv2.imwrite(str(path), np.full((20, 30), 3, np.uint8))
    with pytest.raises(DatasetError, match="lossy"):
        read_instance_ids(path, 30, 20)


def test_16_bit_images_are_scaled_not_cut_to_their_high_byte(tmp_path: Path) -> None:
    """A 12-bit camera in a 16-bit PNG: its high byte would be 0-15 (black)."""
    rng = np.random.default_rng(1)
    twelve = rng.integers(0, 4096, (30, 40), dtype=np.uint16)
    path = tmp_path / "g.png"
    cv2.imwrite(str(path), twelve)
    img = read_image(path, (40, 30))
    assert img.dtype == np.uint8 and img.shape == (30, 40, 3)
    assert img.max() == 255 and np.corrcoef(img[:, :, 0].ravel(), twelve.ravel())[0, 1] > 0.999
    assert to_uint8(np.zeros((2, 2), np.uint16)).max() == 0


def test_missing_and_corrupt_files_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.png: cannot read the image"):
        read_image(tmp_path / "nope.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(DatasetError, match=r"bad\.png: cannot read the mask image"):
        read_mask(bad, 10, 10)
