"""Every admin route across sites: the owner, site A's admin and site B's admin acting
on site A's objects, and the audit event each change leaves.

Rules: the owner administers every site; a site admin manages its own site's
clinicians, researchers and stations (another site's objects are 404, a role or an
object it may not manage is 403); creating, renaming and deleting sites is the
owner's. Every change (``admin.<object>.<verb>``) is audited once, allowed or
refused, with the object's site and its state before and after, never a secret.
"""
from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.models import AuditEvent, Outcome
from tests.service.support import TEST_PASSWORD, Actors, add_spares

ADMINS = ("owner", "admin", "admin_other_site")


@dataclass(frozen=True)
class Ids:
    site_a: uuid.UUID
    site_b: uuid.UUID
    empty_site: uuid.UUID
    clinician: uuid.UUID
    spare_user: uuid.UUID
    admin: uuid.UUID
    station: uuid.UUID
    spare_station: uuid.UUID

    def fill(self, template: str) -> str:
        return template.format(**{k: str(v) for k, v in self.__dict__.items()})


@dataclass(frozen=True)
class AdminRoute:
    method: str
    path: str
    #: Expected status for the owner, site A's admin and site B's admin.
    expected: tuple[int, int, int]
    body: Callable[[Ids], dict[str, Any]] | None = None
    #: The audit action of a change (``None``: a read, not audited).
    audit: str | None = None

    @property
    def id(self) -> str:
        return f"{self.method} {self.path}"


def _user(site: str, role: str = "clinician") -> Callable[[Ids], dict[str, Any]]:
    return lambda ids: {"email": f"new-{role}@{site}.example", "password": "long enough pw",
                        "role": role, "site_id": str(getattr(ids, site))}


ROUTES = [
    AdminRoute("GET", "/api/v1/admin/sites", (200, 200, 200)),
    AdminRoute("POST", "/api/v1/admin/sites", (201, 403, 403),
               lambda ids: {"name": "Site C"}, "admin.site.create"),
    AdminRoute("GET", "/api/v1/admin/sites/{site_a}", (200, 200, 404)),
    AdminRoute("PATCH", "/api/v1/admin/sites/{site_a}", (200, 403, 403),
               lambda ids: {"name": "Site A renamed"}, "admin.site.update"),
    AdminRoute("DELETE", "/api/v1/admin/sites/{empty_site}", (204, 403, 403),
               audit="admin.site.delete"),
    AdminRoute("GET", "/api/v1/admin/users", (200, 200, 200)),
    AdminRoute("POST", "/api/v1/admin/users", (201, 201, 404), _user("site_a"),
               "admin.user.create"),
    AdminRoute("POST", "/api/v1/admin/users", (201, 403, 404), _user("site_a", "admin"),
               "admin.user.create"),
    AdminRoute("POST", "/api/v1/admin/users", (201, 403, 404), _user("site_a", "owner"),
               "admin.user.create"),
    AdminRoute("GET", "/api/v1/admin/users/{clinician}", (200, 200, 404)),
    AdminRoute("PATCH", "/api/v1/admin/users/{spare_user}", (200, 200, 404),
               lambda ids: {"role": "researcher", "password": "a new long password"},
               "admin.user.update"),
    AdminRoute("PATCH", "/api/v1/admin/users/{spare_user}", (200, 403, 404),
               lambda ids: {"role": "admin"}, "admin.user.update"),
    AdminRoute("PATCH", "/api/v1/admin/users/{spare_user}", (200, 404, 404),
               lambda ids: {"site_id": str(ids.site_b)}, "admin.user.update"),
    AdminRoute("PATCH", "/api/v1/admin/users/{admin}", (200, 422, 404),
               lambda ids: {"is_active": False}, "admin.user.update"),
    AdminRoute("PATCH", "/api/v1/admin/users/{admin}", (200, 404, 404),
               lambda ids: {"site_id": str(ids.site_b)}, "admin.user.update"),
    AdminRoute("DELETE", "/api/v1/admin/users/{spare_user}", (204, 204, 404),
               audit="admin.user.delete"),
    AdminRoute("DELETE", "/api/v1/admin/users/{admin}", (204, 422, 404),
               audit="admin.user.delete"),
    AdminRoute("GET", "/api/v1/admin/stations", (200, 200, 200)),
    AdminRoute("POST", "/api/v1/admin/stations", (201, 201, 404),
               lambda ids: {"name": "station-a-9", "site_id": str(ids.site_a)},
               "admin.station.create"),
    AdminRoute("GET", "/api/v1/admin/stations/{station}", (200, 200, 404)),
    AdminRoute("PATCH", "/api/v1/admin/stations/{spare_station}", (200, 200, 404),
               lambda ids: {"is_active": False}, "admin.station.update"),
    AdminRoute("POST", "/api/v1/admin/stations/{spare_station}/key", (200, 200, 404),
               audit="admin.station.rotate_key"),
    AdminRoute("DELETE", "/api/v1/admin/stations/{spare_station}", (204, 204, 404),
               audit="admin.station.delete"),
    AdminRoute("GET", "/api/v1/audit", (200, 200, 200)),
]


@pytest.fixture
def ids(app, actors: Actors) -> Ids:
    spares = add_spares(app, actors)
    return Ids(site_a=actors.site_a.id, site_b=actors.site_b.id, empty_site=spares.empty_site,
               clinician=actors.users["clinician"].id, spare_user=spares.spare_user,
               admin=actors.users["admin"].id, station=actors.station.id,
               spare_station=spares.spare_station)


