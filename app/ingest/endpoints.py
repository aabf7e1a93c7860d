"""``POST /api/v1/sessions``: the one-request upload (a session's own routes are
:mod:`app.sessions.endpoints`').

The upload body is parsed as it arrives (:mod:`app.ingest.streaming`): the ``bundle``
file goes straight to a file on this host's scratch (:mod:`app.store.scratch`) while its
SHA-256 is computed. Memory stays flat and a body over ``TREMOR_MAX_BUNDLE_BYTES`` is
refused with 413 as soon as it crosses the limit (or before reading, from
``Content-Length``). Larger bundles use the resumable tus upload (:mod:`app.ingest.tus`,
included here).
"""
from __future__ import annotations

import hashlib
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request, Response
from fastapi.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from app.analysis.errors import Problem
from app.api.deps import STATION, SessionDep, SettingsDep, allow
from app.auth.principal import Principal
from app.core.errors import (
    PROBLEM_MEDIA_TYPE,
    PROBLEM_RESPONSES,
    BadRequest,
    PayloadTooLarge,
    ProblemDetail,
    problem_responses,
)
from app.ingest import tus
from app.ingest.schemas import SessionAccepted
from app.ingest.service import ingest_bundle, storage_full
from app.ingest.streaming import MultipartError, ThreadedSink, TooLarge, spool_multipart_file
from app.store.scratch import Scratch

router = APIRouter(tags=["sessions"], responses=PROBLEM_RESPONSES)
def _tus_resumable(tus_resumable: Annotated[str | None, Header(
        description="The tus protocol version: `1.0.0` (required on every request but "
                    "OPTIONS; without it 412)")] = None) -> None:
    """Documents the tus header in OpenAPI; :mod:`app.ingest.tus` checks it."""


router.include_router(tus.router, dependencies=[Depends(_tus_resumable)],
                      responses=problem_responses(400, 409, 410, 412, 413, 415, 423, 460, 507))

#: Multipart framing allowed on top of the bundle itself (boundaries, part headers).
MULTIPART_OVERHEAD_BYTES = 64 << 10

Uploader = Annotated[Principal, Depends(allow(STATION, audit_action="session.upload"))]


_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object", "required": ["bundle"],
            "properties": {"bundle": {"type": "string", "format": "binary",
                                      "description": "the session bundle (.zip, .tar, .tar.gz)"}},
        }}},
    }
}


@router.post(
    "/sessions", status_code=202, response_model=SessionAccepted, openapi_extra=_UPLOAD_BODY,
    responses={200: {"model": SessionAccepted, "description": "Duplicate: the same recording "
                     "(as any archive) was already uploaded; the existing session"},
               413: {"model": ProblemDetail, "content": {PROBLEM_MEDIA_TYPE: {}},
                     "description": "Bundle over TREMOR_MAX_BUNDLE_BYTES (use /uploads)"},
               507: {"model": ProblemDetail, "content": {PROBLEM_MEDIA_TYPE: {}},
                     "description": "Data folder full; nothing kept"},
               **problem_responses(400, 503, headers={"Retry-After": "seconds to wait (503)"})},
)
async def upload_session(request: Request, response: Response, db: SessionDep,
                         settings: SettingsDep, principal: Uploader) -> SessionAccepted:
    """Upload one session bundle as the multipart field ``bundle`` (stations only).

    The bundle is validated completely before anything is kept: a bad bundle is
    answered 422 with every problem in ``errors``. A new session is ``queued`` (202);
    the same recording again (the same archive, or another archive of the same content)
    answers 200 with the existing session and ``duplicate``.
    """
    limit = settings.max_bundle_bytes
    declared = request.headers.get("content-length")
    if (declared is not None and declared.isdigit()
            and int(declared) > limit + MULTIPART_OVERHEAD_BYTES):
        raise PayloadTooLarge(f"the body has {declared} bytes; POST /sessions accepts bundles "
                              f"up to {limit} bytes (TREMOR_MAX_BUNDLE_BYTES): use the resumable "
                              "upload /api/v1/uploads/ for larger ones")
    # Authenticated: end the read transaction so that no pooled database connection is
    # held while a large body arrives (the station row is re-read by the ingest).
    await run_in_threadpool(db.rollback)
    scratch = Scratch(settings.data_dir)
    spool = scratch.new_file_path(".upload")
    bundle_hash = hashlib.sha256()
    out = open(spool, "xb")  # noqa: SIM115 - closed below, in both ways out

    def write(data: bytes | memoryview) -> None:
        out.write(data)

    sink = ThreadedSink(bundle_hash.update, write)
    try:
        try:
            await spool_multipart_file(request.stream(), request.headers.get("content-type"),
                                       "bundle", sink, limit)
            out.close()
        except TooLarge as exc:
            await sink.abandon()
            raise PayloadTooLarge(f"the bundle exceeds {exc.limit_bytes} bytes "
                                  "(TREMOR_MAX_BUNDLE_BYTES): use the resumable upload "
                                  "/api/v1/uploads/") from exc
        except MultipartError as exc:
            await sink.abandon()
            raise BadRequest(str(exc), errors=[Problem("bundle", str(exc))]) from exc
        except ClientDisconnect:  # nobody to answer; the spool is removed below
            await sink.abandon()
            return Response(status_code=400)  # type: ignore[return-value]
        except OSError as exc:  # writing the upload: a full disk is the client's 507
            await sink.abandon()
            if (full := storage_full(exc)) is None:
                raise
            raise full from exc
        assert principal.station is not None
        session, duplicate = await run_in_threadpool(
            ingest_bundle, db, principal.station, spool, bundle_hash.hexdigest(),
            settings=settings, request=request)
    finally:
        out.close()
        scratch.remove(spool)
    if duplicate:
        response.status_code = 200
    return SessionAccepted(id=session.id, status=session.status, duplicate=duplicate,
                           content_sha256=session.content_sha256)
