"""``/api/v1/dashboard``: the clinician dashboard's JSON views, notes, ratings and
acknowledgements (the pages are :mod:`app.dashboard.pages`, the figures
:mod:`app.dashboard.figure_endpoints`).

The views are for clinicians (hospital ids, exact times). Like every route touching
patient data each is audited through :func:`app.api.deps.audited`, allowed or refused,
and answers an object outside the caller's site with 404.
"""
from __future__ import annotations

import json
import uuid
from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from fastapi import Path as PathParam
from fastapi.responses import Response

from app.api.deps import audited
from app.audit.service import AuditedAccess
from app.core.errors import PROBLEM_RESPONSES, BadRequest, problem_responses
from app.core.limits import IDENTIFIER_PATTERN, Identifier
from app.dashboard import notes, ratings, service, visits
from app.dashboard.conditional import NOT_MODIFIED, conditional_json
from app.dashboard.schemas import (
    Acknowledgement,
    Comparison,
    NoteList,
    NoteText,
    NoteView,
    PatientList,
    PatientPage,
    RatingList,
    RatingScore,
    RatingView,
    SessionPage,
    VisitSummary,
)
from app.models import RecordingSession, Role
from app.research import fhir
from app.sessions.scope import visible_session

router = APIRouter(prefix="/dashboard", tags=["dashboard"], responses=PROBLEM_RESPONSES)

#: Clinicians only, each route audited under its own action.
PatientsReader = Annotated[AuditedAccess, audited("dashboard.patients", Role.clinician)]
PatientReader = Annotated[AuditedAccess, audited("dashboard.patient", Role.clinician)]
SessionReader = Annotated[AuditedAccess, audited("dashboard.session", Role.clinician)]
NotesReader = Annotated[AuditedAccess, audited("note.read", Role.clinician)]
NoteAdder = Annotated[AuditedAccess, audited("note.add", Role.clinician)]
NoteEditor = Annotated[AuditedAccess, audited("note.edit", Role.clinician)]
RatingsReader = Annotated[AuditedAccess, audited("rating.read", Role.clinician)]
RatingSetter = Annotated[AuditedAccess, audited("rating.set", Role.clinician)]
Acknowledger = Annotated[AuditedAccess, audited("session.acknowledge", Role.clinician)]
Unacknowledger = Annotated[AuditedAccess, audited("session.unacknowledge", Role.clinician)]
VisitReader = Annotated[AuditedAccess, audited("dashboard.visit", Role.clinician)]
VisitReportReader = Annotated[AuditedAccess, audited("fhir.diagnostic_report", Role.clinician)]
CompareReader = Annotated[AuditedAccess, audited("dashboard.compare", Role.clinician)]


@router.get("/patients", response_model=PatientList, responses=NOT_MODIFIED)
def dashboard_patients(
    request: Request, access: PatientsReader,
    q: Annotated[Identifier | None, Query(max_length=128, pattern=IDENTIFIER_PATTERN,
                                   description="search by hospital id (substring)")] = None,
) -> Response:
    """The site's patients: last session, latest POFF per limb, sessions needing a look.

    Conditional (``ETag`` / ``If-None-Match``: 304 when unchanged), as the page polls it."""
    result = service.list_patients(access.db, access.principal, q.strip() if q else None)
    return conditional_json(request, access, result, detail=f"{len(result.patients)} patients")


@router.get("/patients/{patient_id}", response_model=PatientPage, responses=NOT_MODIFIED)
def dashboard_patient(request: Request, patient_id: uuid.UUID, access: PatientReader
                      ) -> Response:
    """One patient's sessions with status in words and their POFF summary (conditional)."""
    page = service.patient_page(access.db, access.principal, patient_id)
    if page is None:
        raise access.not_found(f"no patient {patient_id}", patient_id=patient_id)
    return conditional_json(request, access, page, patient_id=page.id)


@router.get("/sessions/{session_id}", response_model=SessionPage, responses=NOT_MODIFIED)
def dashboard_session(request: Request, session_id: uuid.UUID, access: SessionReader
                      ) -> Response:
    """A session: progress while processing, the reason in words when failed, the report
    view (conditional)."""
    page = service.session_page(access.db, access.principal, session_id)
    if page is None:
        raise access.not_found(f"no session {session_id}", session_id=session_id)
    return conditional_json(request, access, page, patient_id=page.patient_id,
                            session_id=page.id)


@router.get("/visits/{session_id}", response_model=VisitSummary)
def dashboard_visit(session_id: uuid.UUID, access: VisitReader) -> VisitSummary:
    """The visit the session belongs to: every analysed limb × task with its headline,
    the clinician's ratings and the change since the last comparable session before the
    visit, and the left-right asymmetry (:mod:`app.dashboard.visits`)."""
    visit = visits.visit_summary(access.db, access.principal, session_id)
    if visit is None:
        raise access.not_found(f"no session {session_id}", session_id=session_id)
    access.allowed(patient_id=visit.patient_id, session_id=session_id,
                   detail=f"{len(visit.rows)} sessions")
    return visit


@router.get("/visits/{session_id}/fhir", responses={200: {
    "content": {fhir.MEDIA_TYPE: {}},
    "description": "the visit as a FHIR R4 DiagnosticReport referencing its Observations"}})
