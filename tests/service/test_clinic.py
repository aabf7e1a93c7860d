"""Clinical context (manifest to dashboard), notes with versions, acknowledgement of
failed sessions and the comparison of two sessions, through the real API on real
PostgreSQL (or the embedded SQLite) with the audit trail checked."""
from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlalchemy import select

from app.analysis.io.manifest import Manifest
from app.core.db import session_scope
from app.dashboard.context import ContextPoint, context_words, medication_response
from app.dashboard.figures import limb_label
from app.models import AuditEvent, Outcome, RecordingSession, SessionNote, SessionStatus
from tests.service.support import add_patient, add_session
from tests.service.test_ingest_api import bundle
from tests.service.test_ingest_rejects import post_bundle

CONTEXT = {"task": "rest", "medication_state": "off", "last_dose_at": "2026-11-30T22:00:00Z",
           "stimulation": "on", "notes": "patient tired; 12 h without levodopa"}


def _manifest(**changes) -> dict:
    base = {"format": "tremor-session", "format_version": 1,
            "patient": {"external_id": "MRN-1"}, "acquired_at": "2026-12-01T10:00:00Z",
            "station_id": "s-1", "limb": "right_forearm",
            "kinect": {"video": "v.mp4", "frames": "f.csv", "body": "b.csv",
                       "calibration": "c.json"}, "files": {}}
    base.update(changes)
    return base


def test_manifest_context_defaults_when_absent() -> None:
    m = Manifest.model_validate(_manifest())
    assert (m.task, m.medication_state, m.stimulation, m.last_dose_at, m.notes) == \
        ("postural", "unknown", "unknown", None, None)


