"""Receive a request body to disk without holding it in memory.

:class:`ThreadedSink` double-buffers: while one buffer (``buffer_bytes``, 4 MiB) is
being hashed and written in a worker thread, the event loop keeps receiving into the
next one, so network, SHA-256 and disk overlap on two cores and at most two buffers
are in memory. :func:`spool_multipart_file` streams the one file field of a
``multipart/form-data`` body through ``python-multipart``'s push parser (Starlette's
``request.form()`` would spool it too, but through its own temporary file: a second
copy on disk). The parser finds boundaries with ``bytes.find``: about 2 GB/s of a
core on incompressible data in 256 KiB chunks, far above the SHA-256 it
feeds. :func:`spool_body` does the same for a raw body (tus PATCH).
"""
from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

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

    The part data the parser hands over is queued and fed to ``sink`` after each
    ``write`` (the callbacks cannot await). Returns the part's ``filename`` (``None`` when absent). Raises
    :class:`MultipartError` when the body is malformed or has no such field and
    :class:`TooLarge` as soon as the file passes ``max_bytes``.
    """
    boundary = multipart_boundary(content_type)
    state: dict[str, object] = {"part": None, "found": False, "size": 0, "other": 0,
                                "ended": False, "filename": None}
    pending: list[bytes] = []
    header_field = bytearray()
    header_value = bytearray()

    def on_part_begin() -> None:
        state["part"] = _Part(headers={})

    def on_header_field(data: bytes, start: int, end: int) -> None:
        header_field.extend(data[start:end])

    def on_header_value(data: bytes, start: int, end: int) -> None:
        header_value.extend(data[start:end])
        if len(header_value) > MAX_PART_HEADER_BYTES:
            raise MultipartError("a multipart part header is too long")

    def on_header_end() -> None:
        part = state["part"]
        assert isinstance(part, _Part)
        part.headers[bytes(header_field).lower()] = bytes(header_value)
        header_field.clear()
        header_value.clear()

    def on_headers_finished() -> None:
        part = state["part"]
        assert isinstance(part, _Part)
        _, params = parse_options_header(part.headers.get(b"content-disposition", b""))
        name = params.get(b"name")
        part.name = name.decode("utf-8", "replace") if name is not None else None
        filename = params.get(b"filename")
        part.filename = filename.decode("utf-8", "replace") if filename is not None else None
        if part.name == field:
            if state["found"]:
                raise MultipartError(f"multipart field {field!r} appears more than once")
            state["found"] = True
            state["filename"] = part.filename

    def on_part_data(data: bytes, start: int, end: int) -> None:
        part = state["part"]
        assert isinstance(part, _Part)
        n = end - start
        if part.name == field:
            size = int(state["size"]) + n  # type: ignore[call-overload]
            if size > max_bytes:
                raise TooLarge(max_bytes)
            state["size"] = size
            pending.append(data[start:end])
        else:
            other = int(state["other"]) + n  # type: ignore[call-overload]
            if other > MAX_OTHER_FIELD_BYTES:
                raise MultipartError(f"form fields other than {field!r} exceed "
                                     f"{MAX_OTHER_FIELD_BYTES} bytes")
            state["other"] = other

    def on_end() -> None:
        state["ended"] = True

    parser = MultipartParser(boundary, {
        "on_end": on_end,
        "on_part_begin": on_part_begin, "on_header_field": on_header_field,
        "on_header_value": on_header_value, "on_header_end": on_header_end,
        "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
    })
    try:
        async for chunk in chunks:
            parser.write(chunk)
            for piece in pending:
                await sink.feed(piece)
            pending.clear()
        parser.finalize()
    except MultipartParseError as exc:
        raise MultipartError(f"malformed multipart body: {exc}") from exc
    if not state["found"]:
        raise MultipartError(f"multipart field {field!r} (the bundle archive) is missing")
    if not state["ended"]:
        raise MultipartError("the multipart body ended before its closing boundary")
    await sink.flush()
    filename = state.get("filename")
    return filename if isinstance(filename, str) else None
