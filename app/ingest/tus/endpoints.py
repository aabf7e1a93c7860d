"""The tus routes under ``/api/v1/uploads/``.

When the last byte arrives, the parts are read back from the object store and the
archive goes through the same ingest (:func:`~app.ingest.service.ingest_source`) as
``POST /sessions``, in that PATCH request; the upload's outcome is recorded in the same
transaction as the session. Its answer carries ``Tremor-Session-Id``,
``Tremor-Session-Status``, ``Tremor-Duplicate`` and ``Tremor-Bundle-Sha256`` (also on
later ``HEAD``s, and as JSON from ``GET /api/v1/uploads/{id}``); a bad bundle answers
422 problem+json with every problem. A failed ingest (database or object store away)
records nothing, so it can be retried with an empty PATCH at the final offset, on any
replica.

A creation whose ``Upload-Metadata`` carries ``sha256`` of a bundle the station already
uploaded is born finished, naming the existing session: a re-run sends nothing.
"""
from __future__ import annotations

import logging
import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.requests import ClientDisconnect

from app.analysis.io.manifest import SHA256_RE
from app.api.deps import STATION, Principal, SessionDep, SettingsDep, allow, audited
from app.audit.service import AuditedAccess
from app.core.config import Settings
from app.core.db import after_commit
from app.core.errors import PROBLEM_RESPONSES, ErrorItem, problem_response, problem_responses
from app.ingest.schemas import UploadOut
from app.ingest.service import BundleRejected, ingest_source
from app.ingest.streaming import ThreadedSink, TooLarge, spool_body
from app.ingest.tus.protocol import (
    TUS_VERSION,
    TusError,
    int_header,
    options_headers,
    parse_checksum,
    parse_metadata,
    require_offset_content,
    require_tus_resumable,
    storage_error,
)
from app.ingest.tus.state import (
    commit_parts,
    create_upload,
    current_offset,
    error_items,
    finished,
    load_upload,
    part_rows,
    purge_expired,
    record_outcome,
    remove_upload,
)
from app.ingest.tus.upload import (
    PartWriter,
    StreamedPartWriter,
    UploadedParts,
    part_writer,
    upload_headers,
)
from app.models import RecordingSession, SessionStatus, Upload
from app.store import ObjectStore, open_store
from app.store.scratch import Scratch

log = logging.getLogger(__name__)
router = APIRouter(prefix="/uploads", tags=["uploads"], responses=PROBLEM_RESPONSES)

StationUploader = Annotated[Principal, Depends(allow(STATION))]
#: Every creation is audited, its refusals (401, 403, 400, 413, ...) included.
UploadCreator = Annotated[AuditedAccess, audited("session.upload", STATION)]
#: Declared after the principal, so that credentials are checked first (401/403).
TusResumable = Annotated[None, Depends(require_tus_resumable)]


def _session_status(db: Session, upload: Upload) -> SessionStatus | None:
    if upload.session_id is None:
        return None
    session = db.get(RecordingSession, upload.session_id)
    return session.status if session is not None else None


def _claimed_content(db: Session, metadata: dict[str, str], station_id: uuid.UUID,
                     claimed_sha256: str) -> RecordingSession | None:
    """The station's session of the recording announced by ``content_sha256`` metadata
    (another archive of it), when the archive's own ``sha256`` is announced too."""
    content = metadata.get("content_sha256", "").strip().lower()
    if not (SHA256_RE.match(content) and SHA256_RE.match(claimed_sha256)):
        return None
    return db.scalar(select(RecordingSession).where(
        RecordingSession.content_sha256 == content, RecordingSession.station_id == station_id))


def _session_content(db: Session, upload: Upload) -> str | None:
    session = db.get(RecordingSession, upload.session_id) if upload.session_id else None
    return session.content_sha256 if session is not None else None


