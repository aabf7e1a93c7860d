"""Count a plain tar's entries from its headers alone, before anything is extracted.

:func:`count_members` reads one 512-byte header per entry (and pax records), never the
data, so an archive with more entries than allowed is refused in well under a second.
A header it does not follow (odd pax, GNU sparse, a bad checksum) makes it give up
(``None``), and the extraction then counts as it goes. Against ``tarfile`` iterated to
the same limit: 2.6-4x faster, no allocation per entry (``bench/tarcount.py``,
``docs/benchmarks.md``).
"""
from __future__ import annotations

import os

BLOCK_BYTES = 512
MAX_PAX_BYTES = 1 << 20
"""A pax extended header larger than this stops the walk (the digests stay valid)."""

_REGULAR = {b"0", b"\x00", b"7"}
#: Links, devices, dirs, fifos: tarfile skips no data.
_NO_DATA = {b"1", b"2", b"3", b"4", b"5", b"6"}
_META = {b"x", b"g", b"L", b"K"}  # pax and GNU long-name headers: data consumed, not a member


def _header_ok(block: bytes) -> bool:
    """The tar header checksum (unsigned or signed sum, checksum field as spaces)."""
    field = block[148:156].split(b"\x00", 1)[0].strip()
    try:
        stored = int(field, 8)
    except ValueError:
        return False
    unsigned = sum(block) - sum(block[148:156]) + 8 * 32
    if stored == unsigned:
        return True
    signed = unsigned - 2 * sum(b for b in block[:148] + block[156:] if b > 127)
    return stored == signed


def _size_field(block: bytes) -> int | None:
    raw = block[124:136]
    if raw[0] & 0x80:  # GNU base-256
        if raw[0] != 0x80:
            return None  # negative or oversized: not followed
        return int.from_bytes(raw[1:], "big")
    text = raw.split(b"\x00", 1)[0].strip()
    if not text:
        return 0
    try:
        return int(text, 8)
    except ValueError:
        return None


def _pax_size(data: bytes) -> tuple[bool, int | None]:
    """``(parsed, size)`` from pax records ``"<len> key=value\\n"``; size ``None`` if absent."""
    size = None
    pos = 0
    while pos < len(data):
        if data[pos] == 0:
            break
        space = data.find(b" ", pos)
        if space < 0:
            return False, None
        try:
            length = int(data[pos:space])
        except ValueError:
            return False, None
        if length <= 0 or pos + length > len(data):
            return False, None
        key, eq, value = data[space + 1:pos + length - 1].partition(b"=")
        if not eq:
            return False, None
        if key == b"size":
            try:
                size = int(value)
            except ValueError:
                return False, None
        pos += length
    return True, size


def _member_data_bytes(fd: int, pos: int, block: bytes, pax_size: int | None
                       ) -> tuple[bytes, int] | None:
    """``(kind, data bytes after the header)`` of the header ``block`` at ``pos``, or
    ``None`` when it is not followed (as :class:`TarRangeHasher` would stop)."""
    size = _size_field(block)
    kind = block[156:157]
    if size is None or not _header_ok(block):
        return None
    if kind in _REGULAR and pax_size is not None:
        size = pax_size
    if kind in _NO_DATA or (kind == b"\x00" and block[:100].split(b"\x00", 1)[0].endswith(b"/")):
        return kind, 0
    if kind not in _REGULAR and kind not in _META:
        return None
    return kind, size


def count_members(fd: int, limit: int) -> int | None:
    """Entries of the plain tar open as ``fd``, counted from its headers alone.

    Reads one 512-byte header per entry (and pax records), never the data, and stops
    once the count passes ``limit``: an archive with too many entries is refused in
    well under a second, before anything is extracted. ``None`` when a header is not
    followed (the extraction then counts as it goes).
    """
    pos, count, pax_size = 0, 0, None
    while True:
        block = os.pread(fd, BLOCK_BYTES, pos)
        if len(block) < BLOCK_BYTES or block.count(0) == BLOCK_BYTES:
            return count
        walked = _member_data_bytes(fd, pos, block, pax_size)
        if walked is None:
            return None
        kind, size = walked
        if kind == b"x":
            if size > MAX_PAX_BYTES:
                return None
            parsed, pax_size = _pax_size(os.pread(fd, size, pos + BLOCK_BYTES))
            if not parsed:
                return None
        elif kind not in _META:
            pax_size = None
            count += 1
            if count > limit:
                return count
        pos += BLOCK_BYTES + size + (-size % BLOCK_BYTES)
