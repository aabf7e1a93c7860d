"""Store one analysis result: the run, every window, the summaries and the alignment.

The rows are written into the transaction of :meth:`app.pipeline.run.Run.store`,
which has taken the session row's lock and ended the request by compare-and-set on
its owner (so a worker that lost its lease stores nothing): another connection sees
either nothing or the whole run. ``unique(request_id)`` on runs makes a second store
of the same request fail even if everything else went wrong.
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import func, insert, select, text, update
from sqlalchemy.orm import Session

from app.analysis.report import MethodResult, Report
from app.models import RecordingSession
from app.models.analysis import (
    AnalysisAlignment,
    AnalysisRun,
    AnalysisWindow,
    SessionSummary,
)
from app.pipeline.clinical_run import becomes_clinical


@dataclass(frozen=True)
class StoredRun:
    run_id: uuid.UUID
    run_number: int
    n_windows: int


def backend_pid(db: Session) -> int | None:
    """The PostgreSQL backend of ``db``'s connection (``None`` on SQLite)."""
    if db.get_bind().dialect.name != "postgresql":
        return None
    return int(db.execute(text("SELECT pg_backend_pid()")).scalar_one())


def _window_rows(run_id: uuid.UUID, method: str, result: MethodResult) -> list[dict[str, Any]]:
    return [
        {
            "run_id": run_id, "method": method, "window_index": i,
            "start_s": w.start_s, "duration_s": w.duration_s,
            "dominant_frequency_hz": w.dominant_frequency_hz,
            "burg_frequency_hz": w.burg_frequency_hz, "lsq_frequency_hz": w.lsq_frequency_hz,
            "peak_to_peak_mm": w.peak_to_peak_mm, "rms_mm": w.rms_mm, "usable": w.usable,
            "quality": w.quality.model_dump(mode="json"),
            "psd": None if w.psd is None else w.psd.model_dump(mode="json"),
        }
        for i, w in enumerate(result.windows)
    ]


#: ``MethodSummary`` fields stored as ``session_summaries`` columns of the same name.
SUMMARY_FIELDS = ("verdict", "verdict_reasons", "dominant_frequency_hz", "peak_to_peak_mm",
                  "rms_mm", "n_windows", "usable_s", "limited", "detection_limit_mm",
                  "frequency_iqr_hz", "peak_to_peak_iqr_mm", "tremor_time_fraction", "advice",
                  "peak_to_peak_max_mm")


def _summary_columns(result: MethodResult) -> dict[str, Any]:
    s = result.summary
    values = {name: getattr(s, name) for name in SUMMARY_FIELDS}
    values["verdict_reasons"] = list(s.verdict_reasons)
    values["n_windows_total"] = s.n_windows_total or len(result.windows)
    low, high = s.peak_to_peak_ci_mm or (None, None)
    values["peak_to_peak_ci_low_mm"], values["peak_to_peak_ci_high_mm"] = low, high
    low, high = s.peak_to_peak_max_ci_mm or (None, None)
    values["peak_to_peak_max_ci_low_mm"], values["peak_to_peak_max_ci_high_mm"] = low, high
    values["detection_limit_by_band"] = [b.model_dump() for b in s.detection_limit_by_band]
    return values


def write_run(
    db: Session,
    *,
    request_id: uuid.UUID,
    session_id: uuid.UUID,
    worker: str,
    report: Report,
    parameters: dict[str, Any],
    timings_s: dict[str, Any],
    started_at: datetime,
    finished_at: datetime,
) -> StoredRun:
    """Write the run of ``request_id`` with its windows, summaries and alignment into
    the caller's transaction (which has locked the session row and ended the request)."""
    sess = db.execute(
        select(RecordingSession.patient_id, RecordingSession.limb,
               RecordingSession.acquired_at, RecordingSession.bundle_sha256)
        .where(RecordingSession.id == session_id)
    ).one()
    clinical = becomes_clinical(db, session_id, parameters)
    run_number = 1 + (db.scalar(
        select(func.max(AnalysisRun.run_number)).where(AnalysisRun.session_id == session_id)
    ) or 0)
    run = AnalysisRun(
        session_id=session_id, request_id=request_id, run_number=run_number,
        bundle_sha256=sess.bundle_sha256, algorithm_version=report.algorithm_version,
        parameters=parameters, timings_s=timings_s, report=report.model_dump(mode="json"),
        wrist_depth_m=report.session.wrist_depth_m,
        video_codec=report.session.video_codec[:32] if report.session.video_codec else None,
        worker=worker, started_at=started_at, finished_at=finished_at,
    )
    db.add(run)
    db.flush()
    windows: list[dict[str, Any]] = []
    summaries: list[dict[str, Any]] = []
    for method, result in report.methods.present():
        windows += _window_rows(run.id, method, result)
        summaries.append({
            "run_id": run.id, "session_id": session_id, "patient_id": sess.patient_id,
            "limb": sess.limb, "method": method, "acquired_at": sess.acquired_at,
            "current": clinical, **_summary_columns(result),
        })
    if windows:
        db.execute(insert(AnalysisWindow), windows)
    # Only the clinical run of a session shows in the patient history (app.pipeline
    # .clinical_run): the latest run of default parameters unless another is promoted.
    if clinical:
        db.execute(
            update(SessionSummary).where(SessionSummary.session_id == session_id)
            .values(current=False).execution_options(synchronize_session=False)
        )
    if summaries:
        db.execute(insert(SessionSummary), summaries)
    if report.alignment is not None:
        a = report.alignment
        db.add(AnalysisAlignment(
            run_id=run.id, offset_s=a.offset_s, ncc_peak=a.ncc_peak, drift_ppm=a.drift_ppm,
            reference=a.reference, lag_s=list(a.lag_s), ncc=list(a.ncc),
        ))
    db.flush()
    return StoredRun(run.id, run_number, len(windows))