def _rejected_response(upload: Upload, errors: list[ErrorItem]) -> JSONResponse:
    headers = upload_headers(upload, upload.length)
    headers["Tremor-Session-Status"] = "rejected"
    return problem_response(422, "Unprocessable Content",
                            f"the bundle is invalid: {len(errors)} problem(s) found",
                            errors, headers)


def _finished_response(db: Session, upload: Upload) -> Response:
    """A retried last PATCH: answered as the first time."""
    errors = error_items(upload)
    if errors is not None:
        return _rejected_response(upload, errors)
    headers = upload_headers(upload, upload.length)
    headers["Tremor-Session-Status"] = (_session_status(db, upload) or SessionStatus.queued).value
    return Response(status_code=204, headers=headers)


@router.options("/", status_code=204, include_in_schema=True)
@router.options("", status_code=204, include_in_schema=False)
def tus_options(settings: SettingsDep) -> Response:
    """Server capabilities (tus discovery; no credentials needed)."""
    return Response(status_code=204, headers=options_headers(settings))


@router.options("/{upload_id}", status_code=204)
def tus_upload_options(upload_id: str, settings: SettingsDep) -> Response:
    """Server capabilities, asked at an upload's URL (tus discovery; no credentials needed;
    the upload is not looked up)."""
    return Response(status_code=204, headers=options_headers(settings))


def _upload_length(request: Request, settings: Settings) -> int:
    if request.headers.get("upload-defer-length") is not None:
        raise TusError(400, "Bad Request",
                       "Upload-Defer-Length is not supported: send Upload-Length")
    length = int_header(request, "upload-length")
    if length == 0:
        raise TusError(400, "Bad Request", "Upload-Length is 0: an empty file is not a bundle")
    if length > settings.max_upload_bytes:
        raise TusError(413, "Content Too Large",
                       f"Upload-Length {length} exceeds Tus-Max-Size {settings.max_upload_bytes} "
                       "(TREMOR_MAX_UPLOAD_BYTES)")
    return length


@router.post("/", status_code=201, responses=problem_responses(503))
@router.post("", status_code=201, include_in_schema=False)
def upload_create(request: Request, settings: SettingsDep, access: UploadCreator,
                  _tus: TusResumable) -> Response:
    """Create an upload (tus ``creation``): ``Upload-Length`` bytes, ``Upload-Metadata``.

    With ``sha256`` in the metadata naming a bundle this station already uploaded, the
    upload is created finished (``Upload-Offset`` = ``Upload-Length``, the existing
    session in ``Tremor-Session-Id``, ``Tremor-Duplicate: true``): nothing is sent
    again. The claim only ever reveals the station's own sessions.
    """
    db, principal = access.db, access.principal
    length = _upload_length(request, settings)
    header = request.headers.get("upload-metadata", "")
    metadata = parse_metadata(header)
    purge_expired(db, open_store(settings))
    claimed = metadata.get("sha256", "").strip().lower()
    existing = db.scalar(select(RecordingSession).where(
        RecordingSession.bundle_sha256 == claimed, RecordingSession.station_id == principal.id,
        RecordingSession.bundle_size_bytes == length)) if SHA256_RE.match(claimed) else None
    existing = existing or _claimed_content(db, metadata, principal.id, claimed)
    outcome = ({"sha256": claimed, "session_id": existing.id, "duplicate": True}
               if existing is not None else {})
    upload = create_upload(db, principal.id, length, header.strip(), metadata, **outcome)
    if existing is not None:
        access.allowed(patient_id=existing.patient_id, session_id=existing.id,
                       detail=f"upload {upload.id}: duplicate upload announced by its sha256 "
                              "(tus creation)")
    else:
        access.allowed(detail=f"upload {upload.id} created: {length} bytes (tus creation)")
    location = f"{request.url.path.rstrip('/')}/{upload.id}"
    headers = upload_headers(upload)
    if existing is not None:
        headers["Tremor-Session-Status"] = existing.status.value
    return Response(status_code=201, headers={"Location": location, **headers})


