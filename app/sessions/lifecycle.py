"""A session's status and the one way it changes: :func:`transition`.

A session is born ``queued`` (:func:`new_session`, the ingest), a worker's claim makes it
``processing``, its run ends it ``done`` or ``failed``; a reprocess, a release (a
transient error, a clean shutdown) or a requeue makes it ``queued`` again.
:data:`TRANSITIONS` lists every change that may happen and why; any other raises
:class:`IllegalTransition`.

Every change happens under the session row's lock (:func:`lock`): ``SELECT ... FOR
UPDATE`` on PostgreSQL (a row lock held to the end of the transaction). SQLite has no row
locks and ignores ``FOR UPDATE``: its transactions begin ``IMMEDIATE``
(:func:`app.core.db.make_engine`), so the transaction already holds the database's write
lock. Either way, two transactions that lock one session run one after the other: a
claim, a run's ending and a reprocess of one session never interleave.
"""
from __future__ import annotations

import uuid
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.core.db import rows_changed
from app.models import RecordingSession, SessionStatus

Q, P, D, F = (SessionStatus.queued, SessionStatus.processing, SessionStatus.done,
              SessionStatus.failed)

#: ``(from, to)``: why it may happen. A reprocess does not wait for a run in progress
#: (the report keeps showing the latest finished run), so a run may end a session that a
#: reprocess made ``queued`` again, and the reprocess's claim then finds it ended.
TRANSITIONS: dict[tuple[SessionStatus, SessionStatus], str] = {
    (Q, P): "a worker claimed its request",
    (P, P): "a worker took over an interrupted delivery",
    (D, P): "a worker claimed a reprocess queued before the previous run ended",
    (F, P): "a worker claimed a reprocess queued before the previous run ended",
    (P, D): "its run was stored",
    (Q, D): "a run stored while a reprocess waits",
    (P, F): "its run failed or was interrupted too often",
    (Q, F): "its request failed before or while a reprocess waits",
    (D, F): "a reprocess's request failed: its retries ran out",
    (F, F): "a reprocess's request failed: its retries ran out",
    (Q, Q): "reprocessed while waiting",
    (P, Q): "reprocessed, or its run gave the request back (transient error, shutdown)",
    (D, Q): "reprocessed",
    (F, Q): "reprocessed",
}


class IllegalTransition(RuntimeError):
    """A status change :data:`TRANSITIONS` does not allow (a bug, never a user's error)."""

    def __init__(self, session_id: uuid.UUID, before: SessionStatus, after: SessionStatus):
        super().__init__(f"session {session_id}: {before.value} -> {after.value} "
                         "is not a transition of a session's life")
        self.session_id, self.before, self.after = session_id, before, after


def allowed(before: SessionStatus, after: SessionStatus) -> bool:
    return (before, after) in TRANSITIONS


def new_session(**columns: Any) -> RecordingSession:
    """A session row as ingest creates it: ``queued`` (not yet added to the database)."""
    return RecordingSession(**columns, status=SessionStatus.queued)


def lock(db: Session, session_id: Any) -> SessionStatus | None:
    """Take the session row's lock (module docstring) and return its status (``None``:
    no such session). ``session_id`` may be a scalar subquery. Make it the
    transaction's first statement when what follows must be read under the lock."""
    status = db.scalar(select(RecordingSession.status)
                       .where(RecordingSession.id == session_id).with_for_update())
    return None if status is None else SessionStatus(status)


def transition(db: Session, session_id: uuid.UUID, to: SessionStatus, *,
               error: str | None = None, stage: str | None = None,
               progress_pct: float | None = None) -> bool:
    """Change the session's status to ``to`` under its lock, with its error, stage and
    percent (each cleared unless given). ``False``: no such session. Raises
    :class:`IllegalTransition` for a change :data:`TRANSITIONS` does not list."""
    before = lock(db, session_id)
    if before is None:
        return False
    if not allowed(before, to):
        raise IllegalTransition(session_id, before, to)
    return bool(rows_changed(db,
        update(RecordingSession).where(RecordingSession.id == session_id)
        .values(status=to, error=error, stage=stage, progress_pct=progress_pct)
        .execution_options(synchronize_session=False)
    ))


def record_progress(db: Session, session_id: uuid.UUID, stage: str, pct: float) -> None:
    """The stage and percent of a ``processing`` session (a session no longer processing
    keeps its status: progress never changes it)."""
    db.execute(
        update(RecordingSession)
        .where(RecordingSession.id == session_id,
               RecordingSession.status == SessionStatus.processing)
        .values(stage=stage, progress_pct=pct)
        .execution_options(synchronize_session=False)
    )
