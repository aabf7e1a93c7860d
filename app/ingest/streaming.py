"""Receive a request body to disk without holding it in memory.

:class:`ThreadedSink` hands the received chunks, joined once into 4 MiB buffers, to
writer threads, one per writer, while the event loop keeps receiving, so network,
SHA-256s and disk overlap on two cores with at most ``depth`` buffers in memory.
:func:`spool_multipart_file` streams the one file field of a
``multipart/form-data`` body through ``python-multipart``'s push parser (Starlette's
``request.form()`` would spool it too, but through its own temporary file: a second
copy on disk). The parser finds boundaries with ``bytes.find``: about 2 GB/s of a
core on incompressible data in 256 KiB chunks, far above the SHA-256 it
feeds. :func:`spool_body` does the same for a raw body (tus PATCH).
"""
from __future__ import annotations

import asyncio
import contextlib
import queue
import threading
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

BUFFER_BYTES = 4 << 20
MAX_PART_HEADER_BYTES = 16 << 10
MAX_OTHER_FIELD_BYTES = 64 << 10


class TooLarge(Exception):
    """An upload crossed its byte limit."""

    def __init__(self, limit_bytes: int):
        self.limit_bytes = limit_bytes
        super().__init__(f"upload exceeds the limit of {limit_bytes} bytes")


class ThreadedSink:
    """Feed bytes from the event loop; each ``writer`` consumes them in a thread of its own.

    The received chunks are kept as they come (bytes, or memoryviews of bytes, which
    nobody modifies) until about ``buffer_bytes`` are queued, then joined once into one
    buffer that every writer reads (see :meth:`_submit`). Every
    writer (e.g. a SHA-256, the file write) has its own thread and goes through the
    buffers in order at its own pace: ``hashlib`` and file I/O release the GIL, so the
    two cores stay busy with whichever writer has work, instead of every writer waiting
    for the slowest at each buffer. At most ``depth`` buffers are in memory: ``feed``
    waits while the slowest writer is that far behind. A writer's exception stops the
    stream and is raised by the next ``feed`` or by ``flush``.
    """

    def __init__(self, *writers: Callable[[bytes | memoryview], None],
                 buffer_bytes: int = BUFFER_BYTES, depth: int = 4):
        if not writers:
            raise ValueError("ThreadedSink needs at least one writer")
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._writers = writers
        self.buffer_bytes, self.depth = buffer_bytes, depth
        self._chunks: list[bytes | memoryview] = []
        self._size = 0
        self._queues: list[queue.SimpleQueue] = []
        self._threads: list[threading.Thread] = []
        self._done = [0] * len(writers)  # buffers each writer has finished
        self._submitted = 0
        self._error: BaseException | None = None
        self._cancelled = False
        self._progress: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def feed(self, data: bytes | memoryview) -> None:
        """Queue ``data`` (not copied: it must not change afterwards)."""
        if isinstance(data, bytearray):  # mutable: the caller may reuse it
            data = bytes(data)
        self._chunks.append(data)
        self._size += len(data)
        if self._size >= self.buffer_bytes:
            await self._submit()

    def _start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._progress = asyncio.Event()
        for i, w in enumerate(self._writers):
            q: queue.SimpleQueue = queue.SimpleQueue()
            t = threading.Thread(target=self._run, args=(i, w, q), daemon=True,
                                 name=f"ingest-sink-{i}")
            self._queues.append(q)
            self._threads.append(t)
            t.start()

    def _run(self, i: int, writer: Callable, q: queue.SimpleQueue) -> None:
        while (data := q.get()) is not None:
            if self._error is None and not self._cancelled:
                try:
                    writer(data)
                except BaseException as exc:  # noqa: BLE001 - raised by feed/flush
                    self._error = exc
            self._done[i] += 1
            assert self._loop is not None and self._progress is not None
            with contextlib.suppress(RuntimeError):  # the loop is closed: nobody is waiting
                self._loop.call_soon_threadsafe(self._progress.set)

    async def _wait(self, behind: int) -> None:
        """Until the slowest writer is at most ``behind`` buffers behind (or failed)."""
        assert self._progress is not None
        while self._submitted - min(self._done) > behind and self._error is None:
            self._progress.clear()
            if self._submitted - min(self._done) <= behind:
                break
            await self._progress.wait()
        if self._error is not None:
            error, self._error = self._error, None
            self._cancelled = True
            self._stop()
            raise error

    async def _submit(self) -> None:
        if not self._threads:
            self._start()
        await self._wait(self.depth - 1)
        if self._chunks:
            chunks, self._chunks, self._size = self._chunks, [], 0
            # One copy into one object: each writer then makes one call per buffer, and a
            # SHA-256 releases the GIL for a whole 4 MiB instead of for each 64 KiB chunk
            # (a thread that gives the GIL back that often waits up to the 5 ms switch
            # interval to get it again while the event loop runs Python).
            data = chunks[0] if len(chunks) == 1 else b"".join(chunks)
            self._submitted += 1
            for q in self._queues:
                q.put(data)

    def _stop(self) -> None:
        for q in self._queues:
            q.put(None)
        self._queues = []

    async def flush(self) -> None:
        """Write what is buffered and wait for every writer to finish it all."""
        await self._submit()
        await self._wait(0)
        self._stop()

    async def abandon(self) -> None:
        """Drop what is buffered; wait for running writes so files can be removed safely."""
        self._chunks, self._size = [], 0
        self._cancelled = True
        if self._threads:
            with contextlib.suppress(Exception):
                await self._wait(0)
            self._stop()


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


