"""Login, password rehash, token lifetime and expiry, station keys."""
from __future__ import annotations

from datetime import UTC, datetime, timedelta

import jwt
import pytest
from argon2 import PasswordHasher
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.core.db import session_scope
from app.core.security import hash_station_key, verify_password
from app.models import Station, User
from tests.service.conftest import TEST_PASSWORD, TEST_SECRET, Actors


def _login(client: TestClient, email: str, password: str):
    return client.post("/api/v1/auth/token", data={"username": email, "password": password})


def test_login_gives_a_token_of_at_most_30_minutes(client: TestClient, actors: Actors) -> None:
    response = _login(client, "Clinician@A.example", TEST_PASSWORD)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["token_type"] == "bearer" and 0 < body["expires_in"] <= 1800
    claims = jwt.decode(body["access_token"], TEST_SECRET, algorithms=["HS256"])
    assert claims["exp"] - claims["iat"] <= 1800
    me = client.get("/api/v1/auth/me",
                    headers={"Authorization": f"Bearer {body['access_token']}"}).json()
    assert (me["name"], me["role"], me["site_name"]) == ("clinician@a.example", "clinician", "Site A")


@pytest.mark.parametrize(("email", "password"), [
    ("clinician@a.example", "wrong password"),
    ("nobody@a.example", TEST_PASSWORD),
])
def test_bad_credentials_are_401_problem(client: TestClient, actors: Actors, email: str,
                                         password: str) -> None:
    response = _login(client, email, password)
    assert response.status_code == 401
    assert response.headers["content-type"] == "application/problem+json"
    assert response.json()["detail"] == "incorrect e-mail or password"


def test_inactive_user_cannot_log_in_nor_use_a_token(app, client: TestClient,
                                                     actors: Actors) -> None:
    headers = actors.headers("clinician")
    with session_scope(app.state.sessionmaker) as db:
        db.get(User, actors.users["clinician"].id).is_active = False
    assert _login(client, "clinician@a.example", TEST_PASSWORD).status_code == 401
    assert client.get("/api/v1/auth/me", headers=headers).status_code == 401


def test_old_hash_is_replaced_on_login(app, client: TestClient, actors: Actors) -> None:
    weak = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1).hash(TEST_PASSWORD)
    user_id = actors.users["researcher"].id
    with session_scope(app.state.sessionmaker) as db:
        db.get(User, user_id).password_hash = weak
    assert _login(client, "researcher@b.example", TEST_PASSWORD).status_code == 200
    with session_scope(app.state.sessionmaker) as db:
        stored = db.get(User, user_id).password_hash
    assert stored != weak
    ok, again = verify_password(TEST_PASSWORD, stored)
    assert ok and again is None  # current parameters: no further rehash


def test_unknown_user_still_verifies_a_hash() -> None:
    assert verify_password(TEST_PASSWORD, None) == (False, None)


def test_token_expires(client: TestClient, actors: Actors) -> None:
    issued = datetime.now(UTC) - timedelta(minutes=31)
    stale = actors.token("clinician", now=issued, lifetime=timedelta(minutes=30))
    response = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {stale}"})
    assert response.status_code == 401
    assert response.json()["detail"] == "token expired"
    fresh = actors.token("clinician")
    assert client.get("/api/v1/auth/me",
                      headers={"Authorization": f"Bearer {fresh}"}).status_code == 200


@pytest.mark.parametrize("header", ["Basic abc", "Bearer ", "Bearer not-a-jwt",
                                    "Bearer tsk_unknown-key"])
def test_malformed_or_unknown_credentials_are_401(client: TestClient, actors: Actors,
                                                  header: str) -> None:
    response = client.get("/api/v1/auth/me", headers={"Authorization": header})
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"


def test_token_signed_with_another_secret_is_401(client: TestClient, actors: Actors) -> None:
    forged = jwt.encode({"sub": str(actors.users["admin"].id), "typ": "access",
                         "iat": int(datetime.now(UTC).timestamp()),
                         "exp": int(datetime.now(UTC).timestamp()) + 600},
                        "another-secret-of-sufficient-length-000000", algorithm="HS256")
    assert client.get("/api/v1/auth/me",
                      headers={"Authorization": f"Bearer {forged}"}).status_code == 401


def test_station_key_is_shown_once_and_only_its_hash_stored(
        app, client: TestClient, actors: Actors) -> None:
    admin = actors.headers("admin")
    created = client.post("/api/v1/admin/stations", headers=admin,
                          json={"name": "station-a-2", "site_id": str(actors.site_a.id)})
    assert created.status_code == 201, created.text
    key = created.json()["api_key"]
    assert key.startswith("tsk_") and len(key) >= 40
    listed = client.get(f"/api/v1/admin/stations/{created.json()['id']}", headers=admin).json()
    assert "api_key" not in listed and listed["station_id"] == "station-a-2"
    with session_scope(app.state.sessionmaker) as db:
        row = db.scalar(select(Station).where(Station.station_id == "station-a-2"))
        assert row.key_hash == hash_station_key(key) and key not in row.key_hash
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {key}"}).json()
    assert (me["actor_type"], me["name"], me["role"]) == ("station", "station-a-2", "station")

    rotated = client.post(f"/api/v1/admin/stations/{created.json()['id']}/key", headers=admin)
    new_key = rotated.json()["api_key"]
    assert new_key != key
    assert client.get("/api/v1/auth/me",
                      headers={"Authorization": f"Bearer {key}"}).status_code == 401
    assert client.get("/api/v1/auth/me",
                      headers={"Authorization": f"Bearer {new_key}"}).status_code == 200


def test_deactivated_station_is_refused(client: TestClient, actors: Actors) -> None:
    client.patch(f"/api/v1/admin/stations/{actors.station.id}", headers=actors.headers("admin"),
                 json={"is_active": False}).raise_for_status()
    assert client.get("/api/v1/auth/me", headers=actors.headers("station")).status_code == 401
