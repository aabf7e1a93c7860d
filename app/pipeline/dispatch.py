"""Processing requests: created, sent, run by a delivery, and recovered by the sweep.

Ingest's hand-off (:func:`app.processing.request_processing`, after the session's
row is committed) sends a message carrying the session id only. The delivery that
receives it finds or creates the session's *upload* request (there is exactly one
per session, created under the session row's lock), so a repeated delivery, even one
that arrives after the first finished, finds the same request and does nothing.
A reprocess creates a new request whose id the message carries: a new run.

The recovery :func:`sweep` re-sends what a lost message left behind: a ``queued``
session with no live request (the message never reached a worker), a ``pending``
request not sent for ``requeue_after_s``, and a ``running`` request whose lease
expired (its worker died). Each re-send is claimed by compare-and-set on
``enqueued_at`` so that two sweepers send it once; and sending twice would be
harmless anyway: the claim lets one delivery work at a time.
"""
from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import and_, exists, or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from app.core.db import session_scope
from app.models import RecordingSession, SessionStatus, utcnow
from app.models.analysis import ProcessingRequest, RequestReason, RequestState
from app.pipeline.config import PipelineSettings
from app.pipeline.service import Outcome, process_request

log = logging.getLogger(__name__)

#: ``send(session_id, request_id)``: hand one request to an executor (Celery or embedded).
Send = Callable[[uuid.UUID, uuid.UUID | None], None]

LIVE_STATES = (RequestState.pending, RequestState.running)


def _lock_session(db: Session, session_id: uuid.UUID) -> bool:
    """Take the session row's lock (first statement of the transaction: a write)."""
    return bool(db.execute(
        update(RecordingSession).where(RecordingSession.id == session_id)
        .values(stage=RecordingSession.stage).execution_options(synchronize_session=False)
    ).rowcount)


def ensure_upload_request(db: Session, session_id: uuid.UUID) -> uuid.UUID | None:
    """The session's upload request, created if it has none (``None``: no such session)."""
    if not _lock_session(db, session_id):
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
    if not _lock_session(db, session_id):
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
    db.execute(
        update(RecordingSession).where(RecordingSession.id == session_id)
        .values(status=SessionStatus.queued, error=None, stage=None, progress_pct=None)
        .execution_options(synchronize_session=False)
    )
    db.flush()
    return req, True


def run_delivery(
    factory: sessionmaker[Session], session_id: uuid.UUID, request_id: uuid.UUID | None, *,
    data_dir: Path, settings: PipelineSettings, owner: str, reclaim_owner: str | None = None,
) -> Outcome | None:
    """One delivery of a message: resolve its request, then :func:`process_request`.

    Returns ``None`` when the session no longer exists. Transient errors propagate.
    """
    if request_id is None:
        with session_scope(factory) as db:
            request_id = ensure_upload_request(db, session_id)
        if request_id is None:
            log.warning("session %s no longer exists; message dropped", session_id)
            return None
    return process_request(factory, request_id, data_dir=data_dir, settings=settings,
                           owner=owner, reclaim_owner=reclaim_owner)


def sweep(factory: sessionmaker[Session], send: Send, settings: PipelineSettings) -> int:
    """Re-send what lost messages left behind (module docstring); returns how many."""
    now = utcnow()
    cutoff = now - timedelta(seconds=settings.requeue_after_s)
    expired_cutoff = now - timedelta(seconds=settings.lease_s)
    to_send: list[tuple[uuid.UUID, uuid.UUID]] = []
    with session_scope(factory) as db:
        orphans = list(db.scalars(
            select(RecordingSession.id).where(
                RecordingSession.status == SessionStatus.queued,
                RecordingSession.created_at < cutoff,
                ~exists().where(ProcessingRequest.session_id == RecordingSession.id,
                                ProcessingRequest.state.in_(LIVE_STATES)),
            ).limit(1000)
        ))
    for session_id in orphans:
        with session_scope(factory) as db:
            if not _lock_session(db, session_id):
                continue
            live = db.scalar(select(ProcessingRequest.id).where(
                ProcessingRequest.session_id == session_id,
                ProcessingRequest.state.in_(LIVE_STATES)).limit(1))
            if live is not None:
                continue
            has_upload = db.scalar(select(ProcessingRequest.id).where(
                ProcessingRequest.session_id == session_id,
                ProcessingRequest.reason == RequestReason.upload).limit(1))
            req = ProcessingRequest(
                session_id=session_id,
                reason=RequestReason.recovery if has_upload else RequestReason.upload,
                state=RequestState.pending, enqueued_at=now)
            db.add(req)
            db.flush()
            to_send.append((session_id, req.id))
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
    for request_id, session_id, seen in stale:
        with session_scope(factory) as db:
            taken = db.execute(
                update(ProcessingRequest)
                .where(ProcessingRequest.id == request_id,
                       ProcessingRequest.enqueued_at.is_not_distinct_from(seen))
                .values(enqueued_at=now).execution_options(synchronize_session=False)
            ).rowcount
        if taken:
            to_send.append((session_id, request_id))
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


def send_celery(session_id: uuid.UUID, request_id: uuid.UUID | None) -> None:
    """Publish one ``process_session`` message to the analysis queue."""
    from app.pipeline.config import get_pipeline_settings
    from workers.celery_app import TASK_PROCESS_SESSION, celery_app

    kwargs = {"request_id": str(request_id)} if request_id else {}
    celery_app.send_task(TASK_PROCESS_SESSION, args=[str(session_id)], kwargs=kwargs,
                         queue=get_pipeline_settings().analysis_queue)


def hand_off(session_id: uuid.UUID, request_id: uuid.UUID | None = None) -> str:
    """Send a committed session (or request) to whichever executor this process has.

    The embedded executor if one is installed (``tremor serve`` without a broker),
    else Celery if ``TREMOR_BROKER_URL`` is set; else nothing is sent and the next
    sweep of a worker or of ``tremor serve`` picks the session up. Returns which.
    """
    from app.core.config import get_settings
    from app.pipeline import embedded

    executor = embedded.installed()
    if executor is not None:
        executor.send(session_id, request_id)
        return "embedded"
    if get_settings().broker_url:
        send_celery(session_id, request_id)
        return "celery"
    log.info("session %s: no executor in this process; a sweep will pick it up", session_id)
    return "none"
