"""One run of a processing request, from its claim to its release: :class:`Run`.

A :class:`Run` holds the request's lease and is the only writer of its state:

* :meth:`Run.claim` -- one short transaction that works the same on PostgreSQL and
  SQLite. Its first statement takes the session row's lock
  (:func:`app.sessions.lifecycle.lock`), so claims of one session are serialised
  whichever request they are for. The request is read
  again under that lock and judged: finished, held by a live lease (the same request
  elsewhere, or another request of the session), or free (pending, or running with
  an expired lease = an interrupted delivery). It is taken by compare-and-set on the
  state, owner and expiry that were read, so a heartbeat racing the claim cannot be
  overwritten silently.
* ``with run:`` -- a heartbeat thread renews the lease every ``heartbeat_s``; a
  worker that is killed stops renewing, the lease expires and the sweep sends the
  request again.
* :meth:`Run.progress` -- the analysis' ``progress(stage, fraction)`` callback; it
  stops the analysis when the lease was lost (:class:`LeaseLost`) or the executor
  is shutting down (:class:`Interrupted`).
* :meth:`Run.store` / :meth:`Run.fail` / :meth:`Run.release` -- the three endings,
  each one transaction that names the owner, so a run that lost its lease changes
  nothing.
"""
from __future__ import annotations

import enum
import logging
import threading
import time
import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from app.analysis.report import Report
from app.core.db import rows_changed, session_scope
from app.models import SessionStatus, StoredFile, utcnow
from app.models.analysis import ProcessingRequest, RequestState
from app.pipeline.bundle import StoredEntry, materialise_bundle
from app.pipeline.config import PipelineSettings
from app.pipeline.hooks import pause_point
from app.pipeline.stages import stage_pct
from app.pipeline.store import StoredRun, backend_pid, write_run
from app.sessions.lifecycle import lock, record_progress, transition
from app.store import ObjectStore

log = logging.getLogger(__name__)


class LeaseLost(RuntimeError):
    """The request's lease belongs to someone else now: this run must not store."""


class Interrupted(RuntimeError):
    """The executor is shutting down: the run gives its lease back unfinished."""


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