@pytest.mark.parametrize(("changes", "message"), [
    ({"task": "walking"}, "task"),
    ({"medication_state": "half"}, "medication_state"),
    ({"stimulation": "yes"}, "stimulation"),
    ({"last_dose_at": "2026-12-01T08:00:00"}, "last_dose_at must carry a time zone"),
    ({"last_dose_at": "2026-12-01T11:00:00Z"}, "must not be after acquired_at"),
    ({"notes": "x" * 2001}, "notes"),
])
def test_manifest_context_is_bounded(changes: dict, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        Manifest.model_validate(_manifest(**changes))


def test_uploaded_context_is_stored_and_shown(ingest_app: FastAPI, ingest_client: TestClient,
                                              actors, tmp_path: Path) -> None:
    data = bundle(tmp_path, manifest_overrides=CONTEXT)
    r = post_bundle(ingest_client, actors.headers("station"), data)
    assert r.status_code == 202, r.text
    session_id = r.json()["id"]
    with session_scope(ingest_app.state.sessionmaker) as db:
        row = db.get(RecordingSession, uuid.UUID(session_id))
        assert row is not None
        assert (row.task, row.medication_state, row.stimulation, row.operator_notes) == \
            ("rest", "off", "on", CONTEXT["notes"])
        assert row.last_dose_at == datetime(2026, 11, 30, 22, tzinfo=UTC)
        acquired_at, patient_id = row.acquired_at, row.patient_id

    page = ingest_client.get(f"/api/v1/dashboard/sessions/{session_id}",
                             headers=actors.headers("clinician")).json()
    hours = (acquired_at - datetime(2026, 11, 30, 22, tzinfo=UTC)).total_seconds() / 3600
    assert page["context"]["task"] == "rest"
    assert page["context"]["hours_since_dose_h"] == pytest.approx(hours)
    assert page["operator_notes"] == CONTEXT["notes"]
    assert "medication OFF" in page["context"]["words"] and "DBS on" in page["context"]["words"]
    listing = ingest_client.get(f"/api/v1/dashboard/patients/{patient_id}",
                                headers=actors.headers("clinician")).json()
    assert listing["sessions"][0]["context"]["medication_state"] == "off"


def test_context_words() -> None:
    assert context_words("postural", "on", "none", 2.0) == \
        "postural · medication ON · 2.0 h after the last dose"
    assert context_words("kinetic", "unknown", "off", None) == \
        "kinetic · medication unknown · DBS off"


def test_medication_response_medians_and_counts_per_task_and_limb() -> None:
    points = [ContextPoint("postural", "right_forearm", "off", v) for v in (10.0, 12.0, 20.0)]
    points += [ContextPoint("postural", "right_forearm", "on", v) for v in (4.0, 6.0)]
    points += [ContextPoint("rest", "right_forearm", "on", 3.0),
               ContextPoint("postural", "left_forearm", "unknown", 9.0)]
    rows = medication_response(points, limb_label)
    assert [(r.task, r.limb) for r in rows] == [("postural", "right_forearm"),
                                                ("rest", "right_forearm")]
    postural = rows[0]
    assert (postural.off_peak_to_peak_mm, postural.n_off) == (12.0, 3)
    assert (postural.on_peak_to_peak_mm, postural.n_on) == (5.0, 2)
    assert postural.change_pct == pytest.approx(100 * (5.0 - 12.0) / 12.0)
    assert postural.words == "OFF 12.0 mm (3 sessions) → ON 5.0 mm (2 sessions): -58 % ON"
    rest = rows[1]
    assert rest.off_peak_to_peak_mm is None and rest.change_pct is None
    assert rest.words == "OFF: no session → ON 3.0 mm (1 session)"


def _events(app: FastAPI, action: str) -> list[AuditEvent]:
    """The audit events of ``action``, read in a transaction of their own (SQLite: no lock
    held across the next request)."""
    with session_scope(app.state.sessionmaker) as s:
        return list(s.scalars(select(AuditEvent).where(AuditEvent.action == action)))


def _n_note_rows(app: FastAPI) -> int:
    with session_scope(app.state.sessionmaker) as s:
        return len(s.scalars(select(SessionNote)).all())


def test_notes_keep_every_version_and_every_write_is_audited(
        app: FastAPI, client: TestClient, actors) -> None:
    with session_scope(app.state.sessionmaker) as s:
        patient = add_patient(s, actors.site_a, "MRN-N-1")
        session_id = add_session(s, patient, actors.station).id
    h = actors.headers("clinician")
    base = f"/api/v1/dashboard/sessions/{session_id}/notes"
    created = client.post(base, headers=h, json={"text": "first look: tremor at rest"})
    assert created.status_code == 201, created.text
    note_id = created.json()["note_id"]
    edited = client.put(f"{base}/{note_id}", headers=h, json={"text": "tremor at rest, 5 Hz"})
    assert edited.status_code == 200 and edited.json()["version"] == 2
    assert client.post(base, headers=h, json={"text": ""}).status_code == 422
    assert client.post(base, headers=h, json={"text": "y" * 2001}).status_code == 422

    notes = client.get(base, headers=h).json()["notes"]
    assert len(notes) == 1
    assert notes[0]["text"] == "tremor at rest, 5 Hz"
    assert notes[0]["edited_by"] == "clinician@a.example"
    assert [v["text"] for v in notes[0]["versions"]] == ["first look: tremor at rest",
                                                         "tremor at rest, 5 Hz"]
    assert _n_note_rows(app) == 2  # nothing overwritten
    added = _events(app, "note.add")
    assert [e.detail for e in added if e.outcome is Outcome.allowed] == [
        f"note {note_id} version 1"]
    assert [e.detail[:4] for e in added if e.outcome is Outcome.denied] == ["422:"] * 2
    assert [e.detail for e in _events(app, "note.edit")] == [f"note {note_id} version 2"]
    # the other site sees neither the session nor its notes
    other = actors.headers("clinician_other_site")
    assert client.get(base, headers=other).status_code == 404
    assert client.put(f"{base}/{note_id}", headers=other, json={"text": "x"}).status_code == 404
    assert _n_note_rows(app) == 2
    patient_page = client.get(f"/api/v1/dashboard/patients/{patient.id}", headers=h).json()
    assert patient_page["sessions"][0]["n_notes"] == 1


def _failed_marks(client: TestClient, headers: dict, external_id: str) -> int:
    rows = client.get("/api/v1/dashboard/patients", headers=headers).json()["patients"]
    return next(r for r in rows if r["external_id"] == external_id)["marks"]["failed"]


def test_acknowledging_a_failure_takes_it_out_of_needs_attention_and_back(
        app: FastAPI, client: TestClient, actors) -> None:
    with session_scope(app.state.sessionmaker) as s:
        patient = add_patient(s, actors.site_a, "MRN-F-1")
        failed_id = add_session(s, patient, actors.station, status=SessionStatus.failed).id
        queued_id = add_session(s, patient, actors.station,
                                acquired_at=datetime(2026, 12, 2, tzinfo=UTC)).id
    h = actors.headers("clinician")
    url = f"/api/v1/dashboard/sessions/{failed_id}/acknowledgement"
    assert _failed_marks(client, h, "MRN-F-1") == 1
    r = client.put(url, headers=h)
    assert r.status_code == 200 and r.json()["acknowledged_at"] is not None
    assert _failed_marks(client, h, "MRN-F-1") == 0
    page = client.get(f"/api/v1/dashboard/sessions/{failed_id}", headers=h).json()
    assert page["acknowledged_at"] is not None
    assert client.delete(url, headers=h).json()["acknowledged_at"] is None
    assert _failed_marks(client, h, "MRN-F-1") == 1
    refused = client.put(f"/api/v1/dashboard/sessions/{queued_id}/acknowledgement", headers=h)
    assert refused.status_code == 409
    assert refused.headers["content-type"].startswith("application/problem+json")
    outcomes = [e.outcome for e in _events(app, "session.acknowledge")]
    assert outcomes.count(Outcome.allowed) == 1
    assert [e.outcome for e in _events(app, "session.unacknowledge")] == [Outcome.allowed]


def test_compare_needs_two_sessions_of_one_patient(app: FastAPI, client: TestClient,
                                                   actors) -> None:
    with session_scope(app.state.sessionmaker) as s:
        p1, p2 = add_patient(s, actors.site_a, "MRN-C-1"), add_patient(s, actors.site_a, "MRN-C-2")
        later = add_session(s, p1, actors.station, status=SessionStatus.failed,
                            acquired_at=datetime(2026, 12, 3, tzinfo=UTC)).id
        earlier = add_session(s, p1, actors.station, status=SessionStatus.failed,
                              acquired_at=datetime(2026, 12, 1, tzinfo=UTC)).id
        elsewhere = add_session(s, p2, actors.station).id
    h = actors.headers("clinician")
    r = client.get("/api/v1/dashboard/compare", headers=h, params={"a": later, "b": earlier})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["a"]["id"], body["b"]["id"]) == (str(earlier), str(later))  # A the earlier
    assert body["differences"] == []  # neither was analysed
    assert "neither session" in json.dumps(body["psd"]["layout"]["annotations"])
    for b in (elsewhere, later):
        bad = client.get("/api/v1/dashboard/compare", headers=h, params={"a": later, "b": b})
        assert bad.status_code == 400
        assert bad.headers["content-type"].startswith("application/problem+json")
