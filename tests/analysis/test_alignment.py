"""NCC clock alignment on a synthetic Kinect track and accelerometer with a known
offset and drift, noise, tilted gravity and a shake at the start."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.alignment import align_clocks, kinect_acceleration
from app.analysis.errors import InvalidRecording
from tests.analysis.synthetic_motion import Motion, accelerometer, kinect_track

OFFSET_S, DRIFT_PPM = 2.3717, 40.0


def _session(seconds, *, shake_s=4.0, seed=0, fs_hz=1000.0, **motion):
    m = Motion(shake_s=shake_s, amplitude_mm=3.0, **motion)
    acc = accelerometer(m, seconds, fs_hz=fs_hz, offset_s=OFFSET_S, drift_ppm=DRIFT_PPM,
                        tilt_deg=(25.0, -15.0, 40.0), noise_ms2=0.02, jitter=0.3, seed=seed)
    t, p = kinect_track(m, seconds, noise_mm=1.0, white_mm=0.2, seed=seed + 1)
    return t, p, acc


def test_offset_within_1ms_and_drift_within_15ppm_on_60s():
    t, p, acc = _session(60.0)
    r = align_clocks(t, p, acc)
    assert r.offset_s == pytest.approx(OFFSET_S, abs=1e-3)
    assert r.drift_ppm == pytest.approx(DRIFT_PPM, abs=15.0)
    assert abs(r.coarse_offset_s - OFFSET_S) < 0.05
    assert r.ncc_peak > 0.9
    assert r.lag_s.shape == r.ncc.shape and r.lag_s.size == 201
    assert abs(r.lag_s[np.argmax(r.ncc)] - OFFSET_S) < 0.005
    assert np.allclose(r.rotation @ r.rotation.T, np.eye(3), atol=1e-9) and np.linalg.det(r.rotation) > 0
    assert r.tremor_frequency_hz == pytest.approx(5.3, abs=0.3)


def test_short_session_gives_no_drift_and_still_the_offset():
    t, p, acc = _session(20.0, seed=3)
    r = align_clocks(t, p, acc)
    assert r.drift_ppm is None
    assert r.offset_s == pytest.approx(OFFSET_S, abs=1.5e-3)  # 40 ppm over 20 s is 0.8 ms


def test_one_dimensional_track():
    t, p, acc = _session(30.0, seed=5)
    axis = np.array([0.2, -0.5, 0.84])
    r = align_clocks(t, (p - p.mean(axis=0)) @ axis, acc)
    assert r.offset_s == pytest.approx(OFFSET_S, abs=2e-3)
    assert r.rotation.shape == (3, 1)


def test_kinect_acceleration_of_a_known_tone():
    rng = np.random.default_rng(0)
    t = (np.arange(300) + rng.uniform(-0.15, 0.15, 300)) / 30.0
    x = 0.004 * np.sin(2 * np.pi * 3.0 * t)
    tu, a = kinect_acceleration(t, x)
    mid = slice(200, -200)
    expected = -0.004 * (2 * np.pi * 3.0) ** 2 * np.sin(2 * np.pi * 3.0 * tu[mid])
    assert np.allclose(np.diff(tu), 1 / 200)
    # the second difference at 30 Hz scales a 3 Hz tone by (sin(pi f/fs)/(pi f/fs))^2 = 0.97
    assert np.max(np.abs(a[mid, 0] - 0.968 * expected)) < 0.05 * np.max(np.abs(expected))


def test_accelerometer_that_misses_the_session_is_rejected():
    t, p, acc = _session(20.0)
    late = type(acc)(acc.times_s[-4000:], acc.accel_ms2[-4000:], "late")  # the last 4 s only
    with pytest.raises(InvalidRecording):
        align_clocks(t, p, late)


def test_displacement_instead_of_recording_is_a_clear_type_error():
    from app.analysis.accelerometer import accelerometer_displacement_mm

    t, p, acc = _session(20.0)
    with pytest.raises(TypeError, match="needs the AccelRecording"):
        align_clocks(t, p, accelerometer_displacement_mm(acc))
