"""A method's verdict over its windows: tremor, no tremor, or not measurable.

Each window's most significant peak has been tested against that window's own noise
floor (:mod:`app.analysis.detection`): noise alone passes with probability
:data:`~app.analysis.detection.WINDOW_FALSE_ALARM` (5 %, calibrated on simulated noise of
the window's shape). A window is *measured* when that test could run on trustworthy data
(the limb still, the joints tracked, the forearm rigid): it is then either usable (peak
detected) or shows no peak. The analysed stretches of consecutive windows (4 s every
2 s, 1 s trimmed at each end) do not overlap, so their noise is independent and the
number of detections among ``n`` measured windows of a tremor-free recording is
binomial. The session rule is a binomial test on that count:

* ``tremor`` when at least :func:`min_detections` windows detect a peak, the fewest that
  noise alone reaches with probability at most :data:`SESSION_FALSE_ALARM` (1 %) among
  ``n`` (judged at :data:`SESSION_WINDOW_RATE`, the 5 % with its calibration's
  margin). A single measured window can never reach that count (5 % > 1 %); it is a tremor
  when its peak passes the test at 1 % itself. One strong window among several is not
  enough: a voluntary movement (the end of a shake) shows as strong a peak as a tremor,
  but not in window after window.
* ``no_tremor`` otherwise, when windows were measured: fewer detections than noise alone
  would show with 1 % probability. So a tremor-free recording is called ``tremor`` with
  probability at most 1 % and ``no_tremor`` with at least 99 %, whatever its length (the
  rule "no detection in any window" gave ``no_tremor`` with probability 0.95ⁿ).
* ``not_measurable``: no window could be measured (or the method cannot see absence:
  ``absence_caveat``).

The recording's detection limit (:func:`session_limits`) is the peak-to-peak of a
sinusoid this rule calls ``tremor`` with probability :data:`LIMIT_PROBABILITY` (0.95, so
that "detected in at least 90 % of sessions" can be shown by a Monte Carlo), at the least
sensitive frequency of a part of the band: each measured window's probability of
detecting it over the noise's density (the windows' floors pooled) with its own floor's error
(:func:`~app.analysis.detection.detection_probability`), and the probability that at
least :func:`min_detections` of them do (Poisson binomial).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.detection import (
    STRICT_FALSE_ALARM,
    detection_probability,
)
from app.analysis.lazy_module import lazy_module
from app.analysis.report import LIMITED_BELOW_S, BandLimit, Verdict, WindowResult

if TYPE_CHECKING:
    from scipy import stats
else:
    stats = lazy_module("scipy.stats")

__all__ = ["LIMIT_BANDS_HZ", "LIMIT_PROBABILITY", "SESSION_FALSE_ALARM",
           "SESSION_WINDOW_RATE", "MethodVerdict",
           "is_measured",
           "method_verdict", "min_detections", "session_limits", "tremor_time_fraction",
           "usable_seconds"]

#: Probability that a recording without tremor is called ``tremor``, at most (with 5 %
#: per window, judged at 5.5 %: 2 detections of 2-3 windows, 3 of 4-8, 4 of 9-16, 5 of
#: 17-24, 6 of 25-34).
SESSION_FALSE_ALARM = STRICT_FALSE_ALARM
#: The per-window false-alarm rate the session's count is judged against: the nominal
#: 5 % plus the calibration's measured spread. The simulated null's 5 % point is known
#: to ± 0.15 %, and over white, f^-2 and f^-4 noise at 30 and 100 Hz the windows' rate
#: was 4.6-5.4 % (bench/verdict_mc.py, 4000 windows each); with 299 windows (600 s) a
#: true 5.3 % doubles the binomial tail at the 5 % count, and 600 s records read 2.3 %
#: tremor against the 1 % meant. Judged at 5.5 %, the 1 % holds up to that rate.
SESSION_WINDOW_RATE = 0.055
#: The session's detection limit is the peak-to-peak called ``tremor`` with this
#: probability. The claim it stands for is "at least 90 % of sessions"; a Monte Carlo of
#: n sessions shows a rate above 0.9 (Wilson's 95 % lower bound) only when the true rate
#: exceeds 0.9 by about 1.96 sqrt(p (1 - p) / n), which a limit designed at exactly 0.9
#: never does. At 0.95 the margin is 0.05: a true 0.95 over 200 sessions has a Wilson
#: lower bound of 0.91 (and the model is itself a lower bound, detection.py step 5).
#: Chosen from that arithmetic before the Monte Carlo was run (bench/verdict_mc.py).
LIMIT_PROBABILITY = 0.95
#: The parts of the band a detection limit is given for: slow (Holmes, cerebellar)
#: tremor, the rest tremor of Parkinson's disease and essential tremor, and the faster
#: physiological and enhanced-physiological tremor.
LIMIT_BANDS_HZ: tuple[tuple[float, float], ...] = ((1.5, 3.0), (3.0, 6.0), (6.0, 9.5))
#: Peak-to-peak amplitudes (mm) the session's detection probability is evaluated at.
_PP_GRID_MM = np.geomspace(1e-3, 1e3, 241)
#: At most this many distinct window reasons are quoted in a ``not_measurable`` verdict.
MAX_QUOTED_REASONS = 3


@dataclass(frozen=True)
class MethodVerdict:
    """The verdict fields of a :class:`~app.analysis.report.MethodSummary`."""

    verdict: Verdict
    reasons: list[str]
    detection_limit_mm: float | None
    usable_s: float
    limited: bool
    tremor_time_fraction: float | None = None
    detection_limit_by_band: tuple[BandLimit, ...] = ()


def is_measured(window: WindowResult) -> bool:
    """True when the window's peak test ran on trustworthy data: it is usable, or its
    only reason is that no peak stood above the noise floor."""
    if window.usable:
        return True
    return window.quality.tremor_detected is False and len(window.quality.reasons) == 1


def usable_seconds(windows: list[WindowResult]) -> float:
    """Seconds covered by the usable windows: the union of their spans."""
    return _covered_seconds([w for w in windows if w.usable])


def tremor_time_fraction(windows: list[WindowResult]) -> float | None:
    """Seconds covered by windows with a tremor peak over the seconds covered by the
    measured windows (:func:`is_measured`), 0..1; None when none was measured."""
    measured = [w for w in windows if is_measured(w)]
    total = _covered_seconds(measured)
    if not measured or total <= 0:
        return None
    return min(1.0, _covered_seconds([w for w in measured if w.usable]) / total)


def _covered_seconds(windows: list[WindowResult]) -> float:
    """The union of the windows' spans, s."""
    spans = sorted((w.start_s, w.start_s + w.duration_s) for w in windows)
    total, end = 0.0, -np.inf
    for start, stop in spans:
        if stop > end:
            total += stop - max(start, end)
            end = stop
    return float(total)


