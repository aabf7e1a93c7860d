"""Ingest on a real S3 store (SeaweedFS, auth on), as separate API replicas: each app has
a data folder of its own (its private scratch), so nothing an upload needs may hide on
one replica's disk; the object store stopped mid-upload answers 503 with
``Retry-After``, keeps nothing half-stored, and the upload resumes once it is back."""
from __future__ import annotations

import hashlib
import itertools
import uuid
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.models import RecordingSession, StoredFile, UploadPart
from app.pipeline.bundle import StoredEntry, materialise_bundle
from app.store import open_store
from app.store.scratch import is_process_lock
from tests.service.ingest_helpers import make_ingest_app, pack, phantom_bundle_dir, row_counts

TUS = {"Tus-Resumable": "1.0.0"}
OCTETS = {"Content-Type": "application/offset+octet-stream"}


@pytest.fixture(scope="module")
def bundle_zip(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return pack(phantom_bundle_dir(tmp_path_factory.mktemp("s3-bundle")))


@pytest.fixture
def replicas(database_url: str, clean_db, s3_server, tmp_path: Path):
    """Two API replicas on one database and one bucket prefix, each with its own folder."""
    prefix = f"ingest-{uuid.uuid4().hex[:8]}"
    apps = [make_ingest_app(database_url, tmp_path / f"replica-{i}",
                            **s3_server.settings_env("tremor", prefix)) for i in (1, 2)]
    yield apps
    for app in apps:
        app.state.engine.dispose()


def _patch(client: TestClient, loc: str, headers: dict, offset: int, data: bytes):
    return client.patch(loc, content=data, headers=headers | TUS | OCTETS |
                        {"Upload-Offset": str(offset)})


def _local_files(app: FastAPI) -> list[str]:
    """What the replica left in its own folder (scratch entries, stray objects)."""
    root: Path = app.state.settings.data_dir
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*")
                  if p.is_file() and not is_process_lock(p))


@pytest.mark.slow  # 6.3 s on the idle machine (fast tier: under 1 s a test)
def test_patches_on_alternating_replicas_store_the_identical_bundle_in_s3(
        replicas: list[FastAPI], actors, bundle_zip: bytes, tmp_path: Path) -> None:
    one_app, two_app = replicas
    st = actors.headers("station")
    data = bundle_zip
    with TestClient(one_app) as one, TestClient(two_app) as two:
        r = one.post("/api/v1/uploads/", headers=st | TUS | {"Upload-Length": str(len(data))})
        assert r.status_code == 201, r.text
        loc = r.headers["Location"]
        cuts = [0, len(data) // 3, 2 * len(data) // 3, len(data)]
        for i, (a, b) in enumerate(itertools.pairwise(cuts)):
            r = _patch((one, two)[i % 2], loc, st, a, data[a:b])
            assert r.status_code == 204, r.text
            if b < len(data):  # the other replica sees the offset at once
                assert (two, one)[i % 2].head(loc, headers=st | TUS).headers[
                    "Upload-Offset"] == str(b)
        assert r.headers["Tremor-Bundle-Sha256"] == hashlib.sha256(data).hexdigest()
        session_id = uuid.UUID(r.headers["Tremor-Session-Id"])
    # nothing stays on either replica's disk: objects are in the bucket, parts are gone
    assert _local_files(one_app) == [] and _local_files(two_app) == []
    with one_app.state.sessionmaker() as db:
        rows = db.execute(select(StoredFile.role, StoredFile.sha256, StoredFile.size_bytes)
                          .where(StoredFile.session_id == session_id)).all()
        assert db.scalar(select(func.count()).select_from(UploadPart)) == 0
    store = open_store(one_app.state.settings)
    stored = dict(store.objects())
    assert {r.sha256 for r in rows} <= set(stored)
    # a worker on a third host fetches the bundle into its own scratch, verified
    bundle = materialise_bundle(store, [StoredEntry(*r) for r in rows], tmp_path / "w")
    for role, sha256, size in rows:
        content = (bundle / role).read_bytes()
        assert len(content) == size and hashlib.sha256(content).hexdigest() == sha256


@pytest.mark.slow  # 4.5 s on the idle machine (fast tier: under 1 s a test)
def test_a_stopped_store_answers_503_keeps_nothing_and_the_upload_resumes(
        replicas: list[FastAPI], actors, bundle_zip: bytes, s3_server) -> None:
    one_app, two_app = replicas
    st = actors.headers("station")
    data = bundle_zip
    half = len(data) // 2
    with TestClient(one_app) as one, TestClient(two_app) as two:
        loc = one.post("/api/v1/uploads/",
                       headers=st | TUS | {"Upload-Length": str(len(data))}).headers["Location"]
        assert _patch(one, loc, st, 0, data[:half]).status_code == 204
        with one_app.state.sessionmaker() as db:
            before = row_counts(db)
        s3_server.stop()
        try:
            r = _patch(two, loc, st, half, data[half:])
            assert r.status_code == 503, r.text
            assert int(r.headers["Retry-After"]) > 0
            assert "object store is unavailable" in r.json()["detail"]
            # the one-request upload too
            r = two.post("/api/v1/sessions", headers=st,
                         files={"bundle": ("b.zip", data, "application/zip")})
            assert r.status_code == 503 and int(r.headers["Retry-After"]) > 0
            assert one.head(loc, headers=st | TUS).headers["Upload-Offset"] == str(half)
        finally:
            s3_server.start()
        with one_app.state.sessionmaker() as db:
            assert row_counts(db) == before  # nothing half-stored
        assert _local_files(one_app) == [] and _local_files(two_app) == []
        r = _patch(two, loc, st, half, data[half:])
        assert r.status_code == 204, r.text
        assert r.headers["Tremor-Bundle-Sha256"] == hashlib.sha256(data).hexdigest()
    with one_app.state.sessionmaker() as db:
        assert db.scalar(select(func.count()).select_from(RecordingSession)) == 1
