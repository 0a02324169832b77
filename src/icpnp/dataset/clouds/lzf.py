"""Pure-Python LZF (liblzf) codec, the compression of PCL's ``DATA binary_compressed``.

The stream is a sequence of tokens, each starting with a control byte ``ctrl``:

* ``ctrl < 32``: a literal run; the next ``ctrl + 1`` bytes are copied to the output.
* otherwise a back-reference of length ``(ctrl >> 5) + 2`` (if ``ctrl >> 5 == 7`` one more byte
  follows and is added to the length) whose source starts ``((ctrl & 0x1f) << 8) + byte + 1``
  bytes back from the current end of the output. The source may overlap the bytes it produces
  (an offset of 1 repeats the last byte), so such references repeat a period of the output.

The codec has no header or checksum: the caller stores the uncompressed size (PCL writes it in
front of the stream) and :func:`decompress` checks that the stream produces exactly that many
bytes. Both functions copy whole runs with slice operations, so their cost grows with the number
of tokens, not bytes (decompressing PCL's 2.6 MB lidar scans takes a few tens of milliseconds).
"""

from __future__ import annotations

__all__ = ["MAX_LITERAL", "MAX_MATCH", "MAX_OFFSET", "MAX_RATIO", "compress", "decompress"]

MAX_LITERAL = 32
"""Longest literal run of one token, bytes."""
MAX_OFFSET = 8192
"""Farthest a back-reference may reach back from the output end, bytes."""
MAX_MATCH = 264
"""Longest back-reference, bytes (7 + 255 + 2)."""
MAX_RATIO = 88
"""Most output bytes per input byte: a 3-byte back-reference token yields at most 264 bytes, so
a stream claiming more than 88 times its length is corrupt (checked before decoding)."""
_MIN_MATCH = 3


def decompress(data: bytes | bytearray | memoryview, expected_size: int) -> bytearray:
    """Decode an LZF stream.

    The output buffer is allocated once, at ``expected_size`` bytes, and filled in place: no
    token can make it grow, and no copy is made at the end (a 128 MiB scan takes 128 MiB).

    Args:
        data: The compressed stream (bytes-like).
        expected_size: The size of the decoded data, bytes (PCL stores it in the file).

    Returns:
        The decoded bytes, exactly ``expected_size`` long.

    Raises:
        ValueError: The stream is corrupt: a token runs past the end of the input, a
            back-reference points before the start of the output, the output would not be
            ``expected_size`` bytes long, or ``expected_size`` is more than :data:`MAX_RATIO`
            times the input.
    """
    if expected_size < 0:
        raise ValueError(f"expected size {expected_size} is negative")
    src = bytes(data)
    n_in = len(src)
    if expected_size > MAX_RATIO * n_in:
        raise ValueError(
            f"{n_in} bytes of LZF cannot decode to {expected_size} bytes (at most {MAX_RATIO}x)"
        )
    out = bytearray(expected_size)
    ip = 0
    op = 0  # bytes written so far
    while ip < n_in:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            run = ctrl + 1
            if ip + run > n_in:
                raise ValueError(
                    f"literal run at input byte {ip - 1} runs past the end of the input"
                )
            if op + run > expected_size:
                raise ValueError(f"stream decodes to more than the expected {expected_size} bytes")
            out[op : op + run] = src[ip : ip + run]
            ip += run
            op += run
        else:
            length = ctrl >> 5
            if length == 7:
                if ip >= n_in:
                    raise ValueError("back-reference runs past the end of the input")
                length += src[ip]
                ip += 1
            if ip >= n_in:
                raise ValueError("back-reference runs past the end of the input")
            offset = ((ctrl & 0x1F) << 8) + src[ip] + 1
            ip += 1
            length += 2
            start = op - offset
            if start < 0:
                raise ValueError(
                    f"back-reference at input byte {ip} points {offset} bytes back, "
                    f"before the start of the output ({op} bytes so far)"
                )
            if op + length > expected_size:
                raise ValueError(f"stream decodes to more than the expected {expected_size} bytes")
            if offset >= length:
                out[op : op + length] = out[start : start + length]
            else:
                # The source overlaps its own output: it repeats the last `offset` bytes.
                period = out[start:op]
                out[op : op + length] = (period * (length // offset + 1))[:length]
            op += length
    if op != expected_size:
        raise ValueError(f"stream decodes to {op} bytes, expected {expected_size}")
    return out


def compress(data: bytes | bytearray | memoryview) -> bytes:
    """Encode bytes as an LZF stream that liblzf (and so PCL) can decode.

    A greedy LZ77 coder like liblzf's: a table maps each 3-byte sequence to its last position,
    matches reach at most :data:`MAX_OFFSET` bytes back and are at most :data:`MAX_MATCH` long,
    and unmatched bytes go out as literal runs of up to :data:`MAX_LITERAL` bytes. Incompressible
    input grows by one byte in 32.

    Args:
        data: The bytes to encode (bytes-like).

    Returns:
        The compressed stream (empty for empty input).
    """
    src = bytes(data)
    n = len(src)
    out = bytearray()
    table: dict[bytes, int] = {}
    ip = 0
    lit_start = 0
    last = n - _MIN_MATCH  # last position where a 3-byte sequence starts
    while ip <= last:
        key = src[ip : ip + 3]
        ref = table.get(key)
        table[key] = ip
        if ref is None or ip - ref > MAX_OFFSET:
            ip += 1
            continue
        length = _match_length(src, ref, ip, min(MAX_MATCH, n - ip))
        if lit_start < ip:
            _emit_literals(out, src, lit_start, ip)
        offset = ip - ref - 1
        code = length - 2
        if code < 7:
            out.append((code << 5) | (offset >> 8))
        else:
            out.append((7 << 5) | (offset >> 8))
            out.append(code - 7)
        out.append(offset & 0xFF)
        ip += length
        lit_start = ip
        # Index the last two positions of the match, as liblzf's fast mode does: runs of
        # repeated records then keep matching at the nearest offset.
        for pos in (ip - 2, ip - 1):
            if pos <= last:
                table[src[pos : pos + 3]] = pos
    if lit_start < n:
        _emit_literals(out, src, lit_start, n)
    return bytes(out)


def _match_length(src: bytes, ref: int, ip: int, max_length: int) -> int:
    """Length of the common prefix of ``src[ref:]`` and ``src[ip:]``, in [3, max_length].

    The first three bytes are known to match (same table key). Short matches are the common
    case, so check a few bytes one by one before bisecting with slice comparisons.
    """
    length = _MIN_MATCH
    quick = min(max_length, 8)
    while length < quick and src[ref + length] == src[ip + length]:
        length += 1
    if length < quick or length == max_length:
        return length
    if src[ref : ref + max_length] == src[ip : ip + max_length]:
        return max_length
    lo, hi = length, max_length  # prefix of length lo matches, of length hi does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if src[ref + lo : ref + mid] == src[ip + lo : ip + mid]:
            lo = mid
        else:
            hi = mid
    return lo


def _emit_literals(out: bytearray, src: bytes, start: int, end: int) -> None:
    """Append ``src[start:end]`` as literal runs of at most :data:`MAX_LITERAL` bytes."""
    for run_start in range(start, end, MAX_LITERAL):
        run = src[run_start : min(run_start + MAX_LITERAL, end)]
        out.append(len(run) - 1)
        out += run
