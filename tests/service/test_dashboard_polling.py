"""The dashboard's polled views answer 304 on an unchanged ETag and then write no audit
row; a changed view, a refusal and an out-of-scope request are audited as before.
Real PostgreSQL (or the embedded SQLite) and the real API."""
from __future__ import annotations

from datetime import UTC, datetime

from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.core.db import session_scope
from app.models import AuditEvent, Outcome, SessionStatus
from tests.service.support import add_patient, add_session


def _n_events(app: FastAPI, action: str, outcome: Outcome | None = None) -> int:
    with session_scope(app.state.sessionmaker) as s:
        statement = select(func.count()).select_from(AuditEvent).where(AuditEvent.action == action)
        if outcome is not None:
            statement = statement.where(AuditEvent.outcome == outcome)
        return int(s.scalar(statement) or 0)


def test_an_unchanged_poll_is_a_304_without_an_audit_row(app: FastAPI, client: TestClient,
                                                          actors) -> None:
    with session_scope(app.state.sessionmaker) as s:
        patient = add_patient(s, actors.site_a, "MRN-P-1")
        session_id = add_session(s, patient, actors.station).id
        patient_id = patient.id
    h = actors.headers("clinician")
    views = [("dashboard.patients", "/api/v1/dashboard/patients"),
             ("dashboard.patient", f"/api/v1/dashboard/patients/{patient_id}"),
             ("dashboard.session", f"/api/v1/dashboard/sessions/{session_id}")]
    tags = {}
    for action, url in views:
        first = client.get(url, headers=h)
        assert first.status_code == 200, first.text
        etag = tags[url] = first.headers["etag"]
        assert etag.startswith('"') and first.headers["cache-control"] == "no-store"
        assert _n_events(app, action) == 1
        for _ in range(3):
            again = client.get(url, headers={**h, "If-None-Match": etag})
            assert again.status_code == 304 and again.content == b""
            assert again.headers["etag"] == etag
        assert _n_events(app, action) == 1  # nothing disclosed: no row
        other = client.get(url, headers={**h, "If-None-Match": '"something else"'})
        assert other.status_code == 200 and other.headers["etag"] == etag
        assert _n_events(app, action, Outcome.allowed) == 2

    # a change (a new session) gives a new tag, served and audited
    with session_scope(app.state.sessionmaker) as s:
        add_session(s, patient, actors.station, status=SessionStatus.failed,
                    acquired_at=datetime(2026, 12, 5, tzinfo=UTC))
    for action, url in views[:2]:
        changed = client.get(url, headers={**h, "If-None-Match": tags[url]})
        assert changed.status_code == 200 and changed.headers["etag"] != tags[url]
        assert _n_events(app, action, Outcome.allowed) == 3
    assert changed.json()["sessions"][0]["status"] == "failed"


def test_a_known_tag_does_not_pass_scope_or_role(app: FastAPI, client: TestClient,
                                                 actors) -> None:
    with session_scope(app.state.sessionmaker) as s:
        patient = add_patient(s, actors.site_a, "MRN-P-2")
        patient_id = patient.id
    url = f"/api/v1/dashboard/patients/{patient_id}"
    etag = client.get(url, headers=actors.headers("clinician")).headers["etag"]
    other_site = client.get(url, headers={**actors.headers("clinician_other_site"),
                                          "If-None-Match": etag})
    assert other_site.status_code == 404
    assert _n_events(app, "dashboard.patient", Outcome.not_found) == 1
    unsigned = client.get(url, headers={"If-None-Match": etag})
    assert unsigned.status_code == 401
    researcher = client.get(url, headers={**actors.headers("researcher"), "If-None-Match": etag})
    assert researcher.status_code == 403
    assert _n_events(app, "dashboard.patient", Outcome.denied) == 2
