"""A session is its recording: the manifest and every listed file's SHA-256, whatever the
archive. Zip, tar, tar.gz and a directory of one recording are one session; the
migration gives existing sessions their identity and merges duplicates."""
from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from app.analysis.io.bundle_writer import bundle_files, write_manifest_hashes
from app.analysis.io.hashing import content_sha256, sha256_file
from app.client.upload import upload_bundle
from tests.analysis.bundle_factory import make_bundle
from tests.service.ingest_helpers import live_server, pack, row_counts

# On SQLite as well as PostgreSQL (tests/conftest.py): the duplicate rule's queries and
# constraints on each dialect.
pytestmark = pytest.mark.both_databases

STATION = "station-a-1"


def _post(client: TestClient, headers: dict, data: bytes, name: str):
    return client.post("/api/v1/sessions", headers=headers,
                       files={"bundle": (name, data, "application/octet-stream")})


def test_content_identity_ignores_the_archive_and_binds_every_file(tmp_path: Path) -> None:
    root = make_bundle(tmp_path / "b", station_id=STATION)
    digests = {p: sha256_file(root / p) for p in bundle_files(root)}
    identity = content_sha256(digests)
    assert identity == content_sha256(dict(reversed(list(digests.items()))))
    assert "manifest.json" in digests
    for path in digests:  # any file's bytes, or its path, change the identity
        assert content_sha256(digests | {path: "0" * 64}) != identity
    renamed = {("x/" + p if p == "kinect/frames.csv" else p): d for p, d in digests.items()}
    assert content_sha256(renamed) != identity


def test_zip_tar_tar_gz_and_a_directory_of_one_recording_are_one_session(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path) -> None:
    root = make_bundle(tmp_path / "b", station_id=STATION)
    headers = actors.headers("station")
    first = _post(ingest_client, headers, pack(root, "zip"), "b.zip")
    assert first.status_code == 202, first.text
    identity = first.json()["content_sha256"]
    assert identity == content_sha256({p: sha256_file(root / p) for p in bundle_files(root)})
    for fmt in ("tar", "tar.gz"):
        again = _post(ingest_client, headers, pack(root, fmt), f"b.{fmt}")
        assert again.status_code == 200, again.text
        assert again.json() == {"id": first.json()["id"], "status": "queued",
                                "duplicate": True, "content_sha256": identity}
    with ingest_app.state.sessionmaker() as db:
        assert row_counts(db)["sessions"] == 1
    view = ingest_client.get(f"/api/v1/sessions/{first.json()['id']}", headers=headers).json()
    assert view["content_sha256"] == identity

    # over tus from the directory (packed as a tar): announced by its content, born finished
    with live_server(ingest_app) as base:
        result = upload_bundle(root, base, actors.station_key, state_file=tmp_path / "s.json",
                               progress=False)
    assert result.duplicate and result.session_id == first.json()["id"]
    assert result.content_sha256 == identity and result.confirmed
    with ingest_app.state.sessionmaker() as db:
        assert row_counts(db)["sessions"] == 1


def test_a_recording_whose_content_differs_is_a_new_session(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path) -> None:
    root = make_bundle(tmp_path / "b", station_id=STATION)
    headers = actors.headers("station")
    first = _post(ingest_client, headers, pack(root, "tar"), "b.tar")
    manifest = json.loads((root / "manifest.json").read_text())
    write_manifest_hashes(root, manifest | {"clothing": "long sleeves"})
    second = _post(ingest_client, headers, pack(root, "zip"), "b.zip")
    assert (first.status_code, second.status_code) == (202, 202)
    assert second.json()["id"] != first.json()["id"]
    assert second.json()["content_sha256"] != first.json()["content_sha256"]


def test_the_migration_identifies_existing_sessions_and_merges_duplicates(
        request: pytest.FixtureRequest, tmp_path: Path, database_url: str) -> None:
    from alembic import command

    from app.core.migrate import alembic_config

    url = (f"sqlite:///{tmp_path / 'old.db'}" if database_url.startswith("sqlite")
           else request.getfixturevalue("throwaway_postgres")())
    command.upgrade(alembic_config(url), "0100")
    files_a = {"manifest.json": "a" * 64, "kinect/color.mp4": "b" * 64}
    files_b = {"manifest.json": "c" * 64, "kinect/color.mp4": "b" * 64}
    site, station, patient = uuid.uuid4(), uuid.uuid4(), uuid.uuid4()
    sessions = {"zip": uuid.uuid4(), "tar": uuid.uuid4(), "other": uuid.uuid4()}
    engine = create_engine(url)
    sid = (lambda u: u.hex) if url.startswith("sqlite") else (lambda u: str(u))
    try:
        with engine.begin() as c:
            c.execute(text("INSERT INTO sites (id, name) VALUES (:i, 'S')"), {"i": sid(site)})
            c.execute(text("INSERT INTO stations (id, site_id, name, station_id, key_hash, "
                           "key_prefix, is_active) VALUES (:i, :s, 'st', 'st', 'h', 'p', :t)"),
                      {"i": sid(station), "s": sid(site), "t": True})
            c.execute(text("INSERT INTO patients (id, site_id, external_id, pseudonym) "
                           "VALUES (:i, :s, 'MRN', 'P-1')"), {"i": sid(patient), "s": sid(site)})
            for n, (name, files) in enumerate((("zip", files_a), ("tar", files_a),
                                               ("other", files_b))):
                c.execute(text(
                    "INSERT INTO sessions (id, patient_id, station_id, acquired_at, limb, pose, "
                    "bundle_sha256, bundle_size_bytes, status, created_at, updated_at) VALUES "
                    "(:i, :p, :s, :a, 'right_forearm', 'outstretched', :b, 1, 'done', :c, :c)"),
                    {"i": sid(sessions[name]), "p": sid(patient), "s": sid(station),
                     "a": datetime(2026, 12, 1, tzinfo=UTC), "b": f"{n}" * 64,
                     "c": datetime(2026, 12, 1, 10, n, tzinfo=UTC)})
                for role, digest in files.items():
                    c.execute(text("INSERT INTO stored_files (id, session_id, sha256, "
                                   "size_bytes, role, created_at) VALUES (:i, :s, :d, 1, :r, "
                                   ":c)"), {"i": sid(uuid.uuid4()), "s": sid(sessions[name]),
                                            "d": digest, "r": role,
                                            "c": datetime(2026, 12, 1, tzinfo=UTC)})
                c.execute(text("INSERT INTO processing_requests (id, session_id, reason, state, "
                               "claims, interruptions, created_at, updated_at) VALUES (:i, :s, "
                               "'upload', 'done', 1, 0, :c, :c)"),
                          {"i": sid(uuid.uuid4()), "s": sid(sessions[name]),
                           "c": datetime(2026, 12, 1, tzinfo=UTC)})
        command.upgrade(alembic_config(url), "0300")
        with engine.connect() as c:
            rows = dict(c.execute(text("SELECT id, content_sha256 FROM sessions")).all())
            kept = {str(k).replace("-", ""): v for k, v in rows.items()}
            n_files = c.execute(text("SELECT count(*) FROM stored_files")).scalar()
            n_requests = c.execute(text("SELECT count(*) FROM processing_requests")).scalar()
        assert kept == {sessions["zip"].hex: content_sha256(files_a),
                        sessions["other"].hex: content_sha256(files_b)}
        assert (n_files, n_requests) == (4, 2)  # the older session's, and the other one's
        command.downgrade(alembic_config(url), "0100")
        command.upgrade(alembic_config(url), "0300")
    finally:
        engine.dispose()
