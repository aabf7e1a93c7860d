"""The marker baseline's stored rows in every research export: JSON, CSV, Parquet, the
agreement against the accelerometer, FHIR, and the ``method=marker`` filter."""
from __future__ import annotations

import io
from datetime import UTC, datetime

import pyarrow.parquet as pq
import pytest

from app.core.db import session_scope
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import ensure_upload_request
from app.pipeline.run import Run
from tests.pipeline.helpers import small_report
from tests.service.support import add_patient, add_session


def _with_marker(freq_hz: float, peak_to_peak_mm: float, marker_hz: float, marker_mm: float):
    report = small_report(freq_hz, peak_to_peak_mm)
    twin = small_report(marker_hz, marker_mm)
    return report.model_copy(update={"methods": report.methods.model_copy(
        update={"marker": twin.methods.poff})})


@pytest.fixture
def marker_sessions(app, actors) -> list:
    factory = app.state.sessionmaker
    ids = []
    for k, (f, a, mf, ma) in enumerate(((5.0, 6.0, 5.1, 5.5), (6.0, 3.0, 5.8, 3.3))):
        with session_scope(factory) as db:
            patient = add_patient(db, actors.site_a, f"MRN-MARK-{k}")
            sid = add_session(db, patient, actors.station,
                              acquired_at=datetime(2026, 12, 3 + k, 8, 0, tzinfo=UTC)).id
            request_id = ensure_upload_request(db, sid)
        run = Run.claim(factory, request_id, "test-worker", PipelineSettings())
        assert run.verdict.kind.value == "claimed"
        run.store(_with_marker(f, a, mf, ma), {}, {})
        ids.append(sid)
    return ids


def test_marker_rows_in_json_csv_parquet(client, actors, marker_sessions) -> None:
    h = actors.headers("researcher")
    rows = client.get("/api/v1/research/sessions", params={"method": "marker"},
                      headers=h).json()["rows"]
    assert len(rows) == 2 and {r["method"] for r in rows} == {"marker"}
    assert sorted(r["dominant_frequency_hz"] for r in rows) == [5.1, 5.8]
    # the accelerometer (small_report: POFF's frequency, 1.02 x its amplitude) as reference
    assert sorted(r["reference_frequency_hz"] for r in rows) == [5.0, 6.0]
    every = client.get("/api/v1/research/sessions", headers=h).json()["rows"]
    assert sorted({r["method"] for r in every}) == ["accelerometer", "kinect", "marker", "poff"]

    csv = client.get("/api/v1/research/sessions", params={"method": "marker", "format": "csv"},
                     headers=h)
    assert csv.status_code == 200, csv.text
    lines = csv.text.strip().splitlines()
    header = lines[0].split(",")
    assert len(lines) == 3
    assert {line.split(",")[header.index("method")] for line in lines[1:]} == {"marker"}

    parquet = client.get("/api/v1/research/sessions",
                         params={"method": "marker", "format": "parquet"}, headers=h)
    assert parquet.status_code == 200
    table = pq.read_table(io.BytesIO(parquet.content))
    assert table.num_rows == 2 and set(table.column("method").to_pylist()) == {"marker"}


def test_marker_agreement_and_fhir(client, actors, marker_sessions) -> None:
    h = actors.headers("researcher")
    got = client.get("/api/v1/research/agreement",
                     params={"method": "marker", "quantity": "frequency"}, headers=h)
    assert got.status_code == 200, got.text
    body = got.json()
    assert body["method"] == "marker" and len(body["pairs"]) == 2
    # differences marker - accelerometer: +0.1 and -0.2 Hz
    assert body["mae"] == pytest.approx(0.15)
    fhir = client.get("/api/v1/fhir/Observation", params={"method": "marker"},
                      headers=actors.headers("clinician")).json()
    assert len(fhir["entry"]) == 2
    assert {e["resource"]["method"]["text"] for e in fhir["entry"]} == {"Green wrist marker"}
