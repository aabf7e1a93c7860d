"""``POST /api/v1/sessions`` and ``GET /api/v1/sessions/{id}`` with real bundles:
content-level refusals, a stored session, the duplicate rule, failures half-way
(disk full, database error) that leave nothing, and who may read what."""
from __future__ import annotations

import errno
import hashlib
import uuid
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.exc import OperationalError

from app.models import AuditEvent, Outcome, Patient, RecordingSession, StoredFile
from app.pipeline import handoff
from app.store import LocalStore
from tests.analysis.bundle_factory import DELETE, FRAME_STEP_US, TIMESTAMP0_US, make_bundle
from tests.service.ingest_helpers import data_files, pack, row_counts
from tests.service.test_ingest_rejects import assert_rejected_cleanly, post_bundle

# On SQLite as well as PostgreSQL (tests/conftest.py): an upload's path on the embedded default
# (SQLite's locking) too.
pytestmark = pytest.mark.both_databases

STATION = "station-a-1"  # the ``actors`` station's manifest id
EXTERNAL_ID = "MRN-0042"  # the bundle factory's patient

#: Session ids handed to this module's executor, oldest first.
HANDED_OFF: list[uuid.UUID] = []


class _RecordingExecutor:
    """This process's executor for these tests: records each hand-off (the tests check
    that and when ingest hands a session over, not the analysis)."""

    def send(self, session_id: uuid.UUID, request_id: uuid.UUID | None = None) -> None:
        HANDED_OFF.append(session_id)


@pytest.fixture(autouse=True)
def _record_hand_offs():
    HANDED_OFF.clear()
    previous = handoff.install(_RecordingExecutor())
    yield
    handoff.install(previous)


def bundle(tmp_path: Path, name: str = "b", fmt: str = "zip", drop: tuple[str, ...] = (),
           **options) -> bytes:
    """A factory bundle packed with the phantom's writer; ``drop``: entries left out."""
    options.setdefault("station_id", STATION)
    data = pack(make_bundle(tmp_path / name, **options), fmt)
    if drop:
        import io
        import zipfile

        src, out = zipfile.ZipFile(io.BytesIO(data)), io.BytesIO()
        with zipfile.ZipFile(out, "w") as dst:
            for info in src.infolist():
                if info.filename not in drop:
                    dst.writestr(info, src.read(info))
        data = out.getvalue()
    return data


def _frames_with(bad_row: int, value: int) -> str:
    rows = [TIMESTAMP0_US + FRAME_STEP_US * i for i in range(20)]
    rows[bad_row] = value
    return "frame,timestamp_us\n" + "".join(f"{i},{t}\n" for i, t in enumerate(rows))


CONTENT_CASES = {
    "no manifest": (dict(drop=("manifest.json",)),
                    [("manifest.json", "missing: the bundle root must hold manifest.json")]),
    "bad manifest field": (dict(manifest_overrides={"limb": "leg"}),
                           [("manifest.json", "limb: Input should be")]),
    "bad accelerometer units": (dict(accel="csv", manifest_overrides={"accelerometer": {
                                    "units": "furlongs"}}),
                                [("manifest.json", "accelerometer.units")]),
    "sha mismatch": (dict(tamper=["kinect/calibration.json"]),
                     [("kinect/calibration.json", "SHA-256 mismatch")]),
    "missing referenced file": (dict(remove=["kinect/body.csv"]),
                                [("kinect/body.csv", "referenced by the manifest but missing")]),
    "unlisted file": (dict(unlisted={"notes.txt": b"hello"}),
                      [("notes.txt", "not listed in manifest files")]),
    "bad csv header": (dict(files_text={"kinect/frames.csv": "frame,ts\n0,1\n"}),
                       [("kinect/frames.csv", "header must be 'frame,timestamp_us'")]),
    "non-monotonic timestamps": (dict(files_text={"kinect/frames.csv": _frames_with(10, 100)}),
                                 [("kinect/frames.csv", "timestamps must strictly increase")]),
    "video frame count mismatch": (dict(extra_video_frames=3),
                                   [("kinect/color.avi", "video has 23 frames but "
                                                         "kinect/frames.csv has 20 rows")]),
    "missing wrist joint": (dict(drop_joints={"WristRight"}),
                            [("kinect/body.csv", "lacks the right_forearm joint(s) WristRight")]),
    "gyroscope unit named nowhere": (dict(accel="csv_gyro", manifest_overrides={
                                         "accelerometer": {"gyroscope_units": DELETE}}),
                                     [("accel/recording.csv", "angular rate unit is unknown")]),
    "accelerometer below 50 Hz": (dict(accel="csv", accel_rate_hz=40.0),
                                  [("accel/recording.csv", "below the minimum of 50 Hz")]),
    "station_id mismatch": (dict(station_id="station-b-1"),
                            [("manifest.json", "is not the uploading station 'station-a-1'")]),
    "several problems at once": (dict(tamper=["kinect/calibration.json"],
                                      drop_joints={"ElbowRight"}, extra_video_frames=1),
                                 [("kinect/calibration.json", "SHA-256 mismatch"),
                                  ("kinect/body.csv", "ElbowRight"),
                                  ("kinect/color.avi", "video has 21 frames")]),
}


