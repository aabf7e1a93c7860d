"""Login, password rehash, token lifetime, expiry and revocation, sign-in throttling and
audit, station keys."""
from __future__ import annotations

import subprocess
import sys
import uuid
from datetime import UTC, datetime, timedelta

import jwt
import pytest
from argon2 import PasswordHasher, extract_parameters
from argon2.profiles import RFC_9106_LOW_MEMORY
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.auth import throttle
from app.core.db import session_scope
from app.core.security import PRODUCTION_HASH_PARAMETERS, hash_station_key, verify_password
from app.models import AuditEvent, Outcome, SignInFailure, Station, User
from tests.conftest import REPO_DIR
from tests.service.support import TEST_PASSWORD, TEST_SECRET, Actors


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
    assert (me["name"], me["role"], me["site_name"]) == (
        "clinician@a.example", "clinician", "Site A")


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


@pytest.mark.slow  # 1.4 s on the idle machine (fast tier: under 1 s a test)
def test_a_deployment_hashes_at_the_production_cost() -> None:
    """A fresh interpreter, as a deployment starts (the test processes hash cheaply,
    ``tests/conftest.py``): RFC 9106's low-memory Argon2id, 3 passes over 64 MiB."""
    made = subprocess.run(
        [sys.executable, "-c", "from app.core.security import hash_password, verify_password;"
         "h = hash_password('pw'); print(h); print(verify_password('pw', h))"],
        cwd=REPO_DIR, capture_output=True, text=True, timeout=60, check=True)
    stored, verified = made.stdout.splitlines()
    assert extract_parameters(stored) == PRODUCTION_HASH_PARAMETERS == RFC_9106_LOW_MEMORY
    assert stored.startswith("$argon2id$v=19$m=65536,t=3,p=4$")
    assert verified == "(True, None)"
    # a hash is checked with the parameters written in it, whatever this process's own
    assert verify_password("pw", stored)[0] and not verify_password("other", stored)[0]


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


# --- server-side sessions: tokens end with what they stand for ---------------------------
def _me(client: TestClient, token_or_headers) -> int:
    headers = token_or_headers if isinstance(token_or_headers, dict) else {
        "Authorization": f"Bearer {token_or_headers}"}
    return client.get("/api/v1/auth/me", headers=headers).status_code


@pytest.mark.parametrize("change", [
    {"password": "a brand new password"}, {"role": "researcher"}, {"is_active": False},
    {"site_id": "site_b"},
])
def test_token_refused_after_its_user_changes(client: TestClient, actors: Actors,
                                              change: dict) -> None:
    headers = actors.headers("clinician")
    assert _me(client, headers) == 200
    if change.get("site_id") == "site_b":
        change = {"site_id": str(actors.site_b.id)}
    client.patch(f"/api/v1/admin/users/{actors.users['clinician'].id}",
                 headers=actors.headers("owner"), json=change).raise_for_status()
    response = client.get("/api/v1/auth/me", headers=headers)
    assert response.status_code == 401
    assert response.json()["detail"].startswith("session ended")


def test_sign_out_ends_the_session_on_the_server(client: TestClient, actors: Actors,
                                                 db) -> None:
    token = _login(client, "clinician@a.example", TEST_PASSWORD).json()["access_token"]
    assert _me(client, token) == 200
    out = client.post("/api/v1/auth/sign-out", headers={"Authorization": f"Bearer {token}"})
    assert out.status_code == 204
    assert _me(client, token) == 401
    actions = [e.action for e in db.scalars(select(AuditEvent).order_by(AuditEvent.id))]
    assert actions == ["auth.sign_in", "auth.sign_out"]


def _forge(actors: Actors, claims: dict) -> str:
    now = int(datetime.now(UTC).timestamp())
    payload = {"sub": str(actors.users["admin"].id), "typ": "access", "iat": now,
               "exp": now + 600, **claims}
    return jwt.encode({k: v for k, v in payload.items() if v is not None}, TEST_SECRET,
                      algorithm="HS256")


def test_a_long_exp_signed_with_the_real_key_is_refused(client: TestClient,
                                                        actors: Actors) -> None:
    """A token is refused past the maximum lifetime however far its exp lies, and a
    token without a server-side session is refused even with a valid signature."""
    real = actors.token("admin")
    sid = jwt.decode(real, TEST_SECRET, algorithms=["HS256"])["sid"]
    now = int(datetime.now(UTC).timestamp())
    ten_years = 10 * 365 * 86400
    assert _me(client, _forge(actors, {"sid": sid})) == 200  # the forgery is well-formed
    assert _me(client, _forge(actors, {"sid": sid, "iat": now - 3600,
                                       "exp": now + ten_years})) == 401
    assert _me(client, _forge(actors, {"sid": None, "exp": now + ten_years})) == 401
    assert _me(client, _forge(actors, {"sid": str(uuid.uuid4())})) == 401
    assert _me(client, _forge(actors, {"sid": sid, "iat": now + 3600})) == 401


