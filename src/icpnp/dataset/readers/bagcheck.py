"""A bag's own structure checked against its length before rosbags reads it.

rosbags trusts the lengths a bag states: a record claiming 2**60 bytes makes it allocate that
much, and a compressed chunk (ROS1 bz2/lz4, MCAP lz4/zstd) is decompressed whole, however far it
expands. :func:`check_bag` walks the records first (seeks, no decoding): every length must fit
in the bytes that follow, and every compressed chunk must decompress, with a bounded
decompressor, to exactly the size it declares, at most :data:`MAX_CHUNK_BYTES`. A bag that
passes can only make rosbags allocate what the file justifies.

ROS2 sqlite3 bags hold each message as a database row; sqlite bounds those itself.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, BinaryIO

from icpnp.dataset.limits import MiB
from icpnp.errors import DatasetError

MAX_CHUNK_BYTES = 256 * MiB
"""Largest decompressed chunk accepted (rosbag record's default chunk is 768 KiB)."""
MAX_HEADER_BYTES = 16 * MiB
"""Largest ROS1 record header accepted."""
ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
_MCAP_CHUNK, _MCAP_FOOTER = 0x06, 0x02
_ROS1_CHUNK = 0x05


def check_bag(path: Path) -> None:
    """Check a ``.bag`` or ``.mcap`` file, or the ``.mcap`` files of a ROS2 bag folder.

    Raises:
        DatasetError: a record runs past the end of the file, or a chunk declares or expands to
            more than it may (the file and the byte offset are named).
    """
    files = [path] if path.is_file() else sorted(path.glob("*.mcap"))
    for f in files:
        try:
            with f.open("rb") as fh:
                size = f.stat().st_size
                if f.suffix == ".bag":
                    _check_ros1(fh, size, f)
                elif f.suffix == ".mcap":
                    _check_mcap(fh, size, f)
        except OSError as err:
            raise DatasetError(f"{f}: cannot read ({err.strerror or err})") from err


def _bad(where: Path, problem: str) -> DatasetError:
    return DatasetError(f"{where}: not a readable ROS bag ({problem})")


def _read(fh: BinaryIO, n: int, where: Path, what: str) -> bytes:
    data = fh.read(n)
    if len(data) != n:
        raise _bad(where, f"{what} at byte {fh.tell() - len(data)} is cut off")
    return data


def _length(fh: BinaryIO, fmt: str, end: int, where: Path, what: str, at: int) -> int:
    """A length field; what it declares must fit in the ``end - here`` bytes that follow."""
    (n,) = struct.unpack(fmt, _read(fh, struct.calcsize(fmt), where, what))
    left = end - fh.tell()
    if n > left:
        raise _bad(where, f"{what} at byte {at} declares {n:,} bytes but {left:,} follow")
    return int(n)


def _check_ros1(fh: BinaryIO, size: int, where: Path) -> None:
    if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
        return  # not a ROS1 v2.0 bag: rosbags says so in its own words
    while fh.tell() < size:
        at = fh.tell()
        header_len = _length(fh, "<I", size, where, "record header", at)
        if header_len > MAX_HEADER_BYTES:
            raise _bad(where, f"record header of {header_len:,} bytes")
        fields = _ros1_fields(_read(fh, header_len, where, "record header"))
        data_len = _length(fh, "<I", size, where, "record data", at)
        if fields.get("op") == bytes([_ROS1_CHUNK]):
            declared = struct.unpack("<I", fields.get("size", b"\0\0\0\0")[:4].ljust(4, b"\0"))[0]
            compression = fields.get("compression", b"none").decode("ascii", "replace")
            data = _read(fh, data_len, where, "chunk")
            _check_chunk(data, compression, declared, where, at)
        else:
            fh.seek(data_len, 1)


def _ros1_fields(header: bytes) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, pos)
        field = header[pos + 4 : pos + 4 + n]
        name, _, value = field.partition(b"=")
        fields[name.decode("ascii", "replace")] = value
        pos += 4 + n
    return fields


def _check_mcap(fh: BinaryIO, size: int, where: Path) -> None:
    if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return
    while fh.tell() + 9 <= size:
        at = fh.tell()
        opcode = _read(fh, 1, where, "record")[0]
        length = _length(fh, "<Q", size, where, "record", at)
        start = fh.tell()
        if opcode == _MCAP_CHUNK:
            body = _read(fh, length, where, "chunk")
            _check_mcap_chunk(body, where, at)
        else:
            fh.seek(start + length)
        if opcode == _MCAP_FOOTER:
            return


def _check_mcap_chunk(body: bytes, where: Path, at: int) -> None:
    try:
        declared = struct.unpack_from("<Q", body, 16)[0]
        (n,) = struct.unpack_from("<I", body, 28)
        compression = body[32 : 32 + n].decode("ascii", "replace")
        (records,) = struct.unpack_from("<Q", body, 32 + n)
    except struct.error as err:
        raise _bad(where, f"chunk at byte {at} is cut off") from err
    data = body[40 + n : 40 + n + records]
    if len(data) != records:
        raise _bad(where, f"chunk at byte {at} declares {records:,} bytes of records")
    _check_chunk(data, compression or "none", declared, where, at)


def _check_chunk(data: bytes, compression: str, declared: int, where: Path, at: int) -> None:
    """A chunk must expand to exactly ``declared`` bytes, at most MAX_CHUNK_BYTES."""
    if declared > MAX_CHUNK_BYTES:
        limit = MAX_CHUNK_BYTES // MiB
        raise _bad(where, f"chunk at byte {at} declares {declared:,} bytes, more than {limit} MiB")
    got = (
        len(data)
        if compression == "none"
        else _bounded_size(data, compression, declared + 1, where, at)
    )
    if got >= 0 and got != declared:
        more = "+" if got > declared else ""
        raise _bad(where, f"chunk at byte {at} holds {got:,}{more} bytes, not {declared:,}")


def _bounded_size(data: bytes, compression: str, limit: int, where: Path, at: int) -> int:
    """How many bytes ``data`` decompresses to, reading at most ``limit``."""
    decompressor: Any
    try:
        if compression == "bz2":
            import bz2

            decompressor = bz2.BZ2Decompressor()
        elif compression == "lz4":
            from lz4.frame import LZ4FrameDecompressor

            decompressor = LZ4FrameDecompressor()
        elif compression == "zstd":
            try:
                from compression import zstd
            except ImportError:
                from backports import zstd
            decompressor = zstd.ZstdDecompressor()
        else:
            return -1  # rosbags refuses unknown compressions itself
        return len(decompressor.decompress(data, max_length=limit))
    except ImportError:
        return -1
    except Exception as err:  # each decompressor has its own error types for corrupt data
        raise _bad(where, f"chunk at byte {at}: corrupt {compression} data") from err
