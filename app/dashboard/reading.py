"""The clinical reading of a measurement: its headline and its change since the last
comparable session, in words a clinician reads first.

* :func:`headline`: the verdict in words, the frequency, the peak-to-peak with its 95 %
  interval ("no interval" where the analysis gave none) and the rating-scale estimates
  of :func:`app.analysis.scales.scale_estimates` (the task decides the items; always
  "estimate from the measurement", never a rating). "No tremor" is a result with its
  detection limit; "not measurable" says why in one sentence and what to do.
* :func:`change_since`: the ratio of peak-to-peak to the last comparable session (same
  limb, task and medication state) with its interval and the reliable-change flag, and
  after three sessions the patient's minimal detectable change
  (:mod:`app.analysis.change`).

Pure functions over :class:`Reading` (one method's summary with its session's context),
which a stored report's ``MethodSummary`` and a ``session_summaries`` row both give.
"""
from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from app.analysis.change import amplitude_ratio, minimal_detectable_change
from app.analysis.method_names import CLINICAL_METHOD
from app.analysis.report import MethodSummary
from app.analysis.scales import scale_estimates
from app.dashboard.context import MEDICATION_WORDS, TASK_WORDS
from app.dashboard.palette import METHOD_LABELS
from app.dashboard.schemas import ChangeView, Headline, ScaleEstimateView
from app.dashboard.wording import verdict_in_words
from app.models.analysis import SessionSummary

#: What to do when a recording could not be measured and the analysis gave no advice.
DEFAULT_ADVICE = ("Record again with the whole forearm in view and the arm still, then "
                  "check the technical details of this recording.")


@dataclass(frozen=True)
class Reading:
    """One method's summary of one session, with the context the reading needs."""

    session_id: uuid.UUID
    acquired_at: datetime
    limb: str
    task: str
    pose: str | None
    medication_state: str
    method: str
    verdict: str | None
    verdict_reasons: tuple[str, ...] = ()
    frequency_hz: float | None = None
    peak_to_peak_mm: float | None = None
    peak_to_peak_ci_mm: tuple[float, float] | None = None
    peak_to_peak_max_mm: float | None = None
    peak_to_peak_max_ci_mm: tuple[float, float] | None = None
    tremor_time_fraction: float | None = None
    detection_limit_mm: float | None = None
    advice: str | None = None
    limited: bool | None = None
    usable_s: float | None = None

    @property
    def comparable_key(self) -> tuple[str, str, str]:
        """Sessions with the same key are compared: limb, task, medication state."""
        return (self.limb, self.task, self.medication_state)

    @property
    def measured(self) -> bool:
        """A result either way (tremor or no tremor), not "not measurable"."""
        return self.verdict in ("tremor", "no_tremor")

    @property
    def amplitude_mm(self) -> float | None:
        """The peak-to-peak of a tremor (``None`` otherwise or when not positive)."""
        value = self.peak_to_peak_mm
        return value if self.verdict == "tremor" and value is not None and value > 0 else None


def _pair(low: float | None, high: float | None) -> tuple[float, float] | None:
    return None if low is None or high is None else (float(low), float(high))


def reading_of_summary(summary: MethodSummary, *, session_id: uuid.UUID, acquired_at: datetime,
                       limb: str, task: str, pose: str | None, medication_state: str,
                       method: str = CLINICAL_METHOD) -> Reading:
    """The :class:`Reading` of a report's method summary."""
    ci = summary.peak_to_peak_ci_mm
    max_ci = summary.peak_to_peak_max_ci_mm
    return Reading(
        session_id=session_id, acquired_at=acquired_at, limb=limb, task=task, pose=pose,
        medication_state=medication_state, method=method, verdict=summary.verdict,
        verdict_reasons=tuple(summary.verdict_reasons),
        frequency_hz=summary.dominant_frequency_hz, peak_to_peak_mm=summary.peak_to_peak_mm,
        peak_to_peak_ci_mm=_pair(*ci) if ci else None,
        peak_to_peak_max_mm=summary.peak_to_peak_max_mm,
        peak_to_peak_max_ci_mm=_pair(*max_ci) if max_ci else None,
        tremor_time_fraction=summary.tremor_time_fraction,
        detection_limit_mm=summary.detection_limit_mm, advice=summary.advice,
        limited=summary.limited, usable_s=summary.usable_s)


