"""Turn patient rows into the view a principal may see (pseudonymised for researchers)."""
from __future__ import annotations

from datetime import UTC, datetime

from app.models import Patient, RecordingSession
from app.patients.schemas import PatientDetail, PatientOut, SessionBrief


def _day(value: datetime):
    return value.astimezone(UTC).date()


def patient_view(patient: Patient, session_count: int, last: datetime | None, *,
                 identified: bool) -> PatientOut:
    """``identified``: the caller may see the hospital id and exact times (clinicians)."""
    return PatientOut(
        id=patient.id, site_id=patient.site_id, pseudonym=patient.pseudonym,
        external_id=patient.external_id if identified else None,
        created_on=_day(patient.created_at), session_count=session_count,
        last_session_on=_day(last) if last else None,
        last_session_at=last if identified else None,
    )


def session_view(session: RecordingSession, *, identified: bool) -> SessionBrief:
    return SessionBrief(
        id=session.id, acquired_at=session.acquired_at if identified else None,
        acquired_on=_day(session.acquired_at), limb=session.limb, pose=session.pose,
        clothing=session.clothing, status=session.status, error=session.error,
    )


def patient_detail(patient: Patient, sessions: list[RecordingSession], *,
                   identified: bool) -> PatientDetail:
    last = max((s.acquired_at for s in sessions), default=None)
    base = patient_view(patient, len(sessions), last, identified=identified)
    return PatientDetail(**base.model_dump(),
                         sessions=[session_view(s, identified=identified) for s in sessions])
