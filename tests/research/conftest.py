"""Research fixtures: the service fixtures (both backends, principals) and analysed sessions.

Summaries are written as the pipeline's store writes them (a request, a run, one
``session_summaries`` row per method, ``current`` on the latest run), with the
contract's verdict columns filled in.
"""
from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from app.auth.sessions import issue_token
from app.core.config import Settings
from app.core.db import make_engine, make_sessionmaker, session_scope
from app.core.migrate import upgrade_head
from app.core.security import hash_password
from app.main import create_app
from app.models import Patient, Role, SessionStatus, Site, Station, User, utcnow
from app.models.analysis import (
    AnalysisRun,
    ProcessingRequest,
    RequestReason,
    RequestState,
    SessionSummary,
)
from tests.research.bulk import insert_synthetic_cohort
from tests.service.ingest_helpers import live_server as serve_app
from tests.service.support import TEST_RESEARCH_KEY, TEST_SECRET, add_patient, add_session

ALGORITHM = "poff-test-1"


def summary(method: str, verdict: str = "tremor", f_hz: float | None = 5.0,
            p2p_mm: float | None = 4.0, **extra: Any) -> dict[str, Any]:
    """One method's summary values (no_tremor / not_measurable carry no f or amplitude)."""
    if verdict != "tremor":
        f_hz = p2p_mm = None
    return {"method": method, "verdict": verdict, "dominant_frequency_hz": f_hz,
            "peak_to_peak_mm": p2p_mm, "rms_mm": None if p2p_mm is None else p2p_mm / 2.83,
            "usable_s": 10.0, "n_windows": 4, "n_windows_total": 5, "limited": False,
            "detection_limit_mm": 0.2, "verdict_reasons": ["test"], **extra}


@dataclass
class Analysed:
    session_id: uuid.UUID
    run_id: uuid.UUID


def add_analysed_session(db: Session, patient: Patient, station: Station,
                         summaries: list[dict[str, Any]], *, acquired_at: datetime | None = None,
                         algorithm_version: str = ALGORITHM, limb: str = "right_forearm",
                         session_id: uuid.UUID | None = None) -> Analysed:
    """A session (new, or ``session_id`` again: a reprocess) with one stored run."""
    if session_id is None:
        sess = add_session(db, patient, station, status=SessionStatus.done,
                           acquired_at=acquired_at or datetime(2026, 12, 1, 10, 30, tzinfo=UTC))
        sess.limb = limb
        session_id, acquired = sess.id, sess.acquired_at
    else:
        first = db.query(SessionSummary).filter_by(session_id=session_id).first()
        assert first is not None
        acquired, limb = first.acquired_at, first.limb
        db.execute(update(SessionSummary).where(SessionSummary.session_id == session_id)
                   .values(current=False))
    request = ProcessingRequest(session_id=session_id, reason=RequestReason.upload,
                                state=RequestState.done)
    db.add(request)
    db.flush()
    number = db.query(AnalysisRun).filter_by(session_id=session_id).count() + 1
    run = AnalysisRun(session_id=session_id, request_id=request.id, run_number=number,
                      bundle_sha256="b" * 64, algorithm_version=algorithm_version,
                      parameters={}, timings_s={}, report={}, started_at=utcnow(),
                      finished_at=utcnow())
    db.add(run)
    db.flush()
    for values in summaries:
        db.add(SessionSummary(run_id=run.id, session_id=session_id, patient_id=patient.id,
                              limb=limb, acquired_at=acquired, current=True, **values))
    db.flush()
    return Analysed(session_id, run.id)


@dataclass
class Cohort:
    """Two sites, three patients, six analysed sessions (one reprocessed).

    POFF frequency pairs with a tremor reference: (5.0, 4.8), (5.5, 5.6), (6.0, 5.7),
    (4.5, 4.5), the values worked by hand in ``test_statistics``; S5's accelerometer
    found no tremor and S6's POFF none, so neither pairs.
    """

    patients: list[Patient]
    sessions: list[Analysed]
    stations: list[Station]


