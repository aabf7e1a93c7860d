"""Bad bundles through ``POST /api/v1/sessions``: each refused with its own message in
``errors`` (problem+json), and no row and no file left behind."""
from __future__ import annotations

import tarfile
from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.core.errors import PROBLEM_MEDIA_TYPE
from tests.service.ingest_helpers import (
    LIMITS,
    data_files,
    row_counts,
    tar_bytes,
    tar_special,
    zip_bytes,
    zip_symlink,
)


def post_bundle(client: TestClient, headers: dict[str, str], data: bytes, name="bundle.zip"):
    return client.post("/api/v1/sessions", headers=headers,
                       files={"bundle": (name, data, "application/octet-stream")})


def assert_rejected_cleanly(ingest_app: FastAPI, response, expected: list[tuple[str, str]],
                            before_rows: dict[str, int]) -> None:
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE)
    errors = response.json()["errors"]
    for path, fragment in expected:
        assert any(e["path"] == path and fragment in e["message"] for e in errors), \
            f"no error ({path!r}, {fragment!r}) in {errors}"
    with ingest_app.state.sessionmaker() as s:
        assert row_counts(s) == before_rows
    assert data_files(ingest_app.state.settings.data_dir, include_uploads=True) == []


MANIFEST = ("manifest.json", b"{}")
ARCHIVE_CASES = {
    "absolute path": (zip_bytes([MANIFEST, ("/etc/cron.d/x", b"x")]),
                      [("/etc/cron.d/x", "absolute path")]),
    "dot-dot": (zip_bytes([MANIFEST, ("kinect/../../evil.csv", b"x")]),
                [("kinect/../../evil.csv", "must not contain '..'")]),
    "zip symlink": (zip_bytes([MANIFEST, zip_symlink("kinect/body.csv", "/etc/passwd")]),
                    [("kinect/body.csv", "symbolic link")]),
    "tar hard link": (tar_bytes([(tarfile.TarInfo("manifest.json"), b"{}"),
                                 tar_special("kinect/body.csv", tarfile.LNKTYPE, "manifest.json")]),
                      [("kinect/body.csv", "hard link")]),
    "device and fifo": (tar_bytes([(tarfile.TarInfo("manifest.json"), b"{}"),
                                   tar_special("kinect/dev", tarfile.CHRTYPE),
                                   tar_special("kinect/pipe", tarfile.FIFOTYPE)], gz=True),
                        [("kinect/dev", "device entry"), ("kinect/pipe", "fifo entry")]),
    "too many entries": (zip_bytes([MANIFEST] + [(f"kinect/depth/{i}.png", b"p")
                                                 for i in range(LIMITS["max_entries"] + 1)]),
                         [("", f"above the limit of {LIMITS['max_entries']}")]),
    "too large uncompressed": (
        tar_bytes([(tarfile.TarInfo("manifest.json"), b"{}"),
                   (tarfile.TarInfo("kinect/depth/big.bin"),
                    bytes(LIMITS["max_uncompressed_bytes"] + 1))], gz=True),
        [("kinect/depth/big.bin", "total uncompressed size exceeds the limit")]),
    "zip bomb": (zip_bytes([MANIFEST, ("kinect/color.mp4", bytes(20 << 20))]),
                 [("kinect/color.mp4", "refusing a possible decompression bomb")]),
    "not an archive": (b"\x89PNG\r\n\x1a\n" + bytes(100), [("", "not a zip, tar or tar.gz")]),
}


@pytest.mark.parametrize("case", list(ARCHIVE_CASES))
def test_archive_level_problems_are_refused_and_leave_nothing(
        ingest_app: FastAPI, ingest_client: TestClient, actors, case: str) -> None:
    data, expected = ARCHIVE_CASES[case]
    with ingest_app.state.sessionmaker() as s:
        before = row_counts(s)
    response = post_bundle(ingest_client, actors.headers("station"), data)
    assert_rejected_cleanly(ingest_app, response, expected, before)


def test_every_problem_of_an_archive_is_listed(ingest_app, ingest_client, actors) -> None:
    data = zip_bytes([MANIFEST, ("/abs", b"x"), ("../up", b"x"), zip_symlink("ln", "x")])
    response = post_bundle(ingest_client, actors.headers("station"), data)
    assert {e["path"] for e in response.json()["errors"]} == {"/abs", "../up", "ln"}


def test_over_the_limit_is_413_from_content_length_and_while_streaming(
        ingest_app, ingest_client, actors) -> None:
    limit = LIMITS["max_bundle_bytes"]
    big = bytes(limit + 1)
    response = post_bundle(ingest_client, actors.headers("station"), big)
    assert response.status_code == 413 and "TREMOR_MAX_BUNDLE_BYTES" in response.json()["detail"]

    boundary = "b0undary"
    def chunked() -> Iterator[bytes]:  # no Content-Length: the limit bites while streaming
        yield (f"--{boundary}\r\nContent-Disposition: form-data; name=\"bundle\"; "
               f"filename=\"b.zip\"\r\nContent-Type: application/zip\r\n\r\n").encode()
        for _ in range(limit // (1 << 20) + 2):
            yield bytes(1 << 20)
        yield f"\r\n--{boundary}--\r\n".encode()
    response = ingest_client.post(
        "/api/v1/sessions", content=chunked(),
        headers=actors.headers("station")
        | {"Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert response.status_code == 413
    assert data_files(ingest_app.state.settings.data_dir) == []


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_malformed_requests_and_wrong_callers(ingest_app, ingest_client, actors) -> None:
    data = zip_bytes([MANIFEST])
    r = ingest_client.post("/api/v1/sessions", headers=actors.headers("station"),
                           files={"file": ("b.zip", data)})
    assert r.status_code == 400 and r.json()["errors"][0]["path"] == "bundle"
    r = ingest_client.post("/api/v1/sessions", headers=actors.headers("station"), content=data)
    assert r.status_code == 400 and "multipart/form-data" in r.json()["detail"]
    assert post_bundle(ingest_client, actors.headers("none"), data).status_code == 401
    for user in ("clinician", "researcher", "admin"):
        assert post_bundle(ingest_client, actors.headers(user), data).status_code == 403
    assert data_files(ingest_app.state.settings.data_dir) == []
