"""The tus 1.0.0 server: protocol semantics (in-process) and real clients (tuspy and
``tremor upload``) against a uvicorn server on a random loopback port."""
from __future__ import annotations

import base64
import hashlib
import itertools
import time
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select
from tusclient.client import TusClient

from app.client.upload import UploadStateFile, upload_bundle
from app.models import RecordingSession
from tests.service.ingest_helpers import (
    CuttingProxy,
    data_files,
    live_server,
    pack,
    partial_patch,
    phantom_bundle_dir,
    rehash,
    row_counts,
    zip_bytes,
)

TUS = {"Tus-Resumable": "1.0.0"}
OCTETS = {"Content-Type": "application/offset+octet-stream"}


@pytest.fixture(scope="module")
def bundle_zip(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A valid phantom bundle of the test station ``station-a-1``, zipped."""
    return pack(phantom_bundle_dir(tmp_path_factory.mktemp("tus-bundle")))


def _b64sha(data: bytes, algorithm: str = "sha256") -> str:
    return f"{algorithm} " + base64.b64encode(hashlib.new(algorithm, data).digest()).decode()


def _create(ingest_client: TestClient, headers: dict, length: int, **extra) -> str:
    r = ingest_client.post("/api/v1/uploads/",
                           headers=headers | TUS | {"Upload-Length": str(length)} | extra)
    assert r.status_code == 201, r.text
    assert r.headers["Tus-Resumable"] == "1.0.0"
    return r.headers["Location"]


def test_options_advertise_the_server(ingest_client: TestClient) -> None:
    r = ingest_client.options("/api/v1/uploads/")
    assert r.status_code == 204
    assert r.headers["Tus-Version"] == "1.0.0"
    assert set(r.headers["Tus-Extension"].split(",")) == {"creation", "termination", "checksum",
                                                          "expiration"}
    assert "sha256" in r.headers["Tus-Checksum-Algorithm"].split(",")
    assert int(r.headers["Tus-Max-Size"]) == 64 << 20


@pytest.mark.slow  # 1.4 s on the idle machine (fast tier: under 1 s a test)
def test_core_creation_checksum_and_termination_semantics(ingest_client: TestClient,
                                                          actors) -> None:
    st = actors.headers("station")
    body = b"0123456789" * 100
    # creation: Tus-Resumable required (412), Upload-Length required, bounded
    r = ingest_client.post("/api/v1/uploads/", headers=st | {"Upload-Length": "10"})
    assert r.status_code == 412 and r.headers["Tus-Version"] == "1.0.0"
    assert ingest_client.post("/api/v1/uploads/", headers=st | TUS).status_code == 400
    assert ingest_client.post("/api/v1/uploads/",
                              headers=st | TUS | {"Upload-Length": str(65 << 20)}
                              ).status_code == 413
    assert ingest_client.post("/api/v1/uploads/", headers=st | TUS | {"Upload-Length": "5",
                   "Upload-Metadata": "filename not-base64!"}).status_code == 400
    loc = _create(ingest_client, st, len(body), **{"Upload-Metadata": "filename YS56aXA=,empty"})
    head = ingest_client.head(loc, headers=st | TUS)
    assert head.status_code == 200 and head.headers["Upload-Offset"] == "0"
    assert head.headers["Upload-Length"] == str(len(body))
    assert head.headers["Upload-Metadata"] == "filename YS56aXA=,empty"
    assert head.headers["Cache-Control"] == "no-store"

    def patch(offset: int, data: bytes, **extra):
        return ingest_client.patch(loc, content=data, headers=st | TUS | OCTETS |
                        {"Upload-Offset": str(offset)} | extra)

    assert ingest_client.patch(loc, content=b"x", headers=st | TUS | {"Upload-Offset": "0",
                    "Content-Type": "application/json"}).status_code == 415
    r = patch(0, body[:300], **{"Upload-Checksum": _b64sha(body[:300])})
    assert r.status_code == 204 and r.headers["Upload-Offset"] == "300"
    r = patch(0, body[300:400])  # wrong offset
    assert r.status_code == 409 and r.headers["Upload-Offset"] == "300"
    r = patch(300, body[300:400], **{"Upload-Checksum": _b64sha(b"something else")})
    assert r.status_code == 460
    # the chunk was discarded
    assert ingest_client.head(loc, headers=st | TUS).headers["Upload-Offset"] == "300"
    assert patch(300, body[300:400], **{"Upload-Checksum": "crc32 AAAA"}).status_code == 400
    r = patch(300, body[300:400], **{"Upload-Checksum": _b64sha(body[300:400], "sha1")})
    assert r.status_code == 204 and r.headers["Upload-Offset"] == "400"
    assert patch(400, body[400:] + b"extra").status_code == 413  # past Upload-Length
    assert ingest_client.head(loc, headers=st | TUS).headers["Upload-Offset"] == "400"
    # another station's upload does not exist for this one; unknown ids neither
    other = actors.headers("other_station")
    assert ingest_client.head(loc, headers=other | TUS).status_code == 404
    assert ingest_client.patch(loc, content=b"",
                               headers=other | TUS | OCTETS | {"Upload-Offset": "400"}
                               ).status_code == 404
    assert ingest_client.head("/api/v1/uploads/" + "0" * 32, headers=st | TUS).status_code == 404
    assert ingest_client.head("/api/v1/uploads/../../etc", headers=st | TUS).status_code == 404
    # users are not uploaders
    assert ingest_client.head(loc, headers=actors.headers("clinician") | TUS).status_code == 403
    assert ingest_client.head(loc, headers=TUS).status_code == 401
    # termination
    assert ingest_client.delete(loc, headers=other | TUS).status_code == 404
    assert ingest_client.delete(loc, headers=st | TUS).status_code == 204
    assert ingest_client.head(loc, headers=st | TUS).status_code == 404


def test_last_byte_of_a_bad_bundle_answers_422_with_every_problem(
        ingest_app: FastAPI, ingest_client: TestClient, actors) -> None:
    st = actors.headers("station")
    data = zip_bytes([("manifest.json", b"{}"), ("/abs", b"x"), ("../up", b"y")])
    loc = _create(ingest_client, st, len(data))
    r = ingest_client.patch(loc, content=data, headers=st | TUS | OCTETS | {"Upload-Offset": "0"})
    assert r.status_code == 422 and r.headers["Tremor-Session-Status"] == "rejected"
    assert {e["path"] for e in r.json()["errors"]} == {"/abs", "../up"}
    status = ingest_client.get(loc, headers=st | TUS).json()
    assert status["complete"] and status["session_id"] is None
    assert status["sha256"] == hashlib.sha256(data).hexdigest()
    with ingest_app.state.sessionmaker() as s:
        assert row_counts(s) == {"patients": 0, "sessions": 0, "stored_files": 0}
    assert data_files(ingest_app.state.settings.data_dir) == []


def _session_count(app: FastAPI) -> int:
    with app.state.sessionmaker() as s:
        return len(s.scalars(select(RecordingSession)).all())


@pytest.mark.slow  # 1.3 s on the idle machine (fast tier: under 1 s a test)
def test_tuspy_uploads_a_bundle_to_a_live_server(
        ingest_app: FastAPI, actors, bundle_zip: bytes, tmp_path: Path) -> None:
    archive = tmp_path / "bundle.zip"
    archive.write_bytes(bundle_zip)
    sha = hashlib.sha256(bundle_zip).hexdigest()
    with live_server(ingest_app) as base:
        client = TusClient(base + "/api/v1/uploads/", headers=actors.headers("station"))
        uploader = client.uploader(str(archive), chunk_size=40_000, upload_checksum=True,
                                   metadata={"filename": "bundle.zip"})
        uploader.upload()
        final = uploader.request.response_headers
        assert final["tremor-session-status"] == "queued"
        assert final["tremor-bundle-sha256"] == sha
        session_id = final["tremor-session-id"]
        import requests
        head = requests.head(uploader.url, headers=actors.headers("station") | TUS, timeout=10)
        assert head.headers["Tremor-Session-Id"] == session_id
        got = requests.get(f"{base}/api/v1/sessions/{session_id}",
                           headers=actors.headers("station"), timeout=10).json()
        assert got["bundle_sha256"] == sha and got["status"] == "queued"
    assert _session_count(ingest_app) == 1


def _kept_offset(base: str, location: str, headers: dict, timeout_s: float = 20.0) -> int:
    """The offset the server keeps once it has handled a dropped PATCH: its parts are
    committed when the request ends, so wait until HEAD answers some bytes kept."""
    import requests

    deadline = time.monotonic() + timeout_s
    while True:
        head = requests.head(base + location, headers=headers | TUS, timeout=10)
        offset = int(head.headers["Upload-Offset"])
        if offset > 0:
            return offset
        assert time.monotonic() < deadline, "the server kept nothing of the dropped PATCH"
        time.sleep(0.05)


def _cut_patch(base: str, path: str, headers: dict, offset: int, data: bytes, send: int) -> None:
    """A PATCH that announces ``len(data)`` bytes, sends ``send`` of them and drops."""
    sock = partial_patch(base, path, headers, offset, data, send)
    time.sleep(0.3)
    sock.close()


@pytest.fixture(scope="module")
def bundle_tar_gz(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A valid phantom bundle of the test station ``station-a-1``, as a tar.gz."""
    return pack(phantom_bundle_dir(tmp_path_factory.mktemp("tus-tar-gz")), "tar.gz")


@pytest.mark.parametrize("kind", ["zip", "tar", "tar.gz"])
@pytest.mark.slow  # 1.2 s on the idle machine (fast tier: under 1 s a test)
def test_upload_cut_off_halfway_resumes_to_the_identical_bundle(
        ingest_app: FastAPI, actors, tmp_path: Path, kind: str, request) -> None:
    """Cut inside the large payload member (tar), or anywhere (zip, tar.gz). A zip is
    assembled before it is extracted, a tar or tar.gz extracted as its parts are read:
    each across the 1 MiB parts of the resumed upload."""
    import requests

    if kind in ("zip", "tar.gz"):
        bundle = request.getfixturevalue("bundle_zip" if kind == "zip" else "bundle_tar_gz")
        cut = len(bundle) // 2
    else:
        bundle, (start, size) = request.getfixturevalue("bundle_tar")
        cut = start + size // 2
    st = actors.headers("station")
    sha = hashlib.sha256(bundle).hexdigest()
    with live_server(ingest_app) as base:
        r = requests.post(base + "/api/v1/uploads/", timeout=10,
                          headers=st | TUS | {"Upload-Length": str(len(bundle))})
        url = base + r.headers["Location"]
        _cut_patch(base, r.headers["Location"], st, 0, bundle, cut)
        offset = _kept_offset(base, r.headers["Location"], st)
        assert offset <= cut
        # resume with tuspy from the server's offset
        archive = tmp_path / "bundle.zip"
        archive.write_bytes(bundle)
        uploader = TusClient(base + "/api/v1/uploads/", headers=st).uploader(
            str(archive), url=url, chunk_size=1 << 20, upload_checksum=True)
        assert uploader.offset == offset
        uploader.upload()
        assert uploader.request.response_headers["tremor-bundle-sha256"] == sha
        status = requests.get(url, headers=st | TUS, timeout=10).json()
    assert status["sha256"] == sha and status["session_status"] == "queued"
    assert _session_count(ingest_app) == 1


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_tremor_upload_survives_a_dropped_connection_and_a_rerun_is_a_duplicate(
        ingest_app: FastAPI, actors, bundle_zip: bytes, tmp_path: Path) -> None:
    archive = tmp_path / "bundle.zip"
    archive.write_bytes(bundle_zip)
    sha = hashlib.sha256(bundle_zip).hexdigest()
    state = tmp_path / "state.json"
    with live_server(ingest_app) as base:
        proxy = CuttingProxy(int(base.rsplit(":", 1)[1]), cut_after_bytes=len(bundle_zip) // 2)
        try:
            result = upload_bundle(archive, f"http://127.0.0.1:{proxy.port}", actors.station_key,
                                   chunk_bytes=64 << 10, state_file=state, backoff_s=0.05,
                                   progress=False)
        finally:
            proxy.close()
        assert proxy.cuts == 1
        assert result.sha256 == sha and not result.duplicate and result.status == "queued"
        assert UploadStateFile.load(state).entries == {}  # finished: forgotten
        again = upload_bundle(archive, base, actors.station_key, state_file=state,
                              progress=False)
    assert again.duplicate and again.session_id == result.session_id
    assert _session_count(ingest_app) == 1


def test_tremor_upload_resumes_from_its_state_file(
        ingest_app: FastAPI, actors, bundle_zip: bytes, tmp_path: Path) -> None:
    """A previous run died after half the bytes: the next run continues that upload."""
    archive = tmp_path / "bundle.zip"
    archive.write_bytes(bundle_zip)
    sha = hashlib.sha256(bundle_zip).hexdigest()
    state = UploadStateFile.load(tmp_path / "state.json")
    with live_server(ingest_app) as base:
        uploader = TusClient(base + "/api/v1/uploads/", headers=actors.headers("station")
                             ).uploader(str(archive), chunk_size=1 << 14)
        uploader.upload(stop_at=len(bundle_zip) // 2)
        half = uploader.offset
        state.set(sha, uploader.url)
        seen: list[int] = []
        import requests
        real_patch = requests.patch

        def counting_patch(url, *args, **kwargs):
            seen.append(int({k.lower(): v for k, v in kwargs["headers"].items()}["upload-offset"]))
            return real_patch(url, *args, **kwargs)

        requests.patch = counting_patch
        try:
            result = upload_bundle(archive, base, actors.station_key, state_file=state.path,
                                   progress=False)
        finally:
            requests.patch = real_patch
    assert seen and seen[0] == half  # resumed, not restarted
    assert result.sha256 == sha and _session_count(ingest_app) == 1


def test_two_patches_racing_at_one_offset_one_wins_the_other_is_told_409(
        ingest_app: FastAPI, actors, bundle_zip: bytes) -> None:
    """No lock: a PATCH commits its parts only if the offset is still the one it started
    at, so of two PATCHes at one offset (a client retrying while its first attempt is
    still being received, perhaps by another replica) one wins, the other gets 409."""
    import http.client

    import requests

    st = actors.headers("station")
    half = len(bundle_zip) // 2
    with live_server(ingest_app) as base:
        r = requests.post(base + "/api/v1/uploads/", timeout=10,
                          headers=st | TUS | {"Upload-Length": str(len(bundle_zip))})
        loc = r.headers["Location"]
        host, port = urlsplit(base).hostname, urlsplit(base).port
        slow = http.client.HTTPConnection(host, port, timeout=30)
        slow.putrequest("PATCH", loc)
        for k, v in (st | TUS | OCTETS | {"Upload-Offset": "0",
                                            "Content-Length": str(half)}).items():
            slow.putheader(k, v)
        slow.endheaders()
        slow.send(bundle_zip[:100])  # the first attempt is still arriving ...
        time.sleep(0.2)
        fast = requests.patch(base + loc, data=bundle_zip[:half], timeout=10,
                              headers=st | TUS | OCTETS | {"Upload-Offset": "0"})
        assert fast.status_code == 204 and fast.headers["Upload-Offset"] == str(half)
        slow.send(bundle_zip[100:half])  # ... and ends after the second one committed
        late = slow.getresponse()
        assert late.status == 409 and late.getheader("Upload-Offset") == str(half)
        slow.close()
        r = requests.patch(base + loc, data=bundle_zip[half:], timeout=30,
                           headers=st | TUS | OCTETS | {"Upload-Offset": str(half)})
        assert r.status_code == 204, r.text
    assert r.headers["Tremor-Bundle-Sha256"] == hashlib.sha256(bundle_zip).hexdigest()
    assert _session_count(ingest_app) == 1
    assert data_files(ingest_app.state.settings.data_dir, include_uploads=True) == sorted(
        data_files(ingest_app.state.settings.data_dir))  # no part left behind


def test_tremor_upload_command_packs_a_directory_and_prints_the_session(
        ingest_app: FastAPI, actors, tmp_path: Path, capsys) -> None:
    import json

    from app.analysis.io.bundle_writer import pack_bundle
    from app.cli import main
    from tests.analysis.bundle_factory import make_bundle

    root = make_bundle(tmp_path / "bundle", station_id="station-a-1")
    # a directory is packed as a plain tar by default, deterministically
    expected_sha = hashlib.sha256(pack_bundle(root, tmp_path / "ref.tar", "tar").read_bytes()
                                  ).hexdigest()
    state = tmp_path / "state.json"
    with live_server(ingest_app) as base:
        code = main(["upload", str(root), "--url", base, "--key", actors.station_key,
                     "--chunk-mb", "0.05", "--state-file", str(state), "--no-progress", "--json"])
        out = json.loads(capsys.readouterr().out)
        assert code == 0 and out["sha256"] == expected_sha and out["duplicate"] is False
        bad = make_bundle(tmp_path / "bad", station_id="station-a-1", drop_joints={"WristRight"})
        code = main(["upload", str(bad), "--url", base, "--key", actors.station_key,
                     "--state-file", str(state), "--no-progress"])
        err = capsys.readouterr().err
    assert code == 2 and "kinect/body.csv" in err and "WristRight" in err
    assert _session_count(ingest_app) == 1


def test_uploads_expire_and_are_purged(ingest_app: FastAPI, ingest_client: TestClient,
                                       actors) -> None:
    from datetime import timedelta
    from email.utils import parsedate_to_datetime

    from sqlalchemy import update

    from app.ingest.tus.state import UPLOAD_EXPIRY
    from app.models import Upload, utcnow

    st = actors.headers("station")
    loc = _create(ingest_client, st, 10)
    head = ingest_client.head(loc, headers=st | TUS)
    expires = parsedate_to_datetime(head.headers["Upload-Expires"])
    assert abs((expires - utcnow()) - UPLOAD_EXPIRY).total_seconds() < 60
    upload_id = loc.rsplit("/", 1)[1]
    with ingest_app.state.sessionmaker() as db:
        db.execute(update(Upload).where(Upload.id == upload_id)
                   .values(expires_at=utcnow() - timedelta(seconds=1)))
        db.commit()
    assert ingest_client.head(loc, headers=st | TUS).status_code == 410
    _create(ingest_client, st, 10)  # a creation purges what expired
    assert ingest_client.head(loc, headers=st | TUS).status_code == 404
    with ingest_app.state.sessionmaker() as db:
        assert db.get(Upload, upload_id) is None


def test_creation_announcing_a_known_sha256_is_born_finished(
        ingest_app: FastAPI, actors, bundle_zip: bytes, tmp_path: Path) -> None:
    import requests

    archive = tmp_path / "bundle.zip"
    archive.write_bytes(bundle_zip)
    with live_server(ingest_app) as base:
        first = upload_bundle(archive, base, actors.station_key, state_file=tmp_path / "s.json",
                              progress=False)
        sent: list[int] = []
        real_patch = requests.patch
        requests.patch = lambda *a, **k: sent.append(1) or real_patch(*a, **k)
        try:
            again = upload_bundle(archive, base, actors.station_key,
                                  state_file=tmp_path / "s.json", progress=False)
        finally:
            requests.patch = real_patch
        # another station announcing the same sha256 is not told anything
        r = requests.post(base + "/api/v1/uploads/", timeout=10, headers=actors.headers(
            "other_station") | TUS | {"Upload-Length": str(len(bundle_zip)),
                                      "Upload-Metadata": "sha256 " + __import__("base64")
                                      .b64encode(first.sha256.encode()).decode()})
        assert r.status_code == 201 and r.headers["Upload-Offset"] == "0"
        assert "Tremor-Session-Id" not in r.headers
    assert again.duplicate and again.session_id == first.session_id and sent == []
    assert _session_count(ingest_app) == 1


@pytest.fixture
def small_fs(tmp_path: Path):
    from tests.service.small_fs import MiB, SmallFilesystem

    fs = SmallFilesystem(tmp_path / "small", 8 * MiB)
    yield fs
    fs.unmount()


def test_disk_full_during_a_chunk_answers_507_and_the_upload_resumes(
        database_url, clean_db, actors, small_fs) -> None:
    """The data folder on a real 8 MiB filesystem, filled to the last byte after the first
    chunk: the second chunk is discarded with 507, and once space is free again the
    upload resumes from the offset it had."""
    from tests.service.ingest_helpers import make_ingest_app

    st = actors.headers("station")
    body = bytes(range(256)) * 8
    with TestClient(make_ingest_app(database_url, small_fs.data_dir)) as ingest_client:
        loc = _create(ingest_client, st, len(body))
        assert ingest_client.patch(loc, content=body[:1000], headers=st | TUS | OCTETS |
                                   {"Upload-Offset": "0"}).status_code == 204
        small_fs.fill()
        r = ingest_client.patch(loc, content=body[1000:], headers=st | TUS | OCTETS |
                                {"Upload-Offset": "1000"})
        assert r.status_code == 507 and "chunk was discarded" in r.json()["detail"]
        assert r.headers["Upload-Offset"] == "1000"
        assert ingest_client.head(loc, headers=st | TUS).headers["Upload-Offset"] == "1000"
        small_fs.empty()
        r = ingest_client.patch(loc, content=body[1000:1500], headers=st | TUS | OCTETS |
                                {"Upload-Offset": "1000"})
        assert r.status_code == 204 and r.headers["Upload-Offset"] == "1500"


# -- an upload's state in the database, its bytes as parts in the object store --------

PAYLOAD_BYTES = 700_000  # several parts of the smallest segment size used below


@pytest.fixture(scope="module")
def bundle_tar(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, tuple[int, int]]:
    """A valid phantom bundle with a large incompressible depth payload, as a plain tar,
    and the payload's data range in it."""
    import io
    import os
    import tarfile

    root = phantom_bundle_dir(tmp_path_factory.mktemp("tus-tar"))
    (root / "kinect" / "depth").mkdir(parents=True, exist_ok=True)
    (root / "kinect" / "depth" / "payload.bin").write_bytes(os.urandom(PAYLOAD_BYTES))
    rehash(root)
    data = pack(root, "tar")
    with tarfile.open(fileobj=io.BytesIO(data)) as tf:
        (member,) = [m for m in tf.getmembers() if m.name.endswith("payload.bin")]
    return data, (member.offset_data, member.size)


def _patch(client: TestClient, loc: str, headers: dict, offset: int, data: bytes,
           checksum: str | None = None):
    extra = {"Upload-Checksum": checksum} if checksum else {}
    return client.patch(loc, content=data, headers=headers | TUS | OCTETS | extra |
                        {"Upload-Offset": str(offset)})


def _parts(app: FastAPI, loc: str) -> list[tuple[int, int]]:
    from sqlalchemy import select as sql_select

    from app.models import UploadPart

    with app.state.sessionmaker() as db:
        return [(p.offset, p.size) for p in db.scalars(
            sql_select(UploadPart).where(UploadPart.upload_id == loc.rsplit("/", 1)[1])
            .order_by(UploadPart.offset))]


def _part_files(app: FastAPI, loc: str) -> list[Path]:
    folder = Path(app.state.settings.data_dir) / "uploads" / loc.rsplit("/", 1)[1]
    return sorted(folder.iterdir()) if folder.is_dir() else []


def _stored_sha(ingest_client: TestClient, headers: dict, loc: str) -> str:
    status = ingest_client.get(loc, headers=headers | TUS).json()
    assert status["session_status"] == "queued", status
    return status["sha256"]


@pytest.mark.slow  # 1.6 s on the idle machine (fast tier: under 1 s a test)
def test_patches_become_parts_any_replica_can_assemble(
        database_url, ingest_app: FastAPI, actors, bundle_tar, monkeypatch) -> None:
    """Two apps on one database and one store, as two API replicas: the PATCHes
    alternate between them; a PATCH without a sha256 checksum is cut into parts of at
    most the segment size, one with it is streamed into one part, each committed with
    its offset; the replica that gets the last byte assembles the identical archive;
    the parts are gone once the session is stored."""
    import app.ingest.tus.upload as tus_upload
    from tests.service.ingest_helpers import make_ingest_app

    monkeypatch.setattr(tus_upload, "SEGMENT_BYTES", 256 << 10)
    data, _ = bundle_tar
    st = actors.headers("station")
    other = make_ingest_app(database_url, ingest_app.state.settings.data_dir)
    with TestClient(ingest_app) as one, TestClient(other) as two:
        loc = _create(one, st, len(data))
        cuts = [0, len(data) * 45 // 100, len(data) * 90 // 100, len(data)]
        assert cuts[1] > 256 << 10  # each PATCH longer than a segment
        for i, (a, b) in enumerate(itertools.pairwise(cuts)):
            client = (one, two)[i % 2]
            streamed = i == 1
            r = _patch(client, loc, st, a, data[a:b], _b64sha(data[a:b]) if streamed else None)
            assert r.status_code == 204, r.text
            if b < len(data):
                assert (two, one)[i % 2].head(loc, headers=st | TUS).headers[
                    "Upload-Offset"] == str(b)
                parts = _parts(ingest_app, loc)
                assert parts[0][0] == 0 and parts[-1][0] + parts[-1][1] == b
                cut = [size for offset, size in parts if offset < cuts[1]]
                assert len(cut) == -(-cuts[1] // (256 << 10)) and max(cut) <= 256 << 10
                if streamed:  # one part, past the segment size
                    assert parts[-1] == (a, b - a)
                assert b"".join(p.read_bytes() for p in _part_files(ingest_app, loc)) == data[:b]
        assert r.headers["Tremor-Bundle-Sha256"] == hashlib.sha256(data).hexdigest()
        assert _stored_sha(two, st, loc) == hashlib.sha256(data).hexdigest()
    assert _part_files(ingest_app, loc) == []


def test_a_chunk_cut_off_keeps_its_bytes_and_a_checksummed_one_keeps_none(
        ingest_app: FastAPI, ingest_client: TestClient, actors, bundle_tar) -> None:
    data, _ = bundle_tar
    st = actors.headers("station")
    loc = _create(ingest_client, st, len(data))
    r = _patch(ingest_client, loc, st, 0, data[:9000], _b64sha(b"not these bytes"))
    assert r.status_code == 460 and _parts(ingest_app, loc) == []
    assert ingest_client.head(loc, headers=st | TUS).headers["Upload-Offset"] == "0"
    r = _patch(ingest_client, loc, st, 0, data)
    assert r.status_code == 204, r.text
    assert _stored_sha(ingest_client, st, loc) == hashlib.sha256(data).hexdigest()


def test_a_tar_upload_terminated_or_rejected_leaves_no_part(
        ingest_app: FastAPI, ingest_client: TestClient, actors, bundle_tar) -> None:
    data, (start, _) = bundle_tar
    st = actors.headers("station")
    loc = _create(ingest_client, st, len(data))
    assert _patch(ingest_client, loc, st, 0, data[:start + 4096]).status_code == 204
    assert _part_files(ingest_app, loc) != []
    assert ingest_client.delete(loc, headers=st | TUS).status_code == 204
    assert _part_files(ingest_app, loc) == [] and _parts(ingest_app, loc) == []
    # a tar whose payload does not match its manifest: rejected at the last byte
    broken = bytearray(data)
    broken[start + 10] ^= 0xFF
    loc = _create(ingest_client, st, len(broken))
    r = _patch(ingest_client, loc, st, 0, bytes(broken))
    assert r.status_code == 422 and "payload.bin" in r.text
    assert _part_files(ingest_app, loc) == []
    again = _patch(ingest_client, loc, st, len(broken), b"")  # answered as the first time
    assert again.status_code == 422 and "payload.bin" in again.text
    assert data_files(ingest_app.state.settings.data_dir) == []


def test_the_client_reads_each_chunk_and_its_digest_ahead_or_on_demand(tmp_path: Path) -> None:
    import os

    from app.client.upload import _ChunkReader

    data = os.urandom(10_000)
    (tmp_path / "a.tar").write_bytes(data)
    chunks = _ChunkReader(tmp_path / "a.tar", len(data), 3000)
    try:
        for offset in (0, 3000, 6000, 9000, 4500, 7500):  # in order (read ahead), then a resume
            body, digest = chunks.take(offset)
            assert body == data[offset:offset + 3000]
            assert digest == hashlib.sha256(body).digest()
    finally:
        chunks.close()


def test_the_same_tar_again_without_its_sha256_announced_is_the_same_session(
        ingest_client: TestClient, ingest_app: FastAPI, actors, bundle_tar) -> None:
    """Its SHA-256, known only once the parts are read back, names the session the first
    upload stored: nothing is stored twice."""
    bundle, _ = bundle_tar
    st = actors.headers("station")
    answers = []
    for _ in range(2):
        loc = _create(ingest_client, st, len(bundle))
        half = len(bundle) // 2
        for start, end in ((0, half), (half, len(bundle))):
            r = ingest_client.patch(loc, content=bundle[start:end], headers=st | TUS | OCTETS | {
                "Upload-Offset": str(start), "Upload-Checksum": _b64sha(bundle[start:end])})
            assert r.status_code == 204, r.text
        answers.append(r.headers)
    sha = hashlib.sha256(bundle).hexdigest()
    assert [a["Tremor-Duplicate"] for a in answers] == ["false", "true"]
    assert answers[0]["Tremor-Session-Id"] == answers[1]["Tremor-Session-Id"]
    assert answers[0]["Tremor-Bundle-Sha256"] == answers[1]["Tremor-Bundle-Sha256"] == sha
    assert _session_count(ingest_app) == 1
