"""Two API replicas as separate hosts behind a real HAProxy, on PostgreSQL and a real S3
server (SeaweedFS, auth on).

Each replica is a ``tremor serve`` process in a mount namespace of its own
(``unshare -m``) whose data folder is a private tmpfs: a file one replica wrote where
the other would need it is invisible to the other, so a hidden shared file fails the
test. HAProxy spreads the tus PATCHes round-robin over both; one replica is killed
(SIGKILL) in the middle of a PATCH and the station resumes through the proxy on the
other, to the identical bundle.

Then, behind the same proxy, the object store is stopped in the middle of a second upload:
the PATCH through the proxy and a one-request upload answer 503 with ``Retry-After``,
no row and no scratch file is left half-stored (each replica's private folder is read
from inside its namespace), and once the store is back the station resumes through the
proxy at the offset the database holds.

Not covered here: the worker host killed mid-analysis on this layout (the lease and
re-delivery are tested in ``tests/pipeline/test_workers.py`` against a local store).
"""
from __future__ import annotations

import base64
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path, PurePath
from urllib.parse import urlsplit

import pytest

from app.pipeline.bundle import StoredEntry, materialise_bundle
from app.store.scratch import is_process_lock
from tests.conftest import require_service
from tests.proxy import free_port, start_haproxy, wait_port
from tests.service.ingest_helpers import pack, partial_patch, phantom_bundle_dir

pytestmark = [pytest.mark.postgres, pytest.mark.slow]

TUS = {"Tus-Resumable": "1.0.0"}
#: Seconds any one process of this test may live (killed by ``timeout -k`` after).
LIFETIME_S = 600


class Replica:
    """``tremor serve`` in its own mount namespace, its data folder a private tmpfs."""

    def __init__(self, name: str, root: Path, env: dict[str, str]):
        self.name, self.port = name, free_port()
        self.data = root / name
        self.data.mkdir(parents=True)
        self.log = root / f"{name}.log"
        tremor = str(Path(sys.executable).parent / "tremor")
        script = 'mount -t tmpfs -o size=256m,mode=0700 tmpfs "$0" && exec "$@"'
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen(
                ["timeout", "-k", "5", str(LIFETIME_S), "unshare", "-m", "--propagation",
                 "private", "sh", "-c", script, str(self.data), tremor, "serve", "--host",
                 "127.0.0.1", "--port", str(self.port)],
                env=env | {"TREMOR_DATA_DIR": str(self.data)}, stdout=out,
                stderr=subprocess.STDOUT, start_new_session=True)
        wait_port(self.port, self.proc, self.log)

    def kill(self) -> None:
        """SIGKILL, as a host that loses power: no shutdown hook runs."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=20)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.kill()

    def serving_a_request(self) -> bool:
        """An established client connection to this replica's port (a PATCH in flight)."""
        out = subprocess.run(["ss", "-Htn", "state", "established", f"sport = :{self.port}"],
                             capture_output=True, text=True).stdout
        return bool(out.strip())

    def files(self) -> list[str]:
        """Every file in this host's private data folder, listed from inside its namespace."""
        import psutil

        host = psutil.Process(self.proc.pid).children(recursive=True)[0].pid
        out = subprocess.run(["nsenter", "-t", str(host), "-m", "find", str(self.data),
                              "-type", "f"], capture_output=True, text=True, check=True)
        return sorted(f for f in out.stdout.split() if not is_process_lock(PurePath(f)))

    def requests_served(self, method: str) -> int:
        return self.log.read_text(errors="replace").count(f'"{method} /api/v1/uploads/')


def _station(database_url: str) -> str:
    from app.core.db import make_engine, make_sessionmaker, session_scope
    from app.core.security import hash_station_key
    from app.models import Site, Station

    key = f"tsk_multihost{uuid.uuid4().hex}"
    engine = make_engine(database_url)
    with session_scope(make_sessionmaker(engine)) as s:
        site = Site(name="Multi-host clinic")
        s.add_all([site, Station(name="mh", station_id="station-a-1", site=site,
                                 key_hash=hash_station_key(key), key_prefix=key[:12])])
    engine.dispose()
    return key


