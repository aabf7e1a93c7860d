"""A sign-in renewed while its page is in use (``POST /api/v1/auth/renew``): each renewal
another token lifetime, never beyond the sign-in's maximum; signing out ends every token."""
from __future__ import annotations

from datetime import UTC, datetime, timedelta

from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.core.db import session_scope
from app.models import AuditEvent, AuthSession, Outcome
from tests.service.support import TEST_PASSWORD


def _events(app: FastAPI, action: str) -> list[AuditEvent]:
    with session_scope(app.state.sessionmaker) as db:
        return list(db.scalars(select(AuditEvent).where(AuditEvent.action == action)
                               .order_by(AuditEvent.id)))


def test_a_sign_in_is_renewed_while_in_use_up_to_its_maximum(app: FastAPI, client: TestClient,
                                                            actors) -> None:
    login = client.post("/api/v1/auth/token", data={"username": "clinician@a.example",
                                                    "password": TEST_PASSWORD})
    assert login.status_code == 200, login.text
    first = login.json()["access_token"]
    renewed = client.post("/api/v1/auth/renew", headers={"Authorization": f"Bearer {first}"})
    assert renewed.status_code == 200, renewed.text
    second = renewed.json()["access_token"]
    assert second != first and 1700 < renewed.json()["expires_in"] <= 1800
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {second}"})
    assert me.status_code == 200
    assert [e.outcome for e in _events(app, "auth.renew")] == [Outcome.allowed]
    # a sign-in 11 h 50 min old renews for its last 10 minutes only, then no more
    with session_scope(app.state.sessionmaker) as db:
        (session,) = db.scalars(select(AuthSession).where(AuthSession.revoked_at.is_(None)))
        session.issued_at = datetime.now(UTC) - timedelta(hours=11, minutes=50)
    last = client.post("/api/v1/auth/renew", headers={"Authorization": f"Bearer {second}"})
    assert last.status_code == 200 and 500 < last.json()["expires_in"] <= 600
    with session_scope(app.state.sessionmaker) as db:
        (session,) = db.scalars(select(AuthSession).where(AuthSession.revoked_at.is_(None)))
        session.issued_at = datetime.now(UTC) - timedelta(hours=12)
    third = last.json()["access_token"]
    ended = client.post("/api/v1/auth/renew", headers={"Authorization": f"Bearer {third}"})
    assert ended.status_code == 401 and "maximum" in ended.json()["detail"]
    # signing out ends the renewed tokens too
    with session_scope(app.state.sessionmaker) as db:
        (session,) = db.scalars(select(AuthSession).where(AuthSession.revoked_at.is_(None)))
        session.issued_at = datetime.now(UTC)
    assert client.post("/api/v1/auth/sign-out",
                       headers={"Authorization": f"Bearer {third}"}).status_code == 204
    for token in (first, second, third):
        assert client.get("/api/v1/auth/me",
                          headers={"Authorization": f"Bearer {token}"}).status_code == 401
