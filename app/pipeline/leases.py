"""Claiming a processing request: one session is never analysed twice at once.

A claim is one short transaction that works the same on PostgreSQL and SQLite:

1. ``UPDATE sessions ... WHERE id = :session`` takes the session row's lock
   (PostgreSQL row lock; SQLite's write lock), so claims of the same session are
   serialised, whichever request they are for;
2. the request is read again under that lock and judged: finished, held by a live
   lease (the same request elsewhere, or another request of the session), or free
   (pending, or running with an expired lease = an interrupted delivery);
3. the request row is then taken by compare-and-set on the state, owner and expiry
   that were read, so a heartbeat racing the claim cannot be overwritten silently.

The holder renews the lease from a :class:`LeaseKeeper` thread; a worker that is
killed stops renewing, the lease expires and the sweep sends the request again.
Every later write (progress, store, fail, release) names the owner, so a worker that
lost its lease can change nothing.
"""
from __future__ import annotations

import enum
import logging
import threading
import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from app.core.db import session_scope
from app.models import RecordingSession, SessionStatus, utcnow
from app.models.analysis import ProcessingRequest, RequestState

log = logging.getLogger(__name__)


class ClaimKind(enum.StrEnum):
    claimed = "claimed"
    #: The request already ended (done or failed): a repeated delivery, drop it.
    finished = "finished"
    #: The same request runs elsewhere under a live lease: a duplicate delivery, drop it
    #: (if that worker dies, the sweep sends the request again once the lease expires).
    busy_same = "busy_same"
    #: Another request of the session runs: try again when its lease could end.
    busy_other = "busy_other"
    #: The request (or its session) no longer exists.
    gone = "gone"
    #: Interrupted too often: marked failed now.
    exhausted = "exhausted"


@dataclass(frozen=True)
class Claim:
    kind: ClaimKind
    request_id: uuid.UUID
    session_id: uuid.UUID | None = None
    owner: str | None = None
    parameters: dict[str, Any] | None = None
    retry_after_s: float = 0.0
    interruptions: int = 0


def interrupted_reason(n: int) -> str:
    return (
        f"processing was interrupted {n} times (the worker stopped or lost its lease before "
        "finishing); the recording was not analysed. Ask an administrator to check the "
        "workers, then reprocess the session."
    )


def claim_request(
    factory: sessionmaker[Session],
    request_id: uuid.UUID,
    owner: str,
    *,
    lease_s: float,
    max_interruptions: int,
    reclaim_owner: str | None = None,
) -> Claim:
    """Try to take the lease of ``request_id`` for ``owner`` (see the module docstring).

    ``reclaim_owner``: the owner of this request's previous attempt when the task is
    a retry after a transient error whose release may not have reached the database;
    that attempt's lease may be taken over at once and is not an interruption.
    """
    with session_scope(factory) as db:
        # The first statement writes, so it takes the lock before anything is read.
        of_request = (
            select(ProcessingRequest.session_id)
            .where(ProcessingRequest.id == request_id)
            .scalar_subquery()
        )
        locked = db.execute(
            update(RecordingSession)
            .where(RecordingSession.id == of_request)
            .values(stage=RecordingSession.stage)
            .execution_options(synchronize_session=False)
        ).rowcount
        if not locked:
            return Claim(ClaimKind.gone, request_id)
        session_id = db.scalar(
            select(ProcessingRequest.session_id).where(ProcessingRequest.id == request_id)
        )
        req = db.execute(
            select(ProcessingRequest)
            .where(ProcessingRequest.id == request_id)
            .execution_options(populate_existing=True)
        ).scalar_one()
        now = utcnow()
        if req.state in (RequestState.done, RequestState.failed):
            return Claim(ClaimKind.finished, request_id, session_id)
        live = (
            req.state == RequestState.running
            and req.lease_expires_at is not None
            and req.lease_expires_at > now
        )
        if live and (reclaim_owner is None or req.lease_owner != reclaim_owner):
            remaining = (req.lease_expires_at - now).total_seconds()
            return Claim(ClaimKind.busy_same, request_id, session_id, retry_after_s=remaining)
        other_expiry = db.scalar(
            select(ProcessingRequest.lease_expires_at)
            .where(
                ProcessingRequest.session_id == session_id,
                ProcessingRequest.id != request_id,
                ProcessingRequest.state == RequestState.running,
                ProcessingRequest.lease_expires_at > now,
            )
            .order_by(ProcessingRequest.lease_expires_at.desc())
            .limit(1)
        )
        if other_expiry is not None:
            return Claim(
                ClaimKind.busy_other, request_id, session_id,
                retry_after_s=(other_expiry - now).total_seconds() + 1.0,
            )
        interrupted = req.state == RequestState.running and req.lease_owner != reclaim_owner
        interruptions = req.interruptions + (1 if interrupted else 0)
        observed = _observed(req)
        if interruptions >= max_interruptions:
            reason = interrupted_reason(interruptions)
            taken = _cas(db, request_id, observed, state=RequestState.failed, error=reason,
                         interruptions=interruptions, finished_at=now,
                         lease_owner=None, lease_expires_at=None)
            if taken:
                _set_session(db, session_id, status=SessionStatus.failed, error=reason,
                             stage=None, progress_pct=None)
                log.error("request %s: %s", request_id, reason)
                return Claim(ClaimKind.exhausted, request_id, session_id,
                             interruptions=interruptions)
            return Claim(ClaimKind.busy_same, request_id, session_id)
        taken = _cas(
            db, request_id, observed,
            state=RequestState.running, lease_owner=owner,
            lease_expires_at=now + timedelta(seconds=lease_s), heartbeat_at=now,
            claims=req.claims + 1, interruptions=interruptions, started_at=now, error=None,
        )
        if not taken:
            return Claim(ClaimKind.busy_same, request_id, session_id)
        _set_session(db, session_id, status=SessionStatus.processing, error=None,
                     stage="decode", progress_pct=0.0)
        if interrupted:
            log.warning("request %s: taking over an interrupted delivery (%d so far)",
                        request_id, interruptions)
        return Claim(ClaimKind.claimed, request_id, session_id, owner=owner,
                     parameters=req.parameters, interruptions=interruptions)


