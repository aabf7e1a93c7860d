"""The routes of one session: ``GET /api/v1/sessions/{id}`` and its ``reprocess``,
``runs`` (and a run's ``promote``), ``report`` and ``result``. (``POST /api/v1/sessions``,
the one-request upload, is :mod:`app.ingest.endpoints`'.)

Scope and audit as the patient routes: what the caller may not read is 404 (audited
``not_found``, :func:`app.sessions.scope.visible_session`), a role that may not call the
route is 403 (audited ``denied`` by :func:`app.api.deps.audited`), every served read is
audited ``allowed``. Researchers are refused (403): they read every site pseudonymised
through ``/api/v1/research``.
"""
from __future__ import annotations

import uuid
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Body, Path, Query, Request, status
from sqlalchemy.orm import Session

from app.analysis.report import Report
from app.api.deps import STATION, SettingsDep, audited
from app.audit.service import AuditedAccess
from app.auth.principal import Principal
from app.core.db import after_commit
from app.core.errors import PROBLEM_RESPONSES, Conflict, Forbidden, problem_responses
from app.core.limits import MAX_INT32
from app.models import Patient, RecordingSession, Role, SessionStatus
from app.pipeline import clinical_run, repository
from app.pipeline.handoff import hand_off
from app.pipeline.requests import create_reprocess_request
from app.pipeline.schemas import (
    ReprocessAccepted,
    ReprocessIn,
    RequestOut,
    RunOut,
    RunsOut,
    StationResult,
)
from app.pipeline.station_result import station_result
from app.sessions.schemas import SessionOut, StoredFileOut
from app.sessions.scope import reprocessable_sessions, visible_session

router = APIRouter(tags=["sessions"], responses=PROBLEM_RESPONSES)

READERS = (Role.clinician,)
# Researchers read sessions pseudonymised through /api/v1/research only.
Reader = Annotated[AuditedAccess, audited("session.read", STATION, *READERS)]
Reprocessor = Annotated[AuditedAccess, audited("session.reprocess", Role.clinician, Role.admin,
                                               Role.owner)]
Promoter = Annotated[AuditedAccess, audited("session.promote", Role.clinician, Role.owner)]
RunsReader = Annotated[AuditedAccess, audited("session.runs", *READERS)]
ReportReader = Annotated[AuditedAccess, audited("session.report", *READERS)]
#: The uploading station reads its sessions' outcome (what it shows before the patient
#: leaves); the site's clinicians read it too.
ResultReader = Annotated[AuditedAccess, audited("session.result", STATION, *READERS)]


def _day(value: datetime) -> datetime:
    """A time cut to its day (midnight UTC), for researchers."""
    d = value.astimezone(UTC)
    return datetime(d.year, d.month, d.day, tzinfo=UTC)


def _session_or_404(access: AuditedAccess, session_id: uuid.UUID, *,
                    reprocess: bool = False) -> RecordingSession:
    among = reprocessable_sessions(access.principal) if reprocess else None
    session = visible_session(access.db, access.principal, session_id, among=among)
    if session is None:
        raise access.not_found(f"no session {session_id}", session_id=session_id)
    return session


def session_view(session: RecordingSession, principal: Principal, db: Session) -> SessionOut:
    """The view of ``session`` that ``principal`` may see."""
    patient = db.get(Patient, session.patient_id)
    assert patient is not None  # sessions.patient_id is a foreign key
    identified = principal.role is not Role.researcher
    return SessionOut(
        id=session.id, status=session.status, error=session.error, stage=session.stage,
        progress_pct=session.progress_pct, patient_id=session.patient_id,
        patient_pseudonym=patient.pseudonym,
        patient_external_id=patient.external_id if identified else None,
        acquired_at=session.acquired_at if identified else None,
        acquired_on=session.acquired_at.date(), limb=session.limb, pose=session.pose,
        clothing=session.clothing, bundle_sha256=session.bundle_sha256,
        content_sha256=session.content_sha256,
        bundle_size_bytes=session.bundle_size_bytes, uploaded_on=session.created_at.date(),
        files=[StoredFileOut(role=f.role, sha256=f.sha256, size_bytes=f.size_bytes)
               for f in session.files],
    )


