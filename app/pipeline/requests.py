"""Processing requests: created, recovered by the sweep, failed when retries run out.

Ingest's hand-off (:func:`app.pipeline.handoff.hand_off`, after the session's row
is committed) sends a message carrying the session id only. The delivery that
receives it finds or creates the session's *upload* request
(:func:`ensure_upload_request`: exactly one per session, created under the session
row's lock), so a repeated delivery, even one that arrives after the first finished,
finds the same request and does nothing. A reprocess creates a new request
(:func:`create_reprocess_request`) whose id the message carries: a new run.

The recovery :func:`sweep` re-sends what a lost message left behind: a ``queued``
session with no live request (the message never reached a worker), a ``pending``
request not sent for ``requeue_after_s``, and a ``running`` request whose lease
expired (its worker died). Each re-send is claimed by compare-and-set on
``enqueued_at`` so that two sweepers send it once; and sending twice would be
harmless anyway: the claim lets one delivery work at a time. A request released by
an executor that shut down has no ``enqueued_at``: the next sweep sends it at once.
"""
from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import and_, exists, or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from app.core.db import rows_changed, session_scope
from app.models import RecordingSession, SessionStatus, utcnow
from app.models.analysis import ProcessingRequest, RequestReason, RequestState
from app.pipeline.config import PipelineSettings
from app.sessions.lifecycle import lock, transition

log = logging.getLogger(__name__)

#: ``send(session_id, request_id)``: hand one request to an executor (Celery or embedded).
Send = Callable[[uuid.UUID, uuid.UUID | None], object]

LIVE_STATES = (RequestState.pending, RequestState.running)


def ensure_upload_request(db: Session, session_id: uuid.UUID) -> uuid.UUID | None:
    """The session's upload request, created if it has none (``None``: no such session)."""
    if lock(db, session_id) is None:
        return None
    existing = db.scalar(
        select(ProcessingRequest.id).where(ProcessingRequest.session_id == session_id,
                                           ProcessingRequest.reason == RequestReason.upload)
        .order_by(ProcessingRequest.created_at).limit(1)
    )
    if existing is not None:
        return existing
    req = ProcessingRequest(session_id=session_id, reason=RequestReason.upload,
                            state=RequestState.pending, enqueued_at=utcnow())
    db.add(req)
    db.flush()
    return req.id


def create_reprocess_request(
    db: Session, session_id: uuid.UUID, *, requested_by: uuid.UUID | None,
    parameters: dict[str, Any] | None,
) -> tuple[ProcessingRequest, bool]:
    """A new request to analyse the session again; the session becomes ``queued``.

    If a reprocess of the session is already waiting (pending, not started) it is
    returned instead (``created`` False): a double click is one new run, not two.
    Flushes, never commits; send the request after the transaction commits.
    """
    if lock(db, session_id) is None:
        raise LookupError(f"no session {session_id}")
    waiting = db.scalar(
        select(ProcessingRequest).where(ProcessingRequest.session_id == session_id,
                                        ProcessingRequest.reason == RequestReason.reprocess,
                                        ProcessingRequest.state == RequestState.pending)
        .limit(1)
    )
    if waiting is not None:
        return waiting, False
    req = ProcessingRequest(session_id=session_id, reason=RequestReason.reprocess,
                            requested_by_id=requested_by, parameters=parameters,
                            state=RequestState.pending, enqueued_at=utcnow())
    db.add(req)
    transition(db, session_id, SessionStatus.queued)
    db.flush()
    return req, True


def sweep(factory: sessionmaker[Session], send: Send, settings: PipelineSettings) -> int:
    """Re-send what lost messages left behind (module docstring); returns how many."""
    now = utcnow()
    to_send = _recover_orphans(factory, now - timedelta(seconds=settings.requeue_after_s))
    to_send += _take_stale(factory, settings)
    sent = 0
    for session_id, request_id in to_send:
        try:
            send(session_id, request_id)
            sent += 1
        except Exception:  # broker away: the next sweep tries again
            log.warning("sweep: could not send request %s", request_id, exc_info=True)
    if sent:
        log.info("sweep: re-sent %d request(s)", sent)
    return sent


