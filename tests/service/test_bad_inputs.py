"""The bad inputs of the security probe: each is a clear 4xx problem, never a 500, and
nothing is stored.

Manifests go through ``POST /api/v1/sessions`` as a zip holding only the manifest (the
manifest is checked before any other file); queries and bodies go to their routes.
"""
from __future__ import annotations

import base64
import json
import os
import time

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.analysis.io.limits import MAX_JSON_DEPTH
from app.analysis.io.manifest import MAX_MANIFEST_FILES, Manifest
from app.core.db import session_scope
from app.core.errors import MAX_LISTED_ERRORS, PROBLEM_MEDIA_TYPE
from app.models import SessionStatus
from tests.service.ingest_helpers import data_files, row_counts, zip_bytes
from tests.service.support import Actors, PatientData

DIGEST = "0" * 64


def _manifest(**changes) -> dict:
    manifest = {
        "format": "tremor-session", "format_version": 1,
        "patient": {"external_id": "MRN-0042"}, "acquired_at": "2026-12-01T10:00:00+01:00",
        "station_id": "station-a-1", "limb": "right_forearm", "pose": "outstretched",
        "clothing": "t-shirt",
        "kinect": {"video": "kinect/color.mp4", "frames": "kinect/frames.csv",
                   "body": "kinect/body.csv", "calibration": "kinect/calibration.json"},
        "files": {"kinect/color.mp4": DIGEST, "kinect/frames.csv": DIGEST,
                  "kinect/body.csv": DIGEST, "kinect/calibration.json": DIGEST},
    }
    for key, value in changes.items():
        target, _, leaf = key.rpartition(".")
        (manifest[target] if target else manifest)[leaf] = value
    return manifest


def _post_manifest(client: TestClient, actors: Actors, text: str | bytes):
    data = zip_bytes([("manifest.json", text.encode() if isinstance(text, str) else text)])
    return client.post("/api/v1/sessions", headers=actors.headers("station"),
                       files={"bundle": ("b.zip", data, "application/zip")})


def _nested(depth: int) -> list:
    value: list = [1]
    for _ in range(depth):
        value = [value]
    return value


MANIFEST_CASES = {
    "nested 200,000 deep": ("[" * 200_000, "nested more than"),
    "nested a little too deep": (json.dumps(_manifest(clothing=_nested(MAX_JSON_DEPTH))),
                                 "nested more than"),
    "acquired_at year 9999 at -14:00": (json.dumps(_manifest(
        acquired_at="9999-12-31T23:59:59-14:00")), "out of range"),
    "acquired_at year 1 at +14:00": (json.dumps(_manifest(
        acquired_at="0001-01-01T00:00:00+14:00")), "out of range"),
    "acquired_at year 9999": (json.dumps(_manifest(acquired_at="9999-06-01T00:00:00Z")),
                              "out of range"),
    "acquired_at before 1990": (json.dumps(_manifest(acquired_at="1989-12-31T23:59:59Z")),
                                "out of range"),
    "clothing of 200 kB": (json.dumps(_manifest(clothing=base64.b64encode(
        os.urandom(150_000)).decode())), "at most 64"),
    "hospital id with NUL, ESC, CRLF": (json.dumps(_manifest(**{
        "patient.external_id": "MRN\x00\x1b[31m\r\nX"})), "control characters"),
    "station id with a newline": (json.dumps(_manifest(station_id="station-a-1\n")),
                                  "control characters"),
    "file path with ESC": (json.dumps(_manifest(files={"kinect/\x1bx.csv": DIGEST})),
                           "control characters"),
    "body_id beyond 64 bits": (json.dumps(_manifest(**{"kinect.body_id": 2**64})),
                               "less than or equal"),
}


@pytest.mark.parametrize("case", list(MANIFEST_CASES))
def test_bad_manifests_are_422_and_leave_nothing(ingest_app: FastAPI, ingest_client: TestClient,
                                                 actors: Actors, case: str) -> None:
    text, fragment = MANIFEST_CASES[case]
    with ingest_app.state.sessionmaker() as s:
        before = row_counts(s)
    response = _post_manifest(ingest_client, actors, text)
    assert response.status_code == 422, response.text[:500]
    assert response.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE)
    errors = response.json()["errors"]
    assert any(fragment in e["message"] and e["path"].startswith("manifest.json")
               for e in errors), errors[:5]
    assert len(response.content) < 100_000  # the answer does not echo a huge field
    with ingest_app.state.sessionmaker() as s:
        assert row_counts(s) == before
    assert data_files(ingest_app.state.settings.data_dir, include_uploads=True) == []


