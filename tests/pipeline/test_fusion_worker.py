"""A phantom session with an IMU through a real worker: the stored report carries the
camera + IMU fusion, and the store and the research export have its rows."""
from __future__ import annotations

import pytest
from sqlalchemy import select

from app.analysis.phantom import SimulationParams
from app.core.db import session_scope
from app.models import SessionStatus
from app.models.analysis import AnalysisRun, AnalysisWindow, SessionSummary
from app.pipeline.repository import served_report
from app.research.schemas import CohortFilters
from app.research.service import cohort_rows
from tests.pipeline.conftest import PHANTOM
from tests.pipeline.helpers import analyse_in_worker

pytestmark = [pytest.mark.postgres, pytest.mark.redis, pytest.mark.slow]


def test_a_worker_stores_the_fusion_of_a_phantom_session_with_an_imu(
        pg_url, pg_factory, broker_url, queue_name, sender, phantom_bundle, tmp_path):
    sid, state = analyse_in_worker(pg_factory, database_url=pg_url, broker_url=broker_url,
                                   queue=queue_name, sender=sender, bundle_dir=phantom_bundle,
                                   tmp_path=tmp_path, timeout_s=240)
    assert state[0] is SessionStatus.done, state
    with session_scope(pg_factory) as db:
        run = db.scalar(select(AnalysisRun).where(AnalysisRun.session_id == sid))
        assert run is not None
        report = served_report(run)
        assert report is not None and "fusion" in run.timings_s["analysis_stages_s"]
        fusion = report.methods.fusion
        assert fusion is not None and report.alignment is not None
        assert fusion.summary.verdict == "tremor"
        assert fusion.summary.dominant_frequency_hz == pytest.approx(PHANTOM["freq_hz"], abs=0.1)
        # windows after the shake at the start (which every method reads in its first
        # windows) read the phantom's tremor
        shake = SimulationParams(**PHANTOM)
        steady = [w for w in fusion.windows
                  if w.usable and w.start_s >= shake.shake_start_s + shake.shake_s]
        assert steady and all(w.peak_to_peak_mm == pytest.approx(PHANTOM["peak_to_peak_mm"],
                                                                 rel=0.1) for w in steady)
        summaries = {s.method: s for s in db.scalars(
            select(SessionSummary).where(SessionSummary.session_id == sid))}
        assert {"poff", "fusion"} <= set(summaries)
        assert summaries["fusion"].verdict == "tremor"
        n_windows = len(db.scalars(select(AnalysisWindow).where(
            AnalysisWindow.run_id == run.id, AnalysisWindow.method == "fusion")).all())
        assert n_windows == len(fusion.windows)
        rows = list(cohort_rows(db, b"k" * 32, CohortFilters(method="fusion")))
    assert len(rows) == 1 and rows[0].method == "fusion" and rows[0].verdict == "tremor"
    assert rows[0].reference_frequency_hz is not None  # the accelerometer's, same run
