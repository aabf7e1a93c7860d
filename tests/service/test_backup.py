"""``tremor backup`` of a live service, ``tremor restore`` elsewhere, ``tremor check``.

A phantom session is uploaded and analysed (a stored run), users sign in; the running
service is backed up with the CLI, restored into a new database and data folder of
the same backend, and every table row and every stored file must be identical; the
restored service serves the same session and report.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.backup.rows import row_line
from app.core.db import make_engine
from app.core.migrate import upgrade_head
from app.main import create_app
from app.models import Base
from tests.conftest import REPO_DIR
from tests.service.ingest_helpers import pack, phantom_bundle_dir
from tests.service.support import (
    TEST_PASSWORD,
    TEST_RESEARCH_KEY,
    TEST_SECRET,
    Actors,
    make_test_settings,
)

# On SQLite as well as PostgreSQL (tests/conftest.py): the backup reads and restores each
# dialect's tables.
pytestmark = pytest.mark.both_databases


def _tremor(database_url: str, data_dir: Path, *args: str, umask: int | None = None,
            store: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """The CLI in a process of its own; ``store``: settings of an S3 store (else the folder)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")}
    env.update({"TREMOR_ENV": "test", "TREMOR_SECRET_KEY": TEST_SECRET,
                "TREMOR_RESEARCH_KEY": TEST_RESEARCH_KEY,
                "TREMOR_DATABASE_URL": database_url, "TREMOR_DATA_DIR": str(data_dir)})
    env.update({f"TREMOR_{k.upper()}": v for k, v in (store or {}).items()})
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=REPO_DIR, env=env,
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=None if umask is None else (lambda: os.umask(umask)))


def _modes(root: Path) -> tuple[set[int], set[int]]:
    """The permission bits of every folder (``root`` included) and of every file under it."""
    paths = [root, *root.rglob("*")]
    return ({p.stat().st_mode & 0o777 for p in paths if p.is_dir()},
            {p.stat().st_mode & 0o777 for p in paths if p.is_file()})


def _all_rows(database_url: str) -> dict[str, list[str]]:
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            return {t.name: [row_line(r) for r in connection.execute(
                select(t).order_by(*t.primary_key.columns)).mappings()]
                for t in Base.metadata.sorted_tables}
    finally:
        engine.dispose()


def _files(data_dir: Path) -> dict[str, str]:
    root = data_dir / "objects"
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in root.rglob("*") if p.is_file()}


