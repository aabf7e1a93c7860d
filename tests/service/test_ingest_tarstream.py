"""Member SHA-256s computed while a tar streams in, and their use by the extraction."""
from __future__ import annotations

import hashlib
import os
import tarfile
import zipfile
from pathlib import Path

import pytest

from app.ingest.archive import extract_archive
from app.ingest.tarstream import TarRangeHasher
from tests.service.ingest_helpers import tar_bytes, tar_special, zip_bytes

FILES = {
    "manifest.json": b'{"a": 1}',
    "empty.txt": b"",
    "kinect/frames.csv": b"frame,timestamp_us\n" * 40,  # several blocks, not a multiple of 512
    "kinect/depth/" + "d" * 120 + ".png": os.urandom(5000),  # long name: a pax header first
    "kinect/depth/block.bin": os.urandom(1024),  # exactly two blocks
}


def _archive(gz: bool = False) -> bytes:
    members = [(tarfile.TarInfo(name), body) for name, body in FILES.items()]
    members.insert(1, tar_special("kinect", tarfile.DIRTYPE))
    return tar_bytes(members, gz=gz)


def _feed(data: bytes, step: int, max_members: int = 100) -> TarRangeHasher:
    hasher = TarRangeHasher(max_members)
    for i in range(0, len(data), step):
        hasher.update(memoryview(data)[i:i + step])
    return hasher


@pytest.mark.parametrize("step", [1, 7, 512, 1000, 1 << 20])
def test_digests_match_tarfile_ranges_whatever_the_chunking(tmp_path: Path, step: int) -> None:
    data = _archive()
    path = tmp_path / "a.tar"
    path.write_bytes(data)
    with tarfile.open(path) as tf:
        expected = {(m.offset_data, m.size): hashlib.sha256(FILES[m.name]).hexdigest()
                    for m in tf.getmembers() if m.isreg()}
    hasher = _feed(data, step)
    assert not hasher.dead
    assert hasher.digests == expected


def test_a_broken_header_stops_the_walk_and_no_digest_is_wrong() -> None:
    data = bytearray(_archive())
    first = _feed(bytes(data), 4096).digests
    # corrupt the header of the third regular entry: the walk stops there
    offsets = sorted(first)
    bad_header_at = offsets[2][0] - 512
    data[bad_header_at + 10] ^= 0xFF
    hasher = _feed(bytes(data), 4096)
    assert hasher.dead
    assert set(hasher.digests) <= set(offsets[:2])
    for (offset, size), digest in hasher.digests.items():  # each is the range's real digest
        assert digest == hashlib.sha256(data[offset:offset + size]).hexdigest()


@pytest.mark.parametrize("data", [b"PK\x03\x04" + os.urandom(4000), os.urandom(3000), b""])
def test_not_a_tar_records_nothing(data: bytes) -> None:
    hasher = _feed(data, 333)
    assert hasher.digests == {}


def test_max_members_bounds_the_record() -> None:
    hasher = _feed(_archive(), 4096, max_members=2)
    assert hasher.dead and len(hasher.digests) == 2


def test_extraction_takes_range_digests_for_plain_tar(tmp_path: Path) -> None:
    data = _archive()
    archive = tmp_path / "a.tar"
    archive.write_bytes(data)
    hasher = _feed(data, 65536)
    dest = tmp_path / "out"
    dest.mkdir()
    result = extract_archive(archive, dest, range_digests=hasher.digests)
    assert not result.problems
    got = {f.path: f.sha256 for f in result.files}
    assert got == {name: hashlib.sha256(body).hexdigest() for name, body in FILES.items()}
    for name, digest in got.items():  # the digest is that of the file written
        assert hashlib.sha256((dest / name).read_bytes()).hexdigest() == digest

    dest2 = tmp_path / "out2"
    dest2.mkdir()
    plain = extract_archive(archive, dest2)  # no digests given: copied in the kernel, unknown
    assert {f.sha256 for f in plain.files} == {None}


@pytest.mark.parametrize("fmt", ["tar.gz", "zip"])
def test_decompressed_members_are_hashed_as_written(tmp_path: Path, fmt: str) -> None:
    data = (_archive(gz=True) if fmt == "tar.gz"
            else zip_bytes(list(FILES.items()), compression=zipfile.ZIP_DEFLATED))
    archive = tmp_path / "a.bin"
    archive.write_bytes(data)
    dest = tmp_path / "out"
    dest.mkdir()
    result = extract_archive(archive, dest)
    assert not result.problems
    assert {f.path: f.sha256 for f in result.files} == {
        name: hashlib.sha256(body).hexdigest() for name, body in FILES.items()}
