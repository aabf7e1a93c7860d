"""The embedded default: the same pipeline in a thread pool on SQLite, no broker."""
from __future__ import annotations

import threading
import time
import uuid
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.analysis.analyze import ALGORITHM_VERSION
from app.analysis.report import Report
from app.auth.sessions import issue_token
from app.core.db import make_engine, make_sessionmaker, session_scope
from app.core.migrate import upgrade_head
from app.main import create_app
from app.models import Role, SessionStatus, User
from app.models.analysis import AnalysisAlignment, AnalysisRun, RequestState, SessionSummary
from app.pipeline import handoff
from app.pipeline.config import PipelineSettings
from app.pipeline.hooks import PAUSE_AT_ENV, PAUSE_DIR_ENV
from app.pipeline.inprocess import InProcessExecutor
from app.store import LocalStore
from tests.pipeline.helpers import (
    make_clinic,
    requests_of,
    run_count,
    session_state,
    store_session,
    wait_for,
    wait_terminal,
)
from tests.service.support import TEST_PASSWORD_HASH, make_test_settings

pytestmark = pytest.mark.slow


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    url = f"sqlite:///{tmp_path / 'tremor.db'}"
    upgrade_head(url)
    return url


@pytest.fixture
def sqlite_factory(sqlite_url):
    engine = make_engine(sqlite_url)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture
def executor(sqlite_factory, tmp_path):
    ex = InProcessExecutor(sqlite_factory, LocalStore(tmp_path / "data"), PIPELINE)
    previous = handoff.install(ex)
    yield ex
    handoff.install(previous)
    ex.shutdown(wait=True)


PIPELINE = PipelineSettings(lease_s=5, progress_interval_s=0.2, sweep_every_s=0,
                            requeue_after_s=600)


@pytest.fixture
def request_processing(sqlite_url, tmp_path):
    """The ingest hand-off, exactly as after an upload commits (no broker configured)."""
    settings = make_test_settings(sqlite_url, tmp_path / "data")
    assert settings.broker_url is None
    return lambda session_id: handoff.hand_off(session_id, settings=settings)


def _clinician_client(url: str, factory, clinic, data_dir):
    """The API on the same database, and a clinician of the clinic's site."""
    settings = make_test_settings(url, data_dir)
    with session_scope(factory) as db:
        user = User(email="clinician@embedded.example", password_hash=TEST_PASSWORD_HASH,
                    role=Role.clinician, site_id=clinic.site_id)
        db.add(user)
        db.flush()
        token, _ = issue_token(db, user, settings, lifetime=timedelta(minutes=5))
    return TestClient(create_app(settings)), {"Authorization": f"Bearer {token}"}


def test_embedded_executor_analyses_through_the_hand_off(
        sqlite_url, sqlite_factory, executor, request_processing, phantom_bundle, bad_bundle,
        tmp_path, monkeypatch):
    pause = tmp_path / "pause"
    pause.mkdir()
    monkeypatch.setenv(PAUSE_AT_ENV, "spectra")
    monkeypatch.setenv(PAUSE_DIR_ENV, str(pause))
    clinic = make_clinic(sqlite_factory)
    good = store_session(sqlite_factory, tmp_path / "data", phantom_bundle, clinic)
    bad = store_session(sqlite_factory, tmp_path / "data", bad_bundle, clinic)

    request_processing(good)  # the ingest hand-off, exactly as after an upload commits
    wait_for((pause / "spectra.reached").exists, 90, "the analysis to reach spectra")
    status, _, stage, pct = session_state(sqlite_factory, good)
    assert (status, stage) == (SessionStatus.processing, "spectra") and pct >= 60
    client, headers = _clinician_client(sqlite_url, sqlite_factory, clinic, tmp_path / "data")
    shown = client.get(f"/api/v1/sessions/{good}", headers=headers).json()
    assert (shown["status"], shown["stage"], shown["progress_pct"]) == ("processing", "spectra",
                                                                        pct)
    request_processing(good)  # a repeated hand-off while it runs
    request_processing(bad)
    (pause / "spectra.go").touch()

    states = wait_terminal(sqlite_factory, [good, bad], 120)
    assert states[good][0] is SessionStatus.done and states[good][3] == 100.0
    assert states[bad][0] is SessionStatus.failed and "Wrist" in states[bad][1]
    request_processing(good)  # and once more after it finished
    executor.send(good).result(timeout=30)
    assert run_count(sqlite_factory, good) == 1
    (req,) = requests_of(sqlite_factory, good)
    assert req.claims == 1
    with session_scope(sqlite_factory) as db:  # the real report, flattened in the same run
        run = db.scalar(select(AnalysisRun).where(AnalysisRun.session_id == good))
        report = Report.model_validate(run.report)
        methods = set(db.scalars(select(SessionSummary.method)
                                 .where(SessionSummary.run_id == run.id)))
        alignment = db.get(AnalysisAlignment, run.id)
    assert run.algorithm_version == ALGORITHM_VERSION == report.algorithm_version
    assert methods == {"poff", "kinect", "accelerometer", "fusion"}
    assert alignment is not None and alignment.offset_s == report.alignment.offset_s
    assert {"materialise_s", "analysis_s"} <= set(run.timings_s)
    served = client.get(f"/api/v1/sessions/{good}/report", headers=headers)
    assert served.status_code == 200 and Report.model_validate(served.json()) == report
    failed = client.get(f"/api/v1/sessions/{bad}/report", headers=headers)
    assert failed.status_code == 404 and "Wrist" in failed.json()["detail"]


