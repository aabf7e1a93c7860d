"""The ingest API's answers: an accepted upload, a tus upload's progress and outcome
(a session's state: :mod:`app.sessions.schemas`)."""
from __future__ import annotations

import uuid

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
