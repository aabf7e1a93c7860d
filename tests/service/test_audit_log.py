"""GET /api/v1/audit filters and scope; refused accesses survive the request's rollback;
the log is append-only."""
from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import delete, select, update

from app.core.db import session_scope
from app.models import ActorType, AppendOnlyViolation, AuditEvent, Outcome
from tests.service.support import Actors

# On SQLite as well as PostgreSQL (tests/conftest.py): the append-only audit triggers differ per
# dialect.
pytestmark = pytest.mark.both_databases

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
    headers = actors.headers("owner")

    def minutes(**params) -> list[int]:
        response = client.get("/api/v1/audit", params=params, headers=headers)
        assert response.status_code == 200, response.text
        return [int((datetime.fromisoformat(e["at"]) - T0).total_seconds() // 60)
                for e in response.json() if e["action"] != "audit.read"]  # these reads

    assert minutes() == [30, 20, 10, 0]  # newest first
    assert minutes(actor=str(alice)) == [20, 0]
    assert minutes(patient=str(p1)) == [10, 0]
    assert minutes(session=str(s1)) == [0]
    assert minutes(outcome="not_found") == [10]
    assert minutes(action="patient.list") == [30]
    assert minutes(since=(T0 + timedelta(minutes=10)).isoformat()) == [30, 20, 10]
    assert minutes(until=(T0 + timedelta(minutes=20)).isoformat()) == [10, 0]
    assert minutes(actor=str(alice), patient=str(p2)) == [20]
    assert minutes(actor=str(alice), limit=1, offset=1) == [0]
    reads = client.get("/api/v1/audit", params={"action": "audit.read", "limit": 1000},
                       headers=headers).json()
    assert len(reads) == 10 and {e["actor_id"] for e in reads} == {str(actors.users["owner"].id)}


def test_naive_or_bad_filters_are_422_problems(client: TestClient, actors: Actors) -> None:
    headers = actors.headers("admin")
    for params in ({"since": "2026-12-01T08:00:00"}, {"outcome": "maybe"}, {"actor": "x"},
                   {"limit": 0}, {"offset": 2**63}, {"offset": 10**20},
                   {"since": "0001-01-01T00:00:00+14:00"},
                   {"until": "9999-12-31T23:59:59-14:00"}):
        response = client.get("/api/v1/audit", params=params, headers=headers)
        assert response.status_code == 422, params
        problem = response.json()
        assert problem["errors"] and problem["errors"][0]["path"].startswith("query.")


def test_refusals_are_listed_for_admins(client: TestClient, actors: Actors) -> None:
    missing = uuid.uuid4()
    client.get(f"/api/v1/patients/{missing}", headers=actors.headers("station"))
    client.get(f"/api/v1/patients/{missing}", headers=actors.headers("expired"))
    events = client.get("/api/v1/audit", headers=actors.headers("owner"),
                        params={"patient": str(missing)}).json()
    assert [(e["actor_type"], e["outcome"]) for e in events] == [
        ("anonymous", "denied"), ("station", "denied")]
    assert events[0]["detail"] == "token expired"


def test_site_admins_read_their_own_site_only(app, client: TestClient, actors: Actors,
                                              patient_data) -> None:
    """A site admin sees its site's actors and every event about its patients (also a
    researcher's of another site); the owner sees everything."""
    client.get(f"/api/v1/patients/{patient_data.patient_a.id}",
               headers=actors.headers("researcher"))  # site B actor, site A patient
    client.get(f"/api/v1/patients/{patient_data.patient_b.id}",
               headers=actors.headers("clinician_other_site"))  # site B only
    client.get("/api/v1/patients", headers=actors.headers("clinician"))  # site A actor

    def actions(who: str) -> set[tuple[str, str]]:
        response = client.get("/api/v1/audit", headers=actors.headers(who),
                              params={"action": "patient.read"})
        assert response.status_code == 200, response.text
        assert response.headers["cache-control"] == "no-store"
        listed = client.get("/api/v1/audit", headers=actors.headers(who),
                            params={"action": "patient.list"}).json()
        return {(e["actor_role"], e["action"]) for e in response.json() + listed}

    assert actions("admin") == {("researcher", "patient.read"), ("clinician", "patient.list")}
    assert actions("admin_other_site") == {("researcher", "patient.read"),
                                           ("clinician", "patient.read")}
    assert actions("owner") == {("researcher", "patient.read"), ("clinician", "patient.read"),
                                ("clinician", "patient.list")}


def test_the_log_is_append_only(app, client: TestClient, actors: Actors) -> None:
    client.get(f"/api/v1/patients/{uuid.uuid4()}", headers=actors.headers("clinician"))
    with session_scope(app.state.sessionmaker) as db:
        event = db.scalars(select(AuditEvent)).one()
        event_id = event.id
    with pytest.raises(AppendOnlyViolation), session_scope(app.state.sessionmaker) as db:
        db.get(AuditEvent, event_id).detail = "rewritten"
    with pytest.raises(AppendOnlyViolation), session_scope(app.state.sessionmaker) as db:
        db.delete(db.get(AuditEvent, event_id))
    with pytest.raises(AppendOnlyViolation), session_scope(app.state.sessionmaker) as db:
        db.execute(update(AuditEvent).values(detail="rewritten"))
    with pytest.raises(AppendOnlyViolation), session_scope(app.state.sessionmaker) as db:
        db.execute(delete(AuditEvent))
    with session_scope(app.state.sessionmaker) as db:
        stored = db.get(AuditEvent, event_id)
        assert stored is not None and stored.detail is None
