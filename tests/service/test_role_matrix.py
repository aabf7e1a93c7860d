"""Every route x every kind of caller: the status each one gets, and the audit trail.

The table :data:`ROUTES` is the one place to extend: add a :class:`Route` per new
endpoint (ingest, pipeline, dashboard API) with the expected status for *every*
name in ``ACTOR_NAMES`` (the test refuses an incomplete row), and ``audit`` set to
the action name when the route touches patient data. Paths and bodies are built from
the :class:`Ctx` of ids created for each test.

Rules the table encodes: no or expired credentials → 401; a role that may not use
the route → 403; an object outside the caller's scope → 404 (never 403).
"""
from __future__ import annotations

import re
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.models import AuditEvent, Outcome
from tests.service.support import (
    ACTOR_NAMES,
    TEST_PASSWORD,
    Actors,
    PatientData,
    add_spares,
)

# On SQLite as well as PostgreSQL (tests/conftest.py): every route as every actor: the API's
# contract on the embedded default too.
pytestmark = pytest.mark.both_databases


@dataclass(frozen=True)
class Ctx:
    """Ids a route's path or body may name, fresh for every test."""

    site_a: uuid.UUID
    site_b: uuid.UUID
    empty_site: uuid.UUID
    patient_a: uuid.UUID
    patient_b: uuid.UUID
    session_a: uuid.UUID
    session_b: uuid.UUID
    clinician: uuid.UUID
    spare_user: uuid.UUID
    station: uuid.UUID
    spare_station: uuid.UUID
    missing: uuid.UUID = field(default_factory=uuid.uuid4)
    #: A rating-scale item session_a's task (postural) rates.
    rated_item: str = "3.15"
    #: A run number session_a does not have (it has no run).
    first_run: int = 1

    def fill(self, template: str) -> str:
        return template.format(**{k: str(v) for k, v in self.__dict__.items()})


Kwargs = Callable[[Ctx], dict[str, Any]]

# Expected statuses, by kind of route.
PUBLIC = dict.fromkeys(ACTOR_NAMES, 200)
ANY_PRINCIPAL = {**dict.fromkeys(ACTOR_NAMES, 200), "none": 401, "expired": 401}


def admin_only(ok: int) -> dict[str, int]:
    return {"admin": ok, "clinician": 403, "clinician_other_site": 403, "researcher": 403,
            "station": 403, "none": 401, "expired": 401}


def _CLINICIAN_OF_A(ok: int) -> dict[str, int]:  # noqa: N802  reads as a table constant
    """Clinicians only; the other site's clinician gets 404 for site A's data."""
    return {"admin": 403, "clinician": ok, "clinician_other_site": 404, "researcher": 403,
            "station": 403, "none": 401, "expired": 401}


@dataclass(frozen=True)
class Route:
    method: str
    path: str
    expected: dict[str, int]
    #: httpx keyword arguments (json=, data=, files=, params=) built from the context.
    kwargs: Kwargs | None = None
    #: Audit action for patient-data routes: one event per call is asserted.
    audit: str | None = None
    #: The patient (Ctx attribute) the audit event must name, if any.
    audit_patient: str | None = None
    audit_session: str | None = None
    #: Whether to send the caller's credentials (False: the route takes its own, e.g. login).
    send_credentials: bool = True

    @property
    def id(self) -> str:
        return f"{self.method} {self.path}"


def _login(_: Ctx) -> dict[str, Any]:
    return {"data": {"username": "clinician@a.example", "password": TEST_PASSWORD}}