def _may_change_parameters(access: AuditedAccess, session: RecordingSession) -> None:
    """403 unless the caller is the owner or the designated clinician of the session's
    site (still an active clinician there)."""
    if not clinical_run.may_change_clinical_results(access.db, access.principal,
                                                    session.patient_id):
        raise Forbidden("reprocessing with other than the default parameters, and choosing "
                        "the clinical run, is for the owner and the site's designated "
                        "clinician")


@router.post("/sessions/{session_id}/reprocess", status_code=status.HTTP_202_ACCEPTED,
             response_model=ReprocessAccepted)
def reprocess_session(
    session_id: uuid.UUID, access: Reprocessor, settings: SettingsDep,
    body: Annotated[ReprocessIn | None, Body()] = None,
) -> ReprocessAccepted:
    """Analyse the session again as a new run (e.g. after an algorithm upgrade).

    With the default parameters: clinicians, the site's admin and the owner. With
    other parameters (they change what the clinician reads): the owner and the site's
    designated clinician only (403 otherwise). The report keeps showing the clinical
    run until the new one is stored; a run with other parameters becomes the clinical
    one only when promoted (``POST /sessions/{id}/runs/{run}/promote``).
    """
    session = _session_or_404(access, session_id, reprocess=True)
    parameters = body.parameters.model_dump(mode="json") if body and body.parameters else None
    if clinical_run.changed_parameters(parameters):
        _may_change_parameters(access, session)
    req, created = create_reprocess_request(access.db, session.id,
                                            requested_by=access.principal.id,
                                            parameters=parameters)
    access.allowed(patient_id=session.patient_id, session_id=session.id, target_id=req.id,
                   detail=f"request {req.id}" + ("" if created else " (already waiting)"),
                   changes={"after": {"parameters": parameters}} if parameters else None)
    if created:
        request_id = req.id
        after_commit(access.db, lambda: hand_off(session.id, request_id, settings=settings))
    return ReprocessAccepted(session_id=session.id, request_id=req.id,
                             status=SessionStatus.queued, created=created)


@router.get("/sessions/{session_id}/runs", response_model=RunsOut)
def list_runs(session_id: uuid.UUID, access: RunsReader) -> RunsOut:
    """The session's stored runs (oldest first, ``clinical``: the one the report serves by
    default, with who asked and the parameters that differ from the defaults) and its
    requests without a run."""
    session = _session_or_404(access, session_id)
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return _runs_out(access, session)


def _runs_out(access: AuditedAccess, session: RecordingSession) -> RunsOut:
    db, who = access.db, access.identified
    clinical = clinical_run.clinical_run(db, session.id)
    runs = [
        RunOut(id=run.id, run_number=run.run_number, request_id=run.request_id, reason=reason,
               algorithm_version=run.algorithm_version, bundle_sha256=run.bundle_sha256,
               parameters=run.parameters, timings_s=run.timings_s,
               clinical=clinical is not None and run.id == clinical.id,
               changed_parameters=clinical_run.changed_parameters(run.parameters),
               requested_by_id=requester.id if (requester := clinical_run.requested_by(
                   db, run)) is not None and who else None,
               finished_at=run.finished_at if who else None,
               finished_on=run.finished_at.astimezone(UTC).date())
        for run, reason in repository.runs_of(db, session.id)
    ]
    requests = [
        RequestOut(id=r.id, reason=r.reason, state=r.state, error=r.error, claims=r.claims,
                   interruptions=r.interruptions)
        for r in repository.open_requests(db, session.id)
    ]
    return RunsOut(session_id=session.id, status=session.status, runs=runs, requests=requests)


@router.post("/sessions/{session_id}/runs/{run_number}/promote", response_model=RunsOut,
             responses=problem_responses(409))
