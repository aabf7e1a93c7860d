"""A method's verdict over its windows (app.analysis.verdict, via quality.summarize)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from app.analysis.detection import detection_probability, null_distribution
from app.analysis.quality import advice_for, summarize, tremor_windows
from app.analysis.report import NoiseFloor, WindowQuality, WindowResult
from app.analysis.verdict import (
    LIMIT_BANDS_HZ,
    LIMIT_PROBABILITY,
    SESSION_FALSE_ALARM,
    min_detections,
    session_limits,
    usable_seconds,
)

FS = 30.0
_NULL = null_distribution(60, FS, (1.0, 10.0), 4, (1.5, 9.5))
GRID_HZ = np.arange(1.5, 9.5001, 0.25)


def _floor(scale=1.0, alpha=0.0, sigma=0.5):
    """A 2 s window's floor at 30 Hz: ``scale · (2 / fs) · (f / 5)^-alpha`` mm²/Hz."""
    return NoiseFloor(frequency_hz=GRID_HZ.tolist(),
                      floor_mm2_per_hz=(scale * 2.0 / FS * (GRID_HZ / 5.0) ** -alpha).tolist(),
                      log_sigma=[sigma] * GRID_HZ.size, duration_s=2.0,
                      log_threshold=_NULL.log_threshold(0.05),
                      log_threshold_strict=_NULL.log_threshold(0.01), tone_factor=2.0 / 3.0)


def _window(start_s, detected, limit_mm=0.3, other_reason=None, freq_hz=5.0, p_value=0.01,
            floor=None, rms_mm=0.7):
    reasons = [] if detected or detected is None else ["no tremor peak above the noise floor"]
    if other_reason:
        reasons.append(other_reason)
    tested = detected is not None
    return WindowResult(
        start_s=start_s, duration_s=4.0,
        dominant_frequency_hz=freq_hz if detected else None, burg_frequency_hz=None,
        lsq_frequency_hz=None,
        rms_mm=rms_mm if detected else None,
        peak_to_peak_mm=2.0 if detected else None, usable=not reasons,
        quality=WindowQuality(tremor_detected=detected if tested else None,
                              detection_limit_mm=limit_mm if tested else None,
                              peak_p_value=p_value if tested else None,
                              noise_floor=(floor or _floor()) if tested else None,
                              reasons=reasons))


def test_min_detections_bounds_the_session_false_alarm_at_one_percent():
    assert [min_detections(n) for n in (1, 2, 3, 4, 8, 9, 16, 17, 18)] == [
        2, 2, 2, 3, 3, 4, 4, 5, 5]
    assert min_detections(0) == 1


def test_enough_detections_give_a_tremor_with_its_frequency():
    windows = [_window(2.0 * i, i % 4 != 0, limit_mm=0.2 + 0.1 * i) for i in range(6)]
    s = summarize(windows)
    assert s.verdict == "tremor" and s.dominant_frequency_hz == pytest.approx(5.0)
    assert s.n_windows == 4 and s.n_windows_total == 6
    assert s.detection_limit_mm is not None and s.detection_limit_mm > 0
    assert [(b.low_hz, b.high_hz) for b in s.detection_limit_by_band] == list(LIMIT_BANDS_HZ)
    assert "4 of 6 measured windows" in s.verdict_reasons[0]
    assert s.usable_s == pytest.approx(12.0) and not s.limited  # 2-6, 4-8, 6-10, 10-14 s


def test_no_detection_in_measured_windows_is_no_tremor_without_a_frequency():
    s = summarize([_window(2.0 * i, False, limit_mm=0.4) for i in range(5)])
    assert s.verdict == "no_tremor"
    assert s.dominant_frequency_hz is None and s.peak_to_peak_mm is None
    assert s.detection_limit_mm is not None
    assert f"{s.detection_limit_mm:.2f} mm" in s.verdict_reasons[0]
    assert s.rms_mm is None and s.advice is None


def test_fewer_detections_than_noise_reaches_at_one_percent_are_no_tremor():
    """1 of 10 (or 3 of 10: noise reaches 3 with probability 0.012) is what a tremor-free
    recording shows: no_tremor, not not_measurable."""
    for hits in ({3}, {1, 4, 7}):
        windows = [_window(2.0 * i, i in hits) for i in range(10)]
        s = summarize(windows)
        assert s.verdict == "no_tremor" and s.dominant_frequency_hz is None, hits
        assert s.rms_mm is None
        assert f"{len(hits)} of 10" in s.verdict_reasons[0] and "4" in s.verdict_reasons[0]


@pytest.mark.parametrize("n", [1, 2, 5, 15, 60, 300])
def test_the_session_rule_false_alarm_does_not_grow_with_the_record(n):
    """The binomial rule: a tremor-free record of n independent windows (5 % each, or
    up to 5.5 %: the calibration's margin) is called tremor with probability at most
    1 % and no_tremor with at least 99 %, for records from 4 s to 10 minutes (the
    former "no detection anywhere" rule: 0.95^n)."""
    k = min_detections(n)
    false_alarm = stats.binom.sf(k - 1, n, 0.055) if k <= n else 0.0
    if n == 1:
        false_alarm = SESSION_FALSE_ALARM  # a single window's own 1 % test
    assert false_alarm <= SESSION_FALSE_ALARM + 1e-12
    assert 1 - false_alarm >= 0.99


