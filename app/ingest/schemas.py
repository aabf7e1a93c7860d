"""The ingest API's answers: an accepted upload, a session's state, a tus upload's
progress and outcome."""
from __future__ import annotations

import uuid
from datetime import date, datetime

from pydantic import BaseModel

from app.core.errors import ErrorItem
from app.models import SessionStatus


class SessionAccepted(BaseModel):
    """Answer to an upload: the session's id and status."""

    id: uuid.UUID
    status: SessionStatus
    duplicate: bool = False
    #: The recording's identity (manifest and every listed file's SHA-256).
    content_sha256: str | None = None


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


class UploadOut(BaseModel):
    """``GET /uploads/{id}``: progress and outcome of a resumable upload."""

    id: str
    length: int
    offset: int
    complete: bool
    metadata: dict[str, str]
    sha256: str | None = None
    session_id: uuid.UUID | None = None
    session_status: SessionStatus | None = None
    duplicate: bool | None = None
    #: The stored session's content identity, once there is one.
    content_sha256: str | None = None
    errors: list[ErrorItem] | None = None
