"""Pipeline routes: a patient's history of analysed sessions, as JSON and as CSV.

(The routes of one session, its reprocess, runs, report and result, are
:mod:`app.sessions.endpoints`'.) Scope and audit as the patient routes: what the caller
may not read is 404 (audited ``not_found``), a role that may not call the route is 403
(audited ``denied`` by :func:`app.api.deps.audited`), every served read is audited
``allowed``. Researchers are refused (403): they read every site pseudonymised through
``/api/v1/research``.
"""
from __future__ import annotations

import uuid
from datetime import UTC
from typing import Annotated, Any

from fastapi import APIRouter, Response
from pydantic import BaseModel

from app.analysis.method_names import REFERENCE_METHOD
from app.api.deps import audited
from app.audit.service import AuditedAccess
from app.core.errors import PROBLEM_RESPONSES
from app.models import Role
from app.patients import repository as patients
from app.pipeline import repository
from app.pipeline.history_csv import history_csv
from app.pipeline.schemas import GroundTruth, HistoryPoint, LimbHistory, PatientHistory

router = APIRouter(tags=["pipeline"], responses=PROBLEM_RESPONSES)

READERS = (Role.clinician,)
HistoryReader = Annotated[AuditedAccess, audited("patient.history", *READERS)]


def _fields(row, schema: type[BaseModel]) -> dict[str, Any]:
    """The summary columns of a history row that ``schema`` has, by name."""
    skip = {"session_id", "acquired_at", "acquired_on", "ground_truth"}
    return {name: getattr(row, name) for name in schema.model_fields if name not in skip}


def _history(access: AuditedAccess, patient_id: uuid.UUID,
             detail: str | None = None) -> PatientHistory:
    patient = patients.get_patient(access.db, access.principal, patient_id)
    if patient is None:
        raise access.not_found(f"no patient {patient_id}", patient_id=patient_id)
    db, who = access.db, access.identified
    limbs: dict[str, LimbHistory] = {}
    for limb, methods in repository.history_rows(db, patient.id).items():
        truth = {r.session_id: GroundTruth(**_fields(r, GroundTruth))
                 for r in methods.get(REFERENCE_METHOD, [])}
        series: dict[str, list[HistoryPoint]] = {}
        for method, rows in methods.items():
            series[method] = [
                HistoryPoint(
                    **_fields(r, HistoryPoint),
                    session_id=r.session_id, acquired_at=r.acquired_at if who else None,
                    acquired_on=r.acquired_at.astimezone(UTC).date(),
                    ground_truth=None if method == REFERENCE_METHOD else truth.get(r.session_id),
                )
                for r in rows
            ]
        limbs[limb] = LimbHistory(**series)
    access.allowed(patient_id=patient.id, detail=detail)
    return PatientHistory(patient_id=patient.id, pseudonym=patient.pseudonym,
                          external_id=patient.external_id if who else None, limbs=limbs)


@router.get("/patients/{patient_id}/history", response_model=PatientHistory)
def patient_history(patient_id: uuid.UUID, access: HistoryReader) -> PatientHistory:
    """Per limb and per method, the patient's session summaries over time (oldest first),
    each contactless point with the session's accelerometer ground truth if it had one."""
    return _history(access, patient_id)


@router.get("/patients/{patient_id}/history.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}},
                             "description": "one row per session and method"}})
def patient_history_csv(patient_id: uuid.UUID, access: HistoryReader) -> Response:
    """The history as CSV: one row per session and method, the columns named and defined
    as the JSON history's (the report's ``MethodSummary`` names), numbers unrounded."""
    history = _history(access, patient_id, detail="csv")
    return Response(history_csv(history), media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition":
                             f'attachment; filename="history-{history.pseudonym}.csv"'})
