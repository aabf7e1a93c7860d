"""What the dashboard's JSON endpoints answer (clinician views: hospital ids, exact times).

Every number has the report's name and meaning (:mod:`app.analysis.report`):
``peak_to_peak_mm`` is the clinical amplitude, the peak-to-peak excursion of the tremor.
"""
from __future__ import annotations

import uuid
from datetime import datetime

from pydantic import BaseModel, Field

from app.core.limits import multiline_text
from app.models import SessionStatus

#: Longest clinician note, characters (the manifest's operator note has the same bound).
MAX_NOTE_CHARS = 2000


class SessionContext(BaseModel):
    """The clinical context a session was recorded in (the manifest's fields)."""

    task: str = "postural"
    medication_state: str = "unknown"
    last_dose_at: datetime | None = None
    #: Time from the last dose to the start of the recording, hours.
    hours_since_dose_h: float | None = None
    stimulation: str = "unknown"
    #: The context in words, e.g. "postural · medication OFF · DBS on".
    words: str = ""


class StatusMarks(BaseModel):
    """Sessions that need a look: analysed but not opened by you, waiting or running, failed."""

    new: int = 0
    queued: int = 0
    processing: int = 0
    failed: int = 0


class LatestLimb(BaseModel):
    limb: str
    limb_label: str
    session_id: uuid.UUID
    acquired_at: datetime
    verdict: str | None = None
    verdict_words: str | None = None
    frequency_hz: float | None
    peak_to_peak_mm: float | None
    #: No tremor: the smallest peak-to-peak the recording would have shown.
    detection_limit_mm: float | None = None
    limited: bool | None = None


class PatientRow(BaseModel):
    id: uuid.UUID
    external_id: str
    n_sessions: int
    last_session_at: datetime | None
    latest: list[LatestLimb]
    marks: StatusMarks


class PatientList(BaseModel):
    patients: list[PatientRow]


class SessionRow(BaseModel):
    id: uuid.UUID
    acquired_at: datetime
    limb: str
    limb_label: str
    pose: str
    clothing: str | None
    status: SessionStatus
    status_words: str
    is_new: bool
    stage: str | None
    progress_pct: float | None
    error: str | None
    poff_verdict: str | None = None
    verdict_words: str | None = None
    poff_frequency_hz: float | None = None
    poff_peak_to_peak_mm: float | None = None
    poff_peak_to_peak_ci_mm: list[float] | None = None
    poff_detection_limit_mm: float | None = None
    n_windows: int = 0
    n_windows_total: int = 0
    usable_s: float | None = None
    limited: bool | None = None
    context: SessionContext = SessionContext()
    acknowledged: bool = False
    n_notes: int = 0


class MedicationResponse(BaseModel):
    """Median POFF peak to peak OFF vs ON levodopa, sessions of one task and limb."""

    task: str
    limb: str
    limb_label: str
    off_peak_to_peak_mm: float | None
    n_off: int
    on_peak_to_peak_mm: float | None
    n_on: int
    #: (ON - OFF) / OFF, percent; negative: the tremor is smaller ON.
    change_pct: float | None
    words: str


class PatientPage(BaseModel):
    id: uuid.UUID
    external_id: str
    sessions: list[SessionRow]
    medication_response: list[MedicationResponse] = []


class ScaleEstimateView(BaseModel):
    """One rating-scale item estimated from the measurement (:mod:`app.analysis.scales`):
    ``low == high`` is one score, otherwise "between" them."""

    scale: str
    item: str
    title: str
    low: float
    high: float
    between: bool
    #: e.g. "MDS-UPDRS 3.15 (postural tremor of the hands): 2, estimate from the measurement"
    text: str
    #: What it rests on, e.g. "largest window 16.5 mm peak-to-peak (95 % interval ...)".
    basis: str