def test_a_session_of_another_user_is_refused(client: TestClient, actors: Actors) -> None:
    sid = jwt.decode(actors.token("clinician"), TEST_SECRET, algorithms=["HS256"])["sid"]
    assert _me(client, _forge(actors, {"sid": sid})) == 401  # sub is the admin


def test_token_answers_are_not_cached(client: TestClient, actors: Actors) -> None:
    response = _login(client, "clinician@a.example", TEST_PASSWORD)
    assert response.headers["cache-control"] == "no-store"
    assert _login(client, "clinician@a.example", "wrong").headers["cache-control"] == "no-store"


# --- sign-in throttling and audit -------------------------------------------------------
def test_many_wrong_passwords_lock_the_account_for_a_while(client: TestClient, actors: Actors,
                                                          db) -> None:
    """The filed probe: 40 wrong passwords, then the right one, is refused with 429."""
    statuses = [_login(client, "clinician@a.example", f"wrong {i}").status_code
                for i in range(40)]
    assert statuses[:throttle.ACCOUNT_MAX_FAILURES] == [401] * throttle.ACCOUNT_MAX_FAILURES
    assert set(statuses[throttle.ACCOUNT_MAX_FAILURES:]) == {429}
    right = _login(client, "clinician@a.example", TEST_PASSWORD)
    assert right.status_code == 429
    assert right.headers["content-type"] == "application/problem+json"
    assert 0 < int(right.headers["retry-after"]) <= throttle.WINDOW.total_seconds() + 1
    # another account from elsewhere is not affected
    assert _login(client, "researcher@b.example", TEST_PASSWORD).status_code == 200
    failed = list(db.scalars(select(AuditEvent).where(AuditEvent.action == "auth.sign_in_failed")))
    assert len(failed) == 41
    assert {e.actor_id for e in failed} == {actors.users["clinician"].id}
    assert {e.detail for e in failed} == {"wrong password", "throttled (account)"}


def test_one_address_trying_many_accounts_is_throttled(client: TestClient,
                                                       actors: Actors) -> None:
    statuses = [_login(client, f"nobody{i}@a.example", "guess").status_code
                for i in range(throttle.ADDRESS_MAX_FAILURES + 1)]
    assert statuses[-1] == 429 and set(statuses[:-1]) == {401}
    assert _login(client, "clinician@a.example", TEST_PASSWORD).status_code == 429


def test_the_lock_lifts_after_the_window(app, client: TestClient, actors: Actors) -> None:
    for i in range(throttle.ACCOUNT_MAX_FAILURES):
        _login(client, "clinician@a.example", f"wrong {i}")
    assert _login(client, "clinician@a.example", TEST_PASSWORD).status_code == 429
    with session_scope(app.state.sessionmaker) as db:
        for failure in db.scalars(select(SignInFailure)):
            failure.at -= throttle.WINDOW
    assert _login(client, "clinician@a.example", TEST_PASSWORD).status_code == 200


def test_sign_ins_are_audited_without_secrets(client: TestClient, actors: Actors, db) -> None:
    _login(client, "clinician@a.example", TEST_PASSWORD).raise_for_status()
    _login(client, "stranger@elsewhere.example", TEST_PASSWORD)
    events = list(db.scalars(select(AuditEvent).order_by(AuditEvent.id)))
    assert [(e.action, e.outcome, e.actor_id) for e in events] == [
        ("auth.sign_in", Outcome.allowed, actors.users["clinician"].id),
        ("auth.sign_in_failed", Outcome.denied, None)]
    assert events[0].target_id is not None  # the new session
    text = " ".join(str(e.detail) for e in events)
    assert TEST_PASSWORD not in text and "stranger" not in text


@pytest.mark.parametrize("path", ["/api/v1/health", "/api/v1/patients", "/api/v1/nowhere"])
def test_api_answers_carry_security_headers(client: TestClient, actors: Actors,
                                            path: str) -> None:
    response = client.get(path, headers=actors.headers("clinician"))
    assert response.headers["cache-control"] == "no-store"
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.headers["referrer-policy"] == "no-referrer"
    assert "default-src 'none'" in response.headers["content-security-policy"]
