"""The 95 % interval of a peak-to-peak (app.analysis.amplitude, quality.summarize)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.analysis.amplitude import (
    amplitude_metrics,
    expected_exposure_response,
    exposure_loss,
    measurement_sd,
    median_interval,
    single_interval,
)
from app.analysis.detection import detect_tone
from app.analysis.filters import bandpass, trim_edges
from app.analysis.quality import summarize
from app.analysis.report import WindowQuality, WindowResult


def test_measurement_sd_follows_the_peak_over_floor():
    assert measurement_sd(10.0) == pytest.approx(math.sqrt((2 / 3) / (2 * 9.0)))
    assert measurement_sd(0.0) == pytest.approx(math.sqrt(1 / 3))  # R - 1 at least 1
    assert measurement_sd(None) is None
    assert exposure_loss(7.5, 1 / 30) == pytest.approx(0.0997, abs=1e-3)
    assert exposure_loss(5.0, 0.0) == 0.0


def test_an_unstated_exposure_widens_each_bound_towards_its_extreme():
    plain = median_interval([2.0, 2.1, 1.9], [0.05] * 3, 3.0, 0.02)
    blurred = median_interval([2.0, 2.1, 1.9], [0.05] * 3, 3.0, 0.02, 7.5, 1 / 30)
    assert plain is not None and blurred is not None
    mean = expected_exposure_response(7.5, 1 / 30)
    down, up = -math.log(mean), math.log(mean / (1 - exposure_loss(7.5, 1 / 30)))
    half = math.log(plain.high_mm / 2.0)
    assert blurred.low_mm == pytest.approx(2.0 * math.exp(-(half + down)))
    assert blurred.high_mm == pytest.approx(2.0 * math.exp(half + up))
    assert blurred.exposure_loss == pytest.approx(exposure_loss(7.5, 1 / 30))
    one = single_interval(2.0, 0.05, 0.02)
    assert one is not None and one.low_mm < 2.0 < one.high_mm
    assert single_interval(2.0, None) is None and median_interval([], [], 1.0) is None


@pytest.mark.slow
def test_interval_covers_a_noisy_tone_at_its_nominal_rate():
    """Monte Carlo: 3 half-overlapping 4 s windows of a 5 Hz tone in white noise at 30 Hz
    (SNR near the detection limit), each measured as the pipeline does; the interval
    must hold the true peak-to-peak in 90-99.5 % of 300 sessions."""
    rng = np.random.default_rng(3)
    fs, f, pp_true = 30.0, 5.0, 0.6
    covered = 0
    n_sessions = 300
    for _ in range(n_sessions):
        t = np.arange(int(8 * fs)) / fs
        x = 0.5 * pp_true * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
        x = x + rng.normal(0.0, 0.25, t.size)
        pps, sds = [], []
        for i0 in (0, 60, 120):
            w = trim_edges(bandpass(x[i0:i0 + 120], fs, (1.0, 10.0)), fs)
            pp = amplitude_metrics(w, fs, f).peak_to_peak_mm
            det = detect_tone(w, fs, (1.5, 9.5))
            pps.append(pp)
            sds.append(measurement_sd(det.peak_over_floor_db))
        ci = median_interval(pps, sds, 2.0)
        assert ci is not None
        covered += ci.low_mm <= pp_true <= ci.high_mm
    assert 0.90 <= covered / n_sessions <= 0.995


def _window(start_s: float, pp_mm: float, over_db: float) -> WindowResult:
    return WindowResult(
        start_s=start_s, duration_s=4.0, dominant_frequency_hz=6.0, burg_frequency_hz=None,
        lsq_frequency_hz=None, rms_mm=pp_mm / (2 * math.sqrt(2)), peak_to_peak_mm=pp_mm,
        usable=True, quality=WindowQuality(tremor_detected=True, detection_limit_mm=0.2,
                                           peak_p_value=1e-4, peak_over_floor_db=over_db))


def test_summary_fills_the_intervals_of_a_tremor_only():
    windows = [_window(2.0 * i, pp, 20.0) for i, pp in enumerate([2.0, 2.2, 1.9, 2.4, 2.1])]
    s = summarize(windows, scale_sd=0.03, exposure_max_s=1 / 30)
    assert s.verdict == "tremor"
    assert s.peak_to_peak_max_mm == pytest.approx(2.4)
    assert s.peak_to_peak_ci_mm is not None and s.peak_to_peak_max_ci_mm is not None
    low, high = s.peak_to_peak_ci_mm
    assert low < s.peak_to_peak_mm < high
    assert s.peak_to_peak_max_ci_mm[0] < 2.4 < s.peak_to_peak_max_ci_mm[1]
    # a wider scale uncertainty widens it
    wide = summarize(windows, scale_sd=0.10, exposure_max_s=1 / 30).peak_to_peak_ci_mm
    assert wide is not None and wide[0] < low and wide[1] > high
    quiet = [w.model_copy(update={"usable": False, "quality": w.quality.model_copy(update={
        "tremor_detected": False, "reasons": ["no tremor peak above the noise floor"]})})
        for w in windows]
    s0 = summarize(quiet)
    assert s0.peak_to_peak_ci_mm is None and s0.peak_to_peak_max_mm is None


def test_poff_scale_combines_the_joint_depth_and_the_flow_gain():
    from app.analysis.amplitude import (
        FLOW_GAIN_SD,
        JOINT_DEPTH_SD_M,
        REGISTRATION_GAIN_SD,
        poff_scale_sd,
    )

    assert poff_scale_sd(2.0) == pytest.approx(math.hypot(JOINT_DEPTH_SD_M / 2.0, FLOW_GAIN_SD))
    assert poff_scale_sd(4.0) < poff_scale_sd(2.0)
    assert poff_scale_sd(float("nan")) == pytest.approx(FLOW_GAIN_SD)
    assert poff_scale_sd(float("nan"), REGISTRATION_GAIN_SD) == pytest.approx(
        REGISTRATION_GAIN_SD)