class Headline(BaseModel):
    """The clinical headline of one limb and task (one session, the clinical method)."""

    session_id: uuid.UUID
    acquired_at: datetime
    limb: str
    limb_label: str
    task: str
    task_words: str
    medication_state: str
    medication_words: str
    method: str
    method_label: str
    verdict: str | None
    verdict_words: str
    #: The result in one sentence, e.g. "Tremor measured: 5.3 Hz, 16.5 mm peak-to-peak
    #: (95 % interval 14.1-18.9 mm)" or "No tremor detected: a tremor of 1.2 mm ...".
    sentence: str
    #: Not measurable: what to do, in one sentence.
    advice: str | None = None
    #: A tremor resting on less than 8 s of usable signal: the caution, in words.
    limited_words: str | None = None
    frequency_hz: float | None = None
    peak_to_peak_mm: float | None = None
    peak_to_peak_ci_mm: list[float] | None = None
    #: "95 % interval 14.1-18.9 mm" or "no interval" (tremor only).
    interval_words: str | None = None
    detection_limit_mm: float | None = None
    estimates: list[ScaleEstimateView] = []


class ChangeView(BaseModel):
    """Change since the last comparable session (same limb, task, medication state)."""

    previous_session_id: uuid.UUID
    previous_acquired_at: datetime
    previous_verdict: str | None
    previous_peak_to_peak_mm: float | None
    #: Comparable measured sessions up to this one, this one included.
    n_comparable: int
    #: ``after / before`` of peak-to-peak (both sessions a tremor), 95 % interval and RCI.
    ratio: float | None = None
    ratio_ci: list[float] | None = None
    rci: float | None = None
    #: |RCI| > 1.96; ``None`` without both sessions' intervals.
    beyond_noise: bool | None = None
    #: The ratio (or its inverse) exceeds the patient's minimal detectable change.
    beyond_mdc: bool | None = None
    words: str
    mdc_factor: float | None = None
    mdc_n_sessions: int = 0
    mdc_words: str | None = None


class MethodSummaryRow(BaseModel):
    """A method's ``MethodSummary`` (the report's names) and its evidence in words."""

    method: str
    label: str
    verdict: str
    verdict_words: str
    verdict_reasons: list[str]
    dominant_frequency_hz: float | None
    frequency_iqr_hz: float | None
    peak_to_peak_mm: float | None
    peak_to_peak_iqr_mm: float | None
    #: 95 % interval of peak_to_peak_mm, [low, high]; ``None``: the analysis gave none.
    peak_to_peak_ci_mm: list[float] | None = None
    rms_mm: float | None
    detection_limit_mm: float | None
    n_windows: int
    n_windows_total: int
    usable_s: float
    limited: bool
    evidence_words: str


class WindowRow(BaseModel):
    start_s: float
    duration_s: float
    dominant_frequency_hz: float | None
    burg_frequency_hz: float | None
    lsq_frequency_hz: float | None
    peak_to_peak_mm: float | None
    rms_mm: float | None
    snr_db: float | None
    usable: bool
    flags: list[str]


class RunFacts(BaseModel):
    """Who asked for a run and with which parameters (empty: the defaults)."""

    run_number: int
    algorithm_version: str
    #: The run the report, history, trends and research rows read by default.
    clinical: bool
    #: The analysis parameters that differ from the defaults, by name.
    changed_parameters: dict[str, object] = {}
    #: e.g. "Dr A. Example (owner)"; ``None``: the upload's own analysis.
    requested_by: str | None = None
    finished_at: datetime
    #: The run's clinical headline (another run of the session than the one shown).
    headline: Headline | None = None
    #: In words, e.g. "Run 2 (band_hz 9.5-10.0, asked by ...): not the clinical run."
    words: str


class ReportView(BaseModel):
    run_number: int
    algorithm_version: str
    #: The shown run: its parameters and who asked.
    run: RunFacts | None = None
    facts: dict[str, object]
    summary: list[MethodSummaryRow]
    #: The clinical method's headline for the session's limb and task.
    headline: Headline | None = None
    quality_words: list[str]
    windows: dict[str, list[WindowRow]]


class SessionPage(BaseModel):
    id: uuid.UUID
    patient_id: uuid.UUID
    external_id: str
    acquired_at: datetime
    limb: str
    limb_label: str
    pose: str
    clothing: str | None
    status: SessionStatus
    status_words: str
    stage: str | None
    progress_pct: float | None
    error: str | None
    failure_words: str | None
    report: ReportView | None
    context: SessionContext = SessionContext()
    operator_notes: str | None = None
    acknowledged_at: datetime | None = None
    #: Since the patient's last comparable session (same limb, task, medication state).
    change: ChangeView | None = None
    #: The session's other runs (not the one shown), newest first.
    other_runs: list[RunFacts] = []
    #: Whether the caller may promote another run to the clinical one.
    may_promote: bool = False