def test_a_manifest_listing_many_missing_files_is_answered_at_once(
        ingest_client: TestClient, actors: Actors) -> None:
    """Error lists are capped: the first MAX_LISTED_ERRORS problems and their count."""
    files = {f"kinect/depth/{i:06d}.png": DIGEST for i in range(150)}
    response = _post_manifest(ingest_client, actors, json.dumps(_manifest(
        files=_manifest()["files"] | files)))
    assert response.status_code == 422
    body = response.json()
    assert len(body["errors"]) == MAX_LISTED_ERRORS
    assert f"the first {MAX_LISTED_ERRORS} listed" in body["detail"]


def test_a_manifest_with_more_files_than_the_limit_is_refused_quickly() -> None:
    """The filed 200,000 missing files took 6.6 s to answer; the model refuses them
    before any file is looked at."""
    raw = _manifest(files={f"d/{i}.png": DIGEST for i in range(MAX_MANIFEST_FILES + 1)})
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="at most 100000 items"):
        Manifest.model_validate(raw)
    assert time.perf_counter() - t0 < 5.0  # generous: the point is no per-file work


@pytest.mark.parametrize(("path", "params"), [
    ("/api/v1/patients", {"offset": 10**20}),
    ("/api/v1/patients", {"offset": 2**63}),
    ("/api/v1/patients", {"external_id": "MRN\x1b[2J"}),
    ("/api/v1/dashboard/patients", {"q": "MRN\x00"}),
    ("/api/v1/sessions/{session_a}/report", {"run": 2**63}),
])
def test_out_of_range_queries_are_422(client: TestClient, actors: Actors,
                                      patient_data: PatientData, path: str,
                                      params: dict) -> None:
    response = client.get(path.format(session_a=patient_data.session_a.id), params=params,
                          headers=actors.headers("clinician"))
    assert response.status_code == 422, response.text
    assert response.json()["errors"][0]["path"].startswith("query.")


def test_a_nul_in_a_static_path_is_404(client: TestClient) -> None:
    assert client.get("/static/js/api.js%00.js").status_code == 404


@pytest.mark.parametrize("body", [
    {"name": "Site\x00C"}, {"name": "x" * 129}, {"name": "Site\r\nC"},
])
def test_admin_text_is_bounded_and_one_line(client: TestClient, actors: Actors,
                                            body: dict) -> None:
    response = client.post("/api/v1/admin/sites", json=body, headers=actors.headers("owner"))
    assert response.status_code == 422, response.text


def test_a_deeply_nested_request_body_is_422(client: TestClient, actors: Actors) -> None:
    response = client.post("/api/v1/admin/sites", content="[" * 200_000,
                           headers=actors.headers("owner") | {"Content-Type": "application/json"})
    assert response.status_code in (400, 422), response.text[:300]
    assert response.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE)


@pytest.mark.parametrize("parameters", [
    {"window_s": -4, "hop_s": 0}, {"window_s": 1e308}, {"hop_s": 8.0, "window_s": 4.0},
    {"band_hz": [10.0, 1.0]}, {"band_hz": [1.0, 40.0]}, {"nfft": 2**40}, {"burg_order": 0},
])
def test_reprocess_parameters_outside_their_bounds_are_422(
        client: TestClient, actors: Actors, patient_data: PatientData, db,
        parameters: dict) -> None:
    response = client.post(f"/api/v1/sessions/{patient_data.session_a.id}/reprocess",
                           json={"parameters": parameters}, headers=actors.headers("clinician"))
    assert response.status_code == 422, response.text
    assert response.json()["errors"][0]["path"].startswith("body.parameters")


def test_a_failed_attempt_does_not_hide_the_good_report(
        app, client: TestClient, actors: Actors, patient_data: PatientData) -> None:
    """The dashboard shows the latest good report and the failure beside it."""
    from app.models import RecordingSession
    from tests.pipeline.helpers import small_report, store_report

    factory = app.state.sessionmaker
    session_id = patient_data.session_a.id
    store_report(factory, session_id, small_report())
    with session_scope(factory) as db:  # a later reprocess failed
        row = db.get(RecordingSession, session_id)
        row.status, row.error = SessionStatus.failed, "internal error (ValueError: bad window)"
    page = client.get(f"/api/v1/dashboard/sessions/{session_id}",
                      headers=actors.headers("clinician")).json()
    assert page["status"] == "failed" and page["failure_words"]
    assert page["report"] is not None and page["report"]["run_number"] == 1
    report = client.get(f"/api/v1/sessions/{session_id}/report",
                        headers=actors.headers("clinician"))
    assert report.status_code == 200


def test_max_json_depth_leaves_room_for_the_real_manifest() -> None:
    from app.analysis.io.limits import json_depth

    assert json_depth(_manifest()) < MAX_JSON_DEPTH
