from __future__ import annotations

import uuid
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import AuditEvent, Outcome


def list_events(
    db: Session, *, actor_id: uuid.UUID | None = None, patient_id: uuid.UUID | None = None,
    session_id: uuid.UUID | None = None, outcome: Outcome | None = None,
    action: str | None = None, since: datetime | None = None, until: datetime | None = None,
    limit: int = 100, offset: int = 0,
) -> list[AuditEvent]:
    """Events matching every given filter, newest first; ``since`` inclusive, ``until`` exclusive."""
    statement = select(AuditEvent)
    if actor_id is not None:
        statement = statement.where(AuditEvent.actor_id == actor_id)
    if patient_id is not None:
        statement = statement.where(AuditEvent.patient_id == patient_id)
    if session_id is not None:
        statement = statement.where(AuditEvent.session_id == session_id)
    if outcome is not None:
        statement = statement.where(AuditEvent.outcome == outcome)
    if action is not None:
        statement = statement.where(AuditEvent.action == action)
    if since is not None:
        statement = statement.where(AuditEvent.at >= since)
    if until is not None:
        statement = statement.where(AuditEvent.at < until)
    statement = statement.order_by(AuditEvent.at.desc(), AuditEvent.id.desc())
    return list(db.scalars(statement.limit(limit).offset(offset)))