@pytest.fixture
def cohort(app, actors) -> Cohort:
    with session_scope(app.state.sessionmaker) as db:
        p1 = add_patient(db, actors.site_a, "MRN-A-0001")
        p2 = add_patient(db, actors.site_b, "MRN-B-0001")
        p3 = add_patient(db, actors.site_b, "MRN-B-0002")
        st_a, st_b = actors.station, actors.other_station
        day = lambda d, h=10: datetime(2026, 11, d, h, 17, tzinfo=UTC)  # noqa: E731
        s1 = add_analysed_session(db, p1, st_a, [summary("poff", f_hz=9.0)], acquired_at=day(1),
                                  algorithm_version="poff-old")
        s1 = add_analysed_session(db, p1, st_a, [
            summary("poff", f_hz=5.0, p2p_mm=4.0), summary("kinect", f_hz=5.2, p2p_mm=3.0),
            summary("accelerometer", f_hz=4.8, p2p_mm=4.5)], session_id=s1.session_id)
        s2 = add_analysed_session(db, p1, st_a, [
            summary("poff", f_hz=5.5, p2p_mm=6.0), summary("kinect", "no_tremor"),
            summary("accelerometer", f_hz=5.6, p2p_mm=5.0)], acquired_at=day(15, 23))
        s3 = add_analysed_session(db, p2, st_b, [
            summary("poff", f_hz=6.0, p2p_mm=2.0), summary("kinect", "not_measurable"),
            summary("accelerometer", f_hz=5.7, p2p_mm=2.5)], acquired_at=day(3),
            limb="left_forearm")
        s4 = add_analysed_session(db, p2, st_b, [
            summary("poff", f_hz=4.5, p2p_mm=1.0, usable_s=6.0, limited=True),
            summary("kinect", f_hz=4.4, p2p_mm=1.2),
            summary("accelerometer", f_hz=4.5, p2p_mm=1.5)], acquired_at=day(20))
        s5 = add_analysed_session(db, p3, st_b, [
            summary("poff", f_hz=7.0, p2p_mm=3.0), summary("accelerometer", "no_tremor")],
            acquired_at=day(5))
        s6 = add_analysed_session(db, p3, st_b, [
            summary("poff", "no_tremor"), summary("accelerometer", f_hz=5.0, p2p_mm=2.0)],
            acquired_at=day(6), algorithm_version="poff-test-2")
    return Cohort([p1, p2, p3], [s1, s2, s3, s4, s5, s6], [st_a, st_b])


# --------------------------------------------------------------------------- a live server
RESEARCHER = "researcher@research.example"
CLINICIAN = "clinician@research.example"
PASSWORD = "research page password 42"


@dataclass
class ResearchServer:
    base_url: str
    researcher_id: uuid.UUID
    settings: Settings
    factory: sessionmaker[Session]

    def token(self) -> str:
        """A signed token of a new server-side session of the researcher."""
        with session_scope(self.factory) as db:
            token, _ = issue_token(db, self.researcher_id, self.settings,
                                   lifetime=timedelta(minutes=5))
        return token


@pytest.fixture(scope="module")
def research_server(throwaway_postgres, tmp_path_factory) -> Iterator[ResearchServer]:
    url = throwaway_postgres()
    upgrade_head(url)
    engine = make_engine(url)
    insert_synthetic_cohort(engine, 60)
    with session_scope(make_sessionmaker(engine)) as db:
        site = db.query(Site).first()
        pw = hash_password(PASSWORD)
        researcher = User(email=RESEARCHER, password_hash=pw, role=Role.researcher,
                          site_id=site.id)
        db.add_all([researcher, User(email=CLINICIAN, password_hash=pw, role=Role.clinician,
                                     site_id=site.id)])
        db.flush()
        researcher_id = researcher.id
    settings = Settings(env="test", database_url=url, secret_key=TEST_SECRET,
                        research_key=TEST_RESEARCH_KEY,
                        data_dir=tmp_path_factory.mktemp("research-data"))
    app = create_app(settings)
    with serve_app(app) as base_url:
        yield ResearchServer(base_url, researcher_id, settings, make_sessionmaker(engine))
    app.state.engine.dispose()
    engine.dispose()