def test_a_replica_killed_mid_upload_loses_nothing_and_the_other_finishes(
        throwaway_postgres, s3_server, broker_url: str, tmp_path: Path) -> None:
    import requests

    from app.core.migrate import upgrade_head
    from tests.service.support import TEST_RESEARCH_KEY, TEST_SECRET

    for tool in ("haproxy", "unshare", "ss", "nsenter"):
        if shutil.which(tool) is None:
            require_service(tool, "not installed (Debian: haproxy, util-linux, iproute2)")
    if os.geteuid() != 0:
        require_service("mount namespaces", "unshare -m and mount need root")
    database_url = throwaway_postgres()
    upgrade_head(database_url)
    key = _station(database_url)
    prefix = f"multihost-{uuid.uuid4().hex[:8]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TREMOR_")} | {
        "TREMOR_ENV": "test", "TREMOR_DATABASE_URL": database_url,
        "TREMOR_SECRET_KEY": TEST_SECRET, "TREMOR_RESEARCH_KEY": TEST_RESEARCH_KEY,
        # a broker: the replicas only queue sessions (no in-process analysis)
        "TREMOR_BROKER_URL": broker_url,
        **{f"TREMOR_{k.upper()}": v for k, v in s3_server.settings_env("tremor", prefix).items()},
    }
    bundle = pack(phantom_bundle_dir(tmp_path / "bundle"))
    sha = hashlib.sha256(bundle).hexdigest()
    root = tmp_path / "hosts"
    replicas: list[Replica] = []
    proxy = None
    try:
        replicas = [Replica(f"api-{i}", root, env) for i in (1, 2)]
        proxy, port = start_haproxy(root, {r.name: r.port for r in replicas},
                                    lifetime_s=LIFETIME_S)
        base = f"http://127.0.0.1:{port}"
        st = {"Authorization": f"Bearer {key}"}
        http = requests.Session()
        r = http.post(base + "/api/v1/uploads/", timeout=30,
                      headers=st | TUS | {"Upload-Length": str(len(bundle))})
        assert r.status_code == 201, r.text
        path = urlsplit(r.headers["Location"]).path
        chunk = len(bundle) // 8 + 1
        offset = 0
        for _ in range(3):  # round-robin: both replicas take PATCHes
            piece = bundle[offset:offset + chunk]
            r = http.patch(base + path, data=piece, timeout=30, headers=st | TUS | {
                "Upload-Offset": str(offset), "Content-Type": "application/offset+octet-stream",
                "Upload-Checksum": "sha256 " + base64.b64encode(
                    hashlib.sha256(piece).digest()).decode()})
            assert r.status_code == 204, r.text
            offset += len(piece)
        # a PATCH in flight; the replica serving it loses power
        part = bundle[offset:offset + chunk]
        sock = partial_patch(base, path, st, offset, part, len(part) // 2)
        deadline = time.monotonic() + 10
        victim = None
        while victim is None and time.monotonic() < deadline:
            victim = next((rep for rep in replicas if rep.serving_a_request()), None)
            time.sleep(0.05)
        assert victim is not None, "no replica is serving the PATCH"
        victim.kill()
        sock.close()
        survivor = next(rep for rep in replicas if rep is not victim)
        time.sleep(1.0)  # the proxy's health check marks the victim down
        # the station resumes through the proxy from the offset the database holds
        head = http.head(base + path, headers=st | TUS, timeout=30)
        assert head.status_code == 200, head.text
        offset = int(head.headers["Upload-Offset"])
        assert offset >= 3 * chunk  # every acknowledged byte kept
        while offset < len(bundle):
            piece = bundle[offset:offset + chunk]
            r = http.patch(base + path, data=piece, timeout=60, headers=st | TUS | {
                "Upload-Offset": str(offset), "Content-Type": "application/offset+octet-stream"})
            assert r.status_code == 204, r.text
            offset += len(piece)
        assert r.headers["Tremor-Bundle-Sha256"] == sha  # the identical archive
        assert r.headers["Tremor-Session-Status"] == "queued"
        session_id = r.headers["Tremor-Session-Id"]
        served = {rep.name: rep.requests_served("PATCH") for rep in replicas}
        assert all(n >= 1 for n in served.values()), served
        assert survivor.proc.poll() is None

        _store_stopped_through_the_proxy(http, base, st, s3_server, prefix, [survivor],
                                         database_url, tmp_path)
    finally:
        if proxy is not None:
            os.killpg(proxy.pid, signal.SIGTERM)
            proxy.wait(timeout=20)
        for rep in replicas:
            rep.stop()
    # the replicas' folders were private: nothing of theirs is visible from here
    assert all(list(rep.data.iterdir()) == [] for rep in replicas)
    # a third host (this process) fetches the stored bundle from the bucket, verified
    from sqlalchemy import select

    from app.core.db import make_engine, make_sessionmaker
    from app.models import StoredFile
    from app.store.s3 import S3Store
    from tests.s3server import ACCESS_KEY, SECRET_KEY

    engine = make_engine(database_url)
    with make_sessionmaker(engine)() as db:
        rows = db.execute(select(StoredFile.role, StoredFile.sha256, StoredFile.size_bytes)
                          .where(StoredFile.session_id == uuid.UUID(session_id))).all()
    engine.dispose()
    store = S3Store("tremor", prefix, endpoint_url=s3_server.endpoint,
                    access_key_id=ACCESS_KEY, secret_access_key=SECRET_KEY)
    out = materialise_bundle(store, [StoredEntry(*row) for row in rows], tmp_path / "w")
    assert {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} == {
        row.role for row in rows}


def _row_counts(database_url: str) -> dict[str, int]:
    from app.core.db import make_engine, make_sessionmaker
    from tests.service.ingest_helpers import row_counts

    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as db:
            return row_counts(db)
    finally:
        engine.dispose()


def _keys(s3_server, prefix: str) -> list[str]:
    page = s3_server.client().list_objects_v2(Bucket="tremor", Prefix=prefix + "/")
    assert not page.get("IsTruncated")
    return sorted(item["Key"] for item in page.get("Contents", []))


def _store_stopped_through_the_proxy(http, base: str, st: dict, s3_server, prefix: str,
                                     replicas: list[Replica], database_url: str,
                                     tmp_path: Path) -> None:
    """The object store stopped mid-upload: 503 + Retry-After through the proxy, nothing
    half-stored on any live host, and the upload resumes through the proxy once it returns."""
    bundle = pack(phantom_bundle_dir(tmp_path / "bundle-2", external_id="MRN-0043", seed=1))
    r = http.post(base + "/api/v1/uploads/", timeout=30,
                  headers=st | TUS | {"Upload-Length": str(len(bundle))})
    assert r.status_code == 201, r.text
    path = urlsplit(r.headers["Location"]).path
    half = len(bundle) // 2
    octets = {"Content-Type": "application/offset+octet-stream"}
    r = http.patch(base + path, data=bundle[:half], timeout=30,
                   headers=st | TUS | octets | {"Upload-Offset": "0"})
    assert r.status_code == 204, r.text
    before, keys = _row_counts(database_url), _keys(s3_server, prefix)
    s3_server.stop()
    try:
        rest = bundle[half:]
        checksum = {"Upload-Checksum": "sha256 " + base64.b64encode(
            hashlib.sha256(rest).digest()).decode()}
        for extra in ({}, checksum):  # cut into segments; streamed into one part
            r = http.patch(base + path, data=rest, timeout=60,
                           headers=st | TUS | octets | extra | {"Upload-Offset": str(half)})
            assert r.status_code == 503, r.text
            assert int(r.headers["Retry-After"]) > 0
            assert "object store is unavailable" in r.json()["detail"]
        r = http.post(base + "/api/v1/sessions", headers=st, timeout=60,
                      files={"bundle": ("b.zip", bundle, "application/zip")})
        assert r.status_code == 503 and int(r.headers["Retry-After"]) > 0, r.text
        head = http.head(base + path, headers=st | TUS, timeout=30)
        assert head.headers["Upload-Offset"] == str(half)
        assert _row_counts(database_url) == before  # nothing half-stored in the database
        assert all(rep.files() == [] for rep in replicas)  # nor on any host's disk
    finally:
        s3_server.start()
    assert _keys(s3_server, prefix) == keys  # nor in the bucket
    r = http.patch(base + path, data=rest, timeout=60,
                   headers=st | TUS | octets | checksum | {"Upload-Offset": str(half)})
    assert r.status_code == 204, r.text
    assert r.headers["Tremor-Bundle-Sha256"] == hashlib.sha256(bundle).hexdigest()
    assert r.headers["Tremor-Session-Status"] == "queued"
    after = _row_counts(database_url)
    assert after["sessions"] == before["sessions"] + 1, (before, after)
