"""One PATCH body into upload parts (:func:`part_writer`), and a finished upload's parts
back into one archive on this host's scratch (:func:`assemble`).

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
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from email.utils import format_datetime
from pathlib import Path
from typing import Any

from app.ingest.tus.protocol import CHECKSUM_ALGORITHMS, TUS_VERSION
from app.ingest.tus.state import PartRef, current_offset, new_part_key
from app.models import Upload, UploadPart
from app.store import ObjectStore
from app.store.base import DamagedObject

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


def assemble(store: ObjectStore, parts: list[UploadPart], length: int, dest: Path,
             on_chunk: Callable[[bytes], Any] | None = None) -> str:
    """Write the upload's parts in order into the new file ``dest``; its SHA-256.

    Every part is verified against its recorded SHA-256 as it is read; the parts must
    tile ``[0, length)`` exactly.
    """
    bundle = hashlib.sha256()
    expected = 0
    with open(dest, "xb") as out:
        for part in parts:
            if part.offset != expected:
                raise DamagedObject(f"upload parts leave a gap at byte {expected}")
            digest, size = hashlib.sha256(), 0
            for chunk in store.part_chunks(part.key):
                digest.update(chunk)
                bundle.update(chunk)
                out.write(chunk)
                size += len(chunk)
                if on_chunk is not None:
                    on_chunk(chunk)
            if size != part.size or digest.hexdigest() != part.sha256:
                raise DamagedObject(f"upload part at byte {part.offset} is damaged in the store")
            expected += size
    if expected != length:
        raise DamagedObject(f"upload parts hold {expected} of {length} bytes")
    return bundle.hexdigest()
