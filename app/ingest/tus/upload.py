"""One PATCH body into upload parts (:func:`part_writer`), and a finished upload's parts
read back as one archive (:class:`PartsReader`) and extracted as they are read, or
first assembled into one file on this host's scratch (:class:`UploadedParts`).

A body whose size and SHA-256 the client announces (``Content-Length`` and
``Upload-Checksum: sha256``, as ``tremor upload`` sends every chunk) is streamed into
one part as it arrives (:class:`StreamedPartWriter`). Any other body is cut into
segments of at most :data:`SEGMENT_BYTES` (:class:`PartWriter`); each goes to the
object store as a part of its own, with its SHA-256 (verified by the store on write),
while the next segment arrives. The parts are committed together once the whole body
is in and its ``Upload-Checksum`` (if any) matched; a body cut off by the client is
committed as far as it arrived (unless it carried a checksum, which then cannot be
verified). A segment is kept as the views of the received buffers it spans and written
into its part piece by piece (:meth:`~app.store.base.ObjectStore.open_part`), never
joined into one more copy. Memory per PATCH: the segment arriving, the one being
stored, and the sink's buffers.
"""
from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from email.utils import format_datetime
from pathlib import Path

from app.ingest.archive import (
    FORMAT_HEAD_BYTES,
    ArchiveLimits,
    Extraction,
    detect_format_of,
    extract_archive,
    extract_tar_stream,
)
from app.ingest.service import BundleSource
from app.ingest.tus.protocol import CHECKSUM_ALGORITHMS, TUS_VERSION
from app.ingest.tus.state import PartRef, current_offset, new_part_key
from app.models import Upload, UploadPart
from app.store import ObjectStore
from app.store.base import CHUNK_BYTES, DamagedObject
from app.store.scratch import Scratch

#: The largest part one PATCH writes (the rest of its body goes into further parts).
SEGMENT_BYTES = 16 << 20
#: The largest PATCH body streamed into one part (S3 takes at most 5 GiB in one PUT).
STREAMED_PART_MAX_BYTES = 4 << 30


def upload_headers(upload: Upload, offset: int | None = None) -> dict[str, str]:
    """The headers every answer about an upload carries (and its session once known)."""
    headers = {"Tus-Resumable": TUS_VERSION,
               "Upload-Offset": str(current_offset(upload) if offset is None else offset),
               "Upload-Length": str(upload.length), "Cache-Control": "no-store",
               "Upload-Expires": format_datetime(upload.expires_at, usegmt=True)}
    if upload.metadata_header:
        headers["Upload-Metadata"] = upload.metadata_header
    if upload.session_id is not None:
        headers["Tremor-Session-Id"] = str(upload.session_id)
        headers["Tremor-Duplicate"] = "true" if upload.duplicate else "false"
    if upload.sha256:
        headers["Tremor-Bundle-Sha256"] = upload.sha256
    return headers