def min_detections(n_measured: int, window_false_alarm: float = SESSION_WINDOW_RATE,
                   session_false_alarm: float = SESSION_FALSE_ALARM) -> int:
    """Fewest detections among ``n_measured`` independent windows that noise alone
    reaches with probability at most ``session_false_alarm`` (binomial tail); at least 1,
    and ``n_measured + 1`` (never) when even all of them would not be enough."""
    for k in range(1, n_measured + 1):
        tail = stats.binom.sf(k - 1, n_measured, window_false_alarm)
        if tail <= session_false_alarm * (1 + 1e-9):
            return k
    return n_measured + 1


def _at_least(probabilities: np.ndarray, k: int) -> np.ndarray:
    """P(at least ``k`` successes) of independent trials with success ``probabilities``
    along the last axis (Poisson binomial, by recursion over the trials)."""
    p = np.asarray(probabilities, dtype=float)
    if k <= 0:
        return np.ones(p.shape[:-1])
    # dist[..., j]: P(j successes so far), j < k; the last column holds ">= k".
    dist = np.zeros((*p.shape[:-1], k + 1))
    dist[..., 0] = 1.0
    for i in range(p.shape[-1]):
        q = p[..., i, None]
        moved = dist * q
        dist = dist * (1.0 - q)
        dist[..., 1:] += moved[..., :-1]
        dist[..., k] += moved[..., k]
    return dist[..., k]


