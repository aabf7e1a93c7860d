"""Reports of an older schema are reprocessed, never served under the new meaning.

Migration 0200 runs on a database holding a stored run (brought back to revision 0100
with that run marked schema 1), on SQLite and PostgreSQL: the session gets one pending
reprocess request, which the sweep sends; until the new run is stored the report route
answers 409 "being reprocessed", the dashboard shows the session waiting and the
history leaves it out; after the run it is served again.
"""
from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command

from app.analysis.report import REPORT_SCHEMA_VERSION
from app.core.db import session_scope
from app.core.migrate import alembic_config, upgrade_head
from app.models import RecordingSession, SessionStatus
from app.models.analysis import JSONDoc, ProcessingRequest, RequestReason, RequestState
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import sweep
from app.pipeline.run import Run
from tests.pipeline.helpers import small_report
from tests.pipeline.test_endpoints import _analyse

_RUNS = sa.table("analysis_runs", sa.column("id", sa.Uuid()),
                 sa.column("report", JSONDoc))


def _as_schema_1_at_0100(database_url: str, engine: sa.Engine) -> None:
    """The database as a deployment of revision 0100 left it: every run of schema 1."""
    command.downgrade(alembic_config(database_url), "0100")
    with engine.begin() as connection:
        for run_id, doc in connection.execute(sa.select(_RUNS.c.id, _RUNS.c.report)).all():
            connection.execute(sa.update(_RUNS).where(_RUNS.c.id == run_id)
                               .values(report={**doc, "schema_version": 1}))


def _migrated_from_schema_1(database_url: str, engine: sa.Engine) -> None:
    """Back to 0100 with every run of schema 1, then ``upgrade head`` (always)."""
    engine.dispose()
    try:
        _as_schema_1_at_0100(database_url, engine)
        engine.dispose()
    finally:
        upgrade_head(database_url)
    engine.dispose()


# downgrades and upgrades the schema on its own connections: real commits
@pytest.mark.commits
@pytest.mark.slow  # 1.4 s on the idle machine (fast tier: under 1 s a test)
def test_schema_1_runs_are_reprocessed_not_served(app, client, actors, patient_data,
                                                  database_url):
    factory, engine = app.state.sessionmaker, app.state.engine
    sid = patient_data.session_a.id
    clinician = actors.headers("clinician")
    _analyse(factory, sid, small_report(5.0, 4.0))
    report_url = f"/api/v1/sessions/{sid}/report"
    history_url = f"/api/v1/patients/{patient_data.patient_a.id}/history"
    assert client.get(report_url, headers=clinician).status_code == 200
    _migrated_from_schema_1(database_url, engine)
    # going back to 0100 dropped the server-side sessions: sign in again
    clinician = {"Authorization": f"Bearer {actors.token('clinician')}"}

    with session_scope(factory) as db:
        requests = db.scalars(sa.select(ProcessingRequest)
                              .where(ProcessingRequest.session_id == sid)
                              .order_by(ProcessingRequest.created_at)).all()
        assert [(r.reason, r.state) for r in requests] == [
            (RequestReason.upload, RequestState.done),
            (RequestReason.reprocess, RequestState.pending)]
        assert requests[1].enqueued_at is None
        reprocess_id = requests[1].id
        assert db.get(RecordingSession, sid).status == SessionStatus.queued

    stale = client.get(report_url, headers=clinician)
    assert stale.status_code == 409
    assert stale.headers["content-type"].startswith("application/problem+json")
    assert "being reprocessed" in stale.json()["detail"] and "schema 1" in stale.json()["detail"]
    assert client.get(history_url, headers=clinician).json()["limbs"] == {}
    page = client.get(f"/api/v1/dashboard/sessions/{sid}", headers=clinician).json()
    assert page["status"] == "queued" and page["report"] is None

    sent: list = []
    assert sweep(factory, lambda s, r: sent.append((s, r)), PipelineSettings()) == 1
    assert sent == [(sid, reprocess_id)]
    run = Run.claim(factory, reprocess_id, "test-worker", PipelineSettings())
    assert run.verdict.kind.value == "claimed"
    run.store(small_report(5.0, 4.0), {}, {})

    fresh = client.get(report_url, headers=clinician)
    assert fresh.status_code == 200 and fresh.json()["schema_version"] == REPORT_SCHEMA_VERSION
    (point,) = client.get(history_url, headers=clinician).json()["limbs"]["right_forearm"]["poff"]
    assert point["peak_to_peak_mm"] == 4.0 and point["verdict"] == "tremor"
    # the schema-1 run is kept, and still not served
    old = client.get(report_url, params={"run": 1}, headers=clinician)
    assert old.status_code == 409


# downgrades and upgrades the schema on its own connections: real commits
@pytest.mark.commits
def test_a_failed_reprocess_of_a_schema_1_run_says_so(app, client, actors, patient_data,
                                                      database_url):
    factory, engine = app.state.sessionmaker, app.state.engine
    sid = patient_data.session_a.id
    _analyse(factory, sid, small_report(5.0, 4.0))
    _migrated_from_schema_1(database_url, engine)
    with session_scope(factory) as db:
        row = db.get(RecordingSession, sid)
        row.status, row.error = SessionStatus.failed, "The recording could not be analysed: x"
    got = client.get(f"/api/v1/sessions/{sid}/report", headers=actors.headers("clinician"))
    assert got.status_code == 409
    assert "reprocessing it failed (The recording could not be analysed: x)" in got.json()["detail"]