def visit_diagnostic_report(session_id: uuid.UUID, access: VisitReportReader) -> Response:
    """The visit as a FHIR R4 ``DiagnosticReport``: its ``result`` references the
    clinical method's Observation of each session (ids as ``GET /fhir/Observation``
    serves them to clinicians), its ``conclusion`` the headlines in words."""
    visit = visits.visit_summary(access.db, access.principal, session_id)
    if visit is None:
        raise access.not_found(f"no session {session_id}", session_id=session_id)
    body = visits.fhir_report(visit, access.principal.site_id)
    access.allowed(patient_id=visit.patient_id, session_id=session_id)
    return Response(json.dumps(body), media_type=fhir.MEDIA_TYPE)


# --------------------------------------------------------------------------- notes, ratings

def _scoped_session(access: AuditedAccess, session_id: uuid.UUID) -> RecordingSession:
    """The session if the caller may read it (named in a later refusal); else the
    audited 404."""
    session = visible_session(access.db, access.principal, session_id)
    if session is None:
        raise access.not_found(f"no session {session_id}", session_id=session_id)
    access.concerning(patient_id=session.patient_id, session_id=session.id)
    return session


@router.get("/sessions/{session_id}/notes", response_model=NoteList)
def session_notes(session_id: uuid.UUID, access: NotesReader) -> NoteList:
    """The clinicians' notes on a session, each with every version, oldest first."""
    session = _scoped_session(access, session_id)
    result = NoteList(notes=notes.session_notes(access.db, session.id))
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return result


@router.post("/sessions/{session_id}/notes", response_model=NoteView,
             status_code=status.HTTP_201_CREATED)
def add_note(session_id: uuid.UUID, body: NoteText, access: NoteAdder) -> NoteView:
    """A new note on the session by the caller (audited)."""
    session = _scoped_session(access, session_id)
    note = notes.add_note(access.db, access.principal, session, body.text)
    access.allowed(patient_id=session.patient_id, session_id=session.id,
                   detail=f"note {note.note_id} version 1")
    return note


@router.put("/sessions/{session_id}/notes/{note_id}", response_model=NoteView)
def edit_note(session_id: uuid.UUID, note_id: uuid.UUID, body: NoteText,
              access: NoteEditor) -> NoteView:
    """A new version of a note; the earlier versions stay readable (audited)."""
    session = _scoped_session(access, session_id)
    note = notes.edit_note(access.db, access.principal, session, note_id, body.text)
    if note is None:
        raise access.not_found(f"no note {note_id} on this session",
                               patient_id=session.patient_id, session_id=session.id)
    access.allowed(patient_id=session.patient_id, session_id=session.id,
                   detail=f"note {note_id} version {note.version}")
    return note


@router.get("/sessions/{session_id}/ratings", response_model=RatingList)
def session_ratings(session_id: uuid.UUID, access: RatingsReader) -> RatingList:
    """The clinicians' rating-scale scores on a session: every item its task rates, each
    with its current score and every version."""
    session = _scoped_session(access, session_id)
    result = ratings.session_ratings(access.db, session)
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return result


@router.put("/sessions/{session_id}/ratings/{item}", response_model=RatingView)
def set_rating(session_id: uuid.UUID,
               item: Annotated[str, PathParam(max_length=8, pattern=r"^[0-9a-z.]+$",
                                         description="3.15, 3.16, 3.17, 3.18, 4a, 4b or 4c")],
               body: RatingScore, access: RatingSetter) -> RatingView:
    """The caller's score on one item (a new version; earlier ones stay readable;
    ``null`` withdraws). 422 for an item the session's task does not rate or a score the
    item does not allow (audited as denied)."""
    session = _scoped_session(access, session_id)
    rating = ratings.set_rating(access.db, access.principal, session, item, body.score)
    access.allowed(patient_id=session.patient_id, session_id=session.id,
                   detail=f"item {item} version {rating.version} score {body.score}")
    return rating


@router.put("/sessions/{session_id}/acknowledgement", response_model=Acknowledgement,
            responses=problem_responses(409))
def acknowledge_failure(session_id: uuid.UUID, access: Acknowledger) -> Acknowledgement:
    """Acknowledge a failed session: it leaves "needs attention" (409 unless failed,
    audited as denied)."""
    session = _scoped_session(access, session_id)
    notes.acknowledge(access.principal, session)
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return Acknowledgement(session_id=session.id, acknowledged_at=session.acknowledged_at)


@router.delete("/sessions/{session_id}/acknowledgement", response_model=Acknowledgement)
def withdraw_acknowledgement(session_id: uuid.UUID, access: Unacknowledger
                             ) -> Acknowledgement:
    """Withdraw an acknowledgement: a failed session needs attention again."""
    session = _scoped_session(access, session_id)
    notes.withdraw_acknowledgement(session)
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return Acknowledgement(session_id=session.id, acknowledged_at=None)


@router.get("/compare", response_model=Comparison, responses=problem_responses(400))
def compare(access: CompareReader,
            a: Annotated[uuid.UUID, Query(description="one session")],
            b: Annotated[uuid.UUID, Query(description="another session of the same patient")],
            ) -> Comparison:
    """Two sessions of one patient side by side: context, summaries with differences (B - A,
    A the earlier) and the POFF PSDs overlaid (400 for two patients' sessions, audited
    as denied)."""
    try:
        result = service.compare_sessions(access.db, access.principal, a, b)
    except service.NotComparable as exc:
        raise BadRequest(str(exc)) from exc
    if result is None:
        raise access.not_found(f"no sessions {a} and {b}", detail=f"sessions {a} {b}")
    access.allowed(patient_id=result.patient_id, session_id=result.a.id,
                   detail=f"compared with session {result.b.id}")
    return result
