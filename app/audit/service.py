"""Append audit events: every sign-in, administrative change and access to patient data.

An action is recorded once per request: with ``Outcome.allowed`` when it is carried
out (the event is written in the request's transaction, so it commits with the
change it records), and with ``denied`` or ``not_found`` when it is refused (the
event is written in a transaction of its own after the request's one ends, so the
rollback that follows the error keeps it). Routes record through one
:class:`AuditedAccess` bound to their action name (see
:func:`app.api.deps.audited`).

The log is append-only: the ORM refuses to update or delete a stored
:class:`~app.models.AuditEvent` (see :mod:`app.models.entities`), and the database's
triggers refuse it below the ORM (:mod:`app.audit.append_only`).
"""
from __future__ import annotations

import logging
import uuid
from dataclasses import dataclass, field
from typing import Any, Protocol

from sqlalchemy.orm import Session

from app.auth.principal import Principal
from app.core.db import write_after_transaction
from app.core.errors import AppError, NotFound
from app.models import ActorType, AuditEvent, Outcome, utcnow

log = logging.getLogger(__name__)

#: The flag on ``request.state`` saying that the request's refusal is recorded (read by
#: :mod:`app.api.refusals`, which records the refusals no route did).
REFUSAL_RECORDED = "audit_refusal_recorded"

#: Longest ``detail`` kept (the column's size).
MAX_DETAIL_CHARS = 500


class _Address(Protocol):
    @property
    def host(self) -> str: ...


class Caller(Protocol):
    """What the log reads of a request: its client address (a Starlette ``Request``)."""

    @property
    def client(self) -> _Address | None: ...


def client_addr(caller: Caller | None) -> str | None:
    if caller is None or caller.client is None:
        return None
    return caller.client.host[:64]


def record_event(
    db: Session, request: Caller | None, principal: Principal | None, action: str,
    outcome: Outcome, *, patient_id: uuid.UUID | None = None,
    session_id: uuid.UUID | None = None, detail: str | None = None,
    site_id: uuid.UUID | None = None, target_id: uuid.UUID | None = None,
    changes: dict[str, Any] | None = None,
) -> AuditEvent:
    """Append one event (see the module docstring for when it is written).

    ``site_id`` defaults to the actor's site.
    """
    event_row = AuditEvent(
        at=utcnow(),
        actor_type=principal.actor_type if principal else ActorType.anonymous,
        actor_id=principal.id if principal else None,
        actor_role=principal.role_name if principal else None,
        action=action,
        patient_id=patient_id,
        session_id=session_id,
        outcome=outcome,
        client_addr=client_addr(request),
        detail=detail[:MAX_DETAIL_CHARS] if detail else None,
        site_id=site_id if site_id is not None else (principal.site_id if principal else None),
        target_id=target_id,
        changes=changes,
    )
    if outcome is Outcome.allowed:
        db.add(event_row)
    else:
        write_after_transaction(db, event_row)
        state = getattr(request, "state", None)
        if state is not None:
            setattr(state, REFUSAL_RECORDED, True)
    return event_row


def record_system_event(db: Session, action: str, *, site_id: uuid.UUID | None = None,
                        target_id: uuid.UUID | None = None,
                        changes: dict[str, Any] | None = None) -> AuditEvent:
    """Append a change made on the server's command line (actor type ``system``)."""
    event_row = AuditEvent(at=utcnow(), actor_type=ActorType.system, action=action,
                           outcome=Outcome.allowed, site_id=site_id, target_id=target_id,
                           changes=changes, detail="tremor command line")
    db.add(event_row)
    return event_row


def not_found(
    db: Session, request: Caller | None, principal: Principal | None, action: str,
    message: str, *, patient_id: uuid.UUID | None = None,
    session_id: uuid.UUID | None = None, detail: str | None = None,
) -> NotFound:
    """Record a refused read of patient data (outcome ``not_found``) and return the 404
    to raise: out of scope and absent look the same to the caller, never to the log."""
    record_event(db, request, principal, action, Outcome.not_found, patient_id=patient_id,
                 session_id=session_id, detail=detail)
    return NotFound(message)


@dataclass
class AuditedAccess:
    """One route's action, bound to its caller: recorded once, allowed or refused.

    ``principal`` is the authenticated caller; ``db`` the request's session. The
    route calls :meth:`allowed` when it serves or changes something and raises
    :meth:`not_found` for an object out of scope; any other refusal the route raises
    (403, 409, 422, ...) is recorded by :meth:`refused` on its way out.
    """

    db: Session
    request: Caller | None
    principal: Principal
    action: str
    recorded: bool = field(default=False, init=False)
    #: The patient and session a refusal names (:meth:`concerning`).
    patient_id: uuid.UUID | None = field(default=None, init=False)
    session_id: uuid.UUID | None = field(default=None, init=False)

    def concerning(self, *, patient_id: uuid.UUID | None = None,
                   session_id: uuid.UUID | None = None) -> None:
        """Name the patient and session the route acts on, for a refusal raised later."""
        self.patient_id, self.session_id = patient_id, session_id

    def allowed(self, *, patient_id: uuid.UUID | None = None,
                session_id: uuid.UUID | None = None, detail: str | None = None,
                site_id: uuid.UUID | None = None, target_id: uuid.UUID | None = None,
                changes: dict[str, Any] | None = None) -> AuditEvent:
        self.recorded = True
        return record_event(self.db, self.request, self.principal, self.action,
                            Outcome.allowed, patient_id=patient_id, session_id=session_id,
                            detail=detail, site_id=site_id, target_id=target_id,
                            changes=changes)

    def not_found(self, message: str, *, patient_id: uuid.UUID | None = None,
                  session_id: uuid.UUID | None = None, detail: str | None = None) -> NotFound:
        self.recorded = True
        return not_found(self.db, self.request, self.principal, self.action, message,
                         patient_id=patient_id, session_id=session_id, detail=detail)

    def refused(self, error: AppError) -> None:
        """Record ``error`` (raised by the route) unless the route recorded already."""
        if self.recorded:
            return
        self.recorded = True
        outcome = Outcome.not_found if error.status == 404 else Outcome.denied
        record_event(self.db, self.request, self.principal, self.action, outcome,
                     patient_id=self.patient_id, session_id=self.session_id,
                     detail=f"{error.status}: {error.detail or error.title}")

    @property
    def identified(self) -> bool:
        return self.principal.identified
