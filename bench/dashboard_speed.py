"""Dashboard request times with many sessions: trends, patient page, session report.

One patient with ``--sessions`` analysed sessions (default 200), each stored exactly as
a worker stores a run (``app.pipeline.run.Run.claim`` then ``Run.store``) with a
synthetic 16 s report (``tests.dashboard.synthetic``: POFF, Kinect and accelerometer,
3 200-sample traces).
The app is called in-process (FastAPI's TestClient: no network), as a signed-in
clinician; each request is sent ``--repeat`` + 1 times: the first (cold: the figure
caches empty) time, then the median and 95th percentile of the rest are printed.
Goal: trends and session report p95 ≤ 50 ms with 200 sessions.

Run: ``python bench/dashboard_speed.py [--database-url URL] [--sessions 200] [--repeat 40]``
(default: a throwaway SQLite file; give the PostgreSQL test database's URL to time it).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fastapi.testclient import TestClient  # noqa: E402

from app.auth.sessions import issue_token  # noqa: E402
from app.core.config import Settings  # noqa: E402
from app.core.db import session_scope  # noqa: E402
from app.core.migrate import upgrade_head  # noqa: E402
from app.core.security import hash_password  # noqa: E402
from app.main import create_app  # noqa: E402
from app.models import (  # noqa: E402
    Patient,
    RecordingSession,
    Role,
    SessionStatus,
    Site,
    Station,
    User,
)
from app.pipeline.config import PipelineSettings  # noqa: E402
from app.pipeline.requests import ensure_upload_request  # noqa: E402
from app.pipeline.run import Run  # noqa: E402
from tests.dashboard.synthetic import synthetic_report  # noqa: E402

SECRET = "bench-secret-" + "x" * 40


def seed(factory, n_sessions: int) -> tuple[uuid.UUID, uuid.UUID, uuid.UUID]:
    """A site, a clinician, a station and one patient with ``n_sessions`` stored runs."""
    with session_scope(factory) as db:
        site = Site(name="Bench clinic")
        user = User(email="bench@clinic.example", password_hash=hash_password("bench password 1"),
                    role=Role.clinician, site=site)
        station = Station(name="b-1", station_id="bench-1", site=site, key_hash="0" * 64,
                          key_prefix="tsk_b")
        db.add_all([site, user, station])
        db.flush()
        patient = Patient(site_id=site.id, external_id="MRN-BENCH", pseudonym="P-BENCH")
        db.add(patient)
        db.flush()
        ids = (user.id, station.id, patient.id)
    t0 = datetime(2024, 1, 1, 9, tzinfo=UTC)
    session_ids = []
    for i in range(n_sessions):
        with session_scope(factory) as db:
            s = RecordingSession(
                patient_id=ids[2], station_id=ids[1], acquired_at=t0 + timedelta(days=5 * i),
                limb="right_forearm" if i % 3 else "left_forearm", pose="outstretched",
                clothing="t-shirt", task="postural", medication_state=("on", "off")[i % 2],
                bundle_sha256=uuid.uuid4().hex * 2, bundle_size_bytes=1,
                status=SessionStatus.queued)
            db.add(s)
            db.flush()
            request_id = ensure_upload_request(db, s.id)
            session_ids.append(s.id)
        assert request_id is not None
        # the worker's own claim and store (app.pipeline.run.Run), without the analysis
        run = Run.claim(factory, request_id, f"bench/{uuid.uuid4().hex}", PipelineSettings())
        assert run.held
        report = synthetic_report(5.0 + 0.002 * i, 2.0 + 0.01 * i, seed=i)
        run.store(report, report.parameters.model_dump(mode="json"), {})
    return ids[0], ids[2], session_ids[-1]


def time_ms(client: TestClient, url: str, headers: dict[str, str], repeat: int) -> list[float]:
    """Wall times (ms): the first request (cold: caches empty), then ``repeat`` more."""
    out = []
    for _ in range(repeat + 1):
        start = time.perf_counter()
        response = client.get(url, headers=headers)
        out.append(1000.0 * (time.perf_counter() - start))
        assert response.status_code == 200, (url, response.text[:200])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database-url")
    parser.add_argument("--sessions", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=40)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-dashboard-") as tmp:
        url = args.database_url or f"sqlite:///{Path(tmp) / 'bench.db'}"
        upgrade_head(url)
        settings = Settings(env="test", database_url=url, secret_key=SECRET, research_key=SECRET,
                            data_dir=Path(tmp) / "data", broker_url=None)
        app = create_app(settings)
        start = time.perf_counter()
        user_id, patient_id, session_id = seed(app.state.sessionmaker, args.sessions)
        seeded_s = time.perf_counter() - start
        print(f"seeded {args.sessions} sessions in {seeded_s:.1f} s ({url.split(':')[0]})")
        with session_scope(app.state.sessionmaker) as db:
            token, _ = issue_token(db, user_id, settings, lifetime=timedelta(hours=1))
        headers = {"Authorization": f"Bearer {token}"}
        with TestClient(app) as client:
            rows = [("trends", f"/api/v1/figures/patients/{patient_id}/trends"),
                    ("patient page", f"/api/v1/dashboard/patients/{patient_id}"),
                    ("history", f"/api/v1/patients/{patient_id}/history"),
                    ("session page", f"/api/v1/dashboard/sessions/{session_id}"),
                    ("session figures", f"/api/v1/figures/sessions/{session_id}")]
            print(f"{'request':<16} {'first ms':>9} {'median ms':>10} {'p95 ms':>8}")
            for name, path in rows:
                first, *rest = time_ms(client, path, headers, args.repeat)
                t = np.asarray(rest)
                print(f"{name:<16} {first:>9.1f} {np.median(t):>10.1f} "
                      f"{np.percentile(t, 95):>8.1f}")
        app.state.engine.dispose()


if __name__ == "__main__":
    main()