@pytest.mark.parametrize("case", list(CONTENT_CASES))
def test_content_level_problems_are_refused_and_leave_nothing(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path, case: str) -> None:
    options, expected = CONTENT_CASES[case]
    data = bundle(tmp_path, **options)
    with ingest_app.state.sessionmaker() as s:
        before = row_counts(s)
    response = post_bundle(ingest_client, actors.headers("station"), data)
    assert_rejected_cleanly(ingest_app, response, expected, before)


@pytest.mark.parametrize("fmt", ["zip", "tar", "tar.gz"])
def test_a_valid_bundle_is_stored_once_queued_and_handed_over_after_commit(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path, fmt: str) -> None:
    data = bundle(tmp_path, fmt=fmt, accel="csv")
    requested = len(HANDED_OFF)
    r = post_bundle(ingest_client, actors.headers("station"), data, name=f"b.{fmt}")
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] == "queued" and body["duplicate"] is False
    assert HANDED_OFF[requested:] == [uuid.UUID(body["id"])]

    store = LocalStore(ingest_app.state.settings.data_dir)
    with ingest_app.state.sessionmaker() as s:
        session = s.get(RecordingSession, uuid.UUID(body["id"]))
        assert session is not None
        assert session.bundle_sha256 == hashlib.sha256(data).hexdigest()
        assert session.bundle_size_bytes == len(data) and session.limb == "right_forearm"
        patient = s.get(Patient, session.patient_id)
        assert patient.site_id == actors.site_a.id  # the uploading station's site
        assert patient.external_id == EXTERNAL_ID
        roles = {f.role: f for f in s.scalars(select(StoredFile)).all()}
        assert set(roles) == {"manifest.json", "kinect/color.avi", "kinect/frames.csv",
                              "kinect/body.csv", "kinect/calibration.json", "accel/recording.csv"}
        for f in roles.values():  # each file content-addressed under objects/ab/cdef...
            stored = store.object_path(f.sha256).read_bytes()
            assert hashlib.sha256(stored).hexdigest() == f.sha256 and len(stored) == f.size_bytes
        events = s.scalars(select(AuditEvent).where(AuditEvent.action == "session.upload")).all()
        assert [(e.outcome, e.session_id) for e in events] == [(Outcome.allowed, session.id)]
    assert [p for p in data_files(store.data_dir) if not p.startswith("objects/")] == []


@pytest.mark.parametrize("accel", ["csv_gyro", "ide_gyro"])
def test_a_bundle_whose_imu_has_a_gyroscope_is_accepted(
        ingest_client: TestClient, actors, tmp_path: Path, accel: str) -> None:
    r = post_bundle(ingest_client, actors.headers("station"), bundle(tmp_path, accel=accel))
    assert r.status_code == 202, r.text


def test_duplicate_bundle_answers_200_with_the_existing_session(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path) -> None:
    data = bundle(tmp_path)
    first = post_bundle(ingest_client, actors.headers("station"), data)
    assert first.status_code == 202
    with ingest_app.state.sessionmaker() as s:
        rows = row_counts(s)
    files = data_files(ingest_app.state.settings.data_dir)
    again = post_bundle(ingest_client, actors.headers("station"), data)
    assert again.status_code == 200
    assert again.json() == {"id": first.json()["id"], "status": "queued", "duplicate": True,
                            "content_sha256": first.json()["content_sha256"]}
    with ingest_app.state.sessionmaker() as s:
        assert row_counts(s) == rows
    assert data_files(ingest_app.state.settings.data_dir) == files
    # another station sending the same bytes learns nothing about it: plain validation
    other = post_bundle(ingest_client, actors.headers("other_station"), data)
    assert other.status_code == 422
    assert "is not the uploading station 'station-b-1'" in other.text


