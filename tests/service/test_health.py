"""GET /api/v1/health against the real database and the real Redis."""
from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from app.main import create_app
from tests.service.support import make_test_settings


def test_in_process_broker(client: TestClient) -> None:
    response = client.get("/api/v1/health")
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "database": "ok", "broker": "in-process"}


def test_real_redis(database_url: str, broker_url: str, tmp_path: Path) -> None:
    app = create_app(make_test_settings(database_url, tmp_path, broker_url=broker_url))
    with TestClient(app) as client:
        response = client.get("/api/v1/health")
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "database": "ok", "broker": "ok"}


def test_unreachable_services_are_503(tmp_path: Path) -> None:
    settings = make_test_settings(f"sqlite:///{tmp_path}/missing/dir/db.sqlite", tmp_path,
                                  broker_url="redis://127.0.0.1:1/0")
    with TestClient(create_app(settings)) as client:
        response = client.get("/api/v1/health")
    assert response.status_code == 503
    assert response.json() == {"status": "degraded", "database": "unavailable",
                               "broker": "unavailable"}
