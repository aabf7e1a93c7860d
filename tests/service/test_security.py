"""The findings of the second security probe (issue 22), one section each, every case
on SQLite and PostgreSQL where a database is involved.

1. no public secret in any start but the embedded demo, no bearer-equivalent value in
   the audit log;
2. research rows in an order unrelated to acquisition time, values rounded to what the
   method resolves;
3. sign-in throttling that cannot lock a known device out, and that checks at most the
   limit of passwords under a concurrent burst;
4. reprocessing with other parameters: the owner or the site's designated clinician;
   such a run named on the report, clinical only once promoted;
5. NUL and control characters refused (422) in every text input;
6. the audit table append-only in the database;
7. every admin and audit read, and its refusals (401, 403, 422), audited; tus
   creation audited;
9. an embedded restart that requeues at once;
10. bidirectional controls refused in identifiers;
11. booleans and dates that refuse numbers.
"""
from __future__ import annotations

import csv
import io
import json
import logging
import os
import random
import re
import subprocess
import sys
import threading
import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import jwt
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from scipy.stats import spearmanr
from sqlalchemy import delete, select, text, update
from sqlalchemy.exc import DBAPIError

from app.core.config import DEFAULT_SECRET_KEY, Settings
from app.core.db import session_scope
from app.core.migrate import upgrade_head
from app.core.security import create_access_token
from app.main import create_app
from app.models import AuditEvent, Outcome, RecordingSession, SessionStatus
from tests.service.support import (
    TEST_PASSWORD,
    TEST_RESEARCH_KEY,
    Actors,
    PatientData,
    add_patient,
    make_test_settings,
)

#: Every finding is shown on both databases (the issue's "done when").
pytestmark = pytest.mark.both_databases

ADMIN, CLINICIAN, OWNER = "admin@a.example", "clinician@a.example", "owner@a.example"
RESEARCHER = "researcher@b.example"
TOKEN_URL = "/api/v1/auth/token"


def _bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _sign_in(client: TestClient | httpx.Client, email: str, password: str = TEST_PASSWORD):
    return client.post(TOKEN_URL, data={"username": email, "password": password})


def _events(app: FastAPI, **where) -> list[AuditEvent]:
    with session_scope(app.state.sessionmaker) as db:
        statement = select(AuditEvent).order_by(AuditEvent.id)
        for name, value in where.items():
            statement = statement.where(getattr(AuditEvent, name) == value)
        return list(db.scalars(statement))


def _without_tremor_environment(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")}
    return env | extra


# =========================================================================== 1. secrets
@pytest.mark.parametrize("command", ["tremor serve", "uvicorn factory"])
@pytest.mark.slow  # 2.4 s on the idle machine (fast tier: under 1 s a test)
def test_a_configured_start_with_the_public_secret_exits_with_one_line(
        tmp_path: Path, command: str) -> None:
    """``TREMOR_DATABASE_URL`` set, neither ``TREMOR_ENV`` nor a secret: the start is
    refused with one line naming what to set (it used to serve with the public key)."""
    url = f"sqlite:///{tmp_path / 'tremor.db'}"
    upgrade_head(url)
    env = _without_tremor_environment(TREMOR_DATABASE_URL=url,
                                      TREMOR_DATA_DIR=str(tmp_path / "data"))
    port = "0"
    argv = ([sys.executable, "-m", "app.cli", "serve", "--port", port]
            if command == "tremor serve" else
            [sys.executable, "-m", "uvicorn", "--factory", "app.main:create_app",
             "--port", port])
    try:
        done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=40,
                              cwd=tmp_path)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{command} started (and served) with the public development secret")
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode != 0
    assert len(lines) == 1, done.stderr
    assert "TREMOR_SECRET_KEY" in lines[0] and "TREMOR_RESEARCH_KEY" in lines[0]