def _recover_orphans(factory: sessionmaker[Session], cutoff: datetime
                     ) -> list[tuple[uuid.UUID, uuid.UUID]]:
    """A new request for each ``queued`` session older than ``cutoff`` with no live one."""
    with session_scope(factory) as db:
        orphans = list(db.scalars(
            select(RecordingSession.id).where(
                RecordingSession.status == SessionStatus.queued,
                RecordingSession.created_at < cutoff,
                ~exists().where(ProcessingRequest.session_id == RecordingSession.id,
                                ProcessingRequest.state.in_(LIVE_STATES)),
            ).limit(1000)
        ))
    created: list[tuple[uuid.UUID, uuid.UUID]] = []
    for session_id in orphans:
        with session_scope(factory) as db:
            if lock(db, session_id) is None or db.scalar(
                    select(ProcessingRequest.id).where(
                        ProcessingRequest.session_id == session_id,
                        ProcessingRequest.state.in_(LIVE_STATES)).limit(1)) is not None:
                continue
            has_upload = db.scalar(select(ProcessingRequest.id).where(
                ProcessingRequest.session_id == session_id,
                ProcessingRequest.reason == RequestReason.upload).limit(1))
            req = ProcessingRequest(
                session_id=session_id,
                reason=RequestReason.recovery if has_upload else RequestReason.upload,
                state=RequestState.pending, enqueued_at=utcnow())
            db.add(req)
            db.flush()
            created.append((session_id, req.id))
    return created


def _take_stale(factory: sessionmaker[Session], settings: PipelineSettings
                ) -> list[tuple[uuid.UUID, uuid.UUID]]:
    """Pending requests never sent or not sent for ``requeue_after_s``, and running ones
    whose lease expired, each taken by compare-and-set on ``enqueued_at``."""
    now = utcnow()
    cutoff = now - timedelta(seconds=settings.requeue_after_s)
    expired_cutoff = now - timedelta(seconds=settings.lease_s)
    with session_scope(factory) as db:
        stale = db.execute(
            select(ProcessingRequest.id, ProcessingRequest.session_id,
                   ProcessingRequest.enqueued_at).where(or_(
                and_(ProcessingRequest.state == RequestState.pending,
                     or_(ProcessingRequest.enqueued_at.is_(None),
                         ProcessingRequest.enqueued_at < cutoff)),
                and_(ProcessingRequest.state == RequestState.running,
                     ProcessingRequest.lease_expires_at < now,
                     or_(ProcessingRequest.enqueued_at.is_(None),
                         ProcessingRequest.enqueued_at < expired_cutoff)),
            )).limit(1000)
        ).all()
    taken: list[tuple[uuid.UUID, uuid.UUID]] = []
    for request_id, session_id, seen in stale:
        with session_scope(factory) as db:
            if rows_changed(db,
                update(ProcessingRequest)
                .where(ProcessingRequest.id == request_id,
                       ProcessingRequest.enqueued_at.is_not_distinct_from(seen))
                .values(enqueued_at=now).execution_options(synchronize_session=False)
            ):
                taken.append((session_id, request_id))
    return taken


def fail_unfinished(factory: sessionmaker[Session], session_id: uuid.UUID,
                    request_id: uuid.UUID | None, reason: str) -> bool:
    """Fail the request (``None``: the session's upload request) and its session if it
    has not ended: transient errors outlasted the retries."""
    cond = (ProcessingRequest.id == request_id) if request_id else (
        (ProcessingRequest.session_id == session_id)
        & (ProcessingRequest.reason == RequestReason.upload))
    with session_scope(factory) as db:
        lock(db, session_id)  # the session row first, as every writer of a request
        n = rows_changed(db,
            update(ProcessingRequest).where(cond, ProcessingRequest.state.in_(LIVE_STATES))
            .values(state=RequestState.failed, error=reason, finished_at=utcnow(),
                    lease_owner=None, lease_expires_at=None)
            .execution_options(synchronize_session=False))
        if n:
            transition(db, session_id, SessionStatus.failed, error=reason)
        return bool(n)
