"""``ingest_bundle`` / ``ingest_source``: from an uploaded archive (a file on disk, or a
tus upload's parts read from the object store: a :class:`BundleSource`) to a stored,
queued session.

The order matters:

1. **Same archive.** If this station already uploaded these very bytes (the archive's
   SHA-256), the existing session is returned (``duplicate=True``) and nothing else
   happens; a source whose SHA-256 is only known once it was read (an upload's parts,
   hashed while they are extracted) is looked up right after the extraction. (Another
   station's session is never revealed: its upload goes on to validation, which refuses
   the foreign ``station_id``.)
2. **Validation, all of it, before anything is kept.** Safe extraction into a scratch
   folder (:mod:`app.ingest.archive`), then the readers' complete bundle check
   (:func:`app.analysis.io.bundle.check_bundle`) with the uploading station's id. Any
   problem raises :class:`BundleRejected` (422, every problem listed); the scratch
   folder is removed, no row is added.
3. **Same recording.** A session is identified by its content, not by the archive's
   bytes: :func:`app.analysis.io.hashing.content_sha256` over the manifest and every
   file it lists. The same recording sent as zip, tar, tar.gz or packed from a
   directory is the existing session (``duplicate=True``); nothing is stored again.
4. **One transaction.** Patient get-or-create (the station's site, the manifest's
   ``external_id``), the session row (``queued``), one stored-file row per bundle file,
   the audit event. Files go into the object store (:mod:`app.store`, verified by
   SHA-256 on write) *before* the commit; those this request created are removed again
   if the transaction rolls back (disk full, database or object store away half-way,
   commit failure): no session names a file that is not stored.
5. **Hand-off after commit.** :func:`app.pipeline.handoff.hand_off` is registered
   with :func:`app.core.db.after_commit`, so a rolled-back upload is never processed
   and a worker never looks for a row that is not committed yet.

The service flushes, never commits: the caller's unit of work
(:func:`app.core.db.session_scope`, the API's ``get_db``) does.
"""
from __future__ import annotations

import errno
import json
import logging
import os
import threading
from abc import ABC, abstractmethod
from pathlib import Path

from fastapi import Request
from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.analysis.errors import Problem
from app.analysis.io.hashing import content_sha256, sha256_file
from app.analysis.io.manifest import Manifest
from app.auth.principal import Principal
from app.core.config import Settings, get_settings
from app.core.db import after_commit, after_rollback
from app.core.errors import AppError, UnprocessableContent
from app.ingest.archive import ArchiveLimits, ExtractedFile, Extraction, extract_archive
from app.models import (
    Outcome,
    RecordingSession,
    Station,
    StoredFile,
)
from app.patients.service import get_or_create_patient
from app.pipeline.handoff import hand_off
from app.sessions.lifecycle import new_session
from app.store import CreatedObjects, open_store
from app.store.scratch import Scratch

log = logging.getLogger(__name__)

UPLOAD_ACTION = "session.upload"


class BundleRejected(UnprocessableContent):
    """The bundle is invalid; ``errors`` names every problem (path in bundle + message)."""

    def __init__(self, problems: list[Problem]):
        super().__init__(f"the bundle is invalid: {len(problems)} problem(s) found",
                         errors=problems)
        self.problems = problems


class InsufficientStorage(AppError):
    """The data folder is full: the upload is refused and nothing is kept (retry later)."""

    status, title = 507, "Insufficient Storage"


def storage_full(exc: OSError) -> InsufficientStorage | None:
    """The 507 to answer when ``exc`` says the disk (or quota) is full, else ``None``."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return InsufficientStorage("the data folder is full; nothing was kept, "
                                   "retry the upload later")
    return None


def archive_limits(settings: Settings) -> ArchiveLimits:
    """The archive bounds configured by ``TREMOR_MAX_ENTRIES`` etc."""
    return ArchiveLimits(max_entries=settings.max_entries,
                         max_total_bytes=settings.max_uncompressed_bytes,
                         max_ratio=settings.max_ratio)


def _station_principal(station: Station):
    return Principal.of_station(station)


def _find_duplicate(db: Session, sha256: str) -> RecordingSession | None:
    return db.scalar(select(RecordingSession).where(RecordingSession.bundle_sha256 == sha256))


def find_by_content(db: Session, content: str) -> RecordingSession | None:
    """The session holding the recording whose content identity is ``content``."""
    return db.scalar(select(RecordingSession).where(RecordingSession.content_sha256 == content))


def _same_recording(db: Session, station: Station, content: str) -> RecordingSession | None:
    """This station's session of the same recording, if any (another station's never)."""
    existing = find_by_content(db, content)
    return existing if existing is not None and existing.station_id == station.id else None


def _flush_files(root: Path, files: list[ExtractedFile]) -> None:
    """fsync every extracted file (best effort: a local store's ``put_file`` fsyncs again)."""
    for f in files:
        try:
            fd = os.open(root / f.path, os.O_RDONLY)
        except OSError:
            continue
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)


