"""Reprocess, runs, report and history over HTTP, on SQLite and PostgreSQL.

Runs are stored with the pipeline's own claim and store functions (the same calls a
worker makes), so these tests need no worker; scope and audit follow the patient routes.
"""
from __future__ import annotations

import csv
import io
import uuid
from datetime import UTC, datetime

import pytest
from sqlalchemy import select

from app.analysis.report import Report
from app.core.db import session_scope
from app.models import AuditEvent, Outcome, SessionStatus
from app.models.analysis import ProcessingRequest, RequestReason, RequestState
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import ensure_upload_request
from app.pipeline.run import Run
from tests.pipeline.helpers import small_report
from tests.service.support import add_session


def _analyse(factory, session_id, report=None, request_id=None):
    """Store a run for ``session_id`` exactly as a worker would."""
    if request_id is None:
        with session_scope(factory) as db:
            request_id = ensure_upload_request(db, session_id)
    run = Run.claim(factory, request_id, "test-worker", PipelineSettings())
    assert run.verdict.kind.value == "claimed"
    return run.store(report or small_report(), {}, {"analysis_s": 1})


def _events(factory, action):
    with session_scope(factory) as db:
        return db.execute(select(AuditEvent.outcome, AuditEvent.actor_role, AuditEvent.session_id,
                                 AuditEvent.patient_id)
                          .where(AuditEvent.action == action).order_by(AuditEvent.id)).all()


@pytest.mark.slow  # 1.2 s on the idle machine (fast tier: under 1 s a test)
def test_report_latest_or_by_number_and_researchers_refused(
        app, client, actors, patient_data):
    factory = app.state.sessionmaker
    sid = patient_data.session_a.id
    url = f"/api/v1/sessions/{sid}/report"
    missing = client.get(url, headers=actors.headers("clinician"))
    assert missing.status_code == 404 and "no analysis yet (queued)" in missing.json()["detail"]

    report = small_report(5.0)
    report.session.acquired_at = datetime(2026, 12, 1, 10, 42, 7, tzinfo=UTC)
    _analyse(factory, sid, report)
    got = client.get(url, headers=actors.headers("clinician"))
    assert got.status_code == 200
    assert Report.model_validate(got.json()) == report
    assert got.json()["session"]["acquired_at"].startswith("2026-12-01T10:42:07")

    assert client.get(url, headers=actors.headers("researcher")).status_code == 403
    assert client.get(url, headers=actors.headers("clinician_other_site")).status_code == 404
    assert client.get(url, params={"run": 2},
                      headers=actors.headers("clinician")).status_code == 404
    assert client.get(url, params={"run": 1},
                      headers=actors.headers("clinician")).status_code == 200
    outcomes = [(o, role) for o, role, s, _ in _events(factory, "session.report") if s == sid]
    assert outcomes == [(Outcome.not_found, "clinician"), (Outcome.allowed, "clinician"),
                        (Outcome.denied, "researcher"), (Outcome.not_found, "clinician"),
                        (Outcome.not_found, "clinician"), (Outcome.allowed, "clinician")]


def test_reprocess_creates_one_new_run_and_the_report_follows_the_latest(
        app, client, actors, patient_data):
    factory = app.state.sessionmaker
    sid = patient_data.session_a.id
    _analyse(factory, sid, small_report(5.0))
    url = f"/api/v1/sessions/{sid}/reprocess"
    body = {"parameters": {"window_s": 3.0, "hop_s": 1.5}}
    assert client.post(url, json=body, headers=actors.headers("clinician")).status_code == 403
    designated = client.patch(  # other parameters: the site's designated clinician only
        f"/api/v1/admin/sites/{actors.site_a.id}", headers=actors.headers("owner"),
        json={"designated_clinician_id": str(actors.users["clinician"].id)})
    assert designated.status_code == 200, designated.text
    first = client.post(url, json=body, headers=actors.headers("clinician"))
    assert first.status_code == 202, first.text
    assert first.json()["created"] is True and first.json()["status"] == "queued"
    again = client.post(url, headers=actors.headers("admin"))  # admins may reprocess too
    assert again.status_code == 202
    assert again.json() == {**first.json(), "created": False}
    assert client.post(url, headers=actors.headers("researcher")).status_code == 403
    assert client.post(url, headers=actors.headers("clinician_other_site")).status_code == 404
    bad = client.post(url, json={"parameters": {"window_s": "long"}},
                      headers=actors.headers("clinician"))
    assert bad.status_code == 422

    with session_scope(factory) as db:
        req = db.get(ProcessingRequest, uuid.UUID(first.json()["request_id"]))
        assert (req.reason, req.state) == (RequestReason.reprocess, RequestState.pending)
        assert req.parameters["window_s"] == 3.0
        assert req.requested_by_id == actors.users["clinician"].id
    runs = client.get(f"/api/v1/sessions/{sid}/runs", headers=actors.headers("clinician")).json()
    assert runs["status"] == SessionStatus.queued
    assert [r["run_number"] for r in runs["runs"]] == [1]
    assert [r["state"] for r in runs["requests"]] == ["pending"]

    _analyse(factory, sid, small_report(6.0), request_id=req.id)
    runs = client.get(f"/api/v1/sessions/{sid}/runs", headers=actors.headers("clinician")).json()
    assert [(r["run_number"], r["reason"]) for r in runs["runs"]] == [(1, "upload"),
                                                                      (2, "reprocess")]
    assert runs["runs"][0]["finished_at"] and runs["runs"][0]["finished_on"]
    latest = client.get(f"/api/v1/sessions/{sid}/report", headers=actors.headers("clinician"))
    assert latest.json()["methods"]["poff"]["summary"]["dominant_frequency_hz"] == 6.0
    first_run = client.get(f"/api/v1/sessions/{sid}/report", params={"run": 1},
                           headers=actors.headers("clinician"))
    assert first_run.json()["methods"]["poff"]["summary"]["dominant_frequency_hz"] == 5.0
    assert [o for o, *_ in _events(factory, "session.reprocess")] == [
        Outcome.denied, Outcome.allowed, Outcome.allowed, Outcome.denied, Outcome.not_found,
        Outcome.denied]  # the last: the 422