def promote_run(session_id: uuid.UUID, run_number: Annotated[int, Path(ge=1, le=MAX_INT32)],
                access: Promoter) -> RunsOut:
    """Make run ``run_number`` the session's clinical run: the report, the history, the
    trends and the research rows then read it. The owner and the site's designated
    clinician only (403 otherwise); 409 for a run of an older report schema."""
    session = _session_or_404(access, session_id)
    run = repository.run_report(access.db, session.id, run_number)
    if run is None:
        raise access.not_found(f"session {session_id} has no run {run_number}",
                               patient_id=session.patient_id, session_id=session.id,
                               detail=f"run {run_number}")
    _may_change_parameters(access, session)
    if repository.served_report(run) is None:
        raise Conflict(f"run {run_number} was computed under an older report schema")
    before = clinical_run.clinical_run(access.db, session.id)
    changed = clinical_run.promote(access.db, run)
    access.allowed(patient_id=session.patient_id, session_id=session.id, target_id=run.id,
                   detail=f"run {run_number}" + ("" if changed else " (already clinical)"),
                   changes={"before": {"run": before.run_number if before else None},
                            "after": {"run": run_number,
                                      "parameters": clinical_run.changed_parameters(
                                          run.parameters)}})
    access.db.flush()
    return _runs_out(access, session)


@router.get("/sessions/{session_id}/report", response_model=Report,
            responses=problem_responses(409))
def read_report(
    session_id: uuid.UUID, access: ReportReader,
    run: Annotated[int | None, Query(ge=1, le=MAX_INT32,
                                     description="run number (default: the latest)")] = None,
) -> Report:
    """The analysis report of the session's clinical run (the latest of the default
    parameters, unless another was promoted), or of run ``run``."""
    session = _session_or_404(access, session_id)
    stored = (clinical_run.clinical_run(access.db, session.id) if run is None
              else repository.run_report(access.db, session.id, run))
    if stored is None:
        state = session.status.value + (f": {session.error}" if session.error else "")
        raise access.not_found(f"session {session_id} has no run {run}" if run is not None
                               else f"session {session_id} has no analysis yet ({state})",
                               patient_id=session.patient_id, session_id=session.id,
                               detail=f"run {run}" if run else "no run yet")
    report = repository.served_report(stored)
    if report is None:
        failure = session.error if session.status is SessionStatus.failed else None
        raise Conflict(repository.reprocessing_detail(session.id, stored, failure))
    if not access.identified:
        facts = report.session.model_copy(update={"acquired_at": _day(report.session.acquired_at)})
        report = report.model_copy(update={"session": facts})
    access.allowed(patient_id=session.patient_id, session_id=session.id,
                   detail=f"run {stored.run_number}")
    return report


@router.get("/sessions/{session_id}/result", response_model=StationResult)
def read_result(session_id: uuid.UUID, access: ResultReader, request: Request) -> StationResult:
    """The session's analysis outcome in the station's terms: status, then per limb the
    clinical method's verdict, frequency, peak-to-peak (with its interval) and rating-scale
    estimates, or what to do ("record again: ..."), and the report's URL.

    Stations read the sessions they uploaded, clinicians their site's (others: 404).
    Poll it until ``finished``.
    """
    session = _session_or_404(access, session_id)
    stored = clinical_run.clinical_run(access.db, session.id)
    report = repository.served_report(stored) if stored is not None else None
    url = f"{str(request.base_url).rstrip('/')}/sessions/{session.id}"  # the dashboard's page
    access.allowed(patient_id=session.patient_id, session_id=session.id,
                   detail=session.status.value)
    return station_result(session, report, report_url=url)


@router.get("/sessions/{session_id}", response_model=SessionOut)
def read_session(session_id: uuid.UUID, access: Reader) -> SessionOut:
    """A session's status, error and progress.

    Stations read their own uploads, clinicians their site's sessions; anything else
    is 404 (researchers: 403, they read ``/api/v1/research``).
    """
    session = _session_or_404(access, session_id)
    access.allowed(patient_id=session.patient_id, session_id=session.id)
    return session_view(session, access.principal, access.db)
