"""Processing requests, analysis runs and their results (the pipeline's tables).

One :class:`ProcessingRequest` is one reason to analyse a session (the upload, a
clinician's reprocess, a recovery by the sweep). Its id travels in the task message,
so a repeated delivery of the same message finds the same row, while a new
reprocess is a new row and therefore a new run. The request row also holds the
*lease* that keeps one session from being analysed twice at once.

An :class:`AnalysisRun` is the stored result of one request: the report document and,
flattened for queries, its windows, per-method summaries and alignment, all written
in one transaction. ``unique(request_id)`` (and the wider unique key with the bundle
SHA-256 and algorithm version) makes a second store of the same request fail.

:class:`SessionSummary` is the narrow table the patient history reads, indexed by
(patient, limb, method, acquired_at), so the history never parses report JSON.
"""
from __future__ import annotations

import enum
import uuid
from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import Mapped, mapped_column

from app.models.base import Base, Timestamps, UUIDPk, portable_enum, utcnow

#: JSON documents: JSONB on PostgreSQL, JSON text on SQLite.
JSONDoc = JSON().with_variant(JSONB(), "postgresql")
_BigId = BigInteger().with_variant(Integer, "sqlite")


class RequestState(enum.StrEnum):
    pending = "pending"
    running = "running"
    done = "done"
    failed = "failed"


class RequestReason(enum.StrEnum):
    upload = "upload"
    reprocess = "reprocess"
    recovery = "recovery"


class ProcessingRequest(UUIDPk, Timestamps, Base):
    """One request to analyse a session, with its delivery lease."""

    __tablename__ = "processing_requests"
    __table_args__ = (
        Index("ix_processing_requests_session_id_state", "session_id", "state"),
        Index("ix_processing_requests_state_enqueued_at", "state", "enqueued_at"),
    )

    session_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    reason: Mapped[RequestReason] = mapped_column(portable_enum(RequestReason, "request_reason"))
    #: The user who asked for a reprocess (plain column: users are never deleted).
    requested_by_id: Mapped[uuid.UUID | None]
    #: Analysis parameters (``AnalysisParameters`` as JSON); null means the defaults.
    parameters: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)
    state: Mapped[RequestState] = mapped_column(
        portable_enum(RequestState, "request_state"), default=RequestState.pending
    )
    #: Last time a message for this request was sent (the sweep re-sends stale ones).
    enqueued_at: Mapped[datetime | None]
    #: Who holds the lease (worker host/pid and task attempt) and until when.
    lease_owner: Mapped[str | None] = mapped_column(String(200))
    lease_expires_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    #: Deliveries that claimed the request, and how many of them ended without a
    #: result or a clean release (worker killed, lease lost): capped.
    claims: Mapped[int] = mapped_column(Integer, default=0)
    interruptions: Mapped[int] = mapped_column(Integer, default=0)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    error: Mapped[str | None] = mapped_column(Text)


class AnalysisRun(UUIDPk, Base):
    """The stored result of one processing request."""

    __tablename__ = "analysis_runs"
    __table_args__ = (
        UniqueConstraint("request_id", name="uq_analysis_runs_request_id"),
        UniqueConstraint("session_id", "run_number", name="uq_analysis_runs_session_run"),
        UniqueConstraint(
            "session_id", "bundle_sha256", "algorithm_version", "request_id",
            name="uq_analysis_runs_delivery",
        ),
    )

    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    request_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("processing_requests.id", ondelete="CASCADE")
    )
    #: 1, 2, ... within the session; the report shows the clinical run unless asked
    #: (:mod:`app.pipeline.clinical_run`).
    run_number: Mapped[int] = mapped_column(Integer)
    bundle_sha256: Mapped[str] = mapped_column(String(64))
    algorithm_version: Mapped[str] = mapped_column(String(64))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    #: Pipeline timings (materialise, analyse, store, total) and the analysis' own.
    timings_s: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    #: The ``Report`` document, exactly as the analysis produced it.
    report: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    #: The report's ``session.wrist_depth_m`` and ``session.video_codec``, as columns
    #: (the research rows' recording conditions).
    wrist_depth_m: Mapped[float | None] = mapped_column(Float)
    video_codec: Mapped[str | None] = mapped_column(String(32))
    worker: Mapped[str | None] = mapped_column(String(200))
    started_at: Mapped[datetime]
    finished_at: Mapped[datetime]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AnalysisWindow(Base):
    """One analysis window of one method in one run, with its PSD."""

    __tablename__ = "analysis_windows"
    __table_args__ = (
        UniqueConstraint(
            "run_id", "method", "window_index", name="uq_analysis_windows_run_method_index"
        ),
    )

    id: Mapped[int] = mapped_column(_BigId, primary_key=True)
    run_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("analysis_runs.id", ondelete="CASCADE"))
    method: Mapped[str] = mapped_column(String(16))
    window_index: Mapped[int] = mapped_column(Integer)
    start_s: Mapped[float] = mapped_column(Float)
    duration_s: Mapped[float] = mapped_column(Float)
    dominant_frequency_hz: Mapped[float | None] = mapped_column(Float)
    burg_frequency_hz: Mapped[float | None] = mapped_column(Float)
    lsq_frequency_hz: Mapped[float | None] = mapped_column(Float)
    peak_to_peak_mm: Mapped[float | None] = mapped_column(Float)
    rms_mm: Mapped[float | None] = mapped_column(Float)
    usable: Mapped[bool] = mapped_column(Boolean)
    quality: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    psd: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)


