"""Receive a request body to disk without holding it in memory.

:class:`ThreadedSink` double-buffers: while one buffer (``buffer_bytes``, 4 MiB) is
being hashed and written in a worker thread, the event loop keeps receiving into the
next one, so network, SHA-256 and disk overlap on two cores and at most two buffers
are in memory. :func:`spool_multipart_file` streams the one file field of a
``multipart/form-data`` body through a small boundary splitter (Starlette's
``request.form()`` would spool it too, but through its own temp file, a second copy
and ``python-multipart``'s byte-by-byte parser); :func:`spool_body` does the same for a raw body (tus PATCH).
"""
from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from python_multipart.multipart import parse_options_header

from app.ingest.storage import TooLarge

BUFFER_BYTES = 4 << 20
MAX_PART_HEADER_BYTES = 16 << 10
MAX_OTHER_FIELD_BYTES = 64 << 10


class ThreadedSink:
    """Feed bytes from the event loop; each ``writer`` runs in its own thread, per buffer.

    The writers of one buffer (e.g. the SHA-256 and the file write) run in parallel:
    ``hashlib`` and file I/O release the GIL, so on two cores the hash no longer
    waits for the disk nor the disk for the hash. A buffer is handed over only when
    every writer of the previous one has finished, so each writer sees the stream in
    order.
    """

    def __init__(self, *writers: Callable[[bytearray], None], buffer_bytes: int = BUFFER_BYTES):
        if not writers:
            raise ValueError("ThreadedSink needs at least one writer")
        self._writers = writers
        self.buffer_bytes = buffer_bytes
        self._buf = bytearray()
        self._pending: asyncio.Future | None = None

    async def feed(self, data: bytes | bytearray | memoryview) -> None:
        self._buf += data
        if len(self._buf) >= self.buffer_bytes:
            await self._submit()

    async def _submit(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            await pending
        if self._buf:
            buf, self._buf = self._buf, bytearray()
            loop = asyncio.get_running_loop()
            self._pending = asyncio.gather(*(loop.run_in_executor(None, w, buf)
                                             for w in self._writers))

    async def flush(self) -> None:
        """Write what is buffered and wait for every write to finish."""
        await self._submit()
        if self._pending is not None:
            pending, self._pending = self._pending, None
            await pending

    async def abandon(self) -> None:
        """Drop the buffer; wait for a running write so the file can be removed safely."""
        self._buf = bytearray()
        if self._pending is not None:
            pending, self._pending = self._pending, None
            try:
                await pending
            except Exception:
                pass


async def spool_body(chunks: AsyncIterator[bytes], sink: ThreadedSink, max_bytes: int) -> int:
    """Stream a raw body into ``sink``; raise :class:`TooLarge` past ``max_bytes``."""
    received = 0
    async for chunk in chunks:
        received += len(chunk)
        if received > max_bytes:
            raise TooLarge(max_bytes)
        await sink.feed(chunk)
    await sink.flush()
    return received


class MultipartError(ValueError):
    """The body is not a usable ``multipart/form-data`` upload (message says why)."""


@dataclass
class _Part:
    headers: dict[bytes, bytes]
    name: str | None = None
    filename: str | None = None


def multipart_boundary(content_type: str | None) -> bytes:
    """The boundary of a ``multipart/form-data`` Content-Type, or :class:`MultipartError`."""
    ctype, params = parse_options_header(content_type)
    if ctype != b"multipart/form-data":
        raise MultipartError(f"Content-Type must be multipart/form-data, got {content_type!r}")
    boundary = params.get(b"boundary")
    if not boundary:
        raise MultipartError("multipart/form-data Content-Type has no boundary")
    return boundary


async def spool_multipart_file(
    chunks: AsyncIterator[bytes], content_type: str | None, field: str,
    sink: ThreadedSink, max_bytes: int,
) -> str | None:
    """Stream the file of form field ``field`` into ``sink``; other fields are skipped.

    A small RFC 7578 splitter: part bodies are delimited by ``CRLF--boundary``, found
    with ``bytes.find`` (C speed) in each received chunk plus the few bytes kept from
    the previous one; part headers are parsed with ``python-multipart``'s
    ``parse_options_header``. (``python-multipart``'s byte-by-byte push parser ran at
    390-790 MB/s of a core on incompressible data, this splitter at about 730 MB/s of
    a heavily loaded core: see ``docs/benchmarks.md``.)

    Returns the part's ``filename`` (``None`` when absent). Raises
    :class:`MultipartError` when the body is malformed or has no such field and
    :class:`TooLarge` as soon as the file passes ``max_bytes``.
    """
    boundary = multipart_boundary(content_type)
    first = b"--" + boundary
    marker = b"\r\n--" + boundary
    keep = len(marker) + 1
    state = "preamble"
    buf = bytearray()
    part: _Part | None = None
    found = False
    filename: str | None = None
    size = other = 0

    async def emit(data: memoryview | bytes) -> None:
        nonlocal size, other
        if not data:
            return
        assert part is not None
        if part.name == field:
            size += len(data)
            if size > max_bytes:
                raise TooLarge(max_bytes)
            await sink.feed(data)
        else:
            other += len(data)
            if other > MAX_OTHER_FIELD_BYTES:
                raise MultipartError(f"form fields other than {field!r} exceed "
                                     f"{MAX_OTHER_FIELD_BYTES} bytes")

    async for chunk in chunks:
        buf += chunk
        while True:
            if state == "preamble":
                i = buf.find(first)
                if i < 0:
                    if len(buf) > MAX_PART_HEADER_BYTES:
                        raise MultipartError("no multipart boundary at the start of the body")
                    break
                if len(buf) < i + len(first) + 2:
                    break
                after = bytes(buf[i + len(first):i + len(first) + 2])
                if after == b"--":
                    state = "end"
                    break
                if after != b"\r\n":
                    raise MultipartError("malformed multipart boundary line")
                del buf[:i + len(first) + 2]
                state = "headers"
            elif state == "headers":
                i = buf.find(b"\r\n\r\n")
                if i < 0:
                    if len(buf) > MAX_PART_HEADER_BYTES:
                        raise MultipartError("a multipart part header is too long")
                    break
                part = _parse_part_headers(bytes(buf[:i]))
                del buf[:i + 4]
                if part.name == field:
                    if found:
                        raise MultipartError(f"multipart field {field!r} appears more than once")
                    found, filename = True, part.filename
                state = "body"
            elif state == "body":
                i = buf.find(marker)
                if i < 0:
                    if len(buf) > keep:
                        cut = len(buf) - keep
                        await emit(buf[:cut])
                        del buf[:cut]
                    break
                if len(buf) < i + len(marker) + 2:  # need the two bytes after the boundary
                    await emit(buf[:i])
                    del buf[:i]
                    break
                await emit(buf[:i])
                after = bytes(buf[i + len(marker):i + len(marker) + 2])
                del buf[:i + len(marker) + 2]
                if after == b"--":
                    state = "end"
                elif after == b"\r\n":
                    state = "headers"
                else:
                    raise MultipartError("malformed multipart boundary line")
            else:  # "end": the epilogue is ignored
                buf.clear()
                break
    if not found:
        raise MultipartError(f"multipart field {field!r} (the bundle archive) is missing")
    if state != "end":
        raise MultipartError("the multipart body ended before its closing boundary")
    await sink.flush()
    return filename


def _parse_part_headers(raw: bytes) -> _Part:
    headers: dict[bytes, bytes] = {}
    for line in raw.split(b"\r\n"):
        if not line:
            continue
        name, sep, value = line.partition(b":")
        if not sep:
            raise MultipartError(f"malformed multipart part header {line[:80]!r}")
        headers[name.strip().lower()] = value.strip()
    _, params = parse_options_header(headers.get(b"content-disposition", b""))
    name = params.get(b"name")
    filename = params.get(b"filename")
    return _Part(headers=headers,
                 name=name.decode("utf-8", "replace") if name is not None else None,
                 filename=filename.decode("utf-8", "replace") if filename is not None else None)
