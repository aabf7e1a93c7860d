"""Runs stored by the pipeline's own store appear in the research views as they were stored."""
from __future__ import annotations

from datetime import UTC, datetime

from app.core.db import session_scope
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import create_reprocess_request, ensure_upload_request
from app.pipeline.run import Run
from tests.pipeline.helpers import small_report
from tests.service.support import add_patient, add_session


def _analyse(factory, session_id, report, *, reprocess: bool = False) -> None:
    with session_scope(factory) as db:
        if reprocess:
            request_id = create_reprocess_request(db, session_id, requested_by=None,
                                                  parameters=None)[0].id
        else:
            request_id = ensure_upload_request(db, session_id)
    run = Run.claim(factory, request_id, "test-worker", PipelineSettings())
    assert run.verdict.kind.value == "claimed"
    run.store(report, {}, {})


def test_stored_runs_are_research_rows(app, client, actors) -> None:
    factory = app.state.sessionmaker
    with session_scope(factory) as db:
        patient = add_patient(db, actors.site_a, "MRN-PIPE-1")
        sid = add_session(db, patient, actors.station,
                          acquired_at=datetime(2026, 12, 3, 8, 0, tzinfo=UTC)).id
    _analyse(factory, sid, small_report(5.0))
    # a reprocess: only the latest run shows
    _analyse(factory, sid, small_report(6.0), reprocess=True)
    rows = client.get("/api/v1/research/sessions", headers=actors.headers("researcher")).json()
    by_method = {r["method"]: r for r in rows["rows"]}
    assert sorted(by_method) == ["accelerometer", "kinect", "poff"] and len(rows["rows"]) == 3
    assert by_method["poff"]["dominant_frequency_hz"] == 6.0
    assert by_method["kinect"]["dominant_frequency_hz"] == 6.1
    assert by_method["poff"]["algorithm_version"] == "test-1"
    assert (by_method["poff"]["n_windows"], by_method["poff"]["n_windows_total"]) == (3, 3)
    # the recording's distance and codec, as the report's session facts name them
    report = small_report(6.0)
    assert by_method["poff"]["wrist_depth_m"] == report.session.wrist_depth_m
    assert by_method["poff"]["video_codec"] == report.session.video_codec
    # the reference is there exactly when the accelerometer's stored verdict is tremor
    accel_tremor = by_method["accelerometer"]["verdict"] == "tremor"
    assert (by_method["poff"]["reference_frequency_hz"] is not None) == accel_tremor
    fhir = client.get("/api/v1/fhir/Observation", headers=actors.headers("clinician")).json()
    assert len(fhir["entry"]) == 3
    assert {e["resource"]["subject"]["identifier"]["value"] for e in fhir["entry"]} == {
        "MRN-PIPE-1"}
    assert all(e["resource"]["effectiveDateTime"].startswith("2026-12-03T08:00")
               for e in fhir["entry"])


def test_clinician_fhir_dates_are_the_true_days(client, actors, cohort) -> None:
    h = actors.headers("clinician")
    got = client.get("/api/v1/fhir/Observation", params={"acquired_from": "2026-11-15"},
                     headers=h).json()
    # site A: S1 on 1 Nov, S2 on 15 Nov (23:17 UTC): only S2's three observations
    assert len(got["entry"]) == 3
    assert all(e["resource"]["effectiveDateTime"].startswith("2026-11-15")
               for e in got["entry"])
