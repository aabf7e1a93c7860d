"""Figure builders and dashboard endpoints on a report from a real (small) analysis.

One phantom bundle (480x270, 10 s, with accelerometer) is simulated and analysed by
:func:`app.analysis.analyze_bundle` once per module; the report is stored for three
sessions through the pipeline's own :meth:`app.pipeline.run.Run.store`, and the
endpoints are called through the real app (TestClient) on a migrated SQLite database.
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.analysis.report import Report
from app.auth.sessions import issue_token
from app.core.config import Settings
from app.core.db import make_engine, make_sessionmaker, session_scope
from app.core.migrate import upgrade_head
from app.core.security import hash_password, hash_station_key
from app.dashboard import figures
from app.dashboard.demo import DemoVisit, phantom_params
from app.models import (
    AuditEvent,
    Outcome,
    Patient,
    RecordingSession,
    Role,
    SessionStatus,
    Site,
    Station,
    User,
)
from tests.conftest import REPO_DIR

pytestmark = pytest.mark.slow

TRUTH_FREQ_HZ = 5.4
TRUTH_PEAK_TO_PEAK_MM = 16.0
SECRET = "real-analysis-test-secret-" + "z" * 40


@pytest.fixture(scope="module")
def real_report(tmp_path_factory: pytest.TempPathFactory) -> Report:
    from app.analysis import analyze_bundle
    from app.analysis.phantom import simulate_bundle

    visit = DemoVisit(days_ago=0, limb_side="right", freq_hz=TRUTH_FREQ_HZ,
                      peak_to_peak_mm=TRUTH_PEAK_TO_PEAK_MM,
                      seconds=10.0)
    params = phantom_params(visit, station_id="st-a", external_id="MRN-7", seed=7,
                            acquired_at=datetime(2026, 12, 1, 10, tzinfo=UTC), width_px=480,
                            height_px=270)
    result = simulate_bundle(tmp_path_factory.mktemp("phantom"), params)
    return analyze_bundle(result.bundle_dir)


# --------------------------------------------------------------------------- figures

def test_psd_figure_of_a_real_analysis_marks_each_methods_peak(real_report: Report):
    fig = figures.psd_figure(real_report)
    peaks = {t.meta["method"]: t.x[0] for t in fig.data if t.meta["role"] == "peak"}
    assert set(peaks) == {"poff", "kinect", "accelerometer", "fusion"}
    for method in ("poff", "accelerometer", "fusion"):
        assert abs(peaks[method] - TRUTH_FREQ_HZ) < 0.15, (method, peaks[method])
    lines = [t for t in fig.data if t.meta["role"] == "psd"]
    assert all(len(t.x) == len(t.y) > 50 for t in lines)
    assert all(min(t.y) >= 0 for t in lines)


def test_displacement_and_alignment_of_a_real_analysis(real_report: Report):
    fig = figures.displacement_figure(real_report)
    traces = {t.meta["method"]: t for t in fig.data}
    assert set(traces) == {"poff", "kinect", "accelerometer", "fusion"}
    # one time base: every trace lies within the recording
    for t in traces.values():
        assert min(t.x) >= 0.0 and max(t.x) <= real_report.session.duration_s + 0.1
    # the axis shows the tremor: POFF's peak-to-peak fits with room
    poff_pp = np.percentile(np.abs(traces["poff"].y), 95)
    assert fig.layout.yaxis.range[1] >= poff_pp
    fig = figures.alignment_figure(real_report)
    offset = next(t for t in fig.data if t.meta["role"] == "offset")
    assert offset.x[0] == pytest.approx(real_report.alignment.offset_s)
    assert abs(offset.x[0] - 2.37) < 0.01  # the phantom's accelerometer clock offset


# --------------------------------------------------------------------------- endpoints

@dataclass
class World:
    client: TestClient
    factory: object
    patient_id: uuid.UUID
    sessions: list[uuid.UUID]
    queued: uuid.UUID
    headers_a: dict[str, str]
    headers_b: dict[str, str]
    headers_researcher: dict[str, str]
    clinician_a: uuid.UUID


def _store(factory, session_id: uuid.UUID, report: Report) -> None:
    from tests.pipeline.helpers import store_report

    store_report(factory, session_id, report)


@pytest.fixture(scope="module")
def world(real_report: Report, tmp_path_factory: pytest.TempPathFactory):
    from app.main import create_app

    root = tmp_path_factory.mktemp("dashboard-api")
    url = f"sqlite:///{root / 'tremor.db'}"
    upgrade_head(url)
    settings = Settings(env="test", database_url=url, secret_key=SECRET, research_key=SECRET,
                        data_dir=root / "data")
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    pw = hash_password("pw for tests")
    with session_scope(factory) as db:
        a, b = Site(name="A"), Site(name="B")
        station = Station(name="st-a", station_id="st-a", site=a,
                          key_hash=hash_station_key("tsk_t"),
                          key_prefix="tsk")
        users = [User(email=e, password_hash=pw, role=r, site=s) for e, r, s in
                 (("ca@x.example", Role.clinician, a), ("cb@x.example", Role.clinician, b),
                  ("r@x.example", Role.researcher, b))]
        db.add_all([a, b, station, *users])
        db.flush()
        patient = Patient(site_id=a.id, external_id="MRN-7", pseudonym="P-TESTREAL7")
        db.add(patient)
        db.flush()
        rows = [RecordingSession(patient_id=patient.id, station_id=station.id,
                                 acquired_at=(datetime(2026, 11, 1, 10, tzinfo=UTC)
                                              + timedelta(days=14 * i)),
                                 limb="right_forearm", pose="outstretched", clothing="t-shirt",
                                 bundle_sha256=uuid.uuid4().hex * 2, bundle_size_bytes=1,
                                 status=SessionStatus.queued) for i in range(4)]
        db.add_all(rows)
        db.flush()
        ids = [r.id for r in rows]
        patient_id, user_ids = patient.id, [u.id for u in users]
    for session_id in ids[:3]:
        _store(factory, session_id, real_report)

    def headers(user_id):
        with session_scope(factory) as db:
            token, _ = issue_token(db, user_id, settings, lifetime=timedelta(minutes=5))
        return {"Authorization": f"Bearer {token}"}

    with TestClient(create_app(settings)) as client:
        yield World(client, factory, patient_id, ids[:3], ids[3], headers(user_ids[0]),
                    headers(user_ids[1]), headers(user_ids[2]), user_ids[0])
    engine.dispose()


def _events(world: World, action: str) -> list[AuditEvent]:
    with session_scope(world.factory) as db:
        return list(db.scalars(select(AuditEvent).where(AuditEvent.action == action)))


def test_patient_list_has_latest_poff_counts_and_marks(world: World, real_report: Report):
    body = world.client.get("/api/v1/dashboard/patients", headers=world.headers_a).json()
    (row,) = body["patients"]
    assert row["external_id"] == "MRN-7" and row["n_sessions"] == 4
    (latest,) = row["latest"]
    summary = real_report.methods.poff.summary
    assert latest["frequency_hz"] == pytest.approx(summary.dominant_frequency_hz)
    assert latest["peak_to_peak_mm"] == pytest.approx(summary.peak_to_peak_mm)
    assert latest["session_id"] == str(world.sessions[-1])
    assert row["marks"]["queued"] == 1 and row["marks"]["failed"] == 0
    assert world.client.get("/api/v1/dashboard/patients", params={"q": "NOPE"},
                            headers=world.headers_a).json() == {"patients": []}
    # the other site's clinician does not see the patient
    assert world.client.get("/api/v1/dashboard/patients",
                            headers=world.headers_b).json() == {"patients": []}


def test_opening_a_report_clears_its_new_mark(world: World):
    def new_count() -> int:
        return world.client.get("/api/v1/dashboard/patients", headers=world.headers_a).json(
        )["patients"][0]["marks"]["new"]

    before = new_count()
    rows = world.client.get(f"/api/v1/dashboard/patients/{world.patient_id}",
                            headers=world.headers_a).json()
    unopened = [r["id"] for r in rows["sessions"] if r["is_new"]]
    assert len(unopened) == before
    if unopened:
        assert world.client.get(f"/api/v1/dashboard/sessions/{unopened[0]}",
                                headers=world.headers_a).status_code == 200
        assert new_count() == before - 1


def test_session_page_reports_words_and_windows(world: World, real_report: Report):
    body = world.client.get(f"/api/v1/dashboard/sessions/{world.sessions[0]}",
                            headers=world.headers_a).json()
    assert body["status"] == "done" and body["status_words"] == "Analysed"
    report = body["report"]
    assert [m["method"] for m in report["summary"]] == ["poff", "kinect", "accelerometer",
                                                        "fusion"]
    assert len(report["windows"]["poff"]) == len(real_report.methods.poff.windows)
    unusable = [w for w in report["windows"]["poff"] if not w["usable"]]
    assert all(w["flags"] for w in unusable)  # every unusable window says why
    assert isinstance(report["quality_words"], list)
    queued = world.client.get(f"/api/v1/dashboard/sessions/{world.queued}",
                              headers=world.headers_a).json()
    assert queued["report"] is None and queued["status_words"] == "Uploaded: waiting to be analysed"


def test_trend_figures_draw_every_analysed_session_with_window_quartiles(world: World,
                                                                         real_report: Report):
    body = world.client.get(f"/api/v1/figures/patients/{world.patient_id}/trends",
                            headers=world.headers_a).json()
    (limb,) = body["limbs"]
    assert limb["limb"] == "right_forearm"
    poff = next(t for t in limb["frequency"]["data"] if t["meta"]["method"] == "poff")
    assert len(poff["x"]) == 3
    usable = [w.dominant_frequency_hz for w in real_report.methods.poff.windows if w.usable]
    q1, q3 = np.percentile(usable, [25, 75])
    median = real_report.methods.poff.summary.dominant_frequency_hz
    assert poff["error_y"]["array"][0] == pytest.approx(max(0.0, q3 - median))
    assert poff["error_y"]["arrayminus"][0] == pytest.approx(max(0.0, median - q1))
    amp = next(t for t in limb["amplitude"]["data"] if t["meta"]["method"] == "poff")
    assert amp["y"][0] == pytest.approx(real_report.methods.poff.summary.peak_to_peak_mm)
    # the camera + IMU fusion is in the report, not in the clinicians' trends
    assert real_report.methods.fusion is not None
    assert not [t for q in ("frequency", "amplitude") for t in limb[q]["data"]
                if t["meta"].get("method") == "fusion"]


def test_session_figures_and_their_audit(world: World):
    before = len(_events(world, "figure.session"))
    body = world.client.get(f"/api/v1/figures/sessions/{world.sessions[1]}",
                            headers=world.headers_a).json()
    assert set(body) == {"psd", "displacement", "alignment"}
    assert sum(1 for t in body["psd"]["data"] if t["meta"]["role"] == "psd") == 4
    events = _events(world, "figure.session")
    assert len(events) == before + 1
    assert events[-1].outcome is Outcome.allowed and events[-1].session_id == world.sessions[1]
    assert events[-1].actor_id == world.clinician_a and events[-1].patient_id == world.patient_id


def test_out_of_scope_is_404_and_audited_researchers_refused(world: World):
    for path in (f"/api/v1/figures/sessions/{world.sessions[0]}",
                 f"/api/v1/dashboard/sessions/{world.sessions[0]}",
                 f"/api/v1/dashboard/patients/{world.patient_id}",
                 f"/api/v1/figures/patients/{world.patient_id}/trends"):
        response = world.client.get(path, headers=world.headers_b)
        assert response.status_code == 404, path
        assert response.headers["content-type"].startswith("application/problem+json")
        assert world.client.get(path, headers=world.headers_researcher).status_code == 403
        assert world.client.get(path).status_code == 401
    refused = _events(world, "figure.session")
    assert any(e.outcome is Outcome.not_found and e.session_id == world.sessions[0]
               for e in refused)
    assert world.client.get(f"/api/v1/figures/sessions/{world.queued}",
                            headers=world.headers_a).status_code == 404


def test_pages_and_plotly_are_served_locally(world: World):
    import plotly

    for path in ("/", "/patients", f"/patients/{world.patient_id}",
                 f"/sessions/{world.sessions[0]}"):
        response = world.client.get(path)
        assert (response.status_code == 200
                and response.headers["content-type"].startswith("text/html"))
        assert "default-src 'self'" in response.headers["content-security-policy"]
    js = world.client.get("/static/vendor/plotly-basic-4.1.1.min.js")
    assert js.status_code == 200 and js.headers["content-encoding"] == "gzip"
    assert "immutable" in js.headers["cache-control"]
    # the partial bundle is the plotly.js version the Python package writes figures for
    full = (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_text()[:200]
    assert f"v{full.split(' v', 1)[1].split()[0]}" in js.text[:200]
    assert world.client.get("/static/vendor/missing-1.0.js").status_code == 404
    assert world.client.get("/static/js/api.js").status_code == 200
    for bad in ("/static/../pyproject.toml", "/static/%2e%2e/app/main.py", "/static/js/missing.js"):
        assert world.client.get(bad).status_code == 404


def test_no_page_refers_to_another_host():
    frontend = REPO_DIR / "frontend"
    for path in frontend.rglob("*"):
        if path.is_file() and path.parent.name != "vendor":  # third party: see the browser tests
            text = path.read_text(encoding="utf-8")
            assert "http://" not in text and "https://" not in text and "//cdn" not in text, path
    for page in ("patient.html", "session.html"):
        assert 'src="/static/vendor/plotly-basic-' in (frontend / page).read_text(encoding="utf-8")