@router.head("/{upload_id}")
def upload_head(upload_id: str, db: SessionDep, principal: StationUploader,
                _tus: TusResumable) -> Response:
    """The upload's offset (tus core), and its session once finished."""
    upload = load_upload(db, principal.id, upload_id)
    headers = upload_headers(upload)
    status = _session_status(db, upload)
    if status is not None:
        headers["Tremor-Session-Status"] = status.value
    elif upload.errors is not None:
        headers["Tremor-Session-Status"] = "rejected"
    return Response(status_code=200, headers=headers)


@router.get("/{upload_id}", response_model=UploadOut)
def upload_status(upload_id: str, db: SessionDep, principal: StationUploader) -> UploadOut:
    """Progress and outcome of an upload as JSON (not part of tus)."""
    upload = load_upload(db, principal.id, upload_id)
    offset = current_offset(upload)
    return UploadOut(id=upload.id, length=upload.length, offset=offset,
                     complete=offset == upload.length, metadata=upload.metadata_values,
                     sha256=upload.sha256, session_id=upload.session_id,
                     session_status=_session_status(db, upload), duplicate=upload.duplicate,
                     content_sha256=_session_content(db, upload), errors=error_items(upload))


@router.patch("/{upload_id}", status_code=204,
              responses={409: {"description": "Upload-Offset is not the upload's offset (or "
                                              "another request advanced it meanwhile)"},
                         460: {"description": "checksum mismatch: the chunk was discarded"},
                         503: {"description": "the object store is unavailable: retry later"}})
async def upload_patch(upload_id: str, request: Request, db: SessionDep, settings: SettingsDep,
                       principal: StationUploader, _tus: TusResumable) -> Response:
    """Append bytes at ``Upload-Offset`` (tus core); the last byte ingests the bundle."""
    require_offset_content(request)
    client_offset = int_header(request, "upload-offset")
    checksum = parse_checksum(request.headers.get("upload-checksum"))
    upload = await run_in_threadpool(_load_detached, db, principal.id, upload_id)
    if finished(upload):
        return _finished_response(db, upload)
    start = upload.offset
    if client_offset != start:
        raise _conflict(client_offset, start)
    store = open_store(settings)
    if start < upload.length:
        await run_in_threadpool(db.rollback)  # hold no DB connection while the chunk arrives
        received = await _receive(request, db, store, upload, checksum)
        if received is None:
            return Response(status_code=400, headers={"Tus-Resumable": TUS_VERSION})
        if start + received < upload.length:
            return Response(status_code=204, headers=upload_headers(upload, start + received))
    return await _ingest(upload, request, db, settings, store, principal)


def _load_detached(db: Session, station_id: uuid.UUID, upload_id: str) -> Upload:
    """The upload as loaded now, kept readable while the request holds no transaction."""
    upload = load_upload(db, station_id, upload_id)
    db.expunge(upload)
    return upload


def _conflict(client_offset: int, offset: int) -> TusError:
    return TusError(409, "Conflict", f"Upload-Offset {client_offset} is not the upload's "
                                     f"offset {offset}: HEAD it and resume from there",
                    {"Upload-Offset": str(offset)})