class _FieldCollector:
    """The parser's callbacks: the data of form field ``field`` queued in ``pending`` (as
    views, no copy), other fields counted and dropped."""

    def __init__(self, field: str, max_bytes: int):
        self.field, self.max_bytes = field, max_bytes
        self.part = _Part(headers={})
        self.found = self.ended = False
        self.filename: str | None = None
        self.size = self.other = 0
        self.pending: list[memoryview] = []
        self._header_field = bytearray()
        self._header_value = bytearray()

    def on_part_begin(self) -> None:
        self.part = _Part(headers={})

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_field.extend(data[start:end])

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value.extend(data[start:end])
        if len(self._header_value) > MAX_PART_HEADER_BYTES:
            raise MultipartError("a multipart part header is too long")

    def on_header_end(self) -> None:
        self.part.headers[bytes(self._header_field).lower()] = bytes(self._header_value)
        self._header_field.clear()
        self._header_value.clear()

    def on_headers_finished(self) -> None:
        part = self.part
        _, params = parse_options_header(part.headers.get(b"content-disposition", b""))
        name = params.get(b"name")
        part.name = name.decode("utf-8", "replace") if name is not None else None
        filename = params.get(b"filename")
        part.filename = filename.decode("utf-8", "replace") if filename is not None else None
        if part.name == self.field:
            if self.found:
                raise MultipartError(f"multipart field {self.field!r} appears more than once")
            self.found = True
            self.filename = part.filename

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        n = end - start
        if self.part.name == self.field:
            self.size += n
            if self.size > self.max_bytes:
                raise TooLarge(self.max_bytes)
            self.pending.append(memoryview(data)[start:end])
        else:
            self.other += n
            if self.other > MAX_OTHER_FIELD_BYTES:
                raise MultipartError(f"form fields other than {self.field!r} exceed "
                                     f"{MAX_OTHER_FIELD_BYTES} bytes")

    def on_end(self) -> None:
        self.ended = True


async def spool_multipart_file(
    chunks: AsyncIterator[bytes], content_type: str | None, field: str,
    sink: ThreadedSink, max_bytes: int,
) -> str | None:
    """Stream the file of form field ``field`` into ``sink``; other fields are skipped.

    The part data the parser hands over is queued and fed to ``sink`` after each
    ``write`` (the callbacks cannot await). Returns the part's ``filename`` (``None`` when
    absent). Raises :class:`MultipartError` when the body is malformed or has no such field and
    :class:`TooLarge` as soon as the file passes ``max_bytes``.
    """
    boundary = multipart_boundary(content_type)
    collector = _FieldCollector(field, max_bytes)
    parser = MultipartParser(boundary, {
        "on_end": collector.on_end, "on_part_begin": collector.on_part_begin,
        "on_header_field": collector.on_header_field,
        "on_header_value": collector.on_header_value, "on_header_end": collector.on_header_end,
        "on_headers_finished": collector.on_headers_finished,
        "on_part_data": collector.on_part_data,
    })
    try:
        async for chunk in chunks:
            parser.write(chunk)
            for piece in collector.pending:
                await sink.feed(piece)
            collector.pending.clear()
        parser.finalize()
    except MultipartParseError as exc:
        raise MultipartError(f"malformed multipart body: {exc}") from exc
    if not collector.found:
        raise MultipartError(f"multipart field {field!r} (the bundle archive) is missing")
    if not collector.ended:
        raise MultipartError("the multipart body ended before its closing boundary")
    await sink.flush()
    return collector.filename
