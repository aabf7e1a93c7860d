"""API schemas of the pipeline routes (reprocess, runs, patient history)."""
from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.analysis.methods import by_method
from app.analysis.report import AnalysisParameters, MethodSummary, Verdict
from app.models import SessionStatus
from app.models.analysis import RequestReason, RequestState


class ReprocessIn(BaseModel):
    """Optional body of ``POST /sessions/{id}/reprocess``."""

    model_config = ConfigDict(extra="forbid")

    parameters: AnalysisParameters | None = Field(
        None, description="analysis parameters for the new run (default: the defaults)")


class ReprocessAccepted(BaseModel):
    session_id: uuid.UUID
    request_id: uuid.UUID
    status: SessionStatus
    #: False when a reprocess of this session was already waiting (returned instead).
    created: bool


class RunOut(BaseModel):
    """One stored analysis run. Researchers get dates only."""

    id: uuid.UUID
    run_number: int
    request_id: uuid.UUID
    reason: RequestReason
    algorithm_version: str
    bundle_sha256: str
    parameters: dict[str, Any]
    timings_s: dict[str, Any]
    #: The run the report serves by default (the history and research rows read it).
    clinical: bool = False
    #: ``parameters`` that differ from the defaults (empty: the default analysis).
    changed_parameters: dict[str, Any] = {}
    #: The user who asked for the run (clinicians; ``None``: the upload's analysis).
    requested_by_id: uuid.UUID | None = None
    finished_at: datetime | None = None  # clinicians
    finished_on: date


class RequestOut(BaseModel):
    """A processing request not (yet) stored as a run: waiting, running or failed."""

    id: uuid.UUID
    reason: RequestReason
    state: RequestState
    error: str | None = None
    claims: int
    interruptions: int


class RunsOut(BaseModel):
    session_id: uuid.UUID
    status: SessionStatus
    runs: list[RunOut]
    #: Requests without a run (pending, running, failed), newest first.
    requests: list[RequestOut]


def _same_as_report(name: str) -> str:
    """The report's description of a ``MethodSummary`` field (one definition per name)."""
    return MethodSummary.model_fields[name].description or ""


class GroundTruth(BaseModel):
    """The session's accelerometer summary, beside a contactless method's point."""

    verdict: Verdict | None = Field(description=_same_as_report("verdict"))
    dominant_frequency_hz: float | None = Field(
        description=_same_as_report("dominant_frequency_hz"))
    peak_to_peak_mm: float | None = Field(description=_same_as_report("peak_to_peak_mm"))
    n_windows: int = Field(description=_same_as_report("n_windows"))


class HistoryPoint(BaseModel):
    """One session's summary of one method: the report's ``MethodSummary`` fields, same
    names and meanings (without the PSD and the reasons)."""

    session_id: uuid.UUID
    acquired_at: datetime | None = None  # clinicians
    acquired_on: date
    verdict: Verdict | None = Field(description=_same_as_report("verdict"))
    dominant_frequency_hz: float | None = Field(
        description=_same_as_report("dominant_frequency_hz"))
    peak_to_peak_mm: float | None = Field(description=_same_as_report("peak_to_peak_mm"))
    rms_mm: float | None = Field(description=_same_as_report("rms_mm"))
    n_windows: int = Field(description=_same_as_report("n_windows"))
    n_windows_total: int = Field(description=_same_as_report("n_windows_total"))
    usable_s: float | None = Field(description=_same_as_report("usable_s"))
    limited: bool | None = Field(description=_same_as_report("limited"))
    detection_limit_mm: float | None = Field(description=_same_as_report("detection_limit_mm"))
    frequency_iqr_hz: float | None = Field(description=_same_as_report("frequency_iqr_hz"))
    peak_to_peak_iqr_mm: float | None = Field(description=_same_as_report("peak_to_peak_iqr_mm"))
    ground_truth: GroundTruth | None = Field(
        None, description="the reference method's summary of the same session (the other "
                          "methods' points)")


class LimbHistory(BaseModel):
    """One limb's points per registered method (:mod:`app.analysis.methods`), in the
    registry's listing order, every method present (an empty list where it has none):
    ``{"poff": [...], "kinect": [...], "accelerometer": [], ...}``."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, list[HistoryPoint]] = Field(init=False)

    @model_validator(mode="before")
    @classmethod
    def _by_registry(cls, data: Any) -> Any:
        return by_method(data, lambda _: []) if isinstance(data, dict) else data

    def of(self, method: str) -> list[HistoryPoint]:
        """The points of ``method``, oldest first."""
        return (self.__pydantic_extra__ or {}).get(method, [])


class PatientHistory(BaseModel):
    """Per limb and per method, the time series of session summaries (oldest first)."""

    patient_id: uuid.UUID
    pseudonym: str
    external_id: str | None = None  # clinicians
    limbs: dict[str, LimbHistory]


class ScaleEstimateOut(BaseModel):
    """One rating-scale item estimated from the measurement (:mod:`app.analysis.scales`):
    ``low == high`` is one score, otherwise "between" them. Never a clinician's rating."""

    scale: str
    item: str
    title: str
    low: float
    high: float
    text: str = Field(description="e.g. 'MDS-UPDRS 3.15 (postural tremor of the hands): 1, "
                                  "estimate from the measurement'")
    basis: str = Field(description="what the estimate rests on, in words")


class LimbResult(BaseModel):
    """The clinical method's summary of one limb, as the station prints it."""

    limb: str
    method: str
    verdict: Verdict = Field(description=_same_as_report("verdict"))
    verdict_reasons: list[str] = Field(description=_same_as_report("verdict_reasons"))
    dominant_frequency_hz: float | None = Field(
        description=_same_as_report("dominant_frequency_hz"))
    peak_to_peak_mm: float | None = Field(description=_same_as_report("peak_to_peak_mm"))
    peak_to_peak_ci_mm: list[float] | None = Field(
        description=_same_as_report("peak_to_peak_ci_mm"))
    detection_limit_mm: float | None = Field(description=_same_as_report("detection_limit_mm"))
    scale_estimates: list[ScaleEstimateOut] = Field(
        description="the items the session's task decides (none for not_measurable)")
    advice: str | None = Field(description="not_measurable: what to do, led by 'record again'")


class StationResult(BaseModel):
    """``GET /sessions/{id}/result``: the analysis outcome the station shows before the
    patient leaves (the uploading station and the site's clinicians read it)."""

    session_id: uuid.UUID
    status: SessionStatus
    finished: bool = Field(description="analysed (a report is stored) or failed: nothing "
                                       "more will come without a new request")
    stage: str | None = None
    progress_pct: float | None = None
    error: str | None = Field(None, description="why the analysis failed")
    advice: str | None = Field(None, description="failed: what to do, led by 'record again'")
    report_url: str = Field(description="the session's page on the dashboard")
    limbs: list[LimbResult] = Field(description="one entry per analysed limb")
