"""Images and masks from files: one reader for every layout.

Every reader reads camera images, binary masks and instance-id masks through these functions, so
that they all agree on what a mask pixel means and check sizes the same way:

- :func:`image_size` reads the size from the file's header (PNG, JPEG, BMP, TIFF) without
  decoding it, so a wrong-size or absurdly large file is refused before any pixel is allocated
  (other formats are refused: OpenCV would decode them without that check);
- :func:`read_image` gives a BGR uint8 image (grey converted; 16-bit scaled, not cut to its high
  byte);
- :func:`read_mask` gives a boolean mask: nonzero = object for lossless files, above half range
  for lossy ones (JPEG blurs a 0/255 outline into a band of small nonzero values);
- :func:`read_instance_ids` gives the ids of an 8- or 16-bit instance-id image.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
from numpy.typing import NDArray

from icpnp.dataset.limits import charge, check_image_size, quiet_stderr
from icpnp.dataset.listing import cached_listing
from icpnp.errors import DatasetError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""Image suffixes accepted as camera images and masks (lossless PNG recommended for masks)."""
LOSSY_SUFFIXES = (".jpg", ".jpeg")
"""Lossy formats: a mask read from one is thresholded at half range."""
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _png_size(head: bytes) -> tuple[int, int] | None:
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR" or len(head) < 24:
        return None
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _bmp_size(head: bytes) -> tuple[int, int] | None:
    if head[:2] != b"BM" or len(head) < 26:
        return None
    if struct.unpack("<I", head[14:18])[0] == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
        w, h = struct.unpack("<HH", head[18:22])
        return int(w), int(h)
    w, h = struct.unpack("<ii", head[18:26])
    return int(w), abs(int(h))


def _tiff_size(f: BinaryIO) -> tuple[int, int] | None:
    """Width and height (tags 256, 257) of a classic TIFF's first image file directory."""
    f.seek(0)
    head = f.read(8)
    order = {b"II*\x00": "<", b"MM\x00*": ">"}.get(head[:4])
    if order is None or len(head) < 8:
        return None
    f.seek(struct.unpack(order + "I", head[4:8])[0])
    raw = f.read(2)
    if len(raw) < 2:
        return None
    size: dict[int, int] = {}
    for _ in range(min(struct.unpack(order + "H", raw)[0], 512)):
        entry = f.read(12)
        if len(entry) < 12:
            return None
        tag, kind = struct.unpack(order + "HH", entry[:4])
        if tag in (256, 257) and kind in (3, 4):  # SHORT or LONG
            fmt = order + ("H" if kind == 3 else "I")
            size[tag] = int(struct.unpack_from(fmt, entry, 8)[0])
    return (size[256], size[257]) if 256 in size and 257 in size else None


def _jpeg_size(f: BinaryIO) -> tuple[int, int] | None:
    """Width and height from a JPEG's first start-of-frame segment (markers walked, no decode)."""
    f.seek(0)
    if f.read(2) != b"\xff\xd8":
        return None
    while True:
        byte = f.read(1)
        while byte == b"\xff":  # fill bytes before a marker
            byte = f.read(1)
        if not byte:
            return None
        marker = byte[0]
        if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers carry no length
            continue
        raw = f.read(2)
        if len(raw) < 2:
            return None
        length = struct.unpack(">H", raw)[0]
        if marker in _JPEG_SOF:
            seg = f.read(5)
            if len(seg) < 5:
                return None
            h, w = struct.unpack(">HH", seg[1:5])
            return int(w), int(h)
        if length < 2:
            return None
        f.seek(length - 2, 1)
        # the next byte must start a marker; anything else is not a JPEG we can walk
        peek = f.read(1)
        if peek != b"\xff":
            return None
        f.seek(-1, 1)


def header_size(f: BinaryIO) -> tuple[int, int] | None:
    """(width, height) from the header of a PNG, JPEG, BMP or TIFF stream; None for another
    format or a header that cannot be parsed."""
    head = f.read(32)
    size = _png_size(head) or _bmp_size(head)
    if size is None and head[:2] == b"\xff\xd8":
        size = _jpeg_size(f)
    if size is None and head[:2] in (b"II", b"MM"):
        size = _tiff_size(f)
    return size