def test_the_session_limit_is_detected_with_the_limit_probability():
    """At the session's limit the rule's Poisson-binomial probability of a tremor at the
    least sensitive frequency is LIMIT_PROBABILITY (0.95); more windows lower the limit;
    a floor steeper towards the low edge makes the slow band's limit the largest."""
    n = 10
    windows = [_window(2.0 * i, False, floor=_floor(alpha=2.0)) for i in range(n)]
    limit, bands = session_limits(windows)
    assert limit is not None and limit == pytest.approx(max(b.detection_limit_mm for b in bands))
    assert bands[0].detection_limit_mm > bands[1].detection_limit_mm > bands[2].detection_limit_mm
    f = GRID_HZ[0]  # the least sensitive frequency of f^-2 noise
    p = float(detection_probability(limit, _floor(alpha=2.0).floor_mm2_per_hz[0], 0.5, 2.0,
                                    _NULL.log_threshold(0.05)))
    k = min_detections(n)
    session = stats.binom.sf(k - 1, n, p)
    assert LIMIT_PROBABILITY == 0.95
    assert session == pytest.approx(LIMIT_PROBABILITY, abs=0.02), (f, p)
    longer, _ = session_limits([_window(2.0 * i, False, floor=_floor(alpha=2.0))
                                for i in range(60)])
    assert longer is not None and longer < limit


def test_tremor_rms_leaves_out_the_shake_and_its_settling():
    """The window after the shake's (it shares 2 s with it) still holds the shake's
    settling: a large rms that is not tremor, left out of the summary's RMS."""
    shake = _window(0.0, None, other_reason="wrist moved 30 cm: not stationary (limit 10 cm)")
    settling = _window(2.0, True, rms_mm=20.0, p_value=1e-9)
    steady = [_window(2.0 * i, True, rms_mm=0.7) for i in range(2, 8)]
    windows = [shake, settling, *steady]
    assert tremor_windows(windows) == steady
    s = summarize(windows)
    assert s.verdict == "tremor" and s.rms_mm == pytest.approx(0.7)
    assert s.rms_mm * 2 * math.sqrt(2) / s.peak_to_peak_mm == pytest.approx(0.99, abs=0.01)


def test_not_measurable_says_what_to_do():
    windows = [_window(0.0, None, other_reason="wrist moved 12 cm: not stationary (limit 10 cm)"),
               _window(2.0, None, other_reason="wrist inferred in 40 % of frames (limit 25 %)")]
    s = summarize(windows)
    assert s.verdict == "not_measurable" and s.advice is not None
    assert "still" in s.advice
    assert "in full view" in advice_for(["none of the 2 windows could be measured: wrist "
                                         "inferred in 40 % of frames (limit 25 %)"])
    assert advice_for(["the recording has no window"]).startswith("Record again")


def test_no_measured_window_is_not_measurable_with_the_windows_reasons():
    windows = [_window(0.0, None, other_reason="wrist moved 12 cm: not stationary (limit 10 cm)"),
               _window(2.0, False, other_reason="wrist inferred in 40 % of frames (limit 25 %)")]
    s = summarize(windows)
    assert s.verdict == "not_measurable" and s.detection_limit_mm is None
    assert "none of the 2 windows" in s.verdict_reasons[0]
    assert "not stationary" in s.verdict_reasons[0] and "inferred" in s.verdict_reasons[0]
    assert summarize([]).verdict == "not_measurable"


def test_a_short_tremor_result_is_limited():
    s = summarize([_window(0.0, True), _window(2.0, True), _window(4.0, True)])
    assert s.verdict == "tremor" and s.usable_s == pytest.approx(8.0) and not s.limited
    s = summarize([_window(0.0, True), _window(2.0, True)])
    assert s.verdict == "tremor" and s.usable_s == pytest.approx(6.0) and s.limited
    assert any("limited" in r for r in s.verdict_reasons)


def test_a_single_window_is_a_tremor_only_at_the_session_level():
    strong = summarize([_window(0.0, True, p_value=1e-9)])
    assert strong.verdict == "tremor" and strong.dominant_frequency_hz == pytest.approx(5.0)
    assert "probability below 1e-6" in strong.verdict_reasons[0]
    assert summarize([_window(0.0, True, p_value=0.02)]).verdict == "no_tremor"


def test_one_strong_window_among_several_is_not_a_tremor():
    """A voluntary movement in one window shows as strong a peak as a tremor."""
    windows = [_window(0.0, True, p_value=1e-12)] + [_window(2.0 * i, False) for i in range(1, 7)]
    s = summarize(windows)
    assert s.verdict == "no_tremor" and s.dominant_frequency_hz is None


def test_usable_seconds_is_the_union_of_spans():
    windows = [_window(0.0, True), _window(2.0, True), _window(10.0, True), _window(6.0, False)]
    assert usable_seconds(windows) == pytest.approx(10.0)  # 0-6 s and 10-14 s


def test_a_method_that_cannot_see_absence_is_not_measurable_instead_of_no_tremor():
    windows = [_window(2.0 * i, False, limit_mm=0.1) for i in range(5)]
    caveat = "the video is H264, which can erase sub-pixel motion"
    s = summarize(windows, absence_caveat=caveat)
    assert s.verdict == "not_measurable" and s.detection_limit_mm is None
    assert s.verdict_reasons[-1] == caveat
    # a tremor it does see is still a tremor
    assert summarize([_window(2.0 * i, True) for i in range(5)], caveat).verdict == "tremor"