def test_history_per_limb_and_method_with_ground_truth_researchers_refused(
        app, client, actors, patient_data):
    factory = app.state.sessionmaker
    patient = patient_data.patient_a
    with session_scope(factory) as db:
        later = [add_session(db, patient, actors.station,
                             acquired_at=datetime(2026, 12, d, 9, 15, tzinfo=UTC)).id
                 for d in (8, 15)]
    sessions = [patient_data.session_a.id, *later]
    _analyse(factory, sessions[0], small_report(5.0, 3.0))
    _analyse(factory, sessions[1], small_report(5.5, 2.0, accelerometer=False))
    _analyse(factory, sessions[2], small_report(6.0, 1.0))
    url = f"/api/v1/patients/{patient.id}/history"

    got = client.get(url, headers=actors.headers("clinician"))
    assert got.status_code == 200, got.text
    h = got.json()
    assert h["external_id"] == "MRN-A-0001" and list(h["limbs"]) == ["right_forearm"]
    limb = h["limbs"]["right_forearm"]
    assert [p["session_id"] for p in limb["poff"]] == [str(s) for s in sessions]
    assert [p["dominant_frequency_hz"] for p in limb["poff"]] == [5.0, 5.5, 6.0]
    assert [p["n_windows"] for p in limb["poff"]] == [3, 3, 3]
    assert [p["ground_truth"] is not None for p in limb["poff"]] == [True, False, True]
    assert limb["poff"][2]["ground_truth"]["peak_to_peak_mm"] == pytest.approx(1.02)
    assert [p["dominant_frequency_hz"] for p in limb["accelerometer"]] == [5.0, 6.0]
    assert limb["poff"][0]["acquired_at"].startswith("2026-12-01T10:30")

    assert client.get(url, headers=actors.headers("researcher")).status_code == 403
    assert client.get(url, headers=actors.headers("clinician_other_site")).status_code == 404
    assert client.get(url, headers=actors.headers("admin")).status_code == 403
    assert [(o, p) for o, _, _, p in _events(factory, "patient.history")] == [
        (Outcome.allowed, patient.id), (Outcome.denied, patient.id),
        (Outcome.not_found, patient.id), (Outcome.denied, patient.id)]

    # the CSV: the JSON's points under the same names, numbers unrounded
    got = client.get(url + ".csv", headers=actors.headers("clinician"))
    assert got.status_code == 200 and got.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(got.text)))
    assert [(r["method"], r["session_id"]) for r in rows] == [
        (m, p["session_id"]) for m in ("poff", "kinect", "accelerometer") for p in limb[m]]
    for r in rows:
        (p,) = [q for q in limb[r["method"]] if q["session_id"] == r["session_id"]]
        for name in ("dominant_frequency_hz", "peak_to_peak_mm", "rms_mm", "usable_s",
                     "peak_to_peak_iqr_mm"):
            assert (float(r[name]) if r[name] else None) == p[name], name
        assert r["verdict"] == p["verdict"] and r["limited"] == str(p["limited"])
    # researchers read the pseudonymised research views, never a patient's history
    assert client.get(url + ".csv", headers=actors.headers("researcher")).status_code == 403
    other_site = actors.headers("clinician_other_site")
    assert client.get(url + ".csv", headers=other_site).status_code == 404