@pytest.fixture
def other_database(database_url: str, request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A new, empty database of the same backend as ``database_url``."""
    if database_url.startswith("sqlite"):
        return f"sqlite:///{tmp_path / 'restored.db'}"
    return request.getfixturevalue("throwaway_postgres")()


@pytest.fixture(scope="module")
def bundle_zip(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """One small phantom bundle for the module (each test uploads it to its own database)."""
    return pack(phantom_bundle_dir(tmp_path_factory.mktemp("backup-bundle")))


def _analysed_session(ingest_app: FastAPI, client: TestClient, actors: Actors,
                      bundle: bytes) -> uuid.UUID:
    from tests.pipeline.helpers import small_report, store_report

    response = client.post("/api/v1/sessions", headers=actors.headers("station"),
                           files={"bundle": ("b.zip", bundle, "application/zip")})
    assert response.status_code == 202, response.text
    session_id = uuid.UUID(response.json()["id"])
    store_report(ingest_app.state.sessionmaker, session_id, small_report())
    return session_id


@pytest.mark.slow  # five CLI processes and a second app: 7 s per database (idle)
def test_backup_of_a_live_service_restores_identically(
        ingest_app: FastAPI, ingest_client: TestClient, actors: Actors, database_url: str,
        other_database: str, bundle_zip: bytes, tmp_path: Path) -> None:
    session_id = _analysed_session(ingest_app, ingest_client, actors, bundle_zip)
    login = ingest_client.post("/api/v1/auth/token", data={"username": "clinician@a.example",
                                                           "password": TEST_PASSWORD})
    headers = {"Authorization": f"Bearer {login.json()['access_token']}"}
    report = ingest_client.get(f"/api/v1/sessions/{session_id}/report", headers=headers).json()
    data_dir = ingest_app.state.settings.data_dir

    dest = tmp_path / "backup"
    made = _tremor(database_url, data_dir, "backup", str(dest), umask=0)
    assert made.returncode == 0, made.stderr
    assert (dest / "backup.json").is_file() and not (tmp_path / "backup.partial").exists()
    # patients' data: owner-only, even under a umask that would leave it world-writable
    assert _modes(dest) == ({0o700}, {0o600})
    assert len(list((dest / "objects").rglob("*"))) > 2
    assert _tremor(database_url, data_dir, "backup", str(dest)).returncode == 1  # not over it

    restored_dir = tmp_path / "restored-data"
    loaded = _tremor(other_database, restored_dir, "restore", str(dest))
    assert loaded.returncode == 0, loaded.stderr
    assert _all_rows(other_database) == _all_rows(database_url)
    assert _files(restored_dir) == _files(data_dir) and _files(data_dir)
    checked = _tremor(other_database, restored_dir, "check")
    assert checked.returncode == 0, checked.stdout + checked.stderr

    # the restored service serves the same session and report, and keeps appending
    settings = make_test_settings(other_database, restored_dir)
    with TestClient(create_app(settings)) as restored:
        again = restored.post("/api/v1/auth/token", data={"username": "clinician@a.example",
                                                          "password": TEST_PASSWORD})
        assert again.status_code == 200, again.text
        h = {"Authorization": f"Bearer {again.json()['access_token']}"}
        assert restored.get(f"/api/v1/sessions/{session_id}/report", headers=h).json() == report
        assert restored.get(f"/api/v1/sessions/{session_id}", headers=h).status_code == 200

    # a second restore into the now non-empty database is refused
    refused = _tremor(other_database, restored_dir, "restore", str(dest))
    assert refused.returncode == 1 and "not empty" in refused.stderr


@pytest.mark.slow  # 5.5 s on the idle machine (fast tier: under 1 s a test)
def test_check_finds_a_damaged_or_missing_file(
        ingest_app: FastAPI, ingest_client: TestClient, actors: Actors, database_url: str,
        bundle_zip: bytes, tmp_path: Path) -> None:
    _analysed_session(ingest_app, ingest_client, actors, bundle_zip)
    data_dir = ingest_app.state.settings.data_dir
    assert _tremor(database_url, data_dir, "check").returncode == 0
    objects = sorted(p for p in (data_dir / "objects").rglob("*") if p.is_file())
    objects[0].write_bytes(objects[0].read_bytes() + b"x")
    objects[1].unlink()
    checked = _tremor(database_url, data_dir, "check")
    assert checked.returncode == 1
    name0 = objects[0].parent.name + objects[0].name
    assert "content has SHA-256" in checked.stdout and name0[2:] in checked.stdout
    assert "is missing or corrupt" in checked.stdout
    # a damaged store cannot be backed up silently
    made = _tremor(database_url, data_dir, "backup", str(tmp_path / "b"))
    assert made.returncode == 1 and "damaged" in made.stderr
    assert not (tmp_path / "b").exists() and not (tmp_path / "b.partial").exists()


@pytest.mark.slow  # 4.3 s on the idle machine (fast tier: under 1 s a test)
def test_a_damaged_backup_is_refused_before_anything_is_loaded(
        ingest_app: FastAPI, ingest_client: TestClient, actors: Actors, database_url: str,
        other_database: str, bundle_zip: bytes, tmp_path: Path) -> None:
    _analysed_session(ingest_app, ingest_client, actors, bundle_zip)
    dest = tmp_path / "backup"
    assert _tremor(database_url, ingest_app.state.settings.data_dir, "backup",
                   str(dest)).returncode == 0
    sessions = dest / "db" / "sessions.jsonl"
    sessions.write_text(sessions.read_text().replace("right_forearm", "left_forearm"))
    refused = _tremor(other_database, tmp_path / "r", "restore", str(dest))
    assert refused.returncode == 1 and "checksum" in refused.stderr
    upgrade_head(other_database)
    assert all(not rows for rows in _all_rows(other_database).values())


@pytest.mark.slow  # CLI processes over the S3 server: 11 s on the idle machine
@pytest.mark.postgres
def test_backup_check_and_restore_cover_an_s3_store(
        database_url: str, clean_db, actors: Actors, s3_server, other_database: str,
        bundle_zip: bytes, tmp_path: Path) -> None:
    """On the real SeaweedFS: the backup lists the bucket's objects and verifies each by
    SHA-256, a restore puts them into an empty bucket prefix, ``check`` reads them back."""
    from tests.service.ingest_helpers import make_ingest_app

    source = s3_server.settings_env("tremor", f"backup-src-{uuid.uuid4().hex[:8]}")
    target = s3_server.settings_env("tremor", f"backup-dst-{uuid.uuid4().hex[:8]}")
    app = make_ingest_app(database_url, tmp_path / "data", **source)
    try:
        with TestClient(app) as client:
            _analysed_session(app, client, actors, bundle_zip)
    finally:
        app.state.engine.dispose()
    client = s3_server.client()

    def objects(settings: dict[str, str]) -> dict[str, str]:
        """key under ``objects/`` -> SHA-256 of its bytes, read straight from the bucket."""
        prefix = settings["store_url"].split("/", 3)[3] + "/objects/"
        keys = [o["Key"] for o in client.list_objects_v2(Bucket="tremor", Prefix=prefix)
                .get("Contents", [])]
        return {k[len(prefix):]: hashlib.sha256(client.get_object(Bucket="tremor", Key=k)[
            "Body"].read()).hexdigest() for k in keys}

    stored = objects(source)
    assert stored and all(k.replace("/", "") == v for k, v in stored.items())
    assert _tremor(database_url, tmp_path / "d1", "check", store=source).returncode == 0

    dest = tmp_path / "backup"
    made = _tremor(database_url, tmp_path / "d1", "backup", str(dest), store=source)
    assert made.returncode == 0, made.stderr
    assert f"{len(stored)} files" in made.stdout
    assert {str(p.relative_to(dest / "objects")) for p in (dest / "objects").rglob("*")
            if p.is_file()} == set(stored)
    assert _modes(dest) == ({0o700}, {0o600})

    assert objects(target) == {}  # an empty store
    loaded = _tremor(other_database, tmp_path / "d2", "restore", str(dest), store=target)
    assert loaded.returncode == 0, loaded.stderr
    assert objects(target) == stored
    assert _all_rows(other_database) == _all_rows(database_url)
    checked = _tremor(other_database, tmp_path / "d2", "check", store=target)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert not list((tmp_path / "d2").rglob("*.restore"))  # the scratch is emptied

    # an object damaged in the bucket: check names it, a backup refuses to copy it
    key = sorted(stored)[0]
    prefix = target["store_url"].split("/", 3)[3]
    client.put_object(Bucket="tremor", Key=f"{prefix}/objects/{key}", Body=b"not the bytes")
    checked = _tremor(other_database, tmp_path / "d2", "check", store=target)
    assert checked.returncode == 1 and key.split("/")[1] in checked.stdout
    refused = _tremor(other_database, tmp_path / "d2", "backup", str(tmp_path / "b2"),
                      store=target)
    assert refused.returncode == 1 and "damaged" in refused.stderr
    assert not (tmp_path / "b2").exists() and not (tmp_path / "b2.partial").exists()