def test_embedded_sweep_at_start_picks_up_what_a_stopped_process_left_queued(
        sqlite_factory, executor, phantom_bundle, tmp_path):
    clinic = make_clinic(sqlite_factory)
    # Stored by a process that stopped before analysing it (messages live in memory only).
    left = store_session(sqlite_factory, tmp_path / "data", phantom_bundle, clinic,
                         created_ago_s=3600)
    assert executor.sweep_once() == 1
    states = wait_terminal(sqlite_factory, [left], 120)
    assert states[left][0] is SessionStatus.done
    assert run_count(sqlite_factory, left) == 1


def test_shutdown_mid_analysis_releases_the_lease_for_the_next_process_at_once(
        sqlite_factory, executor, phantom_bundle, tmp_path, monkeypatch):
    """A clean stop (``tremor serve`` receiving SIGTERM) during the flow stage: the
    session goes back to ``queued`` with its lease released, not "processing" until the
    lease expires, and the next process's first sweep analyses it."""
    pause = tmp_path / "pause"
    pause.mkdir()
    monkeypatch.setenv(PAUSE_AT_ENV, "flow")
    monkeypatch.setenv(PAUSE_DIR_ENV, str(pause))
    sid = store_session(sqlite_factory, tmp_path / "data", phantom_bundle,
                        make_clinic(sqlite_factory))
    running = executor.send(sid)
    wait_for((pause / "flow.reached").exists, 90, "the analysis to reach flow")
    assert session_state(sqlite_factory, sid)[:3] == (SessionStatus.processing, None, "flow")

    stopping = threading.Thread(target=executor.shutdown)
    stopping.start()
    (pause / "flow.go").touch()
    stopping.join(timeout=30)
    assert not stopping.is_alive()
    assert running.result(timeout=5).kind.value == "interrupted"
    assert session_state(sqlite_factory, sid) == (SessionStatus.queued, None, None, None)
    (req,) = requests_of(sqlite_factory, sid)
    assert (req.state, req.lease_owner, req.lease_expires_at, req.enqueued_at) == (
        RequestState.pending, None, None, None)

    # The next process: its start sweep sends the released request without waiting for
    # requeue_after_s (600 s here) or the lease (5 s), and nothing counts as interrupted.
    after = InProcessExecutor(sqlite_factory, LocalStore(tmp_path / "data"), PIPELINE)
    try:
        t0 = time.monotonic()
        assert after.sweep_once() == 1
        states = wait_terminal(sqlite_factory, [sid], 120)
    finally:
        after.shutdown()
    assert states[sid][0] is SessionStatus.done
    (req,) = requests_of(sqlite_factory, sid)
    assert (req.claims, req.interruptions) == (2, 0)
    assert run_count(sqlite_factory, sid) == 1
    assert time.monotonic() - t0 < 120


def test_the_app_stops_its_in_process_executor_when_the_server_stops(
        sqlite_url, sqlite_factory, tmp_path):
    """``tremor serve`` passes the executor's shutdown to the app: uvicorn's graceful stop
    (SIGTERM) runs the lifespan's end, which stops the executor (and so releases a
    running lease, test above) before the engine is disposed."""
    ex = InProcessExecutor(sqlite_factory, LocalStore(tmp_path / "data"), PIPELINE)
    handoff.install(ex)
    app = create_app(make_test_settings(sqlite_url, tmp_path / "data"), on_shutdown=[ex.shutdown])
    with TestClient(app) as client:
        assert client.get("/api/v1/health").status_code in (200, 503)
        assert handoff.installed() is ex
    assert handoff.installed() is None
    with pytest.raises(RuntimeError, match="shutdown"):
        ex.send(uuid.uuid4())
