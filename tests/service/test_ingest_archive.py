"""Archive safety and extraction, and the content-addressed store (no database)."""
from __future__ import annotations

import hashlib
import os
import tarfile
import zipfile
from pathlib import Path

import pytest

from app.ingest.archive import (
    ArchiveLimits,
    detect_format,
    detect_format_of,
    extract_archive,
    extract_tar_stream,
)
from app.store import CreatedObjects, LocalStore
from app.store.scratch import Scratch
from tests.service.ingest_helpers import tar_bytes, tar_special, zip_bytes, zip_symlink


def _extract(tmp_path: Path, data: bytes, limits: ArchiveLimits | None = None, name="a"):
    archive = tmp_path / f"{name}.bin"
    archive.write_bytes(data)
    dest = tmp_path / f"{name}.out"
    dest.mkdir()
    return extract_archive(archive, dest, limits), dest


def _messages(result) -> dict[str, str]:
    return {p.path: p.message for p in result.problems}


PAYLOAD = os.urandom(3 << 20)  # incompressible, above the copy-in-kernel threshold


@pytest.mark.parametrize("fmt", ["zip", "tar", "tar.gz"])
def test_good_archive_extracts_every_file_byte_for_byte(tmp_path: Path, fmt: str) -> None:
    files = {"manifest.json": b"{}", "kinect/frames.csv": b"frame,timestamp_us\n0,1\n",
             "kinect/depth/0.png": PAYLOAD}
    if fmt == "zip":
        data = zip_bytes([(name, body) for name, body in files.items()],
                         compression=zipfile.ZIP_STORED)
    else:
        data = tar_bytes([(tarfile.TarInfo("./" + n), b) for n, b in files.items()],
                         gz=fmt == "tar.gz")
    result, dest = _extract(tmp_path, data)
    assert result.ok, result.problems
    assert result.format == fmt
    assert {f.path: f.size for f in result.files} == {n: len(b) for n, b in files.items()}
    for name, body in files.items():
        assert (dest / name).read_bytes() == body


class _OneWay:
    """Only ``read``, in pieces of at most ``piece`` bytes: no seek, no fileno."""

    def __init__(self, data: bytes, piece: int):
        self._data, self._at, self._piece = data, 0, piece

    def read(self, n: int = -1) -> bytes:
        n = self._piece if n is None or n < 0 else min(n, self._piece)
        out = self._data[self._at:self._at + n]
        self._at += len(out)
        return out


def _extract_stream(tmp_path: Path, data: bytes, limits: ArchiveLimits | None = None,
                    name: str = "s", piece: int = 777_777):
    dest = tmp_path / f"{name}.out"
    dest.mkdir()
    fmt = detect_format_of(data[:512])
    assert fmt in ("tar", "tar.gz")
    return extract_tar_stream(_OneWay(data, piece), fmt, dest, len(data), limits), dest


@pytest.mark.parametrize("gz", [False, True])
def test_a_tar_read_as_a_stream_extracts_as_the_file_does_with_every_digest(
        tmp_path: Path, gz: bool) -> None:
    files = {"manifest.json": b"{}", "kinect/frames.csv": b"frame,timestamp_us\n0,1\n",
             "kinect/depth/0.png": PAYLOAD, "empty.txt": b""}
    data = tar_bytes([(tarfile.TarInfo("./" + n), b) for n, b in files.items()], gz=gz)
    from_file, _ = _extract(tmp_path, data, name="file")
    streamed, dest = _extract_stream(tmp_path, data)
    assert streamed.ok, streamed.problems
    assert streamed.format == ("tar.gz" if gz else "tar")
    assert [(f.path, f.size) for f in streamed.files] == \
        [(f.path, f.size) for f in from_file.files]
    assert {f.path: f.sha256 for f in streamed.files} == \
        {n: hashlib.sha256(b).hexdigest() for n, b in files.items()}
    for name, body in files.items():
        assert (dest / name).read_bytes() == body


