"""Whether a tremor changed between two measurements, and by how much a patient's tremor
must change to stand out of their own session-to-session variation.

Peak-to-peak amplitudes are compared as a **ratio**, on the log scale: tremor amplitude
spans orders of magnitude, the clinical bins grow geometrically (1, 3, 10 cm), the
measurement error grows with the amplitude, and the rating scales follow the logarithm
of the amplitude (Elble et al., Brain 2006;129:2660-6). Pure functions; no web,
database or dashboard here.

* **Ratio with its interval.** Each measurement's own 95 % interval of its peak-to-peak
  (``MethodSummary.peak_to_peak_ci_mm``) gives the standard error of its log amplitude,
  ``se = (ln high − ln low) / (2 z)``, ``z = 1.96`` (the interval read as symmetric on the
  log scale). Two sessions are independent measurements, so ``ln(b / a)`` has
  ``se = √(se_a² + se_b²)`` and the ratio's interval is ``exp(ln(b / a) ± z se)``.
* **Reliable-change index** (Jacobson & Truax, J Consult Clin Psychol 1991;59:12-9),
  with the standard error of the difference taken from the two measurements' own
  uncertainties rather than from a test-retest reliability: ``RCI = ln(b / a) / se``.
  ``|RCI| > 1.96`` is a change beyond measurement noise (two-sided 5 %); it is the same
  statement as "the ratio's interval excludes 1".
* **Minimal detectable change** (MDC95 = 1.96 √2 SEM, e.g. Haley & Fragala-Pinkham, Phys
  Ther 2006;86:735-43) of one patient, from their own comparable sessions in time order:
  the SEM² is estimated by the mean square successive difference of ``ln`` peak-to-peak
  (von Neumann et al., Ann Math Stat 1941;12:367-95), ``SEM² = Σ d_k² / (2 (n − 1))``,
  which a slow trend barely inflates. So ``MDC = 1.96 √(Σ d_k² / (n − 1))`` on the log
  scale, reported as a factor: a session differing from the previous one by more than
  this factor, up or down, changed beyond this patient's session-to-session variation
  (which includes real day-to-day fluctuation, not only measurement noise). At least
  three sessions (two differences); with few it is itself rough, and says from how many.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

__all__ = ["Z95", "RatioChange", "DetectableChange", "log_standard_error", "amplitude_ratio",
           "minimal_detectable_change", "MDC_MIN_SESSIONS"]

#: The two-sided 95 % normal quantile.
Z95 = 1.959963984540054
#: Sessions the minimal detectable change needs (two successive differences).
MDC_MIN_SESSIONS = 3


@dataclass(frozen=True)
class RatioChange:
    """``after / before`` of a peak-to-peak, with its 95 % interval and reliable-change
    index when both measurements carry an interval (else ``None``: "no interval")."""

    ratio: float
    ci: tuple[float, float] | None
    rci: float | None

    @property
    def beyond_noise(self) -> bool | None:
        """``|RCI| > 1.96``; ``None`` without the measurements' intervals."""
        return None if self.rci is None else abs(self.rci) > Z95

    @property
    def percent(self) -> float:
        """The change in percent of ``before`` (``+40`` for a ratio of 1.4)."""
        return 100.0 * (self.ratio - 1.0)


@dataclass(frozen=True)
class DetectableChange:
    """A patient's MDC95 as a factor on the peak-to-peak, from ``n_sessions`` sessions."""

    factor: float
    n_sessions: int

    @property
    def percent(self) -> float:
        """The factor as a rise in percent (``45`` for 1.45)."""
        return 100.0 * (self.factor - 1.0)


def _positive(value: float | None) -> bool:
    return value is not None and math.isfinite(value) and value > 0.0


def log_standard_error(ci_mm: Sequence[float] | None) -> float | None:
    """The standard error of ``ln`` peak-to-peak that a 95 % interval ``[low, high]`` (mm)
    implies; ``None`` without an interval or with an end at or below zero."""
    if ci_mm is None or len(ci_mm) != 2:
        return None
    low, high = float(ci_mm[0]), float(ci_mm[1])
    if not (_positive(low) and _positive(high)) or high < low:
        return None
    return (math.log(high) - math.log(low)) / (2.0 * Z95)


def amplitude_ratio(before_mm: float, before_ci_mm: Sequence[float] | None,
                    after_mm: float, after_ci_mm: Sequence[float] | None) -> RatioChange:
    """``after_mm / before_mm`` with the interval and RCI of the module doc.

    Either interval missing (or not positive) gives the ratio alone. Raises
    ``ValueError`` for an amplitude that is not a finite value above zero.
    """
    if not (_positive(before_mm) and _positive(after_mm)):
        raise ValueError(f"amplitudes must be finite and > 0, got {before_mm!r}, {after_mm!r}")
    log_ratio = math.log(after_mm) - math.log(before_mm)
    se_before, se_after = log_standard_error(before_ci_mm), log_standard_error(after_ci_mm)
    if se_before is None or se_after is None:
        return RatioChange(math.exp(log_ratio), None, None)
    se = math.hypot(se_before, se_after)
    ci = (math.exp(log_ratio - Z95 * se), math.exp(log_ratio + Z95 * se))
    if se == 0.0:  # two exact measurements: any difference is beyond their noise
        return RatioChange(math.exp(log_ratio), ci, math.copysign(math.inf, log_ratio)
                           if log_ratio else 0.0)
    return RatioChange(math.exp(log_ratio), ci, log_ratio / se)


def minimal_detectable_change(series_mm: Sequence[float]) -> DetectableChange | None:
    """The MDC95 factor of a patient's comparable peak-to-peaks in time order (module
    doc); ``None`` under :data:`MDC_MIN_SESSIONS` values. Values must be > 0."""
    if len(series_mm) < MDC_MIN_SESSIONS:
        return None
    if not all(_positive(v) for v in series_mm):
        raise ValueError("peak-to-peak values must be finite and > 0")
    logs = [math.log(v) for v in series_mm]
    squares = [(b - a) ** 2 for a, b in pairwise(logs)]
    mdc_log = Z95 * math.sqrt(sum(squares) / len(squares))
    return DetectableChange(math.exp(mdc_log), len(series_mm))
