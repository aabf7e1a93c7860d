"""Patient reads: site scope for clinicians, pseudonymised view for researchers, audit."""
from __future__ import annotations

from datetime import UTC, datetime

from fastapi.testclient import TestClient
from sqlalchemy import select

from app.core.db import session_scope
from app.models import AuditEvent, Outcome
from app.patients.service import get_or_create_patient
from tests.service.support import Actors, PatientData, add_patient


def test_clinician_lists_only_own_site(client: TestClient, actors: Actors,
                                       patient_data: PatientData) -> None:
    body = client.get("/api/v1/patients", headers=actors.headers("clinician")).json()
    assert [p["external_id"] for p in body] == ["MRN-A-0001"]
    assert body[0]["session_count"] == 1
    assert body[0]["last_session_at"] == "2026-12-01T10:30:00Z"
    other = client.get("/api/v1/patients", headers=actors.headers("clinician_other_site")).json()
    assert [p["external_id"] for p in other] == ["MRN-B-0001"]


def test_clinician_searches_by_hospital_id(app, client: TestClient, actors: Actors,
                                           patient_data: PatientData) -> None:
    with session_scope(app.state.sessionmaker) as db:
        add_patient(db, actors.site_a, "MRN-A-0042")
        add_patient(db, actors.site_a, "OTHER_%")
    found = client.get("/api/v1/patients", params={"external_id": "0042"},
                       headers=actors.headers("clinician")).json()
    assert [p["external_id"] for p in found] == ["MRN-A-0042"]
    wildcard = client.get("/api/v1/patients", params={"external_id": "_%"},
                          headers=actors.headers("clinician")).json()
    assert [p["external_id"] for p in wildcard] == ["OTHER_%"]  # LIKE characters are literal


def test_researchers_are_refused_they_read_the_research_views(
        client: TestClient, actors: Actors, patient_data: PatientData) -> None:
    # these views carry internal ids; researchers read /api/v1/research instead
    headers = actors.headers("researcher")
    assert client.get("/api/v1/patients", headers=headers).status_code == 403
    detail = client.get(f"/api/v1/patients/{patient_data.patient_b.id}", headers=headers)
    assert detail.status_code == 403 and "MRN-B-0001" not in detail.text


def test_clinician_detail_has_identity_and_times(client: TestClient, actors: Actors,
                                                 patient_data: PatientData) -> None:
    detail = client.get(f"/api/v1/patients/{patient_data.patient_a.id}",
                        headers=actors.headers("clinician")).json()
    assert detail["external_id"] == "MRN-A-0001"
    assert detail["sessions"][0]["acquired_at"] == "2026-12-01T10:30:00Z"
    assert detail["sessions"][0]["status"] == "queued"


def test_each_read_is_audited_with_patient_and_client(app, client: TestClient, actors: Actors,
                                                      patient_data: PatientData, db) -> None:
    patient_a, patient_b = patient_data.patient_a.id, patient_data.patient_b.id
    client.get(f"/api/v1/patients/{patient_a}", headers=actors.headers("clinician"))
    client.get(f"/api/v1/patients/{patient_b}", headers=actors.headers("clinician"))
    client.get(f"/api/v1/patients/{patient_a}", headers=actors.headers("admin"))
    client.get(f"/api/v1/patients/{patient_a}")
    events = list(db.scalars(select(AuditEvent).order_by(AuditEvent.id)))
    summary = [(e.actor_role, e.patient_id, e.outcome) for e in events]
    assert summary == [
        ("clinician", patient_a, Outcome.allowed),
        ("clinician", patient_b, Outcome.not_found),
        ("admin", patient_a, Outcome.denied),
        (None, patient_a, Outcome.denied),
    ]
    assert all(e.action == "patient.read" and e.client_addr for e in events)
    assert events[-1].actor_type.value == "anonymous"


def test_get_or_create_patient_once_per_site(app, actors: Actors) -> None:
    with session_scope(app.state.sessionmaker) as db:
        first = get_or_create_patient(db, actors.site_a.id, "MRN-9")
        again = get_or_create_patient(db, actors.site_a.id, "MRN-9")
        elsewhere = get_or_create_patient(db, actors.site_b.id, "MRN-9")
    assert first.id == again.id != elsewhere.id
    assert first.pseudonym.startswith("P-") and first.pseudonym != elsewhere.pseudonym
    assert first.created_at <= datetime.now(UTC)
