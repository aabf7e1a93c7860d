"""Patient views: full for clinicians, pseudonymised for researchers.

The researcher view has no ``external_id`` and no times, only dates (the day in UTC).
"""
from __future__ import annotations

import uuid
from datetime import date, datetime

from pydantic import BaseModel

from app.models import SessionStatus


class SessionBrief(BaseModel):
    id: uuid.UUID
    acquired_at: datetime | None = None  # clinicians
    acquired_on: date  # everyone
    limb: str
    pose: str
    clothing: str | None
    status: SessionStatus
    error: str | None = None


class PatientOut(BaseModel):
    id: uuid.UUID
    site_id: uuid.UUID
    pseudonym: str
    #: The hospital identifier: clinicians only (``null`` for researchers).
    external_id: str | None = None
    created_on: date
    session_count: int
    last_session_on: date | None = None
    last_session_at: datetime | None = None  # clinicians


class PatientDetail(PatientOut):
    sessions: list[SessionBrief]