def reading_of_row(row: SessionSummary, *, task: str, pose: str | None,
                   medication_state: str) -> Reading:
    """The :class:`Reading` of a stored ``session_summaries`` row."""
    return Reading(
        session_id=row.session_id, acquired_at=row.acquired_at, limb=row.limb, task=task,
        pose=pose, medication_state=medication_state, method=row.method, verdict=row.verdict,
        verdict_reasons=tuple(row.verdict_reasons or ()),
        frequency_hz=row.dominant_frequency_hz, peak_to_peak_mm=row.peak_to_peak_mm,
        peak_to_peak_ci_mm=_pair(row.peak_to_peak_ci_low_mm, row.peak_to_peak_ci_high_mm),
        peak_to_peak_max_mm=row.peak_to_peak_max_mm,
        peak_to_peak_max_ci_mm=_pair(row.peak_to_peak_max_ci_low_mm,
                                     row.peak_to_peak_max_ci_high_mm),
        tremor_time_fraction=row.tremor_time_fraction,
        detection_limit_mm=row.detection_limit_mm, advice=row.advice, limited=row.limited,
        usable_s=row.usable_s)


def interval_words(ci_mm: tuple[float, float] | None) -> str:
    """``95 % interval 14.1-18.9 mm``, or ``no interval`` (the analysis gave none)."""
    if ci_mm is None:
        return "no interval"
    return f"95 % interval {ci_mm[0]:.1f}-{ci_mm[1]:.1f} mm"


def no_tremor_words(detection_limit_mm: float | None) -> str:
    """The no-tremor result with what it rules out."""
    if detection_limit_mm is None:
        return "No tremor detected (this recording gave no detection limit)"
    return (f"No tremor detected: a tremor of {detection_limit_mm:.1f} mm peak-to-peak or "
            "more would have been seen")


def _first_sentence(reasons: Sequence[str]) -> str:
    if not reasons:
        return "the recording could not show a tremor either way"
    text = reasons[0].strip().rstrip(".")
    return text[:1].lower() + text[1:]


def _estimates(r: Reading) -> list[ScaleEstimateView]:
    if r.verdict == "tremor" and r.peak_to_peak_max_mm is None and r.peak_to_peak_mm is None:
        return []
    estimates = scale_estimates(
        r.task, r.verdict or "not_measurable", pose=r.pose,
        # the largest window is what raters score; a report without it falls back on
        # the median (and its interval), which the basis then names
        peak_to_peak_max_mm=(r.peak_to_peak_max_mm if r.peak_to_peak_max_mm is not None
                             else r.peak_to_peak_mm),
        peak_to_peak_max_ci_mm=(r.peak_to_peak_max_ci_mm if r.peak_to_peak_max_mm is not None
                                else r.peak_to_peak_ci_mm),
        tremor_time_fraction=r.tremor_time_fraction,
        detection_limit_mm=r.detection_limit_mm)
    fallback = r.verdict == "tremor" and r.peak_to_peak_max_mm is None
    return [ScaleEstimateView(
        scale=e.scale, item=e.item, title=e.title, low=e.low, high=e.high, between=e.between,
        text=e.text, basis=(e.basis.replace("largest window", "median") if fallback
                            else e.basis)) for e in estimates]


def headline(r: Reading, limb_label: str) -> Headline:
    """The headline of one reading (module doc)."""
    verdict_words = verdict_in_words(r.verdict) if r.verdict else "Not analysed"
    advice = None
    limited_words = None
    if r.verdict == "tremor":
        parts = []
        if r.frequency_hz is not None:
            parts.append(f"{r.frequency_hz:.1f} Hz")
        if r.peak_to_peak_mm is not None:
            parts.append(f"{r.peak_to_peak_mm:.1f} mm peak-to-peak "
                         f"({interval_words(r.peak_to_peak_ci_mm)})")
        sentence = verdict_words + (": " + ", ".join(parts) if parts else "")
        if r.limited:
            limited_words = (f"Limited evidence: {r.usable_s or 0:.0f} s of usable signal; "
                             "read the numbers with caution.")
    elif r.verdict == "no_tremor":
        sentence = no_tremor_words(r.detection_limit_mm)
    elif r.verdict == "not_measurable":
        sentence = f"{verdict_words}: {_first_sentence(r.verdict_reasons)}."
        advice = r.advice or DEFAULT_ADVICE
    else:
        sentence = verdict_words
    return Headline(
        session_id=r.session_id, acquired_at=r.acquired_at, limb=r.limb, limb_label=limb_label,
        task=r.task, task_words=TASK_WORDS.get(r.task, r.task),
        medication_state=r.medication_state,
        medication_words=MEDICATION_WORDS.get(r.medication_state, r.medication_state),
        method=r.method, method_label=METHOD_LABELS.get(r.method, r.method),
        verdict=r.verdict, verdict_words=verdict_words, sentence=sentence, advice=advice,
        limited_words=limited_words, frequency_hz=r.frequency_hz if r.verdict == "tremor" else None,
        peak_to_peak_mm=r.amplitude_mm,
        peak_to_peak_ci_mm=list(r.peak_to_peak_ci_mm) if r.peak_to_peak_ci_mm else None,
        interval_words=interval_words(r.peak_to_peak_ci_mm) if r.verdict == "tremor" else None,
        detection_limit_mm=r.detection_limit_mm, estimates=_estimates(r))


