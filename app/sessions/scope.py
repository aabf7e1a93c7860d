"""The sessions a principal may see: :func:`readable_sessions`, :func:`visible_session`.

What a principal may not see is not in the result set at all, so an out-of-scope id is
simply *not found* (404), never *forbidden*: the caller learns nothing about other sites.
Every route that reads one session by its id goes through :func:`visible_session`.
"""
from __future__ import annotations

import uuid

from sqlalchemy import Select, false, select
from sqlalchemy.orm import Session

from app.auth.principal import Principal
from app.models import Patient, RecordingSession, Role


def readable_sessions(principal: Principal) -> Select[RecordingSession]:
    """``SELECT sessions`` restricted to what ``principal`` may read.

    Stations read the sessions they uploaded; clinicians their site's; researchers all.
    """
    statement = select(RecordingSession)
    if principal.station is not None:
        return statement.where(RecordingSession.station_id == principal.id)
    if principal.role is Role.clinician:
        return statement.join(Patient, RecordingSession.patient_id == Patient.id).where(
            Patient.site_id == principal.site_id)
    if principal.role is Role.researcher:
        return statement
    return statement.where(false())


def reprocessable_sessions(principal: Principal) -> Select[RecordingSession]:
    """The sessions ``principal`` may reprocess: clinicians the sessions they read;
    admins their site's; the owner every session (ids only are answered, no patient
    data)."""
    if principal.role is Role.owner:
        return select(RecordingSession)
    if principal.role is Role.admin:
        return select(RecordingSession).join(
            Patient, RecordingSession.patient_id == Patient.id
        ).where(Patient.site_id == principal.site_id)
    if principal.role is Role.clinician:
        return readable_sessions(principal)
    return select(RecordingSession).where(false())


def visible_session(db: Session, principal: Principal, session_id: uuid.UUID, *,
                    among: Select[RecordingSession] | None = None
                    ) -> RecordingSession | None:
    """The session ``session_id`` if ``principal`` may read it (``among``: a narrower or
    other scope, e.g. :func:`reprocessable_sessions`), else ``None``."""
    statement = readable_sessions(principal) if among is None else among
    return db.scalar(statement.where(RecordingSession.id == session_id))