ROUTES: list[Route] = [
    # --- health and auth ------------------------------------------------------------
    Route("GET", "/api/v1/health", PUBLIC),
    Route("POST", "/api/v1/auth/token", PUBLIC, kwargs=_login, send_credentials=False),
    Route("GET", "/api/v1/auth/me", ANY_PRINCIPAL),
    Route("POST", "/api/v1/auth/renew", {**ANY_PRINCIPAL, **dict.fromkeys(
        ["admin", "clinician", "clinician_other_site", "researcher"], 200), "station": 403}),
    Route("GET", "/api/v1/stations/me", {**admin_only(403), "station": 200}),
    Route("POST", "/api/v1/auth/sign-out", {**ANY_PRINCIPAL, **dict.fromkeys(
        ["admin", "clinician", "clinician_other_site", "researcher"], 204), "station": 403}),
    # --- admin: sites (creating, renaming, deleting: the owner only, see
    # test_admin_scope.py for the owner and for every admin route across sites) ----------
    Route("GET", "/api/v1/admin/sites", admin_only(200)),
    Route("POST", "/api/v1/admin/sites", admin_only(403),
          kwargs=lambda c: {"json": {"name": "Site C"}}),
    Route("GET", "/api/v1/admin/sites/{site_a}", admin_only(200)),
    Route("PATCH", "/api/v1/admin/sites/{site_b}", admin_only(403),
          kwargs=lambda c: {"json": {"name": "Site B renamed"}}),
    Route("DELETE", "/api/v1/admin/sites/{empty_site}", admin_only(403)),
    Route("DELETE", "/api/v1/admin/sites/{site_a}", admin_only(403)),
    # --- admin: users ---------------------------------------------------------------
    Route("GET", "/api/v1/admin/users", admin_only(200)),
    Route("POST", "/api/v1/admin/users", admin_only(201),
          kwargs=lambda c: {"json": {"email": "new@a.example", "password": "long enough pw",
                                     "role": "clinician", "site_id": str(c.site_a)}}),
    Route("GET", "/api/v1/admin/users/{clinician}", admin_only(200)),
    Route("PATCH", "/api/v1/admin/users/{spare_user}", admin_only(200),
          kwargs=lambda c: {"json": {"role": "researcher"}}),
    Route("DELETE", "/api/v1/admin/users/{spare_user}", admin_only(204)),
    Route("GET", "/api/v1/admin/users/{missing}", admin_only(404)),
    # --- admin: stations ------------------------------------------------------------
    Route("GET", "/api/v1/admin/stations", admin_only(200)),
    Route("POST", "/api/v1/admin/stations", admin_only(201),
          kwargs=lambda c: {"json": {"name": "station-a-9", "site_id": str(c.site_a)}}),
    Route("GET", "/api/v1/admin/stations/{station}", admin_only(200)),
    Route("PATCH", "/api/v1/admin/stations/{spare_station}", admin_only(200),
          kwargs=lambda c: {"json": {"is_active": False}}),
    Route("POST", "/api/v1/admin/stations/{spare_station}/key", admin_only(200)),
    Route("DELETE", "/api/v1/admin/stations/{spare_station}", admin_only(204)),
    Route("DELETE", "/api/v1/admin/stations/{station}", admin_only(409)),
    # --- audit log ------------------------------------------------------------------
    Route("GET", "/api/v1/audit", admin_only(200)),
    # --- patients (patient data: audited) -------------------------------------------
    Route("GET", "/api/v1/patients",
          {"admin": 403, "clinician": 200, "clinician_other_site": 200, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="patient.list"),
    Route("GET", "/api/v1/patients/{patient_a}",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="patient.read", audit_patient="patient_a"),
    Route("GET", "/api/v1/patients/{patient_b}",
          {"admin": 403, "clinician": 404, "clinician_other_site": 200, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="patient.read", audit_patient="patient_b"),
    Route("GET", "/api/v1/patients/{missing}",
          {"admin": 403, "clinician": 404, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="patient.read", audit_patient="missing"),
    # --- pipeline (patient data: audited); session_a has no run yet: its report is 404 --
    Route("POST", "/api/v1/sessions/{session_a}/reprocess",
          {"admin": 202, "clinician": 202, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="session.reprocess", audit_session="session_a"),
    Route("POST", "/api/v1/sessions/{session_a}/runs/{first_run}/promote",
          {"admin": 403, "clinician": 404, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="session.promote", audit_session="session_a"),
    Route("GET", "/api/v1/sessions/{session_a}/runs",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="session.runs", audit_session="session_a"),
    Route("GET", "/api/v1/sessions/{session_a}/report",
          {"admin": 403, "clinician": 404, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="session.report", audit_session="session_a"),
    Route("GET", "/api/v1/patients/{patient_a}/history",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="patient.history", audit_patient="patient_a"),
    Route("GET", "/api/v1/patients/{patient_a}/history.csv",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="patient.history", audit_patient="patient_a"),
    # --- ingest (patient data: audited); session_a was uploaded by the station --------
    Route("POST", "/api/v1/sessions",
          {"admin": 403, "clinician": 403, "clinician_other_site": 403, "researcher": 403,
           "station": 422, "none": 401, "expired": 401},
          kwargs=lambda c: {"files": {"bundle": ("b.zip", b"not an archive")}},
          audit="session.upload"),
    Route("GET", "/api/v1/sessions/{session_a}",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 200, "none": 401, "expired": 401},
          audit="session.read", audit_session="session_a"),
    Route("GET", "/api/v1/sessions/{session_b}",
          {"admin": 403, "clinician": 404, "clinician_other_site": 200, "researcher": 403,
           "station": 404, "none": 401, "expired": 401},
          audit="session.read", audit_session="session_b"),
    Route("GET", "/api/v1/sessions/{session_a}/result",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 200, "none": 401, "expired": 401},
          audit="session.result", audit_session="session_a"),
    Route("GET", "/api/v1/sessions/{session_b}/result",
          {"admin": 403, "clinician": 404, "clinician_other_site": 200, "researcher": 403,
           "station": 404, "none": 401, "expired": 401},
          audit="session.result", audit_session="session_b"),
    # --- tus uploads (stations only; no Tus-Resumable header here: 412 after auth) ----
    Route("OPTIONS", "/api/v1/uploads/", dict.fromkeys(ACTOR_NAMES, 204)),
    Route("POST", "/api/v1/uploads/", {**admin_only(403), "station": 412}),
    Route("OPTIONS", "/api/v1/uploads/{missing}", dict.fromkeys(ACTOR_NAMES, 204)),
    Route("HEAD", "/api/v1/uploads/{missing}", {**admin_only(403), "station": 412}),
    Route("GET", "/api/v1/uploads/{missing}", {**admin_only(403), "station": 404}),
    Route("PATCH", "/api/v1/uploads/{missing}", {**admin_only(403), "station": 412}),
    Route("DELETE", "/api/v1/uploads/{missing}", {**admin_only(403), "station": 412}),
    # --- dashboard (clinicians only; patient data: audited); session_a has no report --
    Route("GET", "/api/v1/dashboard/patients",
          {"admin": 403, "clinician": 200, "clinician_other_site": 200, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="dashboard.patients"),
    Route("GET", "/api/v1/dashboard/patients/{patient_a}",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="dashboard.patient", audit_patient="patient_a"),
    Route("GET", "/api/v1/dashboard/sessions/{session_a}",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="dashboard.session", audit_session="session_a"),
    Route("GET", "/api/v1/figures/patients/{patient_a}/trends",
          {"admin": 403, "clinician": 200, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="figure.trends", audit_patient="patient_a"),
    Route("GET", "/api/v1/figures/sessions/{session_a}",
          {"admin": 403, "clinician": 404, "clinician_other_site": 404, "researcher": 403,
           "station": 403, "none": 401, "expired": 401},
          audit="figure.session", audit_session="session_a"),
    # --- research (researchers only, every site pseudonymised; FHIR: clinicians too) ---
    Route("GET", "/api/v1/research/sessions",
          {"admin": 403, "clinician": 403, "clinician_other_site": 403, "researcher": 200,
           "station": 403, "none": 401, "expired": 401},
          audit="research.sessions"),
    Route("GET", "/api/v1/research/agreement",
          {"admin": 403, "clinician": 403, "clinician_other_site": 403, "researcher": 200,
           "station": 403, "none": 401, "expired": 401},
          audit="research.agreement"),
    Route("GET", "/api/v1/research/methods",
          {"admin": 403, "clinician": 403, "clinician_other_site": 403, "researcher": 200,
           "station": 403, "none": 401, "expired": 401}),
    Route("GET", "/api/v1/fhir/Observation",
          {"admin": 403, "clinician": 200, "clinician_other_site": 200, "researcher": 200,
           "station": 403, "none": 401, "expired": 401},
          audit="fhir.observation"),
    Route("GET", "/api/v1/dashboard/sessions/{session_a}/notes", _CLINICIAN_OF_A(200),
          audit="note.read", audit_session="session_a"),
    Route("POST", "/api/v1/dashboard/sessions/{session_a}/notes", _CLINICIAN_OF_A(201),
          kwargs=lambda c: {"json": {"text": "tremor worse after a missed dose"}},
          audit="note.add", audit_session="session_a"),
    Route("PUT", "/api/v1/dashboard/sessions/{session_a}/notes/{missing}", _CLINICIAN_OF_A(404),
          kwargs=lambda c: {"json": {"text": "edited"}}, audit="note.edit"),
    Route("GET", "/api/v1/dashboard/sessions/{session_a}/ratings", _CLINICIAN_OF_A(200),
          audit="rating.read", audit_session="session_a"),
    Route("PUT", "/api/v1/dashboard/sessions/{session_a}/ratings/{rated_item}",
          _CLINICIAN_OF_A(200),
          kwargs=lambda c: {"json": {"score": 2}}, audit="rating.set",
          audit_session="session_a"),
    Route("GET", "/api/v1/dashboard/visits/{session_a}", _CLINICIAN_OF_A(200),
          audit="dashboard.visit", audit_session="session_a"),
    Route("GET", "/api/v1/dashboard/visits/{session_a}/fhir", _CLINICIAN_OF_A(200),
          audit="fhir.diagnostic_report", audit_session="session_a"),
    # session_a is queued, not failed: nothing to acknowledge (409, audited as denied)
    Route("PUT", "/api/v1/dashboard/sessions/{session_a}/acknowledgement", _CLINICIAN_OF_A(409),
          audit="session.acknowledge", audit_session="session_a"),
    Route("DELETE", "/api/v1/dashboard/sessions/{session_a}/acknowledgement", _CLINICIAN_OF_A(200),
          audit="session.unacknowledge", audit_session="session_a"),
    Route("GET", "/api/v1/dashboard/compare", _CLINICIAN_OF_A(404),
          kwargs=lambda c: {"params": {"a": str(c.session_a), "b": str(c.session_b)}},
          audit="dashboard.compare"),
    # --- EXTEND HERE: ingest (POST /api/v1/sessions, GET /api/v1/sessions/{session_a},
    # tus /api/v1/uploads/...), pipeline (reprocess, runs, report, history) -------------
]


def _cases() -> list[Any]:
    return [pytest.param(route, actor, id=f"{route.id} as {actor}")
            for route in ROUTES for actor in ACTOR_NAMES]


@pytest.fixture
def ctx(app, actors: Actors, patient_data: PatientData) -> Ctx:
    spares = add_spares(app, actors)
    return Ctx(site_a=actors.site_a.id, site_b=actors.site_b.id, empty_site=spares.empty_site,
               patient_a=patient_data.patient_a.id, patient_b=patient_data.patient_b.id,
               session_a=patient_data.session_a.id, session_b=patient_data.session_b.id,
               clinician=actors.users["clinician"].id, spare_user=spares.spare_user,
               station=actors.station.id, spare_station=spares.spare_station)


def test_every_row_names_every_actor() -> None:
    for route in ROUTES:
        assert set(route.expected) == set(ACTOR_NAMES), f"{route.id}: incomplete row"
    assert len({r.id for r in ROUTES}) == len(ROUTES), "duplicate rows"


def test_table_covers_every_route(app) -> None:
    """A route added to the API (as published in OpenAPI) but not to the table fails here."""
    paths = app.openapi()["paths"]
    served = {f"{method.upper()} {_template(path)}" for path, operations in paths.items()
              if path.startswith("/api/v1") for method in operations}
    assert len(served) > 20, "the OpenAPI listing looks wrong"
    tabled = {f"{r.method} {_template(r.path)}" for r in ROUTES}
    missing = served - tabled
    assert not missing, f"routes missing from ROUTES: {sorted(missing)}"
    stale = tabled - served
    assert not stale, f"rows for routes the API no longer serves: {sorted(stale)}"


def _template(path: str) -> str:
    """``/x/{patient_a}`` and ``/x/{patient_id}`` both become ``/x/{}``: match by shape."""
    return re.sub(r"\{[^}]+\}", "{}", path)


@pytest.mark.parametrize(("route", "actor"), _cases())
def test_route_as_actor(route: Route, actor: str, client: TestClient, actors: Actors,
                        ctx: Ctx, db) -> None:
    kwargs = route.kwargs(ctx) if route.kwargs else {}
    headers = actors.headers(actor) if route.send_credentials else {}
    response = client.request(route.method, ctx.fill(route.path), headers=headers, **kwargs)

    expected = route.expected[actor]
    assert response.status_code == expected, response.text
    if expected >= 400 and route.method != "HEAD":  # HEAD answers carry no body
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.json()["status"] == expected
    if expected == 401:
        assert response.headers.get("www-authenticate") == "Bearer"

    if route.audit is None:
        return
    events = list(db.scalars(select(AuditEvent).where(AuditEvent.action == route.audit)))
    assert len(events) == 1, f"expected one {route.audit!r} event, got {len(events)}"
    event = events[0]
    outcome = (Outcome.allowed if expected < 400 else
               Outcome.not_found if expected == 404 else Outcome.denied)
    assert event.outcome is outcome
    expected_actor = actors.actor_id(actor) if actor not in ("none", "expired") else None
    assert event.actor_id == expected_actor
    if route.audit_patient is not None:
        assert event.patient_id == getattr(ctx, route.audit_patient)
    if route.audit_session is not None:
        assert event.session_id == getattr(ctx, route.audit_session)
    assert event.client_addr  # TestClient's address
