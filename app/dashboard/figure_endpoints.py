"""``/api/v1/figures``: the dashboard's Plotly figures as JSON, built from stored reports.

Clinicians only; each read is audited through :func:`app.api.deps.audited`, and an
object outside the caller's site is answered 404.
"""
from __future__ import annotations

import uuid
from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response

from app.api.deps import audited
from app.audit.service import AuditedAccess
from app.core.errors import PROBLEM_RESPONSES
from app.dashboard import service
from app.dashboard.schemas import TrendFigures
from app.models import Role

router = APIRouter(prefix="/figures", tags=["dashboard"], responses=PROBLEM_RESPONSES)

TrendsReader = Annotated[AuditedAccess, audited("figure.trends", Role.clinician)]
FigureReader = Annotated[AuditedAccess, audited("figure.session", Role.clinician)]


@router.get("/patients/{patient_id}/trends", responses={200: {"model": TrendFigures}})
def trend_figures(
    patient_id: uuid.UUID, access: TrendsReader,
    task: Annotated[Literal["rest", "postural", "kinetic", "other"] | None,
                    Query(description="only sessions of this task")] = None,
) -> Response:
    """Per limb: dominant frequency and peak-to-peak amplitude over time (Plotly JSON)."""
    result = service.patient_trends_json(access.db, access.principal, patient_id, task)
    if result is None:
        raise access.not_found(f"no patient {patient_id}", patient_id=patient_id)
    access.allowed(patient_id=patient_id)
    return Response(result, media_type="application/json")


@router.get("/sessions/{session_id}", responses={
    200: {"description": "{psd, displacement, alignment}: Plotly figure JSON each"}})
def session_figures(session_id: uuid.UUID, access: FigureReader) -> Response:
    """All figures of a session report in one answer (one report read, one audit event).

    404 when the session is out of scope or not analysed yet.
    """
    found = service.session_report(access.db, access.principal, session_id)
    if found is None:
        raise access.not_found(f"no session {session_id}", session_id=session_id)
    session, report, run_number = found
    if report is None or run_number is None:
        raise access.not_found(f"session {session_id} has no report yet",
                               patient_id=session.patient_id, session_id=session.id,
                               detail="not analysed yet")
    body = service.session_figures_json(session.id, run_number, report)
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return Response(body, media_type="application/json")
