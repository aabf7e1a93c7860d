"""What every object store is: content-addressed objects, upload parts, and its errors.

An **object** is a file of a stored bundle (or a backup's copy of one), named by the
lowercase hex SHA-256 of its bytes (``objects/ab/cdef…``). Identical content is stored
once. A backend verifies the SHA-256 when it writes an object (the bytes it keeps are the
bytes the name says) and when it reads one back (:class:`DamagedObject` otherwise).

An **upload part** is a piece of a resumable upload in progress (``uploads/<id>/…``),
written once by whichever API replica received it and read back in order by whichever
replica receives the last byte. Its SHA-256 is given with it and verified on write.

Errors: :class:`StoreUnavailable` (the store cannot be reached or answers 5xx: retry
later; the API answers 503 with ``Retry-After``), :class:`StoreMisconfigured` (wrong
bucket, credentials or permissions: one line saying which, at start-up),
:class:`MissingObject` and :class:`DamagedObject` (no retry helps).
"""
from __future__ import annotations

import hashlib
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from app.analysis.io.manifest import SHA256_RE
from app.core.errors import AppError

CHUNK_BYTES = 1 << 20
#: Seconds a client is asked to wait after a 503 for an unreachable store.
RETRY_AFTER_S = 10


class StoreError(Exception):
    """The object store refused an operation (the message says which and why)."""


class StoreUnavailable(AppError):
    """The object store cannot be reached now (connection refused, timeout, 5xx)."""

    status, title = 503, "Service Unavailable"

    def __init__(self, detail: str):
        self.reason = detail
        super().__init__(f"the object store is unavailable ({detail}); nothing was kept, "
                         "retry later", headers={"Retry-After": str(RETRY_AFTER_S)})


class StoreMisconfigured(StoreError):
    """A configured store is not usable as configured (bucket, credentials, permission)."""


class MissingObject(StoreError):
    """No object of this SHA-256 is stored."""


class DamagedObject(StoreError):
    """The stored bytes no longer hash to the object's name."""


def check_name(sha256: str) -> str:
    if not SHA256_RE.match(sha256):
        raise ValueError(f"not a lowercase SHA-256 hex digest: {sha256!r}")
    return sha256


def object_key(sha256: str) -> str:
    """``objects/ab/cdef…``: the object's path in the store (a file or an S3 key)."""
    check_name(sha256)
    return f"objects/{sha256[:2]}/{sha256[2:]}"


def part_prefix(upload_id: str) -> str:
    return f"uploads/{upload_id}/"


@dataclass
class CreatedObjects:
    """Objects one request added to the store, to be removed if its transaction fails."""

    store: ObjectStore | None = None
    names: list[str] = field(default_factory=list)

    def discard(self) -> None:
        """Remove every object this request created (best effort, idempotent: an object
        the store cannot delete now stays, unreferenced, and ``tremor check`` lists it)."""
        while self.names:
            name = self.names.pop()
            if self.store is None:
                continue
            try:
                self.store.delete(name)
            except StoreUnavailable:  # the store is away: the others would fail the same
                self.names.clear()
            except (StoreError, OSError):
                pass

    def forget(self) -> None:
        """The transaction committed: the objects are now owned by their rows."""
        self.names.clear()


