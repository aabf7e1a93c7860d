"""Append audit events.

Every route that reads or writes patient data calls :func:`record_event` once per
request: with ``Outcome.allowed`` when it serves the data (the event is written in
the request's transaction, so it commits with the data), and with ``denied`` or
``not_found`` when it refuses (the event is written in a transaction of its own
after the request's one ends, so the rollback that follows the error keeps it).
Role refusals are recorded by :func:`app.api.deps.allow` with ``audit_action``.
"""
from __future__ import annotations

import logging
import uuid
from typing import TYPE_CHECKING

from fastapi import Request
from sqlalchemy.orm import Session, sessionmaker

from app.core.db import after_transaction, session_scope
from app.core.errors import NotFound
from app.models import ActorType, AuditEvent, Outcome, utcnow

if TYPE_CHECKING:
    from app.api.deps import Principal

log = logging.getLogger(__name__)


def record_event(
    db: Session, request: Request | None, principal: "Principal | None", action: str,
    outcome: Outcome, *, patient_id: uuid.UUID | None = None,
    session_id: uuid.UUID | None = None, detail: str | None = None,
) -> AuditEvent:
    """Append one event (see the module docstring for when it is written)."""
    event = AuditEvent(
        at=utcnow(),
        actor_type=principal.actor_type if principal else ActorType.anonymous,
        actor_id=principal.id if principal else None,
        actor_role=principal.role_name if principal else None,
        action=action,
        patient_id=patient_id,
        session_id=session_id,
        outcome=outcome,
        client_addr=request.client.host if request is not None and request.client else None,
        detail=detail[:500] if detail else None,
    )
    if outcome is Outcome.allowed:
        db.add(event)
    else:
        factory = sessionmaker(bind=db.get_bind(), expire_on_commit=False)

        def write() -> None:
            with session_scope(factory) as own:
                own.add(event)

        after_transaction(db, write)
    return event


def not_found(
    db: Session, request: Request | None, principal: "Principal | None", action: str,
    message: str, *, patient_id: uuid.UUID | None = None,
    session_id: uuid.UUID | None = None, detail: str | None = None,
) -> NotFound:
    """Record a refused read of patient data (outcome ``not_found``) and return the 404
    to raise: out of scope and absent look the same to the caller, never to the log."""
    record_event(db, request, principal, action, Outcome.not_found, patient_id=patient_id,
                 session_id=session_id, detail=detail)
    return NotFound(message)