def image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the header of a PNG, JPEG, BMP or TIFF file (by its content, not
    its suffix); None for other formats or a header that cannot be parsed."""
    try:
        with Path(path).open("rb") as f:
            return header_size(f)
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from err


def image_size_of(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, from its header (nothing is decoded).

    Raises:
        DatasetError: the file is missing, not a PNG/JPEG/BMP/TIFF, or its size is beyond
            :data:`~icpnp.dataset.limits.MAX_IMAGE_PIXELS`.
    """
    return _checked_size(Path(path), None, "image", "")


def _check_size(
    path: Path, width: int, height: int, expected: tuple[int, int] | None, kind: str, source: str
) -> None:
    if expected is not None and (width, height) != expected:
        raise DatasetError(
            f"{path}: {kind} is {width}x{height} but {source} says {expected[0]}x{expected[1]}"
        )


def _checked_size(
    path: Path, expected: tuple[int, int] | None, kind: str, source: str
) -> tuple[int, int]:
    """The header's size, checked against ``expected`` and the caps; refused when the content
    is no format whose header we read (OpenCV decodes more formats, some without a bound on
    what a tiny header may ask for)."""
    label = "mask image" if kind == "mask" else "image"
    if not path.is_file():
        raise DatasetError(f"{path}: cannot read the {label} (missing)")
    size = image_size(path)
    if size is None:
        raise DatasetError(
            f"{path}: cannot read the {label} (corrupt, or not a PNG, JPEG, BMP or TIFF image)"
        )
    _check_size(path, size[0], size[1], expected, kind, source)
    check_image_size(size[0], size[1], path, label)
    return size


def _decode(path: Path, expected: tuple[int, int] | None, kind: str, source: str) -> NDArray:
    """Pixels as stored (IMREAD_UNCHANGED), the header's size checked before decoding."""
    label = "mask image" if kind == "mask" else "image"
    w, h = _checked_size(path, expected, kind, source)
    charge(w * h * (1 if kind == "mask" else 3), path)
    try:
        with quiet_stderr(path):
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        raise DatasetError(f"{path}: cannot read the {label} (corrupt or not an image)") from err
    if img is None:
        raise DatasetError(f"{path}: cannot read the {label} (corrupt or not an image)")
    _check_size(path, int(img.shape[1]), int(img.shape[0]), expected, kind, source)
    return np.asarray(img)


def decode_bytes(data: bytes, expected: tuple[int, int] | None, where: str) -> NDArray:
    """Pixels of an encoded image held in memory (a bag's CompressedImage), as stored; the
    header's size is checked against ``expected`` (width, height) and the caps first.

    Raises:
        DatasetError: not a PNG/JPEG/BMP/TIFF, a size other than ``expected``, or corrupt.
    """
    size = header_size(io.BytesIO(data))
    if size is None:
        raise DatasetError(
            f"{where}: cannot decode the compressed image (not a PNG, JPEG, BMP or TIFF)"
        )
    if expected is not None and size != expected:
        raise DatasetError(
            f"{where}: image is {size[0]}x{size[1]} but the camera is {expected[0]}x{expected[1]}"
        )
    check_image_size(size[0], size[1], where)
    charge(size[0] * size[1] * 3, where)
    try:
        with quiet_stderr(where):
            pixels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        raise DatasetError(f"{where}: cannot decode the compressed image (corrupt)") from err
    if pixels is None:
        raise DatasetError(f"{where}: cannot decode the compressed image (corrupt)")
    return np.asarray(pixels)


def to_uint8(pixels: NDArray) -> NDArray[np.uint8]:
    """8-bit pixels of an 8- or 16-bit image. 16-bit images are scaled so that their 99.9th
    percentile maps to 255: a 12-bit camera in a 16-bit container stays visible (its high byte
    alone would be nearly black)."""
    if pixels.dtype == np.uint8:
        return pixels
    p = pixels.astype(np.float32)
    top = float(np.percentile(p, 99.9)) if p.size else 1.0
    return np.clip(p * (255.0 / max(top, 1.0)), 0, 255).astype(np.uint8)