class Run:
    """A claimed request: its lease, progress and ending (module docstring).

    Build it with :meth:`claim`; :attr:`held` says whether the lease was taken
    (otherwise :attr:`verdict` says why not and every other method is unusable).
    """

    def __init__(self, factory: sessionmaker[Session], claim: Claim, owner: str,
                 settings: PipelineSettings, stop: threading.Event | None = None):
        self.factory, self.verdict, self.owner, self.settings = factory, claim, owner, settings
        self.request_id = claim.request_id
        self.lost = threading.Event()
        self._stop = stop or threading.Event()
        self._heartbeat_stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self._stage: str | None = None
        self._last_write = 0.0
        self._pct = 0.0
        self.started_at = utcnow()

    # -- claim -----------------------------------------------------------------------
    @classmethod
    def claim(cls, factory: sessionmaker[Session], request_id: uuid.UUID, owner: str,
              settings: PipelineSettings, *, reclaim_owner: str | None = None,
              stop: threading.Event | None = None) -> Run:
        """Try to take the lease of ``request_id`` for ``owner``.

        ``reclaim_owner``: the owner of this request's previous attempt when this is a
        retry after a transient error whose release may not have reached the database;
        that attempt's lease may be taken over at once and is not an interruption.
        ``stop``: set by the executor when it shuts down (:meth:`progress` then raises
        :class:`Interrupted`).
        """
        with session_scope(factory) as db:
            claim = _claim(db, request_id, owner, settings, reclaim_owner)
        return cls(factory, claim, owner, settings, stop)

    @property
    def held(self) -> bool:
        return self.verdict.kind is ClaimKind.claimed

    @property
    def session_id(self) -> uuid.UUID:
        assert self.verdict.session_id is not None
        return self.verdict.session_id

    # -- heartbeat -------------------------------------------------------------------
    def __enter__(self) -> Run:
        self._heartbeat = threading.Thread(target=self._renew_loop, daemon=True,
                                           name=f"lease-{self.request_id}")
        self._heartbeat.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._heartbeat_stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join(timeout=self.settings.heartbeat_s + 5)

    def _renew_loop(self) -> None:
        while not self._heartbeat_stop.wait(self.settings.heartbeat_s):
            try:
                if not self._renew():
                    log.error("request %s: lease lost by %s", self.request_id, self.owner)
                    self.lost.set()
                    return
            except Exception:  # database away: the next tick tries again
                log.warning("request %s: lease renewal failed", self.request_id, exc_info=True)

    def _renew(self) -> bool:
        now = utcnow()
        with session_scope(self.factory) as db:
            return bool(rows_changed(db,
                update(ProcessingRequest).where(self._owned())
                .values(lease_expires_at=now + timedelta(seconds=self.settings.lease_s),
                        heartbeat_at=now)
                .execution_options(synchronize_session=False)
            ))

    # -- the work --------------------------------------------------------------------
    def materialise(self, store: ObjectStore, dest_dir: Path) -> Path:
        """Copy the session's stored files out of the object store into ``dest_dir``."""
        with session_scope(self.factory) as db:
            rows = db.execute(
                select(StoredFile.role, StoredFile.sha256, StoredFile.size_bytes)
                .where(StoredFile.session_id == self.session_id)
            ).all()
        entries = [StoredEntry(r.role, r.sha256, r.size_bytes) for r in rows]
        return materialise_bundle(store, entries, dest_dir)

    def progress(self, stage: str, fraction: float) -> None:
        """Write stage and percent: on each stage change and at most once per
        ``progress_interval_s`` within a stage. A failed write is logged, not raised
        (progress is informative, the result is not)."""
        if self.lost.is_set():
            raise LeaseLost(f"lease lost during {stage}")
        if self._stop.is_set():
            raise Interrupted(f"the executor is shutting down (during {stage})")
        start, end = stage_pct().get(stage, (0.0, 100.0))
        fraction = min(max(float(fraction), 0.0), 1.0)
        # Monotonic: the analysis may revisit a stage (accelerometer after alignment).
        self._pct = max(round(start + (end - start) * fraction, 1), self._pct)
        now = time.monotonic()
        changed = stage != self._stage
        if changed or now - self._last_write >= self.settings.progress_interval_s:
            self._stage, self._last_write = stage, now
            self._write_progress(stage, self._pct)
        if changed and stage != "store":  # "store" pauses inside the store transaction
            pause_point(stage)  # test hook, see app.pipeline.hooks

    def _write_progress(self, stage: str, pct: float) -> None:
        try:
            with session_scope(self.factory) as db:
                record_progress(db, self.session_id, stage, pct)
        except Exception:
            log.warning("session %s: progress write failed", self.session_id, exc_info=True)

    # -- endings ---------------------------------------------------------------------
    def store(self, report: Report, parameters: dict[str, Any],
              timings_s: dict[str, Any]) -> StoredRun:
        """End the request ``done`` and write the whole result, in one transaction:
        another connection sees either nothing or the whole run."""
        now = utcnow()
        with session_scope(self.factory) as db:
            # The session row first: its lock serialises this with claims of the session.
            locked = lock(db, self.session_id) is not None
            ended = self._end(db, state=RequestState.done, finished_at=now, error=None)
            if not (locked and ended):
                raise LeaseLost(f"request {self.request_id} is no longer held by {self.owner}")
            transition(db, self.session_id, SessionStatus.done, progress_pct=100.0)
            stored = write_run(db, request_id=self.request_id, session_id=self.session_id,
                               worker=self.owner.split("/", 1)[0], report=report,
                               parameters=parameters, timings_s=timings_s,
                               started_at=self.started_at, finished_at=now)
            pause_point("store", db_pid=backend_pid(db))  # test hook, see app.pipeline.hooks
        return stored

    def fail(self, reason: str) -> bool:
        """The recording cannot be analysed: request and session ``failed`` with ``reason``."""
        with session_scope(self.factory) as db:
            lock(db, self.session_id)
            if not self._end(db, state=RequestState.failed, error=reason,
                             finished_at=utcnow()):
                return False
            transition(db, self.session_id, SessionStatus.failed, error=reason)
            return True

    def release(self, *, unsent: bool = False) -> bool:
        """Give the request back unfinished: ``pending``, the session ``queued``.

        ``unsent``: no message for it is on its way (the executor is shutting down),
        so the next sweep of any worker sends it at once.
        """
        values: dict[str, Any] = {"state": RequestState.pending}
        if unsent:
            values["enqueued_at"] = None
        with session_scope(self.factory) as db:
            lock(db, self.session_id)
            if not self._end(db, **values):
                return False
            transition(db, self.session_id, SessionStatus.queued)
            return True

    def _owned(self) -> Any:
        return owned(self.request_id, self.owner)

    def _end(self, db: Session, **values: Any) -> bool:
        return bool(rows_changed(db,
            update(ProcessingRequest).where(self._owned())
            .values(lease_owner=None, lease_expires_at=None, **values)
            .execution_options(synchronize_session=False)
        ))