def test_every_admin_route_is_covered(app) -> None:
    served = {f"{method.upper()} {path}" for path, ops in app.openapi()["paths"].items()
              if path.startswith(("/api/v1/admin", "/api/v1/audit")) for method in ops}
    covered = {f"{r.method} {r.path}".replace("{site_a}", "{id}").replace("{empty_site}", "{id}")
               .replace("{clinician}", "{id}").replace("{spare_user}", "{id}")
               .replace("{admin}", "{id}").replace("{station}", "{id}")
               .replace("{spare_station}", "{id}") for r in ROUTES}
    assert served == covered


def _body_id(route: AdminRoute) -> str:
    return json.dumps(route.body(Ids(*[uuid.UUID(int=0)] * 8))) if route.body else ""


@pytest.mark.parametrize(("route", "who"), [
    pytest.param(route, who, id=f"{route.id} {_body_id(route)} as {who}")
    for route in ROUTES for who in ADMINS])
def test_admin_route_across_sites(route: AdminRoute, who: str, client: TestClient,
                                  actors: Actors, ids: Ids, db) -> None:
    body = route.body(ids) if route.body else None
    response = client.request(route.method, ids.fill(route.path), json=body,
                              headers=actors.headers(who))
    expected = route.expected[ADMINS.index(who)]
    assert response.status_code == expected, response.text
    if route.audit is None:
        return
    events = list(db.scalars(select(AuditEvent).where(AuditEvent.action == route.audit)))
    assert len(events) == 1, f"expected one {route.audit!r} event, got {len(events)}"
    event = events[0]
    assert event.actor_id == actors.users[who].id
    assert event.client_addr
    outcome = (Outcome.allowed if expected < 400 else
               Outcome.not_found if expected == 404 else Outcome.denied)
    assert event.outcome is outcome, event.detail
    if outcome is Outcome.allowed:
        assert event.target_id is not None and event.site_id is not None
        assert set(event.changes) >= {"before", "after"}
        assert event.changes["before"] is not None or event.changes["after"] is not None
    stored = json.dumps(event.changes) + (event.detail or "")
    for secret in ("long enough pw", "a new long password", "tsk_", "$argon2"):
        assert secret not in stored or (secret == "tsk_" and '"key_prefix"' in stored)


def test_user_created_by_a_site_admin_cannot_read_another_site(
        client: TestClient, actors: Actors, patient_data) -> None:
    """The filed probe: admin A creating a clinician of site B is refused, and a
    clinician admin A creates of its own site reads its own site only."""
    refused = client.post("/api/v1/admin/users", headers=actors.headers("admin"),
                          json=_user("site_b")(Ids(actors.site_a.id, actors.site_b.id,
                                                   *[uuid.uuid4()] * 6)))
    assert refused.status_code == 404
    created = client.post("/api/v1/admin/users", headers=actors.headers("admin"),
                          json=_user("site_a")(Ids(actors.site_a.id, actors.site_b.id,
                                                   *[uuid.uuid4()] * 6)))
    assert created.status_code == 201, created.text
    token = client.post("/api/v1/auth/token", data={
        "username": "new-clinician@site_a.example", "password": "long enough pw"}).json()
    patients = client.get("/api/v1/patients",
                          headers={"Authorization": f"Bearer {token['access_token']}"}).json()
    assert {p["external_id"] for p in patients} == {"MRN-A-0001"}


def test_admin_lists_show_the_own_site_only(client: TestClient, actors: Actors) -> None:
    def names(who: str, path: str, key: str) -> set[str]:
        response = client.get(path, headers=actors.headers(who))
        assert response.status_code == 200
        return {row[key] for row in response.json()}

    assert names("admin", "/api/v1/admin/sites", "name") == {"Site A"}
    assert names("owner", "/api/v1/admin/sites", "name") == {"Site A", "Site B"}
    assert all(e.endswith("@a.example") for e in names("admin", "/api/v1/admin/users", "email"))
    assert names("admin_other_site", "/api/v1/admin/stations", "station_id") == {"station-b-1"}
    other_site = client.get("/api/v1/admin/users", headers=actors.headers("admin"),
                            params={"site_id": str(actors.site_b.id)})
    assert other_site.json() == []


def test_password_is_never_logged(client: TestClient, actors: Actors, db) -> None:
    client.patch(f"/api/v1/admin/users/{actors.users['clinician'].id}",
                 headers=actors.headers("admin"),
                 json={"password": TEST_PASSWORD + " changed"}).raise_for_status()
    event = db.scalars(select(AuditEvent).where(AuditEvent.action == "admin.user.update")).one()
    assert event.changes["password_changed"] is True
    assert TEST_PASSWORD not in json.dumps(event.changes)


@pytest.mark.parametrize(("method", "path"), [
    ("GET", "/api/v1/patients"), ("GET", "/api/v1/patients/{patient}"),
    ("GET", "/api/v1/dashboard/patients"), ("GET", "/api/v1/sessions/{session}/report"),
])  # POST .../reprocess is the owner's (ids only: 202 names no patient data)
def test_the_owner_reads_no_patient_data(client: TestClient, actors: Actors, patient_data,
                                         method: str, path: str) -> None:
    url = path.format(patient=patient_data.patient_a.id, session=patient_data.session_a.id)
    response = client.request(method, url, headers=actors.headers("owner"))
    assert response.status_code == 403, response.text
