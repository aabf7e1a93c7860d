"""What ``GET /api/v1/sessions/{id}`` answers."""
from __future__ import annotations

import uuid
from datetime import date, datetime

from pydantic import BaseModel

from app.models import SessionStatus


class StoredFileOut(BaseModel):
    role: str
    sha256: str
    size_bytes: int


class SessionOut(BaseModel):
    """A session's state. Researchers get dates only and no hospital id."""

    id: uuid.UUID
    status: SessionStatus
    error: str | None = None
    #: Pipeline stage while processing (decode, flow, spectra, accelerometer, alignment, store).
    stage: str | None = None
    progress_pct: float | None = None
    patient_id: uuid.UUID
    patient_pseudonym: str
    patient_external_id: str | None = None  # clinicians and the uploading station
    acquired_at: datetime | None = None  # clinicians and the uploading station
    acquired_on: date
    limb: str
    pose: str
    clothing: str | None = None
    bundle_sha256: str
    content_sha256: str | None = None
    bundle_size_bytes: int
    uploaded_on: date
    files: list[StoredFileOut] = []