class PartWriter:
    """The writer jobs of one PATCH body: the chunk checksum, and the segments into parts.

    Runs in :class:`~app.ingest.streaming.ThreadedSink`'s threads; a store error is
    raised by the sink's next ``feed`` or ``flush``.
    """

    def __init__(self, store: ObjectStore, upload_id: str, start: int,
                 checksum: tuple[str, bytes] | None):
        self.store, self.upload_id, self.start = store, upload_id, start
        self.checksum = checksum
        self.chunk_hash = CHECKSUM_ALGORITHMS[checksum[0]]() if checksum else None
        self.parts: list[PartRef] = []
        self._segment: list[bytes | memoryview] = []
        self._segment_bytes = 0
        self._segment_hash = hashlib.sha256()
        self._position = start
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="tus-part")
        self._pending: Future | None = None
        self._lock = threading.Lock()

    def writers(self) -> list[Callable[[bytes | memoryview], None]]:
        jobs: list[Callable[[bytes | memoryview], None]] = [self._append]
        if self.chunk_hash is not None:
            jobs.append(self.chunk_hash.update)
        return jobs

    def _append(self, data: bytes | memoryview) -> None:
        view = memoryview(data)
        while view:
            take = min(len(view), SEGMENT_BYTES - self._segment_bytes)
            piece = view[:take]
            self._segment.append(piece)
            self._segment_hash.update(piece)
            self._segment_bytes += take
            view = view[take:]
            if self._segment_bytes == SEGMENT_BYTES:
                self._cut()

    def _cut(self) -> None:
        """Send the segment as a part (after the previous one is stored)."""
        if not self._segment_bytes:
            return
        self._wait()  # the previous part stored first: at most two segments in memory
        ref = PartRef(self._position, self._segment_bytes, self._segment_hash.hexdigest(),
                      new_part_key(self.upload_id, self._position))
        pieces = self._segment
        self._position += self._segment_bytes
        self._segment, self._segment_bytes = [], 0
        self._segment_hash = hashlib.sha256()
        self._pending = self._pool.submit(self._put, ref, pieces)

    def _put(self, ref: PartRef, pieces: list[bytes | memoryview]) -> None:
        """The segment's pieces (views of the received buffers) into one part, never
        joined into one more copy."""
        stream = self.store.open_part(ref.key, ref.size, ref.sha256)
        try:
            for piece in pieces:
                stream.write(piece)
        except BaseException:
            stream.abort()
            raise
        stream.close()
        with self._lock:
            self.parts.append(ref)

    def _wait(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def finish(self) -> None:
        """The body is in: its last segment stored too (blocking)."""
        try:
            self._cut()
            self._wait()
        finally:
            self._pool.shutdown(wait=True)

    def mismatch(self) -> bool:
        """The chunk's checksum was given and does not match what arrived."""
        return (self.checksum is not None and self.chunk_hash is not None
                and self.chunk_hash.digest() != self.checksum[1])

    def discard(self) -> None:
        """Nothing of this PATCH is kept: the parts it stored stay unreferenced and go
        with the upload (its prefix is deleted when it ends)."""
        self._pool.shutdown(wait=True)
        self.parts = []

    @property
    def received(self) -> int:
        return self._position - self.start + self._segment_bytes


class StreamedPartWriter:
    """A PATCH body with a ``sha256`` ``Upload-Checksum`` and a ``Content-Length``: one
    part whose digest is known before its bytes, so each buffer goes on to the store as
    it arrives (:meth:`~app.store.base.ObjectStore.open_part`): no segment is held in
    memory, and the body is hashed once (the checksum, which is also the part's
    SHA-256; the store verifies it again on write). Same interface as
    :class:`PartWriter`; a body that ends early is dropped whole (its checksum cannot be
    verified), as :class:`PartWriter` drops a checksummed one.
    """

    def __init__(self, store: ObjectStore, upload_id: str, start: int, size: int,
                 checksum: tuple[str, bytes]):
        assert checksum[0] == "sha256"
        self.checksum, self.start = checksum, start
        self.ref = PartRef(start, size, checksum[1].hex(), new_part_key(upload_id, start))
        self.chunk_hash = hashlib.sha256()
        self.parts: list[PartRef] = []
        self._stream = store.open_part(self.ref.key, size, self.ref.sha256)
        self._open = True
        self._received = 0

    def writers(self) -> list[Callable[[bytes | memoryview], None]]:
        return [self._write, self.chunk_hash.update]

    def _write(self, data: bytes | memoryview) -> None:
        self._stream.write(data)
        self._received += len(data)

    def finish(self) -> None:
        """The body is in: the part stored (blocking); not kept if the checksum differs."""
        self._open = False
        try:
            self._stream.close()
        except DamagedObject:
            if not self.mismatch():  # the store's own check failed: the bytes changed
                raise
            return
        if not self.mismatch():
            self.parts = [self.ref]

    def mismatch(self) -> bool:
        return self.chunk_hash.digest() != self.checksum[1]

    def discard(self) -> None:
        if self._open:
            self._open = False
            self._stream.abort()
        self.parts = []

    @property
    def received(self) -> int:
        return self._received


def part_writer(store: ObjectStore, upload_id: str, start: int, body_bytes: int | None,
                room_bytes: int, checksum: tuple[str, bytes] | None
                ) -> PartWriter | StreamedPartWriter:
    """The writer of one PATCH body: streamed into one part when its size and SHA-256 are
    announced (``Content-Length``, ``Upload-Checksum: sha256``) and it fits the
    ``room_bytes`` left in the upload and one part, else cut into segments."""
    if (checksum is not None and checksum[0] == "sha256" and body_bytes is not None
            and 0 < body_bytes <= min(room_bytes, STREAMED_PART_MAX_BYTES)):
        return StreamedPartWriter(store, upload_id, start, body_bytes, checksum)
    return PartWriter(store, upload_id, start, checksum)


class PartsReader:
    """An upload's parts read in order from the object store as one stream (``read``),
    each verified against its recorded size and SHA-256 as its last byte is read, the
    whole hashed on the way (:meth:`hexdigest`, the archive's SHA-256).

    The parts must tile ``[0, length)`` exactly. :class:`DamagedObject` is raised by the
    ``read`` that reaches the end of a part whose bytes do not match, or a gap; so bytes
    of a damaged part may have been returned before it is found out: the caller keeps
    nothing it read until the stream ended cleanly (:meth:`drain`).
    """

    def __init__(self, store: ObjectStore, parts: list[UploadPart], length: int):
        self._store, self._parts, self.length = store, list(parts), length
        self._whole = hashlib.sha256()
        self._next = 0  # index of the next part to open
        self._chunks: Iterator[bytes] | None = None
        self._part: UploadPart | None = None
        self._part_hash = hashlib.sha256()
        self._part_bytes = 0
        self._expected = 0  # offset of the next part
        self._pending = memoryview(b"")
        self.ended = False  # every part read and verified
        self._closed = False

    def _open_next(self) -> bool:
        """The next part's chunks; ``False`` when every part was read."""
        if self._next == len(self._parts):
            if self._expected != self.length:
                raise DamagedObject(f"upload parts hold {self._expected} of {self.length} bytes")
            return False
        part = self._parts[self._next]
        if part.offset != self._expected:
            raise DamagedObject(f"upload parts leave a gap at byte {self._expected}")
        self._next += 1
        self._part, self._part_hash, self._part_bytes = part, hashlib.sha256(), 0
        self._chunks = iter(self._store.part_chunks(part.key))
        return True

    def _close_part(self) -> None:
        part = self._part
        assert part is not None
        if self._part_bytes != part.size or self._part_hash.hexdigest() != part.sha256:
            raise DamagedObject(f"upload part at byte {part.offset} is damaged in the store")
        self._expected += part.size
        self._part, self._chunks = None, None

    def _fill(self) -> bool:
        """The next chunk into ``_pending``; ``False`` at the end of the last part."""
        while True:
            if self._chunks is None and not self._open_next():
                self.ended = True
                return False
            assert self._chunks is not None
            chunk = next(self._chunks, None)
            if chunk is None:
                self._close_part()
                continue
            if not chunk:
                continue
            self._part_hash.update(chunk)
            self._whole.update(chunk)
            self._part_bytes += len(chunk)
            self._pending = memoryview(chunk)
            return True

    def read(self, n: int = -1) -> bytes:
        """At most ``n`` bytes (fewer only at the end); ``b""`` once every part was read."""
        if n is None or n < 0:
            n = self.length
        out: list[memoryview] = []
        got = 0
        while got < n:
            if not self._pending and (self.ended or self._closed or not self._fill()):
                break
            take = self._pending[:n - got]
            self._pending = self._pending[len(take):]
            out.append(take)
            got += len(take)
        return b"".join(out)

    def drain(self) -> None:
        """Read (and verify) the rest: after it, :meth:`hexdigest` is the archive's."""
        if self._closed:
            raise ValueError("the parts reader was closed")
        while self._pending or (not self.ended and self._fill()):
            self._pending = memoryview(b"")

    def close(self) -> None:
        """Stop reading: the part being read is closed (its connection released)."""
        close = getattr(self._chunks, "close", None)
        if close is not None:
            close()
        self._chunks, self._pending, self._closed = None, memoryview(b""), True

    def hexdigest(self) -> str:
        """The SHA-256 of every part, in order (only once :meth:`drain` returned)."""
        if not self.ended or self._pending:
            raise ValueError("the parts were not read to their end")
        return self._whole.hexdigest()


class UploadedParts(BundleSource):
    """A finished upload's parts as the archive to ingest, read once from the store.

    A tar or tar.gz is extracted as its parts are read (:func:`extract_tar_stream`): no
    archive is written on this host. A zip needs its central directory, at the end, so
    its parts are first assembled into one file on this host's scratch (removed once
    extracted); so is anything else, which the extraction then refuses. The archive's
    SHA-256 comes from that same read (the rest after the archive's end is read too).
    """

    def __init__(self, store: ObjectStore, parts: list[UploadPart], length: int,
                 scratch: Scratch):
        self.store, self.parts, self.size_bytes, self.scratch = store, parts, length, scratch
        self._sha256: str | None = None

    def known_sha256(self) -> None:
        return None

    @property
    def sha256(self) -> str:
        if self._sha256 is None:
            raise ValueError("the upload's parts were not read yet")
        return self._sha256

    def extract(self, dest: Path, limits: ArchiveLimits) -> Extraction:
        reader = PartsReader(self.store, self.parts, self.size_bytes)
        try:
            head = reader.read(FORMAT_HEAD_BYTES)
            fmt = detect_format_of(head)
            if fmt == "tar" or fmt == "tar.gz":
                extraction = extract_tar_stream(_Prefixed(head, reader), fmt, dest,
                                                self.size_bytes, limits)
            else:
                extraction = self._extract_assembled(head, reader, dest, limits)
            reader.drain()
        finally:
            reader.close()
        self._sha256 = reader.hexdigest()
        return extraction

    def _extract_assembled(self, head: bytes, reader: PartsReader, dest: Path,
                           limits: ArchiveLimits) -> Extraction:
        archive = self.scratch.new_file_path(".upload")
        try:
            with open(archive, "xb") as out:
                out.write(head)
                while chunk := reader.read(CHUNK_BYTES):
                    out.write(chunk)
            return extract_archive(archive, dest, limits)
        finally:
            self.scratch.remove(archive)


class _Prefixed:
    """``head`` (already read from ``rest``), then the rest: a stream's ``read``."""

    def __init__(self, head: bytes, rest: PartsReader):
        self._head, self._rest = memoryview(head), rest

    def read(self, n: int = -1) -> bytes:
        if not self._head:
            return self._rest.read(n)
        if n is None or n < 0 or n >= len(self._head):
            out = bytes(self._head)
            self._head = memoryview(b"")
            more = self._rest.read(-1 if n is None or n < 0 else n - len(out))
            return out + more
        out = bytes(self._head[:n])
        self._head = self._head[n:]
        return out
