"""Reads of patients scoped by who asks (sessions: :mod:`app.sessions.scope`).

What a principal may not see is not in the result set at all, so an out-of-scope
id is simply *not found* (404), never *forbidden*: the caller learns nothing about
other sites. Clinicians see their own site; researchers every site; everyone else
nothing (Polar's ``get_readable_statement``).
"""
from __future__ import annotations

import uuid
from datetime import datetime

from sqlalchemy import Select, false, func, select
from sqlalchemy.orm import Session

from app.auth.principal import Principal
from app.models import Patient, RecordingSession, Role


def readable_patients(principal: Principal) -> Select[Patient]:
    """``SELECT patients`` restricted to what ``principal`` may read."""
    statement = select(Patient)
    if principal.role is Role.clinician:
        return statement.where(Patient.site_id == principal.site_id)
    if principal.role is Role.researcher:
        return statement
    return statement.where(false())


def get_patient(db: Session, principal: Principal, patient_id: uuid.UUID) -> Patient | None:
    return db.scalar(readable_patients(principal).where(Patient.id == patient_id))


def list_patients(
    db: Session, principal: Principal, *, external_id: str | None = None,
    limit: int = 100, offset: int = 0,
) -> list[tuple[Patient, int, datetime | None]]:
    """Patients with their session count and last acquisition time, newest activity first."""
    stats = (
        select(RecordingSession.patient_id.label("pid"),
               func.count(RecordingSession.id).label("n"),
               func.max(RecordingSession.acquired_at).label("last"))
        .group_by(RecordingSession.patient_id).subquery()
    )
    statement = (
        readable_patients(principal)
        .add_columns(func.coalesce(stats.c.n, 0), stats.c.last)
        .outerjoin(stats, stats.c.pid == Patient.id)
        .order_by(Patient.created_at.desc(), Patient.id)
        .limit(limit).offset(offset)
    )
    if external_id:
        # Only principals who may see external ids can search by them (clinicians).
        if principal.role is not Role.clinician:
            return []
        statement = statement.where(Patient.external_id.contains(external_id, autoescape=True))
    return [(row[0], int(row[1]), row[2]) for row in db.execute(statement).all()]


def patient_sessions(db: Session, patient_id: uuid.UUID) -> list[RecordingSession]:
    return list(db.scalars(
        select(RecordingSession).where(RecordingSession.patient_id == patient_id)
        .order_by(RecordingSession.acquired_at.desc())))