class NoteText(BaseModel):
    """The body of a note write."""

    #: Several lines: tab and newline allowed, ``CR LF`` stored as ``LF``, no other
    #: control character.
    text: multiline_text(MAX_NOTE_CHARS, min_length=1)  # type: ignore[valid-type]


class NoteVersion(BaseModel):
    version: int
    text: str
    author: str
    at: datetime


class NoteView(BaseModel):
    """A note: its current text (the last version) and every version, oldest first."""

    note_id: uuid.UUID
    version: int
    text: str
    author: str
    created_at: datetime
    edited_by: str | None = None
    edited_at: datetime | None = None
    versions: list[NoteVersion]


class NoteList(BaseModel):
    notes: list[NoteView]


class RatingScore(BaseModel):
    """The body of a rating write: the clinician's score, ``null`` to withdraw it."""

    score: float | None = Field(description="a score the item allows (ITEM_SCORES); null "
                                            "withdraws the rating")


class RatingVersion(BaseModel):
    version: int
    score: float | None
    author: str
    at: datetime


class RatingView(BaseModel):
    """A clinician's rating of one item beside the instrument's estimate of it."""

    scale: str
    item: str
    title: str
    #: The scores the item allows (MDS-UPDRS 0-4, TETRAS 0-4 in half points above 1).
    allowed_scores: list[float]
    #: The current score (the last version); ``None``: not rated (or withdrawn).
    score: float | None = None
    version: int = 0
    author: str | None = None
    at: datetime | None = None
    versions: list[RatingVersion] = []


class RatingList(BaseModel):
    session_id: uuid.UUID
    ratings: list[RatingView]


class Acknowledgement(BaseModel):
    session_id: uuid.UUID
    acknowledged_at: datetime | None


class Difference(BaseModel):
    """One summary number of one method in both sessions, and B minus A."""

    method: str
    label: str
    quantity: str
    unit: str
    a: float | None
    b: float | None
    b_minus_a: float | None


class Comparison(BaseModel):
    """Two sessions of one patient side by side (A the earlier)."""

    patient_id: uuid.UUID
    external_id: str
    a: SessionPage
    b: SessionPage
    differences: list[Difference]
    psd: dict[str, object]
    #: B against A (the clinical method's peak-to-peak ratio, its interval and flag).
    change: ChangeView | None = None


class LimbTrends(BaseModel):
    limb: str
    label: str
    frequency: dict[str, object]
    amplitude: dict[str, object]


class TrendFigures(BaseModel):
    limbs: list[LimbTrends]


class VisitRow(BaseModel):
    """One limb × task (× medication state) of a visit: its headline, the clinician's
    ratings and the change since the last comparable session before the visit."""

    headline: Headline
    #: The clinician's current score by item (``3.15``, ``4a`` ...); unrated items absent.
    ratings: dict[str, float] = {}
    change: ChangeView | None = None


class Asymmetry(BaseModel):
    """Right against left, one task and medication state of a visit."""

    task: str
    task_words: str
    medication_state: str
    medication_words: str
    right_session_id: uuid.UUID
    left_session_id: uuid.UUID
    right_peak_to_peak_mm: float | None
    left_peak_to_peak_mm: float | None
    #: right / left peak-to-peak (both a tremor), its 95 % interval, |RCI| > 1.96.
    ratio: float | None = None
    ratio_ci: list[float] | None = None
    beyond_noise: bool | None = None
    words: str


class VisitSummary(BaseModel):
    """Every analysed limb × task of one visit (sessions of one patient, each within
    ``gap_h`` hours of the one before), on one page."""

    patient_id: uuid.UUID
    external_id: str
    anchor_session_id: uuid.UUID
    start: datetime
    end: datetime
    gap_h: float
    rows: list[VisitRow]
    asymmetry: list[Asymmetry]
    #: Sessions of the visit without a result yet (waiting, being analysed, failed).
    not_analysed: int = 0
    #: The start of the patient's previous visit, if any.
    previous_visit_start: datetime | None = None
    #: Context in words: "postural · medication OFF" etc. of the rows, for the header.
    words: str = ""