def to_bgr(pixels: NDArray) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 BGR from grey, BGR or BGRA pixels of 8 or 16 bits."""
    img: NDArray = to_uint8(pixels)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.shape[2] == 1:
        img = cv2.cvtColor(img[:, :, 0], cv2.COLOR_GRAY2BGR)
    return np.ascontiguousarray(img, dtype=np.uint8)


def read_image(
    path: Path, size: tuple[int, int] | None = None, source: str = "the camera"
) -> NDArray[np.uint8]:
    """A camera image as (H, W, 3) BGR uint8.

    Args:
        path: the image file.
        size: (width, height) it must have (the camera's), or None (any).
        source: what says the size, for the error (e.g. the camera_info file's path).
    Raises:
        DatasetError: missing, corrupt, or of another size (named, with both sizes).
    """
    return to_bgr(_decode(Path(path), size, "image", source))


def mask_from_pixels(pixels: NDArray, lossy: bool = False) -> NDArray[np.bool_]:
    """Object pixels of a mask image: nonzero in any colour channel (alpha for an alpha-only
    PNG); for a lossy file, above half the range instead."""
    img = np.asarray(pixels)
    if img.ndim == 3 and img.shape[2] == 4 and not img[:, :, :3].any():
        img = img[:, :, 3]  # an alpha-only mask
    elif img.ndim == 3:
        img = img[:, :, :3].max(axis=2)
    if lossy:
        half = 127 if img.dtype == np.uint8 else int(np.iinfo(img.dtype).max // 2)
        return np.asarray(img > half)
    return np.asarray(img != 0)


def read_mask(path: Path, width: int, height: int, source: str = "the camera") -> NDArray[np.bool_]:
    """A binary mask image of ``width`` x ``height`` (see :func:`mask_from_pixels`); ``source``
    names what says the size.

    Raises:
        DatasetError: unreadable, of another size, or empty (the file is named).
    """
    path = Path(path)
    img = _decode(path, (width, height), "mask", source)
    mask = mask_from_pixels(img, lossy=path.suffix.lower() in LOSSY_SUFFIXES)
    if not mask.any():
        raise DatasetError(f"{path}: mask is empty (no object pixel); remove it or fix it")
    return mask


def read_instance_ids(
    path: Path, width: int, height: int, source: str = "the camera"
) -> NDArray[np.integer]:
    """The (H, W) instance ids of an 8- or 16-bit instance-id image (one channel, or three equal
    channels). A lossy file cannot hold ids (JPEG changes them at every outline): refused.

    Raises:
        DatasetError: unreadable, lossy, of another size, or not one channel.
    """
    path = Path(path)
    if path.suffix.lower() in LOSSY_SUFFIXES:
        raise DatasetError(
            f"{path}: instance ids cannot be read from a lossy {path.suffix} file (JPEG changes "
            "ids along every outline); save the id image as PNG"
        )
    img = _decode(path, (width, height), "mask", source)
    if img.ndim == 3:
        if not all(np.array_equal(img[:, :, 0], img[:, :, c]) for c in range(1, img.shape[2])):
            raise DatasetError(
                f"{path}: an instance-id mask must be one channel (8 or 16 bit), got "
                f"{img.shape[2]} different channels"
            )
        img = img[:, :, 0]
    if img.dtype not in (np.uint8, np.uint16):
        raise DatasetError(f"{path}: an instance-id mask must be 8 or 16 bit, got {img.dtype}")
    return np.asarray(img)


@cached_listing
def by_stem(folder: Path, suffixes: tuple[str, ...] = IMAGE_SUFFIXES) -> dict[str, Path]:
    """Files of ``folder`` with one of ``suffixes`` (case-insensitive), by stem; hidden files
    skipped. Two files of one stem are an error (which one would be the frame's?)."""
    found: dict[str, Path] = {}
    if not folder.is_dir():
        return found
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in suffixes and not p.name.startswith("."):
            if p.stem in found:
                raise DatasetError(
                    f"{p}: two files for frame '{p.stem}' ({found[p.stem].name}, {p.name})"
                )
            found[p.stem] = p
    return found