class BundleSource(ABC):
    """An uploaded archive as :func:`ingest_source` takes it: a file on this host's
    scratch (:class:`ArchiveFile`), or read once from where the upload left it (a tus
    upload's parts in the object store, :class:`app.ingest.tus.upload.UploadedParts`)."""

    #: The archive's size in bytes.
    size_bytes: int

    @abstractmethod
    def known_sha256(self) -> str | None:
        """The archive's SHA-256 before it is extracted, if it costs no pass of its own."""

    @abstractmethod
    def extract(self, dest: Path, limits: ArchiveLimits) -> Extraction:
        """Safe extraction into the empty folder ``dest`` (:mod:`app.ingest.archive`);
        afterwards :attr:`sha256` is the archive's, problems or not."""

    @property
    @abstractmethod
    def sha256(self) -> str:
        """The archive's SHA-256 (once known: before, or after :meth:`extract`)."""


class ArchiveFile(BundleSource):
    """An archive complete in a file; its SHA-256 computed here unless given."""

    def __init__(self, path: Path, sha256: str | None = None):
        self.path, self.size_bytes = path, path.stat().st_size
        self._sha256 = sha256 or sha256_file(path)

    def known_sha256(self) -> str:
        return self._sha256

    def extract(self, dest: Path, limits: ArchiveLimits) -> Extraction:
        return extract_archive(self.path, dest, limits)

    @property
    def sha256(self) -> str:
        return self._sha256


def validate_bundle(source: BundleSource, scratch: Path, station: Station,
                    limits: ArchiveLimits, *, flush: bool = True
                    ) -> tuple[Manifest, list[tuple[str, int]]]:
    """Extract ``source`` into ``scratch`` and check all of it.

    The digests of the members hashed while being extracted are handed to
    ``check_bundle`` as ``known_digests``, so those files are not read back just to be
    hashed. ``flush``: write the extracted files back to disk while the check reads
    them (a local store keeps these very files).

    Returns the manifest and the extracted files as ``(bundle path, size)``; raises
    :class:`BundleRejected` with every problem found.
    """
    extraction = source.extract(scratch, limits)
    if extraction.problems:
        raise BundleRejected(extraction.problems)
    from app.analysis.io.bundle import check_bundle

    # The disk writes the extracted files back while the check reads and hashes them
    # (from the page cache): the fsync before each object appears is then short.
    flusher = (threading.Thread(target=_flush_files, args=(scratch, extraction.files),
                                name="ingest-flush", daemon=True) if flush else None)
    if flusher is not None:
        flusher.start()
    try:
        known = {f.path: f.sha256 for f in extraction.files if f.sha256 is not None}
        problems = check_bundle(scratch, expected_station_id=station.station_id,
                                known_digests=known)
    finally:
        if flusher is not None:
            flusher.join()
    if problems:
        raise BundleRejected(list(problems))
    try:
        manifest = Manifest.model_validate_json((scratch / "manifest.json").read_bytes())
    except (OSError, ValidationError, json.JSONDecodeError) as exc:  # check_bundle let it by
        raise BundleRejected([Problem("manifest.json", f"invalid manifest: {exc}")]) from exc
    return manifest, [(f.path, f.size) for f in extraction.files]


def _own_duplicate(db: Session, station: Station, sha256: str) -> RecordingSession | None:
    """This station's session of these very archive bytes (another station's never)."""
    existing = _find_duplicate(db, sha256)
    return existing if existing is not None and existing.station_id == station.id else None


def ingest_bundle(
    db: Session, station: Station, archive_path: Path, sha256: str | None = None, *,
    settings: Settings | None = None, request: Request | None = None,
) -> tuple[RecordingSession, bool]:
    """Validate and store one uploaded bundle archive for ``station``.

    Parameters
    ----------
    db
        The caller's session; flushed here, committed by the caller.
    station
        The authenticated uploading station (its site gets the patient, its
        ``station_id`` must be the manifest's).
    archive_path
        The uploaded archive (zip, tar or tar.gz), complete on this host's scratch
        (:class:`~app.store.scratch.Scratch`); left in place.
    sha256
        Its SHA-256 hex digest when the upload computed it while streaming; computed
        here otherwise.
    settings
        Object store, scratch folder and archive limits (``get_settings()`` by default).
    request
        For the audit event's client address.

    Returns
    -------
    (session, duplicate)
        ``duplicate`` is ``True`` when this station had already uploaded the same
        recording (the same archive, or another archive of the same content).

    Raises
    ------
    BundleRejected
        422: every problem found; nothing was stored.
    InsufficientStorage
        507: the disk filled up; nothing was kept.
    StoreUnavailable
        503: the object store could not be reached; nothing was kept.
    """
    return ingest_source(db, station, ArchiveFile(archive_path, sha256), settings=settings,
                         request=request)