def test_second_session_of_a_patient_reuses_the_patient_and_identical_files(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path) -> None:
    a = post_bundle(ingest_client, actors.headers("station"), bundle(tmp_path, "a"))
    b = post_bundle(ingest_client, actors.headers("station"),
                    bundle(tmp_path, "b", manifest_overrides={"clothing": "jacket"}))
    assert a.status_code == b.status_code == 202 and a.json()["id"] != b.json()["id"]
    with ingest_app.state.sessionmaker() as s:
        assert row_counts(s) == {"patients": 1, "sessions": 2, "stored_files": 10}
        distinct = {f.sha256 for f in s.scalars(select(StoredFile)).all()}
    objects = [p for p in data_files(ingest_app.state.settings.data_dir)
               if p.startswith("objects/")]
    assert len(objects) == len(distinct) == 6  # only the two manifests differ


def _assert_left_nothing(ingest_app: FastAPI, requested_before: int) -> None:
    with ingest_app.state.sessionmaker() as s:
        assert row_counts(s) == {"patients": 0, "sessions": 0, "stored_files": 0}
    assert data_files(ingest_app.state.settings.data_dir) == []
    assert len(HANDED_OFF) == requested_before


def test_disk_full_half_way_leaves_nothing(ingest_app: FastAPI, ingest_client: TestClient,
                                           actors, tmp_path: Path, monkeypatch) -> None:
    real_put = LocalStore.put_file
    calls: list[str] = []

    def put_until_full(self, src, sha256, created, **kwargs):
        calls.append(sha256)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_put(self, src, sha256, created, **kwargs)

    monkeypatch.setattr(LocalStore, "put_file", put_until_full)
    requested = len(HANDED_OFF)
    r = post_bundle(ingest_client, actors.headers("station"), bundle(tmp_path))
    assert r.status_code == 507 and "nothing was kept" in r.json()["detail"]
    assert len(calls) == 3  # two objects were written before the disk "filled"
    _assert_left_nothing(ingest_app, requested)


def test_disk_full_while_receiving_answers_507_and_leaves_nothing(
        database_url, clean_db, actors, tmp_path: Path) -> None:
    """The data folder on a real 8 MiB filesystem with 4 KiB left: the upload meets
    ENOSPC while it is received."""
    from tests.service.ingest_helpers import make_ingest_app
    from tests.service.small_fs import MiB, SmallFilesystem

    fs = SmallFilesystem(tmp_path / "small", 8 * MiB)
    try:
        data = bundle(tmp_path)
        assert len(data) > 16 * 1024
        fs.fill_leaving(4 * 1024)
        app = make_ingest_app(database_url, fs.data_dir)
        requested = len(HANDED_OFF)
        with TestClient(app) as client:
            r = post_bundle(client, actors.headers("station"), data)
        assert r.status_code == 507 and "nothing was kept" in r.json()["detail"]
        fs.empty()
        _assert_left_nothing(app, requested)
    finally:
        fs.unmount()


def test_database_error_half_way_leaves_nothing(ingest_app: FastAPI, actors, tmp_path: Path,
                                                monkeypatch) -> None:
    import app.audit.service as audit  # the ingest service imports it at call time

    real = audit.record_event

    def failing_record(db, request, principal, action, outcome, **kw):
        if action == "session.upload" and outcome is Outcome.allowed:
            db.flush()  # every row and file of the session is in place by now...
            raise OperationalError("INSERT INTO audit_events", {}, Exception("server closed "
                                                                             "the connection"))
        return real(db, request, principal, action, outcome, **kw)

    monkeypatch.setattr(audit, "record_event", failing_record)
    requested = len(HANDED_OFF)
    with TestClient(ingest_app, raise_server_exceptions=False) as client:
        r = post_bundle(client, actors.headers("station"), bundle(tmp_path))
    assert r.status_code == 500 and r.headers["content-type"].startswith("application/problem")
    _assert_left_nothing(ingest_app, requested)


def test_commit_failure_leaves_nothing(ingest_app: FastAPI, actors, tmp_path: Path,
                                       monkeypatch) -> None:
    from sqlalchemy.orm import Session

    from app.core.db import awaits_rollback

    real_commit = Session.commit

    def commit_fails(self):
        # only the upload's transaction: the one that registered a clean-up on rollback
        if awaits_rollback(self):
            raise OperationalError("COMMIT", {}, Exception("connection lost at commit"))
        return real_commit(self)

    monkeypatch.setattr(Session, "commit", commit_fails)
    requested = len(HANDED_OFF)
    with TestClient(ingest_app, raise_server_exceptions=False) as client:
        r = post_bundle(client, actors.headers("station"), bundle(tmp_path))
    assert r.status_code == 500 and r.headers["content-type"].startswith("application/problem")
    monkeypatch.setattr(Session, "commit", real_commit)
    _assert_left_nothing(ingest_app, requested)


