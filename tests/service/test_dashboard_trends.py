"""Trend figures follow the stored runs: a new session, a reprocess and the task filter
show at once although the figures are cached; POFF carries its windows' quartiles.
Real PostgreSQL (or the embedded SQLite), the real request/lease/store path."""
from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.core.db import session_scope
from app.dashboard.repository import quartiles
from app.pipeline.config import PipelineSettings
from app.pipeline.requests import create_reprocess_request, ensure_upload_request
from app.pipeline.run import Run
from tests.dashboard.synthetic import synthetic_report
from tests.service.support import add_patient, add_session


def _store(app: FastAPI, session_id: uuid.UUID, report, *, reprocess: bool = False) -> None:
    factory = app.state.sessionmaker
    with session_scope(factory) as db:
        if reprocess:
            request_id = create_reprocess_request(db, session_id, requested_by=None,
                                                  parameters=None)[0].id
        else:
            request_id = ensure_upload_request(db, session_id)
    run = Run.claim(factory, request_id, f"test/{uuid.uuid4().hex}", PipelineSettings())
    assert run.held
    run.store(report, report.parameters.model_dump(mode="json"), {})


def _poff(client: TestClient, headers: dict, patient_id: uuid.UUID, quantity: str,
          task: str | None = None) -> list[dict]:
    params = {"task": task} if task else {}
    r = client.get(f"/api/v1/figures/patients/{patient_id}/trends", headers=headers,
                   params=params)
    assert r.status_code == 200, r.text
    return [t for limb in r.json()["limbs"] for t in limb[quantity]["data"]
            if t.get("meta", {}).get("method") == "poff" and t["meta"].get("role") == "trend"]


def _ys(traces: list[dict]) -> list[float]:
    return sorted(y for t in traces for y in t["y"] if y is not None)


def test_trends_follow_new_runs_and_reprocessing(app: FastAPI, client: TestClient,
                                                 actors) -> None:
    t0 = datetime(2026, 10, 1, 9, tzinfo=UTC)
    with session_scope(app.state.sessionmaker) as s:
        patient = add_patient(s, actors.site_a, "MRN-T-1")
        ids = [add_session(s, patient, actors.station, acquired_at=t0 + timedelta(days=i)).id
               for i in range(3)]
        patient_id = patient.id
    reports = [synthetic_report(4.5 + 0.5 * i, 3.0 + i, seed=i) for i in range(3)]
    for sid, report in zip(ids[:2], reports[:2], strict=True):
        _store(app, sid, report)
    h = actors.headers("clinician")
    expected = sorted(r.methods.poff.summary.peak_to_peak_mm for r in reports[:2])
    assert _ys(_poff(client, h, patient_id, "amplitude")) == pytest.approx(expected)
    assert _ys(_poff(client, h, patient_id, "amplitude")) == pytest.approx(expected)  # cached

    _store(app, ids[2], reports[2])
    expected = sorted(r.methods.poff.summary.peak_to_peak_mm for r in reports)
    assert _ys(_poff(client, h, patient_id, "amplitude")) == pytest.approx(expected)

    again = synthetic_report(7.0, 9.0, seed=10)
    _store(app, ids[0], again, reprocess=True)  # the session's newer run replaces its point
    expected = sorted([again.methods.poff.summary.peak_to_peak_mm,
                       *(r.methods.poff.summary.peak_to_peak_mm for r in reports[1:])])
    assert _ys(_poff(client, h, patient_id, "amplitude")) == pytest.approx(expected)
    assert _poff(client, h, patient_id, "amplitude", task="rest") == []  # all are postural

    # the error bars are the quartiles of the usable windows of each session's current run
    traces = _poff(client, h, patient_id, "frequency")
    points = {x: (y, up, down) for t in traces
              for x, y, up, down in zip(t["x"], t["y"], t["error_y"]["array"],
                                        t["error_y"]["arrayminus"], strict=True)}
    first = points[min(points)]
    usable = [w.dominant_frequency_hz for w in again.methods.poff.windows if w.usable]
    q1, q3 = np.percentile(usable, [25, 75])
    median = again.methods.poff.summary.dominant_frequency_hz
    assert first[0] == pytest.approx(median)
    assert first[1] == pytest.approx(max(0.0, q3 - median))
    assert first[2] == pytest.approx(max(0.0, median - q1))


@pytest.mark.parametrize("values", [[5.0], [1.0, 2.0], [3.0, 1.0, 2.0, 10.0],
                                    list(np.random.default_rng(3).normal(5, 1, 17))])
def test_quartiles_are_numpys_linear_percentiles(values: list[float]) -> None:
    assert quartiles(values) == pytest.approx(tuple(np.percentile(values, [25, 75])))
    assert quartiles([]) is None
