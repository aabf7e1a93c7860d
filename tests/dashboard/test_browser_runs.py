"""A run with other parameters on the session report, in Debian's Chromium: the page
names the shown run's parameters and who asked, lists the other run with its own, and
offers "promote to clinical run" to the site's designated clinician only; promoting it
makes the report show it.

The server is the real app over SQLite; the two runs are stored through the pipeline's
real request, lease and store path (no analysis runs here).
"""
from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import pytest
from playwright.sync_api import expect
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from app.analysis.report import AnalysisParameters
from app.core.db import session_scope
from app.core.security import hash_password
from app.models import Patient, RecordingSession, Role, SessionStatus, Site, User
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import create_reprocess_request
from app.pipeline.run import Run
from tests.dashboard.clinical_seed import clinical_report
from tests.dashboard.conftest import (
    CLINICIAN_A,
    PASSWORD,
    clinic_station,
    live_database,
    login,
    screenshot,
)
from tests.pipeline.helpers import store_report
from tests.service.ingest_helpers import live_server as serve_app

pytestmark = [pytest.mark.browser, pytest.mark.slow]

OWNER_NAME = "Olga Owner"
BAND = AnalysisParameters(band_hz=(9.5, 10.0))


@dataclass
class RunsServer:
    base_url: str
    factory: sessionmaker[Session]
    site_id: uuid.UUID
    clinician_id: uuid.UUID
    session_id: uuid.UUID


def _store_banded_run(factory: sessionmaker[Session], session_id: uuid.UUID,
                      owner_id: uuid.UUID) -> None:
    """Run 2: the band 9.5-10 Hz, asked for by the owner (not measurable there)."""
    with session_scope(factory) as db:
        request, _ = create_reprocess_request(db, session_id, requested_by=owner_id,
                                              parameters=BAND.model_dump(mode="json"))
        request_id = request.id
    run = Run.claim(factory, request_id, f"test/{uuid.uuid4().hex}", PipelineSettings())
    assert run.held
    report = clinical_report("not_measurable", seed=7)
    report = report.model_copy(update={"parameters": BAND})
    run.store(report, BAND.model_dump(mode="json"), {})


@pytest.fixture(scope="module")
def runs_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunsServer]:
    from app.main import create_app

    settings, engine, factory = live_database(tmp_path_factory.mktemp("runs-live"))
    with session_scope(factory) as db:
        site = Site(name="Clinic A")
        station = clinic_station(site)
        pw = hash_password(PASSWORD)
        clinician = User(email=CLINICIAN_A, password_hash=pw, role=Role.clinician, site=site)
        owner = User(email="owner@site-a.example", full_name=OWNER_NAME, password_hash=pw,
                     role=Role.owner, site=site)
        db.add_all([site, station, clinician, owner])
        db.flush()
        patient = Patient(site_id=site.id, external_id="MRN-4004", pseudonym="P-RUNS000001")
        db.add(patient)
        db.flush()
        session = RecordingSession(
            patient_id=patient.id, station_id=station.id,
            acquired_at=datetime.now(UTC) - timedelta(days=1), limb="right_forearm",
            pose="outstretched", clothing="t-shirt", task="postural", medication_state="off",
            bundle_sha256=uuid.uuid4().hex * 2, bundle_size_bytes=1234,
            status=SessionStatus.queued)
        db.add(session)
        db.flush()
        ids = site.id, clinician.id, owner.id, session.id
    site_id, clinician_id, owner_id, session_id = ids
    store_report(factory, session_id, clinical_report(peak_to_peak_mm=20.0, ci_mm=(17.0, 23.5),
                                                      seed=3))
    _store_banded_run(factory, session_id, owner_id)
    with serve_app(create_app(settings)) as base_url:
        try:
            yield RunsServer(base_url, factory, site_id, clinician_id, session_id)
        finally:
            engine.dispose()


def _designate(server: RunsServer, user_id: uuid.UUID | None) -> None:
    with session_scope(server.factory) as db:
        db.execute(update(Site).where(Site.id == server.site_id)
                   .values(designated_clinician_id=user_id))


def _open_report(page, server: RunsServer) -> None:
    page.goto(f"{server.base_url}/sessions/{server.session_id}")
    page.wait_for_selector("body[data-plots-drawn]", timeout=30_000)


def test_the_report_names_the_other_run_and_the_designated_clinician_promotes_it(
        page, runs_server: RunsServer) -> None:
    login(page, runs_server.base_url)
    _open_report(page, runs_server)
    facts = page.locator("#run-facts")
    expect(facts).to_contain_text("Run 1: the default parameters")
    expect(facts).to_contain_text("The clinical run.")
    expect(page.locator("#headline-sentence")).to_contain_text("Tremor measured")
    other = page.locator("#other-runs li[data-run='2']")
    expect(other).to_contain_text("band_hz 9.5-10.0")
    expect(other).to_contain_text(f"asked for by {OWNER_NAME} (owner)")
    expect(other).to_contain_text("Not the clinical run.")
    expect(page.locator("button.promote")).to_have_count(0)  # not designated

    _designate(runs_server, runs_server.clinician_id)
    try:
        _open_report(page, runs_server)
        button = page.locator("button.promote[data-run='2']")
        expect(button).to_have_text("Promote run 2 to clinical run")
        button.click()
        expect(page.locator("#promote-status")).to_have_text("Run 2 is the clinical run.")
        expect(facts).to_contain_text("Run 2: other parameters than the defaults "
                                      "(band_hz 9.5-10.0)")
        expect(facts).to_contain_text(f"asked for by {OWNER_NAME} (owner)")
        expect(page.locator("#headline-sentence")).not_to_contain_text("Tremor measured")
        expect(page.locator("#other-runs li[data-run='1']")).to_contain_text(
            "the default parameters")
        screenshot(page, "session-promoted-run")
    finally:
        _designate(runs_server, None)
