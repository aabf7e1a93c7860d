"""The accelerometer method with a gyroscope: gravity follows the sensor's orientation.

On the phantom's simulated wrist IMU (no video needed), the amplitude of the tremor's
fundamental is compared with the truth's (the wrist displacement through the same
band-pass), with and without the gyroscope."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.analysis.accelerometer import accelerometer_displacement_mm
from app.analysis.analyze import analyze_session
from app.analysis.filters import bandpass
from app.analysis.io.bundle import open_bundle
from app.analysis.phantom import SimulationParams, simulate_bundle
from app.analysis.phantom._accel import simulate_accel
from app.analysis.phantom._simulate import _gyro, build_scene
from app.analysis.recording import AccelRecording

G = 9.80665


def _imu(freq_hz: float, roll_deg: float, seed: int = 1, gyroscope: bool = True):
    params = SimulationParams(freq_hz=freq_hz, peak_to_peak_mm=6.0, seconds=30.0, shake_s=0.0,
                              posture_roll_deg=roll_deg, seed=seed, gyroscope=gyroscope)
    scene = build_scene(params)
    sim = simulate_accel(scene.motion, scene.arm, duration_s=params.seconds, rate_hz=200.0,
                         offset_s=params.accel_offset_s, drift_ppm=0.0,
                         bias_g=params.accel_bias_g, noise_g=params.accel_noise_g,
                         rng=scene.rng["accel"], gyro=_gyro(params), gyro_rng=scene.rng["gyro"])
    rec = AccelRecording(sim.times_s, sim.accel_g * G, "phantom",
                         gyro_times_s=None if sim.gyro_rad_s is None else sim.times_s,
                         gyro_rad_s=sim.gyro_rad_s)
    truth_mm = bandpass(scene.motion.displacement_m(sim.kinect_times_s) * 1e3, 200.0,
                        (1.0, 10.0), 4)
    return rec, sim, truth_mm


def _fundamental_pp(t: np.ndarray, x: np.ndarray, f: float) -> float:
    a = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    c = np.linalg.lstsq(a, x, rcond=None)[0]
    return float(2 * np.hypot(c[0], c[1]))


def _amplitude_error(rec, sim, truth_mm, f, axis, use_gyroscope):
    d = accelerometer_displacement_mm(rec, axis=axis, use_gyroscope=use_gyroscope)
    ref = np.interp(d.time_s, sim.times_s, truth_mm)
    ratio = _fundamental_pp(d.time_s, d.displacement_mm, f) / _fundamental_pp(d.time_s, ref, f)
    return ratio - 1, d


@pytest.mark.slow  # 1.4 s on the idle machine (fast tier: under 1 s a test)
def test_gyroscope_removes_the_tremor_s_own_gravity_leakage():
    """At 3 Hz a 6 mm tremor turns the forearm by 0.6°: gravity's share of the measured
    acceleration is g / (L (2 pi f)^2) = 9 % of the linear one, in phase with it."""
    rec, sim, truth = _imu(3.0, 0.0)
    without, d0 = _amplitude_error(rec, sim, truth, 3.0, None, use_gyroscope=False)
    with_gyro, d1 = _amplitude_error(rec, sim, truth, 3.0, None, use_gyroscope=True)
    assert not d0.gyroscope and d1.gyroscope and d1.notes == ()
    assert without > 0.02
    assert abs(with_gyro) < 0.01


@pytest.mark.slow  # 1.3 s on the idle machine (fast tier: under 1 s a test)
def test_gyroscope_removes_the_leakage_of_a_forearm_roll():
    """A slow 20° roll of the forearm, along the forearm normal (the session's axis)."""
    rec, sim, truth = _imu(5.0, 20.0)
    normal_sensor = sim.orientation[1]  # the forearm normal in the sensor axes (roll 0)
    without, _ = _amplitude_error(rec, sim, truth, 5.0, normal_sensor, use_gyroscope=False)
    with_gyro, _ = _amplitude_error(rec, sim, truth, 5.0, normal_sensor, use_gyroscope=True)
    assert abs(without) > 0.02
    assert abs(with_gyro) < 0.01


@pytest.mark.slow  # 1.2 s on the idle machine (fast tier: under 1 s a test)
def test_without_gyroscope_the_chain_is_unchanged():
    rec, _, _ = _imu(5.0, 0.0)
    bare = dataclasses.replace(rec, gyro_times_s=None, gyro_rad_s=None)
    a = accelerometer_displacement_mm(rec, use_gyroscope=False)
    b = accelerometer_displacement_mm(bare)
    assert not a.gyroscope and not b.gyroscope
    np.testing.assert_array_equal(a.displacement_mm, b.displacement_mm)
    np.testing.assert_array_equal(a.tremor_axis, b.tremor_axis)


def test_a_gyroscope_that_does_not_cover_the_record_is_left_out_with_a_note():
    rec, _, _ = _imu(5.0, 0.0)
    half = rec.times_s < rec.times_s[0] + 10.0
    short = dataclasses.replace(rec, gyro_times_s=rec.times_s[half],
                                gyro_rad_s=rec.gyro_rad_s[half])
    d = accelerometer_displacement_mm(short)
    assert not d.gyroscope
    assert len(d.notes) == 1 and "gravity removed as one constant vector" in d.notes[0]
    np.testing.assert_array_equal(
        d.displacement_mm, accelerometer_displacement_mm(rec, use_gyroscope=False).displacement_mm)


@pytest.mark.slow  # 1.0 s on the idle machine (fast tier: under 1 s a test)
def test_a_gyroscope_at_its_own_rate_is_resampled_onto_the_accelerometer_s_grid():
    rec, sim, truth = _imu(3.0, 0.0)
    # the same rate signal at 400 Hz on its own instants (linear interpolation of 200 Hz)
    t_g = np.arange(rec.times_s[0] + 0.003, rec.times_s[-1], 1 / 400)
    w_g = np.column_stack([np.interp(t_g, rec.times_s, rec.gyro_rad_s[:, k]) for k in range(3)])
    own = dataclasses.replace(rec, gyro_times_s=t_g, gyro_rad_s=w_g)
    err, d = _amplitude_error(own, sim, truth, 3.0, None, use_gyroscope=True)
    assert d.gyroscope and abs(err) < 0.01


@pytest.mark.slow
def test_phantom_session_with_and_without_gyroscope(tmp_path):
    """The worker's path (open_bundle, analyze_session) on a phantom bundle whose IMU has a
    gyroscope and on the same phantom without one: the report says which was used."""
    params = dict(seconds=10.0, width=480, height=270, distance_m=2.0, peak_to_peak_mm=8.0,
                  freq_hz=4.0, shake_s=2.0, shake_start_s=0.2, seed=11, posture_roll_deg=15.0)
    reports = {}
    for gyroscope in (True, False):
        out = tmp_path / str(gyroscope)
        result = simulate_bundle(out, SimulationParams(gyroscope=gyroscope, **params))
        part = result.manifest["accelerometer"]
        assert (part.get("gyroscope_units") == "rad/s") is gyroscope
        with open_bundle(result.bundle_dir) as rec:
            assert (rec.accelerometer.gyro_rad_s is not None) is gyroscope
            reports[gyroscope] = analyze_session(rec)
    for gyroscope, report in reports.items():
        assert report.session.accelerometer_gyroscope is gyroscope
        acc = report.methods.accelerometer
        assert acc is not None and acc.summary.verdict == "tremor"
        assert acc.summary.dominant_frequency_hz == pytest.approx(4.0, abs=0.15)
    # with the gyroscope the report's amplitude stays within 5 % of the truth (8 mm p-p); the
    # per-window estimates' spread is larger than the leakage here, which
    # bench/accuracy_gyro.py measures on its own
    acc = reports[True].methods.accelerometer
    assert acc is not None and acc.summary.peak_to_peak_mm == pytest.approx(8.0, rel=0.05)