def test_a_streamed_tar_refuses_what_the_file_refuses(tmp_path: Path) -> None:
    hostile = tar_bytes([(tarfile.TarInfo("manifest.json"), b"{}"),
                         tar_special("s", tarfile.SYMTYPE, "/etc/passwd"),
                         (tarfile.TarInfo("../up.txt"), b"x"),
                         tar_special("fifo", tarfile.FIFOTYPE)])
    msgs = _messages(_extract_stream(tmp_path, hostile, name="h")[0])
    assert msgs == _messages(_extract(tmp_path, hostile, name="hf")[0])
    assert "symbolic link" in msgs["s"] and "'..'" in msgs["../up.txt"]
    assert not (tmp_path / "up.txt").exists()

    many = tar_bytes([(tarfile.TarInfo(f"f{i}.txt"), b"x") for i in range(12)])
    result, _ = _extract_stream(tmp_path, many, ArchiveLimits(max_entries=10), "many")
    assert "more than 10 entries" in result.problems[0].message
    big = tar_bytes([(tarfile.TarInfo("big.bin"), PAYLOAD)])
    result, _ = _extract_stream(tmp_path, big, ArchiveLimits(max_total_bytes=1 << 20), "big")
    assert _messages(result)["big.bin"].startswith("total uncompressed size exceeds")
    cut = tar_bytes([(tarfile.TarInfo("big.bin"), PAYLOAD)])[:len(PAYLOAD) // 2]
    assert "corrupt archive" in _extract_stream(tmp_path, cut, name="cut")[0].problems[0].message


def test_every_hostile_zip_entry_is_named(tmp_path: Path) -> None:
    data = zip_bytes([("manifest.json", b"{}"), ("/etc/passwd", b"x"), ("../up.txt", b"x"),
                      ("kinect/../../x", b"x"), zip_symlink("kinect/link", "/etc/passwd"),
                      ("kinect\\win.csv", b"x")])
    result, dest = _extract(tmp_path, data)
    msgs = _messages(result)
    assert "absolute path" in msgs["/etc/passwd"]
    assert "'..'" in msgs["../up.txt"] and "'..'" in msgs["kinect/../../x"]
    assert "symbolic link" in msgs["kinect/link"]
    assert "'/' separators" in msgs["kinect\\win.csv"]
    assert list(dest.iterdir()) == []  # zip headers are all checked before any write
    assert not (tmp_path / "up.txt").exists()


def test_tar_links_devices_and_fifos_are_refused(tmp_path: Path) -> None:
    data = tar_bytes([(tarfile.TarInfo("manifest.json"), b"{}"),
                      tar_special("s", tarfile.SYMTYPE, "/etc/passwd"),
                      tar_special("h", tarfile.LNKTYPE, "manifest.json"),
                      tar_special("dev", tarfile.CHRTYPE), tar_special("blk", tarfile.BLKTYPE),
                      tar_special("fifo", tarfile.FIFOTYPE)], gz=True)
    msgs = _messages(_extract(tmp_path, data)[0])
    assert "symbolic link" in msgs["s"] and "hard link" in msgs["h"]
    assert "device entry" in msgs["dev"] and "device entry" in msgs["blk"]
    assert "fifo entry" in msgs["fifo"]


def test_limits_on_entries_total_size_and_ratio(tmp_path: Path) -> None:
    many = zip_bytes([(f"f{i}.txt", b"x") for i in range(12)])
    result, _ = _extract(tmp_path, many, ArchiveLimits(max_entries=10), "many")
    assert "more than 10 entries" in result.problems[0].message \
        or "above the limit of 10" in result.problems[0].message

    big = zip_bytes([("manifest.json", b"{}"), ("big.bin", PAYLOAD)])
    result, _ = _extract(tmp_path, big, ArchiveLimits(max_total_bytes=1 << 20), "big")
    assert _messages(result)["big.bin"].startswith("total uncompressed size exceeds")

    bomb = zip_bytes([("zeros.bin", bytes(50 << 20))])
    result, dest = _extract(tmp_path, bomb, name="bomb")
    assert "compression ratio" in _messages(result)["zeros.bin"]
    assert not (dest / "zeros.bin").exists()


def test_tar_gz_bomb_stops_while_decompressing(tmp_path: Path) -> None:
    bomb = tar_bytes([(tarfile.TarInfo("zeros.bin"), bytes(40 << 20))], gz=True)
    result, dest = _extract(tmp_path, bomb)
    assert "decompression bomb" in _messages(result)["zeros.bin"]
    written = (dest / "zeros.bin").stat().st_size if (dest / "zeros.bin").exists() else 0
    assert written < 4 << 20  # stopped within a few chunks, not after 40 MB


def test_duplicate_entries_and_not_an_archive(tmp_path: Path) -> None:
    with pytest.warns(UserWarning):
        dup = zip_bytes([("manifest.json", b"{}"), ("manifest.json", b"{}")])
    assert "duplicate entry" in _messages(_extract(tmp_path, dup, name="d")[0])["manifest.json"]
    result, _ = _extract(tmp_path, b"%PDF-1.7 not an archive", name="pdf")
    assert result.format is None and "not a zip, tar or tar.gz" in result.problems[0].message
    truncated = zip_bytes([("manifest.json", b"{}")])[:-30]
    (tmp_path / "t.zip").write_bytes(truncated)
    assert detect_format(tmp_path / "t.zip") == "zip"
    assert not _extract(tmp_path, truncated, name="t")[0].ok


def test_store_is_content_addressed_atomic_and_deduplicated(tmp_path: Path) -> None:
    store = LocalStore(tmp_path / "data")
    scratch = Scratch(tmp_path / "data")
    body = b"calibration"
    digest = hashlib.sha256(body).hexdigest()
    created = CreatedObjects(store)
    for _ in range(2):
        src = scratch.new_file_path()
        src.write_bytes(body)
        store.put_file(src, digest, created)
        assert not src.exists()
    path = store.object_path(digest)
    assert path == tmp_path / "data" / "objects" / digest[:2] / digest[2:]
    assert path.read_bytes() == body
    assert created.names == [digest]  # the second put found it: not "created" by this request
    created.discard()
    assert not path.exists() and scratch.entries() == []


def _multipart(parts: list[tuple[str, str | None, bytes]], boundary: str) -> bytes:
    out = b""
    for name, filename, body in parts:
        disp = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out += (f"--{boundary}\r\nContent-Disposition: {disp}\r\n"
                f"Content-Type: application/octet-stream\r\n\r\n").encode() + body + b"\r\n"
    return out + f"--{boundary}--\r\nepilogue".encode()


@pytest.mark.parametrize("chunk", [1, 7, 64, 4096, 1 << 20])
def test_multipart_spool_finds_the_file_whatever_the_chunking(chunk: int) -> None:
    import asyncio
    import random

    from app.ingest.streaming import ThreadedSink, spool_multipart_file

    boundary = "----b0und4ry"
    rng = random.Random(chunk)
    # a file full of near-boundaries: CRLF, dashes, the boundary without its CRLF
    payload = b"".join(rng.choice([b"\r\n", b"--", b"\r\n--", boundary[:-1].encode(), b"\r\n-",
                                   bytes([rng.randrange(256)]) * 5]) for _ in range(3000))
    body = _multipart([("note", None, b"hello"), ("bundle", "b.zip", payload),
                       ("after", None, b"x" * 10)], boundary)
    got = bytearray()

    async def run() -> str | None:
        async def chunks():
            for i in range(0, len(body), chunk):
                yield body[i:i + chunk]
        sink = ThreadedSink(got.extend, buffer_bytes=1000)
        return await spool_multipart_file(chunks(), f"multipart/form-data; boundary={boundary}",
                                          "bundle", sink, 1 << 30)

    assert asyncio.run(run()) == "b.zip"
    assert bytes(got) == payload


def test_multipart_spool_refuses_truncated_and_missing_fields() -> None:
    import asyncio

    from app.ingest.streaming import MultipartError, ThreadedSink, spool_multipart_file

    def run(body: bytes, field: str = "bundle"):
        async def go():
            async def chunks():
                yield body
            return await spool_multipart_file(chunks(), "multipart/form-data; boundary=B",
                                              field, ThreadedSink(lambda b: None), 1 << 20)
        return asyncio.run(go())

    full = _multipart([("bundle", "a.zip", b"data")], "B")
    assert run(full) == "a.zip"
    with pytest.raises(MultipartError, match="closing boundary"):
        run(full[:-20])
    with pytest.raises(MultipartError, match="missing"):
        run(full, field="other")
    with pytest.raises(MultipartError, match="more than once"):
        run(_multipart([("bundle", "a", b"1"), ("bundle", "b", b"2")], "B"))