def session_limits(windows: list[WindowResult]
                   ) -> tuple[float | None, tuple[BandLimit, ...]]:
    """The recording's detection limit over 1.5-9.5 Hz and per part of the band
    (:data:`LIMIT_BANDS_HZ`), peak-to-peak mm (module doc); None where no measured
    window carries a floor there or even the largest amplitude tried is not reached."""
    measured = [w for w in windows if is_measured(w) and w.quality.noise_floor is not None]
    if not measured:
        return None, tuple(BandLimit(low_hz=lo, high_hz=hi, detection_limit_mm=None)
                           for lo, hi in LIMIT_BANDS_HZ)
    grid_hz = np.asarray(measured[0].quality.noise_floor.frequency_hz)  # type: ignore[union-attr]
    n = len(measured)
    k_min = min_detections(n)
    single = n == 1
    floor = np.full((grid_hz.size, n), np.nan)
    sigma = np.empty((grid_hz.size, n))
    for i, w in enumerate(measured):
        nf = w.quality.noise_floor
        assert nf is not None
        f = np.asarray(nf.frequency_hz)
        # Outside a window's own grid its floor is unknown: it then detects nothing there.
        inside = (grid_hz >= f[0] - 1e-9) & (grid_hz <= f[-1] + 1e-9)
        floor[inside, i] = np.interp(grid_hz[inside], f, nf.floor_mm2_per_hz)
        sigma[:, i] = np.interp(grid_hz, f, nf.log_sigma)
    # The noise's density is the windows' floors pooled (their log mean): one window's
    # floor is known only to its log-error σ (about 1 at 3 Hz on 2 s), and taking each
    # window's estimate for the truth let the limit read 0.77 where 0.9 was meant.
    # Each window's own test still judges against its own floor: its σ stays.
    covered = np.isfinite(floor)
    pooled = np.exp(np.nanmean(np.where(covered, np.log(np.where(covered, floor, 1.0)), np.nan),
                               axis=1)) if covered.any() else np.full(grid_hz.size, np.nan)
    probability = np.zeros((_PP_GRID_MM.size, grid_hz.size, n))
    for i, w in enumerate(measured):
        nf = w.quality.noise_floor
        assert nf is not None
        level = nf.log_threshold_strict if single else nf.log_threshold
        ok = covered[:, i]
        probability[:, ok, i] = detection_probability(
            _PP_GRID_MM[:, None], pooled[None, ok], sigma[None, ok, i], nf.duration_s, level,
            nf.tone_factor)
    session = _at_least(probability, 1 if single else k_min)  # (pp, f)
    reached = session >= LIMIT_PROBABILITY
    index = np.where(reached.any(axis=0), np.argmax(reached, axis=0), -1)
    # Between the grid's amplitudes, linear in log amplitude.
    j = np.clip(index, 1, _PP_GRID_MM.size - 1)
    cols = np.arange(grid_hz.size)
    p0, p1 = session[j - 1, cols], session[j, cols]
    frac = np.clip((LIMIT_PROBABILITY - p0) / np.maximum(p1 - p0, 1e-12), 0.0, 1.0)
    log_pp = np.log(_PP_GRID_MM[j - 1]) + frac * (np.log(_PP_GRID_MM[j]) - np.log(
        _PP_GRID_MM[j - 1]))
    limit_hz = np.where(index > 0, np.exp(log_pp),
                        np.where(index == 0, _PP_GRID_MM[0], np.nan))

    def worst(lo: float, hi: float) -> float | None:
        part = (grid_hz >= lo - 1e-9) & (grid_hz <= hi + 1e-9)
        if not part.any() or np.isnan(limit_hz[part]).any():
            return None
        return float(np.max(limit_hz[part]))

    bands = tuple(BandLimit(low_hz=lo, high_hz=hi, detection_limit_mm=worst(lo, hi))
                  for lo, hi in LIMIT_BANDS_HZ)
    overall = worst(LIMIT_BANDS_HZ[0][0], LIMIT_BANDS_HZ[-1][1])
    return overall, bands


def _quoted_reasons(windows: list[WindowResult]) -> str:
    distinct: list[str] = []
    for w in windows:
        for r in w.quality.reasons:
            if r not in distinct:
                distinct.append(r)
    more = len(distinct) - MAX_QUOTED_REASONS
    text = "; ".join(distinct[:MAX_QUOTED_REASONS])
    return text + (f" (and {more} other reasons)" if more > 0 else "")


def method_verdict(windows: list[WindowResult], absence_caveat: str | None = None
                   ) -> MethodVerdict:
    """Verdict, reasons in words, detection limit (peak-to-peak mm), usable seconds and
    the ``limited`` flag of one method's windows (module doc). ``absence_caveat`` says
    why this method's quiet windows do not show that a tremor is absent (e.g. a video
    codec that erases sub-pixel motion): ``no_tremor`` then becomes ``not_measurable``
    with that reason and no detection limit."""
    measured = [w for w in windows if is_measured(w)]
    detected = [w for w in measured if w.usable]
    usable_s = usable_seconds(windows)
    limited = usable_s < LIMITED_BELOW_S
    share = tremor_time_fraction(windows)
    n, k = len(measured), len(detected)
    if n == 0:
        reason = (f"none of the {len(windows)} windows could be measured: "
                  f"{_quoted_reasons(windows)}" if windows else "the recording has no window")
        return MethodVerdict("not_measurable", [reason], None, usable_s, limited)
    limit, by_band = session_limits(windows)
    k_min = min_detections(n)
    of = f"{k} of {n} measured windows"
    limit_words = "" if limit is None else f" (detection limit {limit:.2f} mm peak-to-peak)"
    strongest = min((w.quality.peak_p_value for w in detected
                     if w.quality.peak_p_value is not None), default=1.0)
    if k >= k_min or (n == 1 and strongest <= SESSION_FALSE_ALARM):
        reasons = [f"a tremor peak above the noise floor in {of} ("
                   + (f"at least {k_min} needed" if k >= k_min else
                      "one so strong that noise shows one like it with probability "
                      + (f"{strongest:.1g}" if strongest >= 1e-6 else "below 1e-6")) + ")"]
        if limited:
            reasons.append(f"limited: usable windows cover only {usable_s:.0f} s (less than "
                           f"{LIMITED_BELOW_S:.0f} s)")
        return MethodVerdict("tremor", reasons, limit, usable_s, limited, share, by_band)
    if k == 0:
        words = f"no tremor peak above the noise floor in any of the {n} measured windows"
    elif n == 1:
        words = ("a peak above the noise floor in the one measured window, but not so strong "
                 f"that noise shows one like it with probability {SESSION_FALSE_ALARM:g} or less")
    else:
        words = (f"a peak above the noise floor in {of}, fewer than the {k_min} noise alone "
                 f"reaches with probability {SESSION_FALSE_ALARM:g}")
    if absence_caveat:
        return MethodVerdict("not_measurable", [words, absence_caveat], None, usable_s,
                             limited, None)
    return MethodVerdict("no_tremor", [words + limit_words], limit, usable_s, limited, share,
                         by_band)