#: How the change words name the earlier session.
LAST_COMPARABLE = "the last comparable session"


def _ratio_words(ratio: float, ci: tuple[float, float] | None, beyond: bool | None,
                 other: str) -> str:
    text = f"{ratio:.2f} × {other} ({100.0 * (ratio - 1.0):+.0f} %"
    if ci is None:
        return text + "; no interval: whether it exceeds measurement noise cannot be said)"
    text += f"; 95 % interval {ci[0]:.2f}-{ci[1]:.2f})"
    return text + (": beyond measurement noise" if beyond else ": within measurement noise")


def change_since(current: Reading, earlier: Sequence[Reading]) -> ChangeView | None:
    """The change of ``current`` since the last comparable measured session among
    ``earlier`` (any order; only those with its limb, task and medication state, acquired
    before it, count); ``None`` when there is none or ``current`` is not measured."""
    series = sorted((e for e in earlier if e.comparable_key == current.comparable_key
                     and e.acquired_at < current.acquired_at and e.measured
                     and e.session_id != current.session_id), key=lambda e: e.acquired_at)
    if not current.measured or not series:
        return None
    return change_between(series[-1], current, series[:-1])


def change_between(previous: Reading, current: Reading, before: Sequence[Reading] = (),
                   other: str = LAST_COMPARABLE) -> ChangeView | None:
    """The change from ``previous`` to ``current`` (both measured, else ``None``);
    ``before``: the comparable sessions before ``previous``, oldest first, for the
    patient's minimal detectable change; ``other``: how the words name ``previous``."""
    if not (previous.measured and current.measured):
        return None
    series = [*before, previous, current]
    amplitudes = [a for e in series if (a := e.amplitude_mm) is not None]
    mdc = (minimal_detectable_change(amplitudes) if current.amplitude_mm is not None
           else None)
    view = ChangeView(
        previous_session_id=previous.session_id, previous_acquired_at=previous.acquired_at,
        previous_verdict=previous.verdict, previous_peak_to_peak_mm=previous.amplitude_mm,
        n_comparable=len(series), words="",
        mdc_factor=mdc.factor if mdc else None, mdc_n_sessions=mdc.n_sessions if mdc else 0,
        # Said only once it is known (MDC_MIN_SESSIONS comparable tremor sessions): a
        # line saying what is not yet known would sit beside every second visit's ratio.
        mdc_words=(f"This patient's minimal detectable change: × {mdc.factor:.2f} "
                   f"(±{mdc.percent:.0f} %), from {mdc.n_sessions} comparable sessions"
                   if mdc else None))
    if previous.comparable_key != current.comparable_key:
        view.mdc_words = None
    before_mm, after_mm = previous.amplitude_mm, current.amplitude_mm
    if before_mm is not None and after_mm is not None:
        change = amplitude_ratio(before_mm, previous.peak_to_peak_ci_mm, after_mm,
                                 current.peak_to_peak_ci_mm)
        view.ratio, view.rci, view.beyond_noise = change.ratio, change.rci, change.beyond_noise
        view.ratio_ci = list(change.ci) if change.ci else None
        view.words = _ratio_words(change.ratio, change.ci, change.beyond_noise, other)
        if mdc is not None:
            view.beyond_mdc = max(change.ratio, 1.0 / change.ratio) > mdc.factor
    elif before_mm is None and after_mm is None:
        view.words = f"No tremor detected, as at {other}"
    elif before_mm is None:
        view.words = (f"A tremor now; {other} detected none"
                      + (f" (under {previous.detection_limit_mm:.1f} mm)"
                         if previous.detection_limit_mm is not None else ""))
    else:
        view.words = (f"No tremor detected now; {other} measured "
                      f"{before_mm:.1f} mm peak-to-peak")
    return view