def ingest_source(
    db: Session, station: Station, source: BundleSource, *,
    settings: Settings | None = None, request: Request | None = None,
) -> tuple[RecordingSession, bool]:
    """:func:`ingest_bundle` for any :class:`BundleSource`. The same archive is looked
    for before the extraction when its SHA-256 is known then, else right after it
    (only a valid bundle can have been stored before, so the outcome is the same)."""
    from app.audit.service import record_event

    settings = settings or get_settings()
    principal = _station_principal(station)

    def duplicate(existing: RecordingSession) -> tuple[RecordingSession, bool]:
        record_event(db, request, principal, UPLOAD_ACTION, Outcome.allowed,
                     patient_id=existing.patient_id, session_id=existing.id,
                     detail="duplicate upload: same bundle SHA-256")
        return existing, True

    known = source.known_sha256()
    if known is not None and (existing := _own_duplicate(db, station, known)) is not None:
        return duplicate(existing)

    store = open_store(settings)
    scratch_space = Scratch(settings.data_dir)
    scratch = scratch_space.new_dir("extract-")
    created = CreatedObjects(store)
    after_rollback(db, created.discard)
    after_commit(db, created.forget)
    try:
        try:
            manifest, files = validate_bundle(source, scratch, station,
                                              archive_limits(settings),
                                              flush=store.keeps_scratch_files)
        except BundleRejected as exc:
            record_event(db, request, principal, UPLOAD_ACTION, Outcome.denied,
                         detail=f"invalid bundle: {exc.detail}")
            raise
        sha256 = source.sha256
        if known is None and (existing := _own_duplicate(db, station, sha256)) is not None:
            return duplicate(existing)

        digests = {path: manifest.files.get(path) or sha256_file(scratch / path)
                   for path, _ in files}
        content = content_sha256(digests)
        existing = _same_recording(db, station, content)
        if existing is not None:
            record_event(db, request, principal, UPLOAD_ACTION, Outcome.allowed,
                         patient_id=existing.patient_id, session_id=existing.id,
                         detail="duplicate upload: same recording (content SHA-256), "
                                "another archive")
            return existing, True

        patient = get_or_create_patient(db, station.site_id, manifest.patient.external_id)
        session = new_session(
            patient_id=patient.id, station_id=station.id, acquired_at=manifest.acquired_at,
            limb=manifest.limb, pose=manifest.pose, clothing=manifest.clothing,
            task=manifest.task, medication_state=manifest.medication_state,
            last_dose_at=manifest.last_dose_at, stimulation=manifest.stimulation,
            operator_notes=manifest.notes,
            bundle_sha256=sha256, content_sha256=content,
            bundle_size_bytes=source.size_bytes,
        )
        try:
            with db.begin_nested():
                db.add(session)
        except IntegrityError:  # the same recording committed a moment ago in parallel
            existing = _find_duplicate(db, sha256) or _same_recording(db, station, content)
            if existing is None or existing.station_id != station.id:
                raise
            record_event(db, request, principal, UPLOAD_ACTION, Outcome.allowed,
                         patient_id=existing.patient_id, session_id=existing.id,
                         detail="duplicate upload: same recording (parallel upload)")
            return existing, True

        for path, size in files:
            store.put_file(scratch / path, digests[path], created, hashed=True)
            db.add(StoredFile(session_id=session.id, sha256=digests[path], size_bytes=size,
                              role=path))
        db.flush()

        record_event(db, request, principal, UPLOAD_ACTION, Outcome.allowed,
                     patient_id=patient.id, session_id=session.id,
                     detail=f"{len(files)} files, {session.bundle_size_bytes} bytes")
        session_id = session.id
        after_commit(db, lambda: hand_off(session_id, settings=settings))
        return session, False
    except OSError as exc:
        created.discard()
        full = storage_full(exc)
        if full is not None:
            raise full from exc
        raise
    except BaseException:
        created.discard()
        raise
    finally:
        scratch_space.remove(scratch)