class ObjectStore(ABC):
    """A place for objects and upload parts (local folder or S3 bucket)."""

    #: Where, in words, for messages: ``folder /srv/data`` or ``s3://bucket/prefix at …``.
    description: str
    #: :meth:`put_file` keeps the very scratch file (linked into the store's folder), so
    #: writing it back to disk early pays off; a remote store only reads it once.
    keeps_scratch_files: bool = False

    # -- objects -------------------------------------------------------------------------
    @abstractmethod
    def exists(self, sha256: str) -> bool: ...

    @abstractmethod
    def put_file(self, src: Path, sha256: str, created: CreatedObjects, *,
                 hashed: bool = False) -> bool:
        """Store the local file ``src`` as object ``sha256``, verified on write.

        ``src`` is consumed either way (a scratch file). Returns ``True`` when the object
        is new (recorded in ``created``), ``False`` when identical content was already
        stored. Raises :class:`DamagedObject` if ``src`` does not hash to ``sha256``.
        ``hashed``: the caller has just computed ``sha256`` from this very file (the
        bundle check does), so a local store, which keeps this very file, need not read
        it again; a remote store verifies what it received whatever ``hashed`` says.
        """

    @abstractmethod
    def chunks(self, sha256: str) -> Iterator[bytes]:
        """The object's bytes (unverified: :meth:`get_file` and :func:`verified_chunks`
        verify). Raises :class:`MissingObject`."""

    @abstractmethod
    def objects(self) -> Iterator[tuple[str, int]]:
        """``(sha256, size)`` of every object, sorted by name; other keys are skipped."""

    @abstractmethod
    def delete(self, sha256: str) -> None: ...

    def stray_files(self) -> list[str]:
        """Keys under ``objects/`` not named as an object (for ``tremor check``)."""
        return []

    def get_file(self, sha256: str, dest: Path, *, mode: int = 0o600) -> int:
        """Copy object ``sha256`` into the new file ``dest`` (created with ``mode``),
        verified on read; its size. On :class:`DamagedObject` or :class:`MissingObject`
        ``dest`` is removed."""
        size = 0
        fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)  # not ours if it exists
        try:
            with open(fd, "wb") as out:
                for chunk in verified_chunks(self, sha256):
                    out.write(chunk)
                    size += len(chunk)
        except BaseException:
            dest.unlink(missing_ok=True)
            raise
        return size

    # -- upload parts --------------------------------------------------------------------
    @abstractmethod
    def put_part(self, key: str, data: bytes | bytearray | memoryview, sha256: str) -> None:
        """Write an upload part (``uploads/<id>/…``), verified on write against ``sha256``."""

    @abstractmethod
    def open_part(self, key: str, size: int, sha256: str) -> PartStream:
        """An upload part of ``size`` bytes whose SHA-256 is known before its bytes (a
        tus chunk with a ``sha256`` ``Upload-Checksum``), written as the bytes arrive:
        no whole part in memory. Verified on write against ``sha256`` as
        :meth:`put_part` is (:meth:`PartStream.close` raises :class:`DamagedObject`)."""

    @abstractmethod
    def part_chunks(self, key: str) -> Iterator[bytes]:
        """The bytes of an upload part."""

    @abstractmethod
    def delete_parts(self, upload_id: str) -> None:
        """Every part of the upload, gone (idempotent)."""

    # -- health --------------------------------------------------------------------------
    @abstractmethod
    def check(self) -> None:
        """Write, read back and delete a probe: raises :class:`StoreMisconfigured` (one
        line naming what is wrong) or :class:`StoreUnavailable`."""


class PartStream(ABC):
    """An upload part being written (:meth:`ObjectStore.open_part`), from one thread.

    ``write`` takes the bytes in order (it may block while the store catches up);
    ``close`` stores the part once exactly ``size`` bytes were written, and raises what
    went wrong (:class:`StoreUnavailable`, :class:`DamagedObject`, ...); ``abort``
    drops it: nothing of it is kept. After either, the stream is finished."""

    @abstractmethod
    def write(self, data: bytes | memoryview) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def abort(self) -> None: ...


def verified_chunks(store: ObjectStore, sha256: str) -> Iterator[bytes]:
    """The object's bytes; the last chunk is yielded only once they hash to its name."""
    digest = hashlib.sha256()
    pending = b""
    for chunk in store.chunks(sha256):
        if pending:
            yield pending
        digest.update(chunk)
        pending = chunk
    if digest.hexdigest() != sha256:
        raise DamagedObject(f"object {sha256} is damaged: its content has SHA-256 "
                            f"{digest.hexdigest()}")
    if pending:
        yield pending
