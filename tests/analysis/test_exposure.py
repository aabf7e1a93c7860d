"""A stated frame exposure undone in the amplitude (app.analysis.amplitude,
window_metrics.undo_exposure, POFF with the manifest's ``color_exposure_us``)."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from pydantic import ValidationError

from app.analysis.amplitude import (
    EXPOSURE_REL_SD,
    amplitude_metrics,
    expected_exposure_response,
    exposure_correction_sd,
    exposure_loss,
    exposure_response,
    mean_sinc,
    measurement_sd,
    median_interval,
    single_interval,
)
from app.analysis.detection import detect_tone
from app.analysis.filters import bandpass, trim_edges
from app.analysis.phantom._render import exposure_response as phantom_response
from app.analysis.window_metrics import analyse_window, undo_expected_exposure, undo_exposure


def _exposed(t_s: np.ndarray, amplitude_mm: float, freq_hz: float, exposure_s: float,
             phase: float = 0.0, nodes: int = 64) -> np.ndarray:
    """What frames exposed uniformly over ``exposure_s`` show of a sinusoid: its mean over
    the exposure (midpoint rule on ``nodes`` instants), independent of the sinc formula."""
    tau = ((np.arange(nodes) + 0.5) / nodes - 0.5) * exposure_s
    inst = amplitude_mm * np.sin(2 * np.pi * freq_hz * (t_s[:, None] + tau[None, :]) + phase)
    return inst.mean(axis=1)


def _three_windows(x: np.ndarray, fs: float, freq_hz: float, response: float
                   ) -> tuple[list[float], list[float | None]]:
    """Three half-overlapping 4 s windows measured as the pipeline does: each one's
    peak-to-peak divided by ``response`` and its own measurement sd."""
    pps, sds = [], []
    for i0 in (0, 60, 120):
        w = trim_edges(bandpass(x[i0:i0 + 120], fs, (1.0, 10.0)), fs)
        pps.append(amplitude_metrics(w, fs, freq_hz).peak_to_peak_mm / response)
        sds.append(measurement_sd(detect_tone(w, fs, (1.5, 9.5)).peak_over_floor_db))
    return pps, sds


def test_the_response_is_the_sinc_the_phantom_renders():
    for f in (1.5, 5.0, 9.5):
        for T in (0.0, 0.010, 1 / 30, 1 / 15):
            assert exposure_response(f, T) == pytest.approx(float(phantom_response(f, T)))
    assert exposure_response(7.5, 1 / 30) == pytest.approx(0.900, abs=1e-3)
    assert exposure_loss(7.5, 1 / 30) == pytest.approx(1 - exposure_response(7.5, 1 / 30))
    assert exposure_response(5.0, 0.0) == 1.0


def test_the_correction_sd_is_the_log_derivative_of_the_sinc():
    for f, T in ((3.0, 0.01), (7.0, 1 / 30), (9.5, 1 / 15)):
        h = 1e-5
        d = (math.log(exposure_response(f, T * (1 + h))) -
             math.log(exposure_response(f, T * (1 - h)))) / (2 * h)
        assert exposure_correction_sd(f, T, 0.1) == pytest.approx(abs(d) * 0.1, rel=1e-4)
    # 1/30 s at 7 Hz: a tenth of the exposure moves the amplitude by under 2 %
    assert exposure_correction_sd(7.0, 1 / 30) < 0.02
    assert exposure_correction_sd(7.0, 0.0) == 0.0
    assert EXPOSURE_REL_SD == 0.1


@pytest.mark.parametrize("freq_hz, exposure_s", [(3.5, 1 / 30), (7.0, 1 / 30), (8.5, 1 / 15)])
def test_undoing_the_exposure_recovers_the_motion(freq_hz, exposure_s):
    """Frames that show the motion's mean over the exposure read sinc(f T) low; the
    window's metrics with the exposure undone read the motion's own peak-to-peak and RMS."""
    fs, pp = 30.0, 4.0
    t = np.arange(int(6 * fs)) / fs
    x = _exposed(t, pp / 2, freq_hz, exposure_s, phase=0.4)
    m = analyse_window(x, fs)
    assert m.peak_to_peak_mm == pytest.approx(pp * exposure_response(freq_hz, exposure_s),
                                              rel=0.01)
    u = undo_exposure(m, exposure_s)
    assert u.peak_to_peak_mm == pytest.approx(pp, rel=0.01)
    assert u.rms_mm / m.rms_mm == pytest.approx(u.peak_to_peak_mm / m.peak_to_peak_mm)
    f = np.asarray(m.psd_frequency_hz)
    np.testing.assert_allclose(np.asarray(u.psd_power) * np.sinc(f * exposure_s) ** 2,
                               m.psd_power)
    np.testing.assert_array_equal(u.filtered, m.filtered)  # the trace stays what is shown
    assert undo_exposure(m, 0.0) is m


def test_a_stated_exposure_replaces_the_upper_bound_by_its_uncertainty():
    vals, sds = [2.0, 2.1, 1.9], [0.05] * 3
    bound = median_interval(vals, sds, 3.0, 0.02, 7.5, 1 / 30)
    stated = median_interval(vals, sds, 3.0, 0.02, 7.5, 1 / 30, exposure_s=1 / 30)
    plain = median_interval(vals, sds, 3.0, 0.02)
    assert bound is not None and stated is not None and plain is not None
    assert bound.exposure_loss > 0 and stated.exposure_loss == 0.0
    assert stated.scale_sd == pytest.approx(math.hypot(0.02, exposure_correction_sd(7.5, 1 / 30)))
    # symmetric on the log scale about the median, and a little wider than without it
    assert math.log(stated.high_mm / 2.0) == pytest.approx(-math.log(stated.low_mm / 2.0))
    assert stated.low_mm < plain.low_mm and stated.high_mm > plain.high_mm
    one = single_interval(2.0, 0.05, 0.02, 7.5, 1 / 30, exposure_s=1 / 30)
    assert one is not None and one.exposure_loss == 0.0
    assert one.scale_sd == pytest.approx(stated.scale_sd)


def test_the_expected_response_is_the_sinc_averaged_over_the_frame_interval():
    from scipy.integrate import quad

    for f in (1.5, 5.0, 7.5, 9.5):
        for T in (1 / 250, 1 / 30, 1 / 15):
            by_quad = quad(lambda t, f=f: float(np.sinc(f * t)), 0.0, T)[0] / T
            assert expected_exposure_response(f, T) == pytest.approx(by_quad, rel=1e-10)
            # between the two extremes, nearer no exposure (sinc is flat at 0)
            s = exposure_response(f, T)
            assert s < expected_exposure_response(f, T) < 1.0
            assert (1.0 - expected_exposure_response(f, T)) < 0.5 * (1.0 - s)
    assert expected_exposure_response(7.5, 1 / 30) == pytest.approx(0.9664, abs=1e-4)
    assert expected_exposure_response(5.0, 0.0) == 1.0
    x = np.array([0.0, 0.1, 0.25, 0.5])
    np.testing.assert_allclose(mean_sinc(x), [1.0] + [expected_exposure_response(v, 1.0)
                                                      for v in x[1:]])


def test_undoing_the_expected_exposure_divides_by_its_mean_response():
    fs, f = 30.0, 6.0
    t = np.arange(int(6 * fs)) / fs
    m = analyse_window(_exposed(t, 2.0, f, 1 / 60, phase=0.3), fs)
    u = undo_expected_exposure(m, 1 / 30)
    gain = expected_exposure_response(m.dominant_frequency_hz, 1 / 30)
    assert u.peak_to_peak_mm == pytest.approx(m.peak_to_peak_mm / gain)
    assert u.rms_mm == pytest.approx(m.rms_mm / gain)
    fr = np.asarray(m.psd_frequency_hz)
    np.testing.assert_allclose(np.asarray(u.psd_power) * mean_sinc(fr / 30) ** 2, m.psd_power)
    assert undo_expected_exposure(m, 0.0) is m


@pytest.mark.parametrize("freq_hz", [3.0, 6.0, 8.5])
@pytest.mark.parametrize("exposure_s", [0.0, 1 / 30])
def test_an_unstated_exposure_interval_holds_both_extremes(freq_hz, exposure_s):
    """Frames at 30 fps exposed for nothing or a whole frame interval, the exposure not
    stated: each window divided by the expected response (exposure uniform on
    0..1/30 s) reads high at no exposure and low at 1/30 s, and the interval holds the
    truth at both."""
    rng = np.random.default_rng(int(100 * freq_hz) + int(exposure_s > 0))
    fs, pp_true, frame_s = 30.0, 4.0, 1 / 30
    t = np.arange(int(8 * fs)) / fs
    x = _exposed(t, pp_true / 2, freq_hz, exposure_s, phase=0.7) if exposure_s > 0 else \
        0.5 * pp_true * np.sin(2 * np.pi * freq_hz * t + 0.7)
    x = x + rng.normal(0.0, 0.1, t.size)
    pps, sds = _three_windows(x, fs, freq_hz, expected_exposure_response(freq_hz, frame_s))
    ci = median_interval(pps, sds, 2.0, 0.0, freq_hz, frame_s)
    assert ci is not None
    assert ci.low_mm <= pp_true <= ci.high_mm
    # the corrected reading is biased towards the other extreme (at 8.5 Hz 4 % high at
    # no exposure, 9 % low at 1/30 s), which the interval has to hold
    med = float(np.median(pps))
    assert (med > pp_true) == (exposure_s == 0.0)
    if freq_hz > 8.0:
        assert abs(math.log(med / pp_true)) > 0.03


@pytest.mark.slow
def test_interval_covers_blurred_tones_with_the_exposure_stated():
    """Monte Carlo: 3 half-overlapping 4 s windows of a tone at 3-8 Hz seen through a
    1/30 s exposure, in white noise, each measured as the pipeline does and divided by
    the stated exposure's response (stated 5 % off, well inside its 10 % sd): the
    interval must hold the true peak-to-peak in 90-99.5 % of 300 sessions."""
    rng = np.random.default_rng(5)
    fs, pp_true, T = 30.0, 0.6, 1 / 30
    covered = 0
    n_sessions = 300
    for _ in range(n_sessions):
        f = rng.uniform(3.0, 8.0)
        t = np.arange(int(8 * fs)) / fs
        x = _exposed(t, pp_true / 2, f, T, phase=rng.uniform(0, 2 * np.pi), nodes=16)
        x = x + rng.normal(0.0, 0.25, t.size)
        stated = T * 1.05 if rng.random() < 0.5 else T * 0.95
        pps, sds = _three_windows(x, fs, f, exposure_response(f, stated))
        ci = median_interval(pps, sds, 2.0, 0.0, f, exposure_s=stated)
        assert ci is not None
        covered += ci.low_mm <= pp_true <= ci.high_mm
    assert 0.90 <= covered / n_sessions <= 0.995


def test_the_manifest_states_an_exposure_of_at_most_a_fifteenth_of_a_second():
    from app.analysis.io.manifest import Manifest
    from app.analysis.phantom import SimulationParams
    from app.analysis.phantom._simulate import _manifest

    m = _manifest(SimulationParams(exposure_s=1 / 30), "kinect/color.avi")
    assert m["color_exposure_us"] == pytest.approx(33333.3)
    assert Manifest.model_validate(m).color_exposure_us == pytest.approx(33333.3)
    assert "color_exposure_us" not in _manifest(SimulationParams(state_exposure=False), "v.avi")
    for bad in (0.0, -5.0, 70_000.0):
        with pytest.raises(ValidationError, match="color_exposure_us"):
            Manifest.model_validate({**m, "color_exposure_us": bad})


@pytest.mark.slow
def test_poff_undoes_the_exposure_the_manifest_states(tmp_path):
    """The same 1/30 s phantom with and without ``color_exposure_us`` in its manifest:
    every window's peak-to-peak with it is the frames' reading over sinc(f T) at the
    window's own frequency, without it the same reading over the sinc's mean over an
    exposure uniform within the frame interval; both intervals hold the truth, and the
    report without it warns that the exposure was assumed."""
    from app.analysis import analyze_bundle
    from app.analysis.phantom import SimulationParams, simulate_bundle

    T = 1 / 30
    simulate_bundle(tmp_path / "stated", SimulationParams(
        seconds=12.0, width=640, height=360, distance_m=2.0, peak_to_peak_mm=6.0,
        freq_hz=7.0, seed=5, exposure_s=T, blur_subframes=None))
    bundle = tmp_path / "stated" / "bundle"
    unstated = tmp_path / "unstated"
    shutil.copytree(bundle, unstated)
    manifest = json.loads((unstated / "manifest.json").read_text())
    assert manifest.pop("color_exposure_us") == pytest.approx(T * 1e6, rel=1e-5)
    (unstated / "manifest.json").write_text(json.dumps(manifest))
    report, report0 = analyze_bundle(bundle), analyze_bundle(unstated)
    with_t, without = report.methods.poff, report0.methods.poff
    assert not any("state its frames' exposure" in w for w in report.warnings)
    assert any("does not state its frames' exposure" in w and "within the frame interval" in w
               for w in report0.warnings), report0.warnings
    pairs = [(a, b) for a, b in zip(with_t.windows, without.windows, strict=True)
             if a.peak_to_peak_mm is not None]
    assert pairs
    for a, b in pairs:
        assert a.dominant_frequency_hz == b.dominant_frequency_hz
        f = a.dominant_frequency_hz
        assert a.peak_to_peak_mm * exposure_response(f, T) == \
            pytest.approx(b.peak_to_peak_mm * expected_exposure_response(f, T),
                          rel=1e-5)  # the report rounds
    s, s0 = with_t.summary, without.summary
    assert s.verdict == s0.verdict == "tremor"
    assert s.peak_to_peak_mm > s0.peak_to_peak_mm
    assert s.peak_to_peak_ci_mm is not None and s0.peak_to_peak_ci_mm is not None
    assert s.peak_to_peak_ci_mm[0] <= 6.0 <= s.peak_to_peak_ci_mm[1]
    assert s0.peak_to_peak_ci_mm[0] <= 6.0 <= s0.peak_to_peak_ci_mm[1]
    # the assumed exposure's range widens the interval beyond the stated one's
    assert s0.peak_to_peak_ci_mm[0] < s.peak_to_peak_ci_mm[0] * s0.peak_to_peak_mm \
        / s.peak_to_peak_mm