def _observed(req: ProcessingRequest) -> tuple[RequestState, str | None, datetime | None]:
    return req.state, req.lease_owner, req.lease_expires_at


def _cas(db: Session, request_id: uuid.UUID,
         observed: tuple[RequestState, str | None, datetime | None], **values: Any) -> bool:
    state, owner, expires = observed
    return bool(db.execute(
        update(ProcessingRequest)
        .where(
            ProcessingRequest.id == request_id,
            ProcessingRequest.state == state,
            ProcessingRequest.lease_owner.is_not_distinct_from(owner),
            ProcessingRequest.lease_expires_at.is_not_distinct_from(expires),
        )
        .values(**values)
        .execution_options(synchronize_session=False)
    ).rowcount)


def _set_session(db: Session, session_id: uuid.UUID, **values: Any) -> None:
    db.execute(
        update(RecordingSession).where(RecordingSession.id == session_id).values(**values)
        .execution_options(synchronize_session=False)
    )


def owned(request_id: uuid.UUID, owner: str) -> Any:
    """WHERE clause: the request is running under ``owner``'s lease."""
    return (
        (ProcessingRequest.id == request_id)
        & (ProcessingRequest.state == RequestState.running)
        & (ProcessingRequest.lease_owner == owner)
    )


def renew_lease(factory: sessionmaker[Session], request_id: uuid.UUID, owner: str,
                lease_s: float) -> bool:
    """Extend the lease; ``False`` when it is no longer ours."""
    now = utcnow()
    with session_scope(factory) as db:
        return bool(db.execute(
            update(ProcessingRequest).where(owned(request_id, owner))
            .values(lease_expires_at=now + timedelta(seconds=lease_s), heartbeat_at=now)
            .execution_options(synchronize_session=False)
        ).rowcount)


def fail_request(factory: sessionmaker[Session], request_id: uuid.UUID, owner: str,
                 session_id: uuid.UUID, reason: str) -> bool:
    """The recording cannot be analysed: request and session ``failed`` with ``reason``."""
    now = utcnow()
    with session_scope(factory) as db:
        n = db.execute(
            update(ProcessingRequest).where(owned(request_id, owner))
            .values(state=RequestState.failed, error=reason, finished_at=now,
                    lease_owner=None, lease_expires_at=None)
            .execution_options(synchronize_session=False)
        ).rowcount
        if n:
            _set_session(db, session_id, status=SessionStatus.failed, error=reason,
                         stage=None, progress_pct=None)
        return bool(n)


def release_request(factory: sessionmaker[Session], request_id: uuid.UUID, owner: str,
                    session_id: uuid.UUID) -> bool:
    """Give the request back (transient error, will be retried): ``pending``, session ``queued``."""
    with session_scope(factory) as db:
        n = db.execute(
            update(ProcessingRequest).where(owned(request_id, owner))
            .values(state=RequestState.pending, lease_owner=None, lease_expires_at=None)
            .execution_options(synchronize_session=False)
        ).rowcount
        if n:
            _set_session(db, session_id, status=SessionStatus.queued, stage=None,
                         progress_pct=None)
        return bool(n)


class LeaseKeeper:
    """Background thread renewing a lease every ``interval_s`` while the work runs.

    ``lost`` is set when a renewal finds the lease taken by someone else; the progress
    callback then stops the analysis. A failed renewal (database away) is logged and
    tried again at the next tick: the lease only expires if the outage outlasts it.
    """

    def __init__(self, factory: sessionmaker[Session], request_id: uuid.UUID, owner: str,
                 lease_s: float, interval_s: float):
        self.factory, self.request_id, self.owner = factory, request_id, owner
        self.lease_s, self.interval_s = lease_s, interval_s
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"lease-{request_id}", daemon=True)

    def __enter__(self) -> "LeaseKeeper":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=self.interval_s + 5)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                if not renew_lease(self.factory, self.request_id, self.owner, self.lease_s):
                    log.error("request %s: lease lost by %s", self.request_id, self.owner)
                    self.lost.set()
                    return
            except Exception:  # database away: the next tick tries again
                log.warning("request %s: lease renewal failed", self.request_id, exc_info=True)