def test_an_app_on_the_public_secret_is_not_built(database_url: str, clean_db, actors: Actors,
                                                 tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """The attack of the probe: an owner token forged with the public secret. The app of
    such a deployment must not exist to answer it."""
    for name in [n for n in os.environ if n.startswith("TREMOR_")]:
        monkeypatch.delenv(name)
    settings = Settings(database_url=database_url, data_dir=tmp_path / "data")
    with pytest.raises(Exception, match="TREMOR_SECRET_KEY"):  # noqa: PT011 - the message
        app = create_app(settings)
        with session_scope(app.state.sessionmaker) as db:
            from app.auth.sessions import issue_token

            _, session = issue_token(db, actors.users["owner"].id, actors.settings)
        forged = create_access_token(actors.users["owner"].id, session_id=session.id,
                                     secret=DEFAULT_SECRET_KEY, lifetime=timedelta(minutes=5))
        with TestClient(app) as client:
            answer = client.get("/api/v1/admin/sites", headers=_bearer(forged))
        app.state.engine.dispose()
        pytest.fail(f"built on the public secret: a forged owner token got {answer.status_code}")


def test_a_token_signed_with_the_development_secret_is_refused_by_a_production_start(
        database_url: str, clean_db, actors: Actors, tmp_path: Path) -> None:
    app = create_app(make_test_settings(database_url, tmp_path / "data", env="production"))
    try:
        with session_scope(app.state.sessionmaker) as db:
            from app.auth.sessions import issue_token

            _, session = issue_token(db, actors.users["owner"].id, app.state.settings)
        forged = create_access_token(actors.users["owner"].id, session_id=session.id,
                                     secret=DEFAULT_SECRET_KEY, lifetime=timedelta(minutes=5))
        with TestClient(app) as client:
            assert client.get("/api/v1/admin/sites", headers=_bearer(forged)).status_code == 401
    finally:
        app.state.engine.dispose()


def test_the_audit_log_holds_no_session_id(app: FastAPI, client: TestClient,
                                           actors: Actors) -> None:
    """A site admin reading the log must not learn the owner's live session id (with the
    public secret it was all a forger needed)."""
    token = _sign_in(client, OWNER).json()["access_token"]
    sid = jwt.decode(token, options={"verify_signature": False})["sid"]
    client.post("/api/v1/auth/sign-out", headers=_bearer(token))
    answer = client.get("/api/v1/audit", headers=actors.headers("admin"),
                        params={"limit": 1000})
    assert answer.status_code == 200
    stored = json.dumps([[str(getattr(e, c.key)) for c in AuditEvent.__table__.columns]
                         for e in _events(app)])
    for form in (sid, uuid.UUID(sid).hex):
        assert form not in answer.text and form not in stored


# ========================================================================== 2. research
def _research_rows(client: TestClient, actors: Actors, **params) -> list[dict[str, str]]:
    answer = client.get("/api/v1/research/sessions", headers=actors.headers("researcher"),
                        params={"format": "csv", **params})
    assert answer.status_code == 200, answer.text
    return list(csv.DictReader(io.StringIO(answer.text)))


def _analysed(db, patient, station, session_id: uuid.UUID, acquired_at: datetime,
              summaries: list[dict]) -> None:
    """A done session of ``session_id`` with one stored run and its current summaries."""
    from app.models.analysis import AnalysisRun, ProcessingRequest, RequestReason, RequestState
    from app.models.analysis import SessionSummary as Summary

    db.add(RecordingSession(id=session_id, patient_id=patient.id, station_id=station.id,
                            acquired_at=acquired_at, limb="right_forearm", pose="outstretched",
                            clothing=None, bundle_sha256=session_id.hex * 2,
                            bundle_size_bytes=1, status=SessionStatus.done))
    db.flush()
    req = ProcessingRequest(session_id=session_id, reason=RequestReason.upload,
                            state=RequestState.done)
    db.add(req)
    db.flush()
    run = AnalysisRun(session_id=session_id, request_id=req.id, run_number=1,
                      bundle_sha256=session_id.hex * 2, algorithm_version="security-1",
                      parameters={}, timings_s={}, report={}, started_at=acquired_at,
                      finished_at=acquired_at)
    db.add(run)
    db.flush()
    for values in summaries:
        db.add(Summary(run_id=run.id, session_id=session_id, patient_id=patient.id,
                       limb="right_forearm", acquired_at=acquired_at, current=True, **values))
    db.flush()


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_research_rows_come_in_an_order_unrelated_to_acquisition(
        app: FastAPI, client: TestClient, actors: Actors) -> None:
    """200 sessions of 20 patients stored in acquisition order (upload order, as in the
    probe; seeded ids): neither the export nor the pages keep that order
    (|Spearman| < 0.1), and paging still gives every row once, in the export's order."""
    from app.research.pseudonym import session_ref
    from tests.research.conftest import summary

    rng = random.Random(22)
    acquired: dict[str, datetime] = {}
    with session_scope(app.state.sessionmaker) as db:
        patients = [add_patient(db, actors.site_a, f"ORD-{i:03d}") for i in range(20)]
        start = datetime(2026, 1, 1, 8, tzinfo=UTC)
        for i in range(200):
            sid = uuid.UUID(int=rng.getrandbits(128), version=4)
            when = start + timedelta(hours=13 * i)
            _analysed(db, patients[rng.randrange(20)], actors.station, sid, when,
                      [summary("poff", f_hz=rng.uniform(4, 7))])
            acquired[session_ref(TEST_RESEARCH_KEY.encode(), sid)] = when
    rows = _research_rows(client, actors)
    assert len(rows) == 200
    order = [acquired[r["session_ref"]].timestamp() for r in rows]
    rho = spearmanr(range(len(order)), order).statistic
    assert abs(rho) < 0.1, f"Spearman {rho:.3f} between export order and acquisition time"
    paged, cursor = [], None
    while True:
        page = client.get("/api/v1/research/sessions", headers=actors.headers("researcher"),
                          params={"limit": 37, **({"cursor": cursor} if cursor else {})})
        assert page.status_code == 200, page.text
        paged += [r["session_ref"] for r in page.json()["rows"]]
        cursor = page.json()["next_cursor"]
        if cursor is None:
            break
    assert paged == [r["session_ref"] for r in rows]


def test_research_values_are_rounded_so_one_report_matches_several_rows(
        app: FastAPI, client: TestClient, actors: Actors) -> None:
    """Two patients whose values differ below what the method resolves give the same
    research values: a clinician's report no longer points at one row."""
    from tests.research.conftest import add_analysed_session, summary

    with session_scope(app.state.sessionmaker) as db:
        for n, (f_hz, p2p) in enumerate([(5.00123, 6.28311), (4.99871, 6.29642)]):
            patient = add_patient(db, actors.site_a, f"RND-{n}")
            add_analysed_session(db, patient, actors.station, [
                summary("poff", f_hz=f_hz, p2p_mm=p2p, usable_s=20.0 + n * 0.02,
                        detection_limit_mm=0.2 + n * 0.001),
                summary("accelerometer", f_hz=f_hz + 0.0004, p2p_mm=p2p * 1.0003)])
    rows = [r for r in _research_rows(client, actors) if r["method"] == "poff"]
    values = ("dominant_frequency_hz", "peak_to_peak_mm", "rms_mm", "usable_s",
              "detection_limit_mm", "reference_frequency_hz", "reference_peak_to_peak_mm")
    assert [{v: r[v] for v in values} for r in rows] == [
        {"dominant_frequency_hz": "5.0", "peak_to_peak_mm": "6.3", "rms_mm": "2.2",
         "usable_s": "20.0", "detection_limit_mm": "0.2", "reference_frequency_hz": "5.0",
         "reference_peak_to_peak_mm": "6.3"}] * 2
    report_value = 5.00123  # what a clinician holding the first report reads
    assert sum(abs(float(r["dominant_frequency_hz"]) - report_value) <= 0.005
               for r in rows) == 2


# ========================================================================== 3. throttling
def test_a_known_device_signs_in_during_an_attack_on_its_account(
        app: FastAPI, client: TestClient, actors: Actors) -> None:
    assert _sign_in(client, CLINICIAN).status_code == 200  # the clinician's own browser
    attacker = TestClient(app)  # another client (same address), no cookie of the account
    statuses = [_sign_in(attacker, CLINICIAN, f"guess {i}").status_code for i in range(20)]
    assert statuses.count(401) == 10 and statuses.count(429) == 10
    assert _sign_in(attacker, CLINICIAN).status_code == 429  # unknown clients of it wait
    assert _sign_in(client, CLINICIAN).status_code == 200  # the known device does not


def test_failures_over_unknown_accounts_do_not_lock_out_a_clinic_behind_one_address(
        app: FastAPI, client: TestClient, actors: Actors) -> None:
    assert _sign_in(client, RESEARCHER).status_code == 200
    attacker = TestClient(app)
    for i in range(31):
        _sign_in(attacker, f"nobody{i}@elsewhere.example", "guess")
    assert _sign_in(attacker, f"nobody@{uuid.uuid4().hex}.example", "guess").status_code == 429
    assert _sign_in(client, RESEARCHER).status_code == 200


@pytest.mark.slow  # 1.4 s on the idle machine (fast tier: under 1 s a test)
def test_a_concurrent_burst_checks_at_most_the_limit_of_passwords(
        app: FastAPI, clean_db, actors: Actors) -> None:
    from app.auth import throttle
    from tests.service.ingest_helpers import live_server

    with live_server(app) as url:
        barrier = threading.Barrier(20)
        statuses: list[int] = []

        def attempt(i: int) -> None:
            with httpx.Client(base_url=url, timeout=60) as c:
                barrier.wait()
                statuses.append(_sign_in(c, ADMIN, f"guess {i}").status_code)

        threads = [threading.Thread(target=attempt, args=(i,)) for i in range(20)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    checked = [e for e in _events(app, action="auth.sign_in_failed")
               if e.detail == "wrong password"]
    assert len(statuses) == 20 and statuses.count(401) == len(checked)
    assert len(checked) <= throttle.ACCOUNT_MAX_FAILURES, sorted(statuses)
    assert set(statuses) <= {401, 429, 503}


# ========================================================================== 4. reprocess
BAND = {"parameters": {"band_hz": [9.5, 10.0]}}


def _designate(client: TestClient, actors: Actors, user: str | None) -> None:
    answer = client.patch(f"/api/v1/admin/sites/{actors.site_a.id}",
                          headers=actors.headers("owner"),
                          json={"designated_clinician_id":
                                str(actors.users[user].id) if user else None})
    assert answer.status_code == 200, answer.text
    assert answer.json()["designated_clinician_id"] == (
        str(actors.users[user].id) if user else None)


def test_only_the_owner_or_the_designated_clinician_reprocesses_with_other_parameters(
        client: TestClient, actors: Actors, patient_data: PatientData) -> None:
    url = f"/api/v1/sessions/{patient_data.session_a.id}/reprocess"
    assert client.post(url, json=BAND, headers=actors.headers("admin")).status_code == 403
    assert client.post(url, json=BAND, headers=actors.headers("clinician")).status_code == 403
    assert client.post(url, headers=actors.headers("admin")).status_code == 202  # defaults
    _designate(client, actors, "clinician")
    assert client.post(url, json=BAND, headers=actors.headers("clinician")).status_code == 202
    assert client.post(url, json=BAND, headers=actors.headers("owner")).status_code == 202
    denied = [e for e in _events(client.app, action="session.reprocess")
              if e.outcome is Outcome.denied]
    assert len(denied) == 2


def test_only_the_owner_designates_an_active_clinician_of_the_site(
        client: TestClient, actors: Actors) -> None:
    url = f"/api/v1/admin/sites/{actors.site_a.id}"
    clinician = str(actors.users["clinician"].id)
    assert client.patch(url, headers=actors.headers("admin"),
                        json={"designated_clinician_id": clinician}).status_code == 403
    for not_a_clinician in ("admin", "researcher"):
        answer = client.patch(url, headers=actors.headers("owner"), json={
            "designated_clinician_id": str(actors.users[not_a_clinician].id)})
        assert answer.status_code == 422, not_a_clinician
    _designate(client, actors, "clinician")
    renamed = client.patch(url, headers=actors.headers("owner"), json={"name": "Site A2"})
    assert renamed.json()["designated_clinician_id"] == clinician  # absent: unchanged
    _designate(client, actors, None)


def _store_run(app: FastAPI, request_id: uuid.UUID, report) -> None:
    """Store ``report`` as the run of ``request_id`` through the real lease and store path."""
    from app.pipeline.config import PipelineSettings
    from app.pipeline.run import Run

    run = Run.claim(app.state.sessionmaker, request_id, f"test/{uuid.uuid4().hex}",
                    PipelineSettings())
    assert run.held
    run.store(report, report.parameters.model_dump(mode="json"), {})


def test_a_run_with_other_parameters_is_named_and_clinical_only_once_promoted(
        app: FastAPI, client: TestClient, actors: Actors, patient_data: PatientData) -> None:
    """The site admin's case: a band of 9.5-10 Hz asked for by the owner is stored as
    run 2; the clinician keeps reading run 1 (5 Hz), the page names run 2's parameters
    and who asked, and only the owner or the designated clinician makes it clinical."""
    from app.analysis.report import AnalysisParameters
    from tests.pipeline.helpers import small_report, store_report

    session_id = patient_data.session_a.id
    store_report(app.state.sessionmaker, session_id, small_report(freq_hz=5.0))
    asked = client.post(f"/api/v1/sessions/{session_id}/reprocess", json=BAND,
                        headers=actors.headers("owner"))
    assert asked.status_code == 202, asked.text
    banded = small_report(freq_hz=9.75)
    banded = banded.model_copy(update={"parameters": AnalysisParameters(band_hz=(9.5, 10.0))})
    _store_run(app, uuid.UUID(asked.json()["request_id"]), banded)

    clinician = actors.headers("clinician")
    report = client.get(f"/api/v1/sessions/{session_id}/report", headers=clinician).json()
    assert report["parameters"]["band_hz"] == [1.0, 10.0]
    runs = client.get(f"/api/v1/sessions/{session_id}/runs", headers=clinician).json()["runs"]
    assert [(r["run_number"], r["clinical"], r["changed_parameters"]) for r in runs] == [
        (1, True, {}), (2, False, {"band_hz": [9.5, 10.0]})]
    assert runs[1]["requested_by_id"] == str(actors.users["owner"].id)
    page = client.get(f"/api/v1/dashboard/sessions/{session_id}", headers=clinician).json()
    assert page["report"]["run_number"] == 1 and page["report"]["run"]["clinical"]
    assert page["report"]["run"]["requested_by"] is None
    [other] = page["other_runs"]
    assert other["changed_parameters"] == {"band_hz": [9.5, 10.0]}
    assert other["requested_by"] == f"{OWNER} (owner)"
    assert "band_hz 9.5-10.0" in other["words"] and OWNER in other["words"]
    assert page["may_promote"] is False
    history = client.get(f"/api/v1/patients/{patient_data.patient_a.id}/history",
                         headers=clinician).json()
    [point] = history["limbs"]["right_forearm"]["poff"]
    assert point["dominant_frequency_hz"] == pytest.approx(5.0)

    promote = f"/api/v1/sessions/{session_id}/runs/2/promote"
    assert client.post(promote, headers=actors.headers("admin")).status_code == 403
    assert client.post(promote, headers=clinician).status_code == 403
    _designate(client, actors, "clinician")
    assert client.get(f"/api/v1/dashboard/sessions/{session_id}",
                      headers=clinician).json()["may_promote"] is True
    promoted = client.post(promote, headers=clinician)
    assert promoted.status_code == 200, promoted.text
    assert [r["clinical"] for r in promoted.json()["runs"]] == [False, True]
    report = client.get(f"/api/v1/sessions/{session_id}/report", headers=clinician).json()
    assert report["parameters"]["band_hz"] == [9.5, 10.0]
    page = client.get(f"/api/v1/dashboard/sessions/{session_id}", headers=clinician).json()
    assert page["report"]["run_number"] == 2
    assert "band_hz 9.5-10.0" in page["report"]["run"]["words"]
    assert [r["run_number"] for r in page["other_runs"]] == [1]
    history = client.get(f"/api/v1/patients/{patient_data.patient_a.id}/history",
                         headers=clinician).json()
    [point] = history["limbs"]["right_forearm"]["poff"]
    assert point["dominant_frequency_hz"] == pytest.approx(9.75)
    events = _events(app, action="session.promote")
    assert [(e.outcome, e.actor_id) for e in events] == [
        (Outcome.denied, actors.users["admin"].id),
        (Outcome.denied, actors.users["clinician"].id),
        (Outcome.allowed, actors.users["clinician"].id)]
    assert events[-1].changes == {"before": {"run": 1},
                                  "after": {"run": 2, "parameters": {"band_hz": [9.5, 10.0]}}}
    # a later run of the default parameters is the clinical one again when stored
    again = client.post(f"/api/v1/sessions/{session_id}/reprocess",
                        headers=actors.headers("admin"))
    _store_run(app, uuid.UUID(again.json()["request_id"]), small_report(freq_hz=5.0))
    report = client.get(f"/api/v1/sessions/{session_id}/report", headers=clinician).json()
    assert report["parameters"]["band_hz"] == [1.0, 10.0]
    _designate(client, actors, None)


# =========================================================================== 5. NUL bytes
def test_a_nul_in_the_sign_in_form_is_a_422(client: TestClient, actors: Actors) -> None:
    answer = client.post(TOKEN_URL, data={"username": "a\x00@x.org", "password": "p" * 12})
    assert answer.status_code == 422


@pytest.mark.parametrize(("note", "status"), [
    ("a\x00b", 422), ("escape \x1b[31m", 422), ("C1 \x85 here", 422), ("DEL \x7f", 422),
    ("carriage\rreturn", 422), ("line one\nline two\twith a tab", 201),
    ("Windows\r\nline ends", 201),
])
def test_notes_refuse_control_characters_but_tab_and_newline(
        client: TestClient, actors: Actors, patient_data: PatientData, note: str,
        status: int) -> None:
    answer = client.post(f"/api/v1/dashboard/sessions/{patient_data.session_a.id}/notes",
                         headers=actors.headers("clinician"), json={"text": note})
    assert answer.status_code == status, answer.text
    if status == 201:
        assert "\r" not in answer.json()["text"]


def _example(schema: dict, components: dict,  # noqa: C901 - one branch per JSON type
             ids: dict[str, str]) -> object:
    """A valid-looking value of ``schema`` (required properties only)."""
    while "$ref" in schema:
        schema = components[schema["$ref"].rsplit("/", 1)[1]]
    for key in ("anyOf", "oneOf"):
        if key in schema:
            options = [s for s in schema[key] if s.get("type") != "null"]
            return _example(options[0], components, ids)
    if "allOf" in schema:
        return _example(schema["allOf"][0], components, ids)
    if "enum" in schema:
        return schema["enum"][0]
    if "const" in schema:
        return schema["const"]
    kind, fmt = schema.get("type"), schema.get("format")
    if kind == "object":
        return {name: _example(prop, components, ids)
                for name, prop in schema.get("properties", {}).items()
                if name in schema.get("required", [])}
    if kind == "array":
        return [_example(schema.get("items", {}), components, ids)
                for _ in range(max(1, schema.get("minItems", 1)))]
    if kind == "integer":
        return max(1, schema.get("minimum", 1))
    if kind == "number":
        return max(1.0, schema.get("minimum", 1.0))
    if kind == "boolean":
        return True
    if fmt == "uuid":
        return ids["session"]
    if fmt == "date-time":
        return "2026-12-01T10:00:00+00:00"
    if fmt == "date":
        return "2026-12-01"
    return "x" * max(1, schema.get("minLength", 1))


def _string_paths(schema: dict, components: dict, prefix: tuple = ()) -> list[tuple]:
    """Paths (property names) of every free string of a body schema."""
    while "$ref" in schema:
        schema = components[schema["$ref"].rsplit("/", 1)[1]]
    found: list[tuple] = []
    for key in ("anyOf", "oneOf", "allOf"):
        for option in schema.get(key, []):
            found += _string_paths(option, components, prefix)
    if schema.get("type") == "string" and "enum" not in schema and schema.get("format") not in (
            "uuid", "date-time", "date", "binary"):
        found.append(prefix)
    for name, prop in schema.get("properties", {}).items():
        found += _string_paths(prop, components, (*prefix, name))
    return found


def _set(body: dict, path: tuple, value: str) -> dict:
    body = json.loads(json.dumps(body))
    target = body
    for name in path[:-1]:
        target = target.setdefault(name, {})
    target[path[-1]] = value
    return body


def _nul_cases(doc: dict, ids: dict[str, str]):
    """One request per free string field of the document, that field holding a NUL."""
    components = doc["components"]["schemas"]
    for path, operations in doc["paths"].items():
        for method, operation in operations.items():
            params = operation.get("parameters", [])
            base = {p["name"]: _example(p.get("schema", {}), components, ids)
                    for p in params if p.get("required") or p["in"] == "path"}
            for p in params:
                if p["in"] == "path" and "patient" in p["name"]:
                    base[p["name"]] = ids["patient"]
            body_schema = operation.get("requestBody", {}).get("content", {})
            media, schema = next(iter(body_schema.items()), (None, {}))
            body = _example(schema.get("schema", {}), components, ids) if media else None
            for p in params:
                names = _string_paths(p.get("schema", {}), components, (p["name"],))
                if not names:
                    continue
                values = dict(base) | {p["name"]: "a\x00b"}
                yield method, path, p["in"], values, media, body, p["name"]
            if media in ("application/json", "application/x-www-form-urlencoded"):
                for field in _string_paths(schema.get("schema", {}), components):
                    yield method, path, "body", base, media, _set(body, field, "a\x00b"), field


def _caller(path: str, method: str) -> str:
    if path.startswith(("/api/v1/admin", "/api/v1/audit")):
        return "owner"
    if path.startswith(("/api/v1/research", "/api/v1/fhir")):
        return "researcher"
    if path.startswith("/api/v1/uploads") or (path, method) == ("/api/v1/sessions", "post"):
        return "station"
    return "clinician"


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_a_nul_in_every_string_field_of_the_openapi_document_is_refused(
        app: FastAPI, actors: Actors, patient_data: PatientData,
        caplog: pytest.LogCaptureFixture) -> None:
    doc = app.openapi()
    ids = {"session": str(patient_data.session_a.id), "patient": str(patient_data.patient_a.id)}
    answers: list[tuple[int, str]] = []
    caplog.set_level(logging.WARNING)
    with TestClient(app, raise_server_exceptions=False) as client:
        for method, path, where, values, media, body, field in _nul_cases(doc, ids):
            url = path
            for name, value in values.items():
                url = url.replace("{" + name + "}", str(value))
            query = {} if where != "query" else {k: v for k, v in values.items()
                                                if "{" + k + "}" not in path}
            headers = actors.headers(_caller(path, method))
            if where == "header":
                headers = headers | {field: "a\x00b"}
            kwargs: dict = {"params": query, "headers": headers}
            if media == "application/json" and body is not None:
                kwargs["json"] = body
            elif media == "application/x-www-form-urlencoded" and body is not None:
                kwargs["data"] = body
            try:
                answer = client.request(method.upper(), url, **kwargs)
            except (httpx.InvalidURL, httpx.LocalProtocolError):
                continue  # the client itself refuses a NUL there (a header)
            answers.append((answer.status_code, f"{method.upper()} {path} {where}:{field}"))
    assert len(answers) >= 30  # every free string of the document (36 when written)
    assert [a for a in answers if a[0] >= 500] == []
    assert [r.getMessage() for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR] \
        == []


# ======================================================================= 6. append-only
# its own connections (app.state.engine) must see the audited rows: real commits
@pytest.mark.commits
def test_the_audit_table_refuses_changes_below_the_orm(app: FastAPI, client: TestClient,
                                                       actors: Actors) -> None:
    _sign_in(client, CLINICIAN)
    engine = app.state.engine
    statements = [update(AuditEvent).values(detail="rewritten"),
                  delete(AuditEvent),
                  text("UPDATE audit_events SET detail = 'rewritten'"),
                  text("DELETE FROM audit_events")]
    if engine.dialect.name == "postgresql":
        statements.append(text("TRUNCATE audit_events"))
    for statement in statements:
        with pytest.raises(DBAPIError, match="append-only"), engine.begin() as connection:
            connection.execute(statement)
    assert [e.detail for e in _events(app)][0].startswith("token issued")


# ========================================================================= 7. audit gaps
@pytest.mark.parametrize(("path", "action"), [
    ("/api/v1/admin/users", "admin.user.list"),
    ("/api/v1/admin/users/{user}", "admin.user.read"),
    ("/api/v1/admin/stations", "admin.station.list"),
    ("/api/v1/admin/stations/{station}", "admin.station.read"),
    ("/api/v1/admin/sites", "admin.site.list"),
    ("/api/v1/admin/sites/{site}", "admin.site.read"),
    ("/api/v1/audit", "audit.read"),
])
def test_every_read_of_admin_data_and_of_the_log_is_audited(
        app: FastAPI, client: TestClient, actors: Actors, path: str, action: str) -> None:
    url = path.format(user=actors.users["clinician"].id, station=actors.station.id,
                      site=actors.site_a.id)
    assert client.get(url, headers=actors.headers("admin")).status_code == 200
    assert client.get(url, headers=actors.headers("clinician")).status_code == 403
    assert client.get(url).status_code == 401
    assert [(e.outcome, e.actor_id) for e in _events(app, action=action)] == [
        (Outcome.allowed, actors.users["admin"].id),
        (Outcome.denied, actors.users["clinician"].id),
        (Outcome.denied, None)]


@pytest.mark.parametrize(("who", "method", "url", "kwargs", "action"), [
    ("researcher", "get", "/api/v1/research/sessions", {"params": {"limit": "many"}},
     "research.sessions"),
    # refused after the route recorded "allowed" (rolled back with the request)
    ("researcher", "get", "/api/v1/research/sessions", {"params": {"format": "csv",
                                                                    "limit": "5"}},
     "research.sessions"),
    ("researcher", "get", "/api/v1/research/agreement", {"params": {"method": "nope"}},
     "research.agreement"),
    ("admin", "get", "/api/v1/audit", {"params": {"limit": "0"}}, "audit.read"),
    ("admin", "post", "/api/v1/admin/users", {"json": {"email": "x"}}, "admin.user.create"),
    # a body that is not JSON is refused before any dependency runs
    ("admin", "post", "/api/v1/admin/users", {"content": b"{", "headers": {
        "Content-Type": "application/json"}}, "admin.user.create"),
    ("admin", "patch", "/api/v1/admin/stations/{station}", {"json": {"is_active": 0}},
     "admin.station.update"),
])
def test_every_422_on_admin_audit_and_research_routes_is_audited(
        app: FastAPI, client: TestClient, actors: Actors, who: str, method: str, url: str,
        kwargs: dict, action: str) -> None:
    kwargs = dict(kwargs)
    headers = actors.headers(who) | kwargs.pop("headers", {})
    answer = client.request(method, url.format(station=actors.station.id), headers=headers,
                            **kwargs)
    assert answer.status_code == 422, answer.text
    events = _events(app, action=action)
    assert [(e.outcome, e.actor_id) for e in events] == [
        (Outcome.denied, actors.users[who].id)], [(e.outcome, e.detail) for e in events]
    assert events[0].detail.startswith("422: ")


def test_tus_upload_creation_is_audited(app: FastAPI, client: TestClient,
                                        actors: Actors) -> None:
    tus = {"Tus-Resumable": "1.0.0"}
    created = client.post("/api/v1/uploads/", headers=actors.headers("station") | tus | {
        "Upload-Length": "1000"})
    assert created.status_code == 201, created.text
    empty = client.post("/api/v1/uploads/", headers=actors.headers("station") | tus | {
        "Upload-Length": "0"})
    assert empty.status_code == 400
    assert client.post("/api/v1/uploads/", headers=actors.headers("clinician") | tus | {
        "Upload-Length": "1000"}).status_code == 403
    upload_id = created.headers["Location"].rsplit("/", 1)[1]
    events = _events(app, action="session.upload")
    assert [(e.outcome, e.actor_id) for e in events] == [
        (Outcome.allowed, actors.station.id), (Outcome.denied, actors.station.id),
        (Outcome.denied, actors.users["clinician"].id)]
    assert upload_id in events[0].detail and "1000 bytes" in events[0].detail


# =========================================================================== 9. leftovers
def _open_files_under(root: Path) -> list[str]:
    """What this process's descriptors name under ``root`` (deleted files included)."""
    names = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # closed meanwhile (the listing's own descriptor)
            continue
        if target.startswith(str(root)) and not target.endswith("/.owner"):
            names.append(target)  # (.owner: the process's scratch lock, held on purpose)
    return names


@pytest.mark.parametrize("where", ["receiving", "receiving many buffers", "storing",
                                   "tus chunk", "tus assembly"])
def test_no_descriptor_stays_open_after_a_full_disk(
        database_url: str, clean_db, actors: Actors, tmp_path: Path, where: str) -> None:
    """The data folder on a real 24 MiB tmpfs, full at the step named: the request is
    answered 507 and no descriptor of this process still names a file there."""
    from tests.service.ingest_helpers import make_ingest_app
    from tests.service.small_fs import MiB, SmallFilesystem
    from tests.service.test_ingest_api import bundle
    from tests.service.test_ingest_rejects import post_bundle

    data = bundle(tmp_path)
    fs = SmallFilesystem(tmp_path / "small", 24 * MiB)
    try:
        app = make_ingest_app(database_url, fs.data_dir)
        station = actors.headers("station")
        tus = {"Tus-Resumable": "1.0.0"}
        with TestClient(app) as ingest:
            if where == "receiving":
                fs.fill_leaving(4 * 1024)
                answer = post_bundle(ingest, station, data)
            elif where == "receiving many buffers":  # full after 1 of 2 writer buffers
                fs.fill_leaving(5 * MiB)
                answer = post_bundle(ingest, station, os.urandom(7 * MiB))
            elif where == "storing":  # the body fits once: extraction meets the full disk
                fs.fill_leaving(len(data) + 8 * 1024)
                answer = post_bundle(ingest, station, data)
            else:
                created = ingest.post("/api/v1/uploads/", headers=station | tus | {
                    "Upload-Length": str(len(data))})
                assert created.status_code == 201, created.text
                # parts fit, the assembled archive beside them does not / nothing fits
                fs.fill_leaving(len(data) + 64 * 1024 if where == "tus assembly" else 0)
                answer = ingest.patch(created.headers["Location"], content=data,
                                      headers=station | tus | {
                                          "Content-Type": "application/offset+octet-stream",
                                          "Upload-Offset": "0"})
            assert answer.status_code == 507, (answer.status_code, answer.text)
            assert _open_files_under(fs.root) == []
        fs.empty()
        assert _open_files_under(fs.root) == []
        app.state.engine.dispose()
    finally:
        fs.unmount()


_KILLED_MID_UPLOAD = """
import os, signal, sys
from app.store.scratch import Scratch
scratch = Scratch(sys.argv[1])
spool = scratch.new_file_path(".upload")
with open(spool, "wb") as f:
    f.write(b"half a multipart body" * 1000)
(scratch.new_dir("extract-") / "color.mp4").write_bytes(b"x" * 1000)
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.slow  # 3.7 s on the idle machine (fast tier: under 1 s a test)
def test_scratch_left_by_a_killed_process_is_reported_and_swept_at_start(
        database_url: str, clean_db, tmp_path: Path) -> None:
    """A process killed (``kill -9``) while it held an upload's spool and extracted files:
    ``tremor check`` names what it left, the next start removes it at once, and the
    scratch of a process still running (this one) is left alone."""
    from app.commands import _store_problem
    from app.store.scratch import Scratch
    from tests.service.test_backup import _tremor

    data_dir = tmp_path / "data"
    killed = subprocess.run([sys.executable, "-c", _KILLED_MID_UPLOAD, str(data_dir)],
                            cwd=Path(__file__).parents[2], capture_output=True, timeout=60)
    assert killed.returncode == -9, killed.stderr
    live = Scratch(data_dir).new_file_path(".upload")
    live.write_bytes(b"a request of a running process")
    [left] = [p for p in (data_dir / "tmp").iterdir() if live.parent != p]
    assert sorted(p.name for p in left.iterdir())[0].startswith(".")  # its lock file

    checked = _tremor(database_url, data_dir, "check")
    assert checked.returncode == 1, checked.stderr
    assert f"{left}: scratch left by a stopped process" in checked.stdout
    assert str(live.parent) not in checked.stdout

    assert _store_problem(make_test_settings(database_url, data_dir)) is None  # the start
    assert not left.exists() and live.exists()
    assert _tremor(database_url, data_dir, "check").returncode == 0
    live.unlink()


@pytest.mark.slow  # 1.3 s on the idle machine (fast tier: under 1 s a test)
def test_an_embedded_restart_requeues_its_own_sessions_at_once(tmp_path: Path) -> None:
    """A session queued a moment before the process died (``kill -9``): the next start's
    first sweep sends it, instead of waiting ten minutes for the requeue rule."""
    from app.core.db import make_engine, make_sessionmaker
    from app.pipeline.config import PipelineSettings
    from app.pipeline.inprocess import InProcessExecutor
    from app.pipeline.requests import ensure_upload_request
    from tests.pipeline.helpers import bare_session, make_clinic, requests_of, wait_for

    url = f"sqlite:///{tmp_path / 'tremor.db'}"
    upgrade_head(url)
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    clinic = make_clinic(factory)
    sid = bare_session(factory, clinic, created_ago_s=10)
    with session_scope(factory) as db:
        ensure_upload_request(db, sid)  # sent to the executor that then died
    executor = InProcessExecutor(factory, tmp_path / "data", PipelineSettings(
        lease_s=5, progress_interval_s=0.2, sweep_every_s=0, requeue_after_s=600))
    try:
        executor.start()
        wait_for(lambda: requests_of(factory, sid)[0].claims >= 1, 30,
                 "the restarted executor to take the queued session")
    finally:
        executor.shutdown()
        engine.dispose()


# ============================================================================== 10. bidi
def test_bidi_controls_in_an_external_id_are_refused(client: TestClient, actors: Actors) -> None:
    from tests.service.test_bad_inputs import _manifest, _post_manifest

    answer = _post_manifest(client, actors, json.dumps(_manifest(**{
        "patient.external_id": "HOSP-\u202e1234"})))
    assert answer.status_code == 422, answer.text
    assert "bidirectional" in answer.text
    search = client.get("/api/v1/patients", params={"external_id": "HOSP-\u2067x"},
                        headers=actors.headers("clinician"))
    assert search.status_code == 422


def test_a_manifest_note_with_a_nul_is_refused(client: TestClient, actors: Actors) -> None:
    from tests.service.test_bad_inputs import _manifest, _post_manifest

    answer = _post_manifest(client, actors, json.dumps(_manifest(notes="left\x00over")))
    assert answer.status_code == 422, answer.text


# ============================================================================ 11. OpenAPI
def test_booleans_and_dates_refuse_integers(client: TestClient, actors: Actors) -> None:
    patched = client.patch(f"/api/v1/admin/stations/{actors.station.id}",
                           headers=actors.headers("owner"), json={"is_active": 0})
    assert patched.status_code == 422
    for path in ("/api/v1/research/sessions", "/api/v1/research/agreement",
                 "/api/v1/fhir/Observation"):
        answer = client.get(path, params={"acquired_to": 0},
                            headers=actors.headers("researcher"))
        assert answer.status_code == 422, path
    since = client.get("/api/v1/audit", params={"since": "1767225600"},
                       headers=actors.headers("owner"))
    assert since.status_code == 422  # a Unix time is not an ISO 8601 time
    assert client.get("/api/v1/audit", params={"since": "2026-12-01T10:00:00+00:00"},
                      headers=actors.headers("owner")).status_code == 200


HTTP_METHODS = ("delete", "get", "head", "options", "patch", "post", "put")


@pytest.mark.slow  # 1.3 s on the idle machine (fast tier: under 1 s a test)
def test_every_405_names_every_method_of_its_path(client: TestClient) -> None:
    doc = client.get("/api/v1/openapi.json").json()
    wrong: list[tuple[str, str, str | None]] = []
    for path, operations in doc["paths"].items():
        declared = sorted(m.upper() for m in operations if m in HTTP_METHODS)
        url = re.sub(r"\{[^}]+\}", str(uuid.uuid4()), path)
        for method in HTTP_METHODS:
            if method.upper() in declared:
                continue
            answer = client.request(method.upper(), url)
            if answer.status_code != 405:
                wrong.append((path, method, f"answered {answer.status_code}"))
            elif sorted(m.strip() for m in answer.headers["allow"].split(",")) != declared:
                wrong.append((path, method, answer.headers["allow"]))
    assert not wrong, wrong


def _declared(doc: dict, path: str, method: str) -> set[int]:
    return {int(code) for code in doc["paths"][path][method]["responses"]}


def test_the_document_declares_each_status_the_routes_answer(
        app: FastAPI, client: TestClient, actors: Actors, patient_data: PatientData) -> None:
    """One request per status the issue found undeclared, each answered as it says and
    declared by its operation."""
    old_schema = uuid.uuid4()
    with session_scope(app.state.sessionmaker) as db:  # a run of another report schema
        _analysed(db, patient_data.patient_a, actors.station, old_schema,
                  datetime(2026, 12, 3, tzinfo=UTC), [])
    session_a = patient_data.session_a.id
    clinician = actors.headers("clinician")
    etag = client.get(f"/api/v1/dashboard/sessions/{session_a}", headers=clinician
                      ).headers["etag"]
    cases = [
        ("get", "/api/v1/sessions/{session_id}/report", f"/api/v1/sessions/{old_schema}/report",
         clinician, {}, 409),
        ("put", "/api/v1/dashboard/sessions/{session_id}/acknowledgement",
         f"/api/v1/dashboard/sessions/{session_a}/acknowledgement", clinician, {}, 409),
        ("get", "/api/v1/dashboard/compare", "/api/v1/dashboard/compare", clinician,
         {"params": {"a": str(session_a), "b": str(session_a)}}, 400),
        ("get", "/api/v1/dashboard/sessions/{session_id}",
         f"/api/v1/dashboard/sessions/{session_a}", clinician | {"If-None-Match": etag}, {},
         304),
        ("post", "/api/v1/sessions", "/api/v1/sessions", actors.headers("station"),
         {"content": b"--x\r\nnot a part", "headers": {
             "Content-Type": "multipart/form-data; boundary=x"}}, 400),
    ]
    doc = client.get("/api/v1/openapi.json").json()
    for method, path, url, headers, kwargs, status in cases:
        kwargs = dict(kwargs)
        answer = client.request(method.upper(), url,
                                headers=headers | kwargs.pop("headers", {}), **kwargs)
        assert answer.status_code == status, (method, path, answer.text)
        assert status in _declared(doc, path, method), (method, path, status)
