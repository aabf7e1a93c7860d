"""GET /api/v1/audit filters; refused accesses survive the request's rollback."""
from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta

from fastapi.testclient import TestClient

from app.core.db import session_scope
from app.models import ActorType, AuditEvent, Outcome
from tests.service.conftest import Actors

T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def _event(minutes: int, outcome: Outcome, actor: uuid.UUID | None, patient: uuid.UUID | None,
           session: uuid.UUID | None = None, action: str = "patient.read") -> AuditEvent:
    return AuditEvent(at=T0 + timedelta(minutes=minutes), outcome=outcome, action=action,
                      actor_type=ActorType.user if actor else ActorType.anonymous,
                      actor_id=actor, actor_role="clinician" if actor else None,
                      patient_id=patient, session_id=session, client_addr="10.0.0.1")


def test_filters(app, client: TestClient, actors: Actors) -> None:
    alice, bob = actors.users["clinician"].id, actors.users["clinician_other_site"].id
    p1, p2, s1 = uuid.uuid4(), uuid.uuid4(), uuid.uuid4()
    with session_scope(app.state.sessionmaker) as db:
        db.add_all([
            _event(0, Outcome.allowed, alice, p1, s1),
            _event(10, Outcome.not_found, bob, p1),
            _event(20, Outcome.allowed, alice, p2),
            _event(30, Outcome.denied, None, p2, action="patient.list"),
        ])
    headers = actors.headers("admin")

    def minutes(**params) -> list[int]:
        response = client.get("/api/v1/audit", params=params, headers=headers)
        assert response.status_code == 200, response.text
        return [int((datetime.fromisoformat(e["at"]) - T0).total_seconds() // 60)
                for e in response.json()]

    assert minutes() == [30, 20, 10, 0]  # newest first
    assert minutes(actor=str(alice)) == [20, 0]
    assert minutes(patient=str(p1)) == [10, 0]
    assert minutes(session=str(s1)) == [0]
    assert minutes(outcome="not_found") == [10]
    assert minutes(action="patient.list") == [30]
    assert minutes(since=(T0 + timedelta(minutes=10)).isoformat()) == [30, 20, 10]
    assert minutes(until=(T0 + timedelta(minutes=20)).isoformat()) == [10, 0]
    assert minutes(actor=str(alice), patient=str(p2)) == [20]
    assert minutes(limit=1, offset=1) == [20]


def test_naive_or_bad_filters_are_422_problems(client: TestClient, actors: Actors) -> None:
    headers = actors.headers("admin")
    for params in ({"since": "2026-12-01T08:00:00"}, {"outcome": "maybe"}, {"actor": "x"},
                   {"limit": 0}):
        response = client.get("/api/v1/audit", params=params, headers=headers)
        assert response.status_code == 422, params
        problem = response.json()
        assert problem["errors"] and problem["errors"][0]["path"].startswith("query.")


def test_refusals_are_listed_for_admins(client: TestClient, actors: Actors) -> None:
    missing = uuid.uuid4()
    client.get(f"/api/v1/patients/{missing}", headers=actors.headers("station"))
    client.get(f"/api/v1/patients/{missing}", headers=actors.headers("expired"))
    events = client.get("/api/v1/audit", headers=actors.headers("admin"),
                        params={"patient": str(missing)}).json()
    assert [(e["actor_type"], e["outcome"]) for e in events] == [
        ("anonymous", "denied"), ("station", "denied")]
    assert events[0]["detail"] == "token expired"