async def _receive(request: Request, db: Session, store: ObjectStore, upload: Upload,
                   checksum: tuple[str, bytes] | None) -> int | None:
    """One PATCH body into parts, committed; the bytes kept (``None``: the client went
    away). Raises :class:`TusError` 409 (another request advanced the offset), 413 (past
    ``Upload-Length``), 460 (checksum mismatch) or 507 (disk full), and
    :class:`~app.store.StoreUnavailable` (503), the chunk discarded in each case."""
    start = upload.offset
    length = request.headers.get("content-length")
    writer = part_writer(store, upload.id, start,
                         int(length) if length and length.isdigit() else None,
                         upload.length - start, checksum)
    sink = ThreadedSink(*writer.writers())
    gone = False
    try:
        try:
            await spool_body(request.stream(), sink, upload.length - start)
        except ClientDisconnect:
            if checksum is not None:  # a partial chunk cannot be verified: drop it
                raise
            gone = True
            await sink.flush()  # keep every byte that arrived: the client resumes after them
        await run_in_threadpool(writer.finish)
    except TooLarge:
        await _discard(sink, writer)
        raise TusError(413, "Content Too Large", f"the chunk goes past Upload-Length "
                                                 f"{upload.length}") from None
    except ClientDisconnect:
        await _discard(sink, writer)
        return None
    except OSError as exc:
        await _discard(sink, writer)
        raise storage_error(exc, start) from exc
    except BaseException:
        await _discard(sink, writer)
        raise
    if writer.mismatch():
        writer.discard()
        assert checksum is not None
        raise TusError(460, "Checksum Mismatch", f"the {checksum[0]} of the {writer.received} "
                       "bytes received does not match Upload-Checksum; the chunk was "
                       "discarded", {"Upload-Offset": str(start)})
    if writer.parts and not await run_in_threadpool(commit_parts, db, upload.id, start,
                                                    writer.parts):
        latest = await run_in_threadpool(load_upload, db, upload.station_id, upload.id)
        raise _conflict(start, current_offset(latest))
    return None if gone else writer.received


async def _discard(sink: ThreadedSink, writer: PartWriter | StreamedPartWriter) -> None:
    await sink.abandon()
    await run_in_threadpool(writer.discard)


def _delete_parts_quietly(store: ObjectStore, upload_id: str) -> None:
    try:
        store.delete_parts(upload_id)
    except Exception:  # unreferenced now; the expiry sweep removes them later
        log.warning("upload %s: its parts stay in the store for now", upload_id, exc_info=True)


async def _ingest(upload: Upload, request: Request, db: Session, settings: Settings,
                  store: ObjectStore, principal: Principal) -> Response:
    """The last byte: the parts read back from the store and ingested exactly as ``POST
    /sessions`` does (a tar extracted as it is read, a zip assembled on this host's
    scratch first); the outcome recorded in the session's transaction."""
    assert principal.station is not None
    upload_id = upload.id
    parts = await run_in_threadpool(part_rows, db, upload_id)
    await run_in_threadpool(db.rollback)
    source = UploadedParts(store, parts, upload.length, Scratch(settings.data_dir))
    try:
        session, duplicate = await run_in_threadpool(
            ingest_source, db, principal.station, source, settings=settings, request=request)
    except BundleRejected as exc:
        if not record_outcome(db, upload_id, sha256=source.sha256, errors=exc.errors):
            return _finished_response(db, load_upload(db, principal.id, upload_id))
        after_commit(db, lambda: _delete_parts_quietly(store, upload_id))
        return _rejected_response(upload, list(exc.errors))
    sha256 = source.sha256
    if not record_outcome(db, upload_id, sha256=sha256, session_id=session.id,
                          duplicate=duplicate):  # another request finished it first
        return _finished_response(db, load_upload(db, principal.id, upload_id))
    after_commit(db, lambda: _delete_parts_quietly(store, upload_id))
    headers = upload_headers(upload, upload.length) | {
        "Tremor-Session-Id": str(session.id), "Tremor-Duplicate": str(duplicate).lower(),
        "Tremor-Bundle-Sha256": sha256, "Tremor-Session-Status": session.status.value}
    return Response(status_code=204, headers=headers)


@router.delete("/{upload_id}", status_code=204, responses=problem_responses(503))
def upload_delete(upload_id: str, db: SessionDep, settings: SettingsDep,
                  principal: StationUploader, _tus: TusResumable) -> Response:
    """Terminate an upload (tus ``termination``): its bytes and state are removed."""
    load_upload(db, principal.id, upload_id)
    remove_upload(db, open_store(settings), upload_id)
    return Response(status_code=204, headers={"Tus-Resumable": TUS_VERSION})
