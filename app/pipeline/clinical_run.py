"""Which run of a session is the clinical one, and its promotion.

A session's clinical run is the one whose summaries are ``current`` (what the patient
history, the dashboard's trends and the research rows read, and what the report
serves by default). A run with the default analysis parameters becomes the clinical
one when it is stored; a run with other parameters (a band, window or estimator
someone chose) does not while the session has a clinical run: it changes what the
clinician reads only when the owner or the site's designated clinician promotes it
(:func:`promote`).
"""
from __future__ import annotations

import uuid
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.analysis.report import AnalysisParameters
from app.auth.principal import Principal
from app.models import Patient, Role, Site, User
from app.models.analysis import AnalysisRun, ProcessingRequest, SessionSummary


def changed_parameters(parameters: dict[str, Any] | None) -> dict[str, Any]:
    """The entries of ``parameters`` (JSON, as stored) that differ from the defaults."""
    defaults = AnalysisParameters().model_dump(mode="json")
    return {name: value for name, value in (parameters or {}).items()
            if name in defaults and value != defaults[name]}


def has_clinical_run(db: Session, session_id: uuid.UUID) -> bool:
    return db.scalar(select(SessionSummary.id).where(
        SessionSummary.session_id == session_id, SessionSummary.current.is_(True)
    ).limit(1)) is not None


def becomes_clinical(db: Session, session_id: uuid.UUID, parameters: dict[str, Any]) -> bool:
    """Whether a run of ``parameters`` being stored becomes the session's clinical run."""
    return not changed_parameters(parameters) or not has_clinical_run(db, session_id)


def clinical_run(db: Session, session_id: uuid.UUID) -> AnalysisRun | None:
    """The session's clinical run: the run of its current summaries; without any (a
    run that measured no method), its latest run of default parameters, else its
    latest run."""
    run_id = db.scalar(select(SessionSummary.run_id).where(
        SessionSummary.session_id == session_id, SessionSummary.current.is_(True)).limit(1))
    if run_id is not None:
        return db.get(AnalysisRun, run_id)
    runs = list(db.scalars(select(AnalysisRun).where(AnalysisRun.session_id == session_id)
                           .order_by(AnalysisRun.run_number.desc())))
    default = next((r for r in runs if not changed_parameters(r.parameters)), None)
    return default or (runs[0] if runs else None)


def make_clinical(db: Session, session_id: uuid.UUID, run_id: uuid.UUID) -> None:
    """Mark ``run_id``'s summaries the session's current ones, and only those."""
    db.execute(update(SessionSummary).where(SessionSummary.session_id == session_id)
               .values(current=SessionSummary.run_id == run_id)
               .execution_options(synchronize_session=False))


def promote(db: Session, run: AnalysisRun) -> bool:
    """Make ``run`` its session's clinical run; ``False`` if it was already."""
    current = clinical_run(db, run.session_id)
    if current is not None and current.id == run.id and has_clinical_run(db, run.session_id):
        return False
    make_clinical(db, run.session_id, run.id)
    return True


def may_change_clinical_results(db: Session, principal: Principal,
                                patient_id: uuid.UUID) -> bool:
    """The owner, or the designated clinician of the patient's site (still an active
    clinician there): who may reprocess with other parameters and promote a run."""
    if principal.role is Role.owner:
        return True
    user = principal.user
    if principal.role is not Role.clinician or user is None or not user.is_active:
        return False
    site = db.scalar(select(Site).join(Patient, Patient.site_id == Site.id)
                     .where(Patient.id == patient_id))
    return (site is not None and site.designated_clinician_id == user.id
            and user.site_id == site.id)


def requested_by(db: Session, run: AnalysisRun) -> User | None:
    """The user who asked for ``run`` (``None``: the upload's own analysis)."""
    user_id = db.scalar(select(ProcessingRequest.requested_by_id)
                        .where(ProcessingRequest.id == run.request_id))
    return db.get(User, user_id) if user_id is not None else None


def requester_words(user: User | None) -> str | None:
    """Who asked, as a report names them: name (or e-mail) and role."""
    if user is None:
        return None
    return f"{user.full_name or user.email} ({user.role.value})"
