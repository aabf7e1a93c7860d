"""The object store's two backends, the same contract: a local folder and a real S3
server (SeaweedFS, auth on). Content-addressed, verified on write and on read, parts of
uploads, the start-up check's one line, and an unreachable store as ``StoreUnavailable``."""
from __future__ import annotations

import hashlib
import uuid
from pathlib import Path

import pytest

from app.store import (
    CreatedObjects,
    DamagedObject,
    LocalStore,
    MissingObject,
    ObjectStore,
    StoreUnavailable,
    check_store,
)
from app.store.base import object_key
from app.store.s3 import S3Store
from tests.s3server import ACCESS_KEY, SECRET_KEY
from tests.service.support import make_test_settings


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(params=["local", "s3"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> ObjectStore:
    if request.param == "local":
        return LocalStore(tmp_path / "data")
    server = request.getfixturevalue("s3_server")
    return S3Store("tremor", f"t-{uuid.uuid4().hex[:8]}", endpoint_url=server.endpoint,
                   access_key_id=ACCESS_KEY, secret_access_key=SECRET_KEY)


def _unreachable_s3() -> tuple[S3Store, int]:
    """An S3 store on a loopback port nothing listens on (and that port)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return S3Store("tremor", "", endpoint_url=f"http://127.0.0.1:{port}",
                   access_key_id=ACCESS_KEY, secret_access_key=SECRET_KEY, timeout_s=2), port


def _damage(store: ObjectStore, sha256: str, data: bytes) -> None:
    """Replace the stored bytes behind the store's back (a disk or a bucket gone bad)."""
    if isinstance(store, LocalStore):
        store.object_path(sha256).write_bytes(data)
    else:
        assert isinstance(store, S3Store)
        store.client.put_object(Bucket=store.bucket, Key=store.prefix + object_key(sha256),
                                Body=data)


def test_objects_are_content_addressed_and_verified(store: ObjectStore, tmp_path: Path) -> None:
    data = b"tremor " * 10_000
    name = _sha(data)
    created = CreatedObjects(store)
    src = tmp_path / "a.bin"
    src.write_bytes(data)
    assert store.put_file(src, name, created) is True
    assert not src.exists()  # consumed
    assert created.names == [name]
    src.write_bytes(data)
    assert store.put_file(src, name, CreatedObjects(store)) is False  # stored once
    assert store.exists(name)
    assert list(store.objects()) == [(name, len(data))]
    out = tmp_path / "out.bin"
    assert store.get_file(name, out) == len(data)
    assert out.read_bytes() == data

    # verified on write: bytes that do not hash to the name are refused, nothing stored
    other = b"other content"
    src.write_bytes(other + b"!")
    with pytest.raises(DamagedObject):
        store.put_file(src, _sha(other), CreatedObjects(store))
    assert not store.exists(_sha(other))

    # verified on read: a damaged object is reported, and the copy removed
    _damage(store, name, data[:-1] + b"X")
    with pytest.raises(DamagedObject):
        store.get_file(name, tmp_path / "damaged.bin")
    assert not (tmp_path / "damaged.bin").exists()
    with pytest.raises(MissingObject):
        store.get_file(_sha(b"never stored"), tmp_path / "missing.bin")

    # a failed transaction takes back what it created
    created.discard()
    assert not store.exists(name)


def test_upload_parts_are_verified_and_removed_together(store: ObjectStore) -> None:
    upload_id = uuid.uuid4().hex
    pieces = [b"a" * 1000, b"b" * 10]
    for i, piece in enumerate(pieces):
        store.put_part(f"uploads/{upload_id}/{i:016d}", piece, _sha(piece))
    assert b"".join(store.part_chunks(f"uploads/{upload_id}/{0:016d}")) == pieces[0]
    if isinstance(store, S3Store):  # the store checks the digest against what arrived
        with pytest.raises(DamagedObject):
            store.put_part(f"uploads/{upload_id}/x", b"bytes", _sha(b"other bytes"))
    with pytest.raises(ValueError):
        store.put_part("objects/ab/cd", b"x", _sha(b"x"))
    store.delete_parts(upload_id)
    with pytest.raises(MissingObject):
        list(store.part_chunks(f"uploads/{upload_id}/{1:016d}"))
    store.delete_parts(upload_id)  # idempotent


def test_a_streamed_part_is_stored_whole_or_not_at_all(store: ObjectStore) -> None:
    """``open_part``: buffers written as they arrive become one part; a part cut short,
    abandoned, or (S3) not matching its SHA-256 leaves nothing under its key."""
    upload_id = uuid.uuid4().hex
    buffers = [bytes([i]) * (3 << 20) for i in range(5)]  # more than the queue holds
    whole = b"".join(buffers)
    key = f"uploads/{upload_id}/0"
    stream = store.open_part(key, len(whole), _sha(whole))
    for buffer in buffers:
        stream.write(memoryview(buffer))
    stream.close()
    assert b"".join(store.part_chunks(key)) == whole

    short = store.open_part(f"uploads/{upload_id}/short", len(whole), _sha(whole))
    short.write(buffers[0])
    with pytest.raises(DamagedObject, match="bytes written"):
        short.close()
    abandoned = store.open_part(f"uploads/{upload_id}/abandoned", len(whole), _sha(whole))
    abandoned.write(buffers[0])
    abandoned.abort()
    if isinstance(store, S3Store):  # the store checks the digest against what arrived
        wrong = store.open_part(f"uploads/{upload_id}/wrong", 5, _sha(b"other"))
        wrong.write(b"bytes")
        with pytest.raises(DamagedObject):
            wrong.close()
    for name in ("short", "abandoned", "wrong"):
        with pytest.raises(MissingObject):
            list(store.part_chunks(f"uploads/{upload_id}/{name}"))
    with pytest.raises(ValueError):
        store.open_part("objects/ab/cd", 1, _sha(b"x"))
    store.delete_parts(upload_id)


@pytest.mark.slow  # 1.2 s on the idle machine (fast tier: under 1 s a test)
def test_a_streamed_part_to_an_unreachable_store_fails_the_writer() -> None:
    store, _ = _unreachable_s3()
    buffer = b"x" * (1 << 20)
    stream = store.open_part("uploads/u/0", 64 * len(buffer), _sha(b"whatever"))
    with pytest.raises(StoreUnavailable):  # raised by a write, not left blocked
        for _ in range(64):
            stream.write(buffer)
    stream.abort()


def test_start_up_check_names_what_is_wrong_in_one_line(s3_server, tmp_path: Path) -> None:
    def problem(**overrides) -> str | None:
        return check_store(make_test_settings("sqlite://", tmp_path / "d", **(
            s3_server.settings_env("tremor", "check") | overrides)))

    assert problem() is None
    wrong_secret = problem(s3_secret_access_key="not-the-secret")
    assert wrong_secret is not None and "credentials were refused" in wrong_secret
    no_bucket = problem(store_url="s3://no-such-bucket")
    assert no_bucket is not None and "'no-such-bucket' does not exist" in no_bucket
    for line in (wrong_secret, no_bucket):
        assert "\n" not in line and line.startswith("object store")
    with pytest.raises(ValueError, match="s3://bucket"):
        make_test_settings("sqlite://", tmp_path / "d", store_url="https://x/y")
    # the embedded default: a writable folder, no server
    assert check_store(make_test_settings("sqlite://", tmp_path / "local")) is None


@pytest.mark.slow  # 2.0 s on the idle machine (fast tier: under 1 s a test)
def test_an_unreachable_store_is_unavailable_not_an_error(tmp_path: Path) -> None:
    store, port = _unreachable_s3()
    src = tmp_path / "x.bin"
    src.write_bytes(b"x")
    with pytest.raises(StoreUnavailable) as info:
        store.put_file(src, _sha(b"x"), CreatedObjects(store))
    assert info.value.status == 503
    assert info.value.headers is not None and int(info.value.headers["Retry-After"]) > 0
    with pytest.raises(StoreUnavailable):
        store.check()
    with pytest.raises(StoreUnavailable):
        list(store.objects())
    line = check_store(make_test_settings(
        "sqlite://", tmp_path / "d", store_url="s3://tremor", s3_access_key_id=ACCESS_KEY,
        s3_secret_access_key=SECRET_KEY, s3_endpoint_url=f"http://127.0.0.1:{port}"))
    assert line is not None and "unreachable" in line and "\n" not in line


def test_reading_the_parts_back_verifies_every_part(store: ObjectStore) -> None:
    from app.ingest.tus.upload import PartsReader
    from app.models import UploadPart

    upload_id = uuid.uuid4().hex
    pieces = [b"first part " * 100, b"second part " * 50]
    parts, offset = [], 0
    for piece in pieces:
        key = f"uploads/{upload_id}/{offset:016d}"
        store.put_part(key, piece, _sha(piece))
        parts.append(UploadPart(upload_id=upload_id, offset=offset, size=len(piece),
                                sha256=_sha(piece), key=key))
        offset += len(piece)
    whole = b"".join(pieces)
    reader = PartsReader(store, parts, len(whole))
    got = reader.read(7) + reader.read(1500) + reader.read(-1)
    assert got == whole and reader.read(10) == b""
    reader.drain()
    assert reader.hexdigest() == _sha(whole)
    reader = PartsReader(store, parts, len(whole))
    reader.read(100)
    with pytest.raises(ValueError):  # not read to its end: no digest of the whole yet
        reader.hexdigest()
    reader.drain()
    assert reader.hexdigest() == _sha(whole)
    parts[1].sha256 = _sha(b"not what was stored")  # the store's copy no longer matches
    with pytest.raises(DamagedObject, match="byte 1100"):
        PartsReader(store, parts, len(whole)).drain()
    with pytest.raises(DamagedObject, match="hold 1100 of"):  # a part missing at the end
        PartsReader(store, parts[:1], len(whole)).drain()
    with pytest.raises(DamagedObject, match="gap at byte 0"):  # the first part missing
        PartsReader(store, parts[1:], len(whole)).drain()
    store.delete_parts(upload_id)