READ_EXPECTED = {"station": 200, "other_station": 404, "clinician": 200,
                 "clinician_other_site": 404, "researcher": 403, "admin": 403, "none": 401,
                 "expired": 401}


def test_who_reads_a_session_and_every_read_is_audited(
        ingest_app: FastAPI, ingest_client: TestClient, actors, tmp_path: Path) -> None:
    r = post_bundle(ingest_client, actors.headers("station"), bundle(tmp_path))
    session_id = r.json()["id"]
    for who, status in READ_EXPECTED.items():
        got = ingest_client.get(f"/api/v1/sessions/{session_id}", headers=actors.headers(who))
        assert got.status_code == status, (who, got.text)
        if status == 200:
            view = got.json()
            assert view["status"] == "queued" and view["stage"] is None
            assert view["acquired_on"] == "2026-12-01"
            assert view["patient_external_id"] is not None and view["acquired_at"]
    missing = "00000000-0000-0000-0000-000000000000"
    assert ingest_client.get(f"/api/v1/sessions/{missing}",
                             headers=actors.headers("clinician")).status_code == 404
    with ingest_app.state.sessionmaker() as s:
        events = s.scalars(select(AuditEvent).where(AuditEvent.action == "session.read")).all()
    outcomes = sorted(e.outcome.value for e in events)
    assert outcomes.count("allowed") == 2
    assert outcomes.count("not_found") == 3  # other station, other site's clinician, missing id
    assert outcomes.count("denied") == 4  # admin, researcher (roles), no credentials, expired


def _lock_waiters(engine) -> int:
    """Backends of this database waiting for a lock another transaction holds."""
    from sqlalchemy import text

    with engine.connect() as conn:
        return conn.scalar(text("SELECT count(*) FROM pg_stat_activity WHERE "
                                "datname = current_database() AND wait_event_type = 'Lock'"))


@pytest.mark.parametrize("database_url", [pytest.param("postgresql", marks=pytest.mark.postgres)],
                         indirect=True)
@pytest.mark.slow  # 1.2 s on the idle machine (fast tier: under 1 s a test)
def test_a_parallel_duplicate_caught_by_the_unique_constraint_is_a_duplicate(
        ingest_app: FastAPI, actors, tmp_path: Path) -> None:
    """Two uploads of one bundle at once: the second one's duplicate check runs while the
    first is not yet committed, so its insert waits on ``bundle_sha256``'s unique index
    and fails once the first commits; it answers the first one's session."""
    import threading
    import time

    from app.core.db import session_scope
    from app.ingest.service import ingest_bundle
    from app.models import Station

    archive = tmp_path / "b.zip"
    archive.write_bytes(bundle(tmp_path))
    factory, settings = ingest_app.state.sessionmaker, ingest_app.state.settings
    second: dict[str, object] = {}

    def upload_again() -> None:
        try:
            with session_scope(factory) as db:
                station = db.get(Station, actors.station.id)
                assert station is not None
                session, duplicate = ingest_bundle(db, station, archive, settings=settings)
                second.update(id=session.id, duplicate=duplicate)
        except BaseException as exc:  # reported by the main thread
            second["error"] = exc

    with session_scope(factory) as db:
        station = db.get(Station, actors.station.id)
        assert station is not None
        first, duplicate = ingest_bundle(db, station, archive, settings=settings)
        assert not duplicate
        files = data_files(settings.data_dir)
        racer = threading.Thread(target=upload_again)
        racer.start()
        deadline = time.monotonic() + 60
        while _lock_waiters(ingest_app.state.engine) == 0:  # the second insert waits on ours
            assert racer.is_alive() and time.monotonic() < deadline, second
            time.sleep(0.05)
    racer.join(60)
    assert not racer.is_alive() and "error" not in second, second
    assert second == {"id": first.id, "duplicate": True}
    with session_scope(factory) as db:
        assert row_counts(db) == {"patients": 1, "sessions": 1, "stored_files": 5}
        events = db.scalars(select(AuditEvent).where(AuditEvent.action == "session.upload")
                            .order_by(AuditEvent.at)).all()
    assert [e.detail for e in events][-1] == "duplicate upload: same recording (parallel upload)"
    assert data_files(settings.data_dir) == files