# -- the claim transaction ---------------------------------------------------------------
def _claim(db: Session, request_id: uuid.UUID, owner: str, settings: PipelineSettings,
           reclaim_owner: str | None) -> Claim:
    """The claim rules (module docstring), inside one transaction."""
    # The first statement takes the session row's lock, before anything is read.
    of_request = (select(ProcessingRequest.session_id)
                  .where(ProcessingRequest.id == request_id).scalar_subquery())
    if lock(db, of_request) is None:
        return Claim(ClaimKind.gone, request_id)
    req = db.execute(
        select(ProcessingRequest).where(ProcessingRequest.id == request_id)
        .execution_options(populate_existing=True)
    ).scalar_one()
    session_id, now = req.session_id, utcnow()
    if req.state in (RequestState.done, RequestState.failed):
        return Claim(ClaimKind.finished, request_id, session_id)
    busy = _busy(db, req, now, reclaim_owner)
    if busy is not None:
        return busy
    interrupted = req.state == RequestState.running and req.lease_owner != reclaim_owner
    interruptions = req.interruptions + (1 if interrupted else 0)
    observed = (req.state, req.lease_owner, req.lease_expires_at)
    if interruptions >= settings.max_interruptions:
        return _exhaust(db, req, observed, interruptions, now)
    taken = _cas(
        db, request_id, observed,
        state=RequestState.running, lease_owner=owner,
        lease_expires_at=now + timedelta(seconds=settings.lease_s), heartbeat_at=now,
        claims=req.claims + 1, interruptions=interruptions, started_at=now, error=None,
    )
    if not taken:
        return Claim(ClaimKind.busy_same, request_id, session_id)
    transition(db, session_id, SessionStatus.processing, stage="decode", progress_pct=0.0)
    if interrupted:
        log.warning("request %s: taking over an interrupted delivery (%d so far)",
                    request_id, interruptions)
    return Claim(ClaimKind.claimed, request_id, session_id, owner=owner,
                 parameters=req.parameters, interruptions=interruptions)


def _busy(db: Session, req: ProcessingRequest, now: datetime,
          reclaim_owner: str | None) -> Claim | None:
    """A live lease on this request (not the one a retry may reclaim) or on another
    request of the session; ``None`` when the request is free to take."""
    expires = req.lease_expires_at
    if (req.state == RequestState.running and expires is not None and expires > now
            and (reclaim_owner is None or req.lease_owner != reclaim_owner)):
        return Claim(ClaimKind.busy_same, req.id, req.session_id,
                     retry_after_s=(expires - now).total_seconds())
    other_expiry = db.scalar(
        select(ProcessingRequest.lease_expires_at)
        .where(ProcessingRequest.session_id == req.session_id,
               ProcessingRequest.id != req.id,
               ProcessingRequest.state == RequestState.running,
               ProcessingRequest.lease_expires_at > now)
        .order_by(ProcessingRequest.lease_expires_at.desc()).limit(1)
    )
    if other_expiry is None:
        return None
    return Claim(ClaimKind.busy_other, req.id, req.session_id,
                 retry_after_s=(other_expiry - now).total_seconds() + 1.0)


def _exhaust(db: Session, req: ProcessingRequest,
             observed: tuple[RequestState, str | None, datetime | None],
             interruptions: int, now: datetime) -> Claim:
    """Interrupted too often: the request and the session fail with the count in words."""
    reason = interrupted_reason(interruptions)
    if not _cas(db, req.id, observed, state=RequestState.failed, error=reason,
                interruptions=interruptions, finished_at=now,
                lease_owner=None, lease_expires_at=None):
        return Claim(ClaimKind.busy_same, req.id, req.session_id)
    transition(db, req.session_id, SessionStatus.failed, error=reason)
    log.error("request %s: %s", req.id, reason)
    return Claim(ClaimKind.exhausted, req.id, req.session_id, interruptions=interruptions)


def _cas(db: Session, request_id: uuid.UUID,
         observed: tuple[RequestState, str | None, datetime | None], **values: Any) -> bool:
    state, owner, expires = observed
    return bool(rows_changed(db,
        update(ProcessingRequest)
        .where(
            ProcessingRequest.id == request_id,
            ProcessingRequest.state == state,
            ProcessingRequest.lease_owner.is_not_distinct_from(owner),
            ProcessingRequest.lease_expires_at.is_not_distinct_from(expires),
        )
        .values(**values)
        .execution_options(synchronize_session=False)
    ))


def owned(request_id: uuid.UUID, owner: str) -> Any:
    """WHERE clause: the request is running under ``owner``'s lease."""
    return (
        (ProcessingRequest.id == request_id)
        & (ProcessingRequest.state == RequestState.running)
        & (ProcessingRequest.lease_owner == owner)
    )