class SessionSummary(Base):
    """Per-method session summary of one run: the rows the patient history reads.

    ``current`` is true for the session's clinical run only (set in the store
    transaction, or by a promotion: :mod:`app.pipeline.clinical_run`), so a
    reprocessed session appears once in the history.
    """

    __tablename__ = "session_summaries"
    __table_args__ = (
        UniqueConstraint("run_id", "method", name="uq_session_summaries_run_method"),
        Index("ix_session_summaries_history", "patient_id", "limb", "method", "acquired_at"),
    )

    id: Mapped[int] = mapped_column(_BigId, primary_key=True)
    run_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("analysis_runs.id", ondelete="CASCADE"))
    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    patient_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("patients.id", ondelete="CASCADE"))
    limb: Mapped[str] = mapped_column(String(32))
    method: Mapped[str] = mapped_column(String(16))
    acquired_at: Mapped[datetime]
    current: Mapped[bool] = mapped_column(Boolean, default=True)
    #: The report's ``MethodSummary`` fields, same names and meanings.
    verdict: Mapped[str | None] = mapped_column(String(16))
    verdict_reasons: Mapped[list[str] | None] = mapped_column(JSONDoc)
    dominant_frequency_hz: Mapped[float | None] = mapped_column(Float)
    peak_to_peak_mm: Mapped[float | None] = mapped_column(Float)
    rms_mm: Mapped[float | None] = mapped_column(Float)
    n_windows: Mapped[int] = mapped_column(Integer)
    n_windows_total: Mapped[int] = mapped_column(Integer)
    usable_s: Mapped[float | None] = mapped_column(Float)
    limited: Mapped[bool | None] = mapped_column(Boolean)
    detection_limit_mm: Mapped[float | None] = mapped_column(Float)
    frequency_iqr_hz: Mapped[float | None] = mapped_column(Float)
    peak_to_peak_iqr_mm: Mapped[float | None] = mapped_column(Float)
    #: ``peak_to_peak_ci_mm`` as its two ends.
    peak_to_peak_ci_low_mm: Mapped[float | None] = mapped_column(Float)
    peak_to_peak_ci_high_mm: Mapped[float | None] = mapped_column(Float)
    peak_to_peak_max_mm: Mapped[float | None] = mapped_column(Float)
    #: ``peak_to_peak_max_ci_mm`` as its two ends.
    peak_to_peak_max_ci_low_mm: Mapped[float | None] = mapped_column(Float)
    peak_to_peak_max_ci_high_mm: Mapped[float | None] = mapped_column(Float)
    detection_limit_by_band: Mapped[list[dict[str, Any]] | None] = mapped_column(JSONDoc)
    tremor_time_fraction: Mapped[float | None] = mapped_column(Float)
    advice: Mapped[str | None] = mapped_column(Text)


class AnalysisAlignment(Base):
    """Accelerometer-to-Kinect clock alignment of one run (absent without accelerometer)."""

    __tablename__ = "analysis_alignments"

    run_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("analysis_runs.id", ondelete="CASCADE"), primary_key=True
    )
    offset_s: Mapped[float] = mapped_column(Float)
    ncc_peak: Mapped[float] = mapped_column(Float)
    drift_ppm: Mapped[float | None] = mapped_column(Float)
    reference: Mapped[str] = mapped_column(String(16))
    lag_s: Mapped[list[float]] = mapped_column(JSONDoc)
    ncc: Mapped[list[float]] = mapped_column(JSONDoc)
