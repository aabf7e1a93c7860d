"""Accelerometer ground truth on synthetic signals (gravity, tilt, bias, noise, drift)
and on the real wrist IMU recordings in shared/samples/imu_tremor."""
from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from app.analysis.accelerometer import (
    accel_time_s,
    accelerometer_displacement_mm,
    accelerometer_windows,
    estimate_gravity,
    kinect_time_s,
    resample_accel,
)
from app.analysis.analyze import analyze_accelerometer, analyze_accelerometer_file
from app.analysis.errors import InvalidRecording
from app.analysis.recording import AccelRecording
from tests.analysis.synthetic_motion import G, Motion, accelerometer, rotation_xyz

TILT = (25.0, -15.0, 40.0)


def test_resample_is_anti_aliased_and_on_time():
    rng = np.random.default_rng(0)
    fs = 3134.0
    # uneven steps
    t = 5.0 + (np.arange(int(6 * fs)) + 0.3 * rng.uniform(-0.5, 0.5, int(6 * fs))) / fs
    tone = np.sin(2 * np.pi * 7.0 * t)
    alias = 0.5 * np.sin(2 * np.pi * 310.0 * t)  # above the new Nyquist (100 Hz): must vanish
    acc = AccelRecording(t, np.column_stack((tone + alias, 2 * tone, np.full_like(t, G))), "test")
    t200, a200 = resample_accel(acc, 200.0)
    assert t200[0] == t[0] and np.allclose(np.diff(t200), 1 / 200)
    mid = slice(100, -100)
    expected = np.sin(2 * np.pi * 7.0 * t200[mid])
    assert np.max(np.abs(a200[mid, 0] - expected)) < 0.01  # the 0.5 alias is gone
    assert np.max(np.abs(a200[mid, 1] - 2 * expected)) < 0.01
    assert np.allclose(a200[mid, 2], G, atol=1e-6)


def test_gravity_and_tilt_are_recovered():
    rec = accelerometer(Motion(amplitude_mm=2.0), 20.0, fs_hz=400, tilt_deg=TILT,
                        bias_ms2=(0, 0, 0))
    t, a = resample_accel(rec)
    g = estimate_gravity(t, a)
    expected = rotation_xyz(*TILT).T @ np.array([0, 0, G])  # gravity reaction in the sensor frame
    np.testing.assert_allclose(g.gravity_ms2, expected, atol=0.02)
    np.testing.assert_allclose(g.rotation @ g.gravity_ms2, [0, 0, g.magnitude_ms2], atol=1e-9)
    assert g.tilt_deg > 20


@pytest.mark.parametrize("fs_hz, freq_hz, amplitude_mm",
                         [(3134.0, 5.3, 2.0), (200.0, 4.1, 0.8), (1000.0, 8.2, 5.0)])
def test_synthetic_frequency_and_amplitude(fs_hz, freq_hz, amplitude_mm):
    motion = Motion(freq_hz=freq_hz, amplitude_mm=amplitude_mm)
    rec = accelerometer(motion, 30.0, fs_hz=fs_hz, tilt_deg=TILT, noise_ms2=0.02, jitter=0.3)
    disp = accelerometer_displacement_mm(rec)
    truth_axis = rotation_xyz(*TILT).T @ (
        np.asarray(motion.direction) / np.linalg.norm(motion.direction)
    )
    assert abs(np.dot(disp.tremor_axis, truth_axis)) > 0.995
    windows = accelerometer_windows(disp, np.arange(0.0, 26.0, 2.0), 4.0)
    assert all(w is not None for w in windows)
    for w in windows:
        assert w.dominant_frequency_hz == pytest.approx(freq_hz, abs=0.05)
        assert w.peak_to_peak_mm == pytest.approx(2 * amplitude_mm, rel=0.10)


def test_naive_integration_drifts_into_metres_ours_does_not():
    motion = Motion(freq_hz=5.3, amplitude_mm=2.0)
    rec = accelerometer(motion, 60.0, fs_hz=400, tilt_deg=TILT, bias_ms2=(0.08, -0.05, 0.12))
    # the thesis's naive five steps: one raw axis, integrated twice, no gravity/mean removal
    dt = np.median(np.diff(rec.times_s))
    naive_m = cumulative_trapezoid(
        cumulative_trapezoid(rec.accel_ms2[:, 0], dx=dt, initial=0), dx=dt, initial=0
    )
    assert np.max(np.abs(naive_m)) > 1000.0  # kilometres, in fact
    disp = accelerometer_displacement_mm(rec)
    assert np.max(np.abs(disp.displacement_mm)) < 1.3 * 2.0
    assert np.sqrt(np.mean(disp.displacement_mm**2)) == pytest.approx(2.0 / np.sqrt(2), rel=0.1)


def test_windows_follow_the_clock_offset_and_drift():
    # 4 Hz for Kinect t < 15 s, 6.5 Hz after; the accelerometer clock is offset and drifts
    offset_s, drift_ppm, fs = 7.3, 40.0, 500.0
    t_acc = np.arange(offset_s - 2.0, offset_s + 32.0, 1 / fs)
    tau = (t_acc - offset_s) / (1 + drift_ppm * 1e-6)
    f = np.where(tau < 15.0, 4.0, 6.5)
    accel_axis = -((2 * np.pi * f) ** 2) * 1.5e-3 * np.sin(2 * np.pi * f * tau)
    rot = rotation_xyz(*TILT)
    world = np.column_stack((accel_axis, np.zeros_like(tau), np.full_like(tau, G)))
    rec = AccelRecording(t_acc, world @ rot, "synthetic")
    starts = [2.0, 8.0, 18.0, 24.0, 40.0]
    windows = accelerometer_windows(rec, starts, 4.0, offset_s=offset_s, drift_ppm=drift_ppm)
    assert ([round(w.dominant_frequency_hz, 2) if w else None for w in windows]
            == [4.0, 4.0, 6.5, 6.5, None])
    assert windows[0].peak_to_peak_mm == pytest.approx(3.0, rel=0.05)
    # ignoring the offset reads the wrong tone
    wrong = accelerometer_windows(rec, [18.0], 4.0, offset_s=0.0)
    assert wrong[0].dominant_frequency_hz == pytest.approx(4.0, abs=0.01)
    assert kinect_time_s(
        accel_time_s(12.5, offset_s, drift_ppm), offset_s, drift_ppm
    ) == pytest.approx(12.5)


def test_bad_recordings_are_rejected():
    t = np.arange(0, 20, 1 / 40.0)
    a = np.column_stack((np.zeros_like(t), np.zeros_like(t), np.full_like(t, G)))
    with pytest.raises(InvalidRecording, match="below the 50 Hz minimum"):
        accelerometer_displacement_mm(AccelRecording(t, a, "slow"))
    t = np.arange(0, 20, 1 / 200.0)
    # g declared as m/s2
    a = np.column_stack((np.zeros_like(t), np.zeros_like(t), np.full_like(t, 1.0)))
    with pytest.raises(InvalidRecording, match="check the declared units"):
        accelerometer_displacement_mm(AccelRecording(t, a, "units"))
    t_bad = t.copy()
    t_bad[100] = t_bad[98]
    with pytest.raises(InvalidRecording, match="must increase"):
        resample_accel(AccelRecording(t_bad, a * G, "order"))
    with pytest.raises(InvalidRecording, match="too short"):
        accelerometer_displacement_mm(AccelRecording(t[:800], a[:800] * G, "short"))


def _imu(samples_dir, subject):
    data = np.loadtxt(samples_dir / "imu_tremor" / f"subject_{subject}.csv", delimiter=",",
                      skiprows=1)
    # mg per the README
    scale = G / 1000.0 if subject in {"001", "002", "005", "006", "007"} else 1.0
    return AccelRecording(data[:, 0], data[:, 1:4] * scale, f"imu_tremor/{subject}")


@pytest.mark.slow  # 2.3 s on the idle machine (fast tier: under 1 s a test)
def test_real_wrist_imu_against_each_recordings_own_peak(samples_dir):
    """The accelerometer method with its usable rules and verdict (the report's summary),
    against each recording's own spectral peak (``bench/accuracy_imu.py``'s documented
    estimator; the dataset's table is shown there, not used as the truth): a ``tremor``
    verdict for 9 of 10 subjects and a mean |error| within 0.05 Hz over them."""
    from bench.accuracy_imu import own_peak_hz

    with open(samples_dir / "imu_tremor" / "peaks_subjects_001_010.csv", newline="") as fh:
        table = {r["id"]: r for r in csv.DictReader(fh)}
    assert len(table) == 10
    errors = []
    for subject in sorted(table):
        acc = _imu(samples_dir, subject)
        result = analyze_accelerometer(acc)
        summary = result.summary
        assert len(result.windows) >= 12
        if summary.verdict != "tremor":
            assert summary.dominant_frequency_hz is None and summary.peak_to_peak_mm is None
            assert summary.verdict_reasons
            continue
        assert summary.n_windows >= 2 and np.isfinite(summary.peak_to_peak_mm)
        errors.append(summary.dominant_frequency_hz - own_peak_hz(acc))
    assert len(errors) >= 9
    assert float(np.mean(np.abs(errors))) <= 0.05, errors


def test_the_own_peak_estimator_reads_a_known_tone():
    """The reference's estimator (``bench/accuracy_imu.own_peak_hz``: per-axis Welch
    summed, a parabola through the log power) on 30 s at 200 Hz of a tone between its
    0.1 Hz bins, on three axes with noise: within 0.01 Hz."""
    from bench.accuracy_imu import own_peak_hz

    rng = np.random.default_rng(4)
    t = np.arange(0.0, 30.0, 1.0 / 200.0)
    for f_hz in (3.83, 5.37, 7.05):
        tone = np.sin(2 * np.pi * f_hz * t)
        a = np.column_stack([0.3 * tone, 0.2 * tone, 9.81 + 0.1 * tone])
        a = a + 0.05 * rng.standard_normal(a.shape)
        assert own_peak_hz(AccelRecording(t, a, "tone")) == pytest.approx(f_hz, abs=0.01)


def test_the_dataset_table_is_one_factor_of_the_recordings_own_peaks(samples_dir):
    """Where the dataset's ``imu_raw_freq`` and ``mocap_raw_freq`` agree (001, 002, 005,
    006, 007), both sit at one factor of each recording's own peak: 0.971 (within the
    table's 0.1 Hz rounding, ±0.01 at 5 Hz), the factor docs/benchmarks.md explains."""
    from bench.accuracy_imu import TABLE_AGREE_HZ, own_peak_hz, table_factor

    with open(samples_dir / "imu_tremor" / "peaks_subjects_001_010.csv", newline="") as fh:
        table = {r["id"]: r for r in csv.DictReader(fh)}
    rows = [{"subject": s, "imu_raw_freq": float(r["imu_raw_freq"]),
             "mocap_raw_freq": float(r["mocap_raw_freq"]),
             "own_peak": own_peak_hz(_imu(samples_dir, s))} for s, r in sorted(table.items())]
    factor, agree = table_factor(rows)
    assert agree == ["001", "002", "005", "006", "007"], (agree, TABLE_AGREE_HZ)
    assert factor == pytest.approx(0.971, abs=0.005)
    for r in rows:
        if r["subject"] in agree:
            assert r["imu_raw_freq"] / r["own_peak"] == pytest.approx(factor, abs=0.02), r


@pytest.mark.parametrize("subject", ["001", "003"])
def test_real_patients_once_without_a_usable_window_get_a_result(samples_dir, subject):
    """001 and 003 had no usable window under the 6 dB SNR gate; the noise-floor test
    finds their tremor (imu_raw_freq 6.0 and 7.2 Hz)."""
    summary = analyze_accelerometer(_imu(samples_dir, subject)).summary
    imu_hz = {"001": 6.0, "003": 7.2}[subject]
    assert summary.verdict == "tremor"
    assert summary.dominant_frequency_hz == pytest.approx(imu_hz, abs=0.3)


def test_the_fit_starts_at_the_most_significant_peak_not_the_bound(samples_dir):
    """Subject 010's window at 13 s: started from the largest displacement the
    least-squares fit ran onto 1.5 Hz, the lower bound of the 1.5-9.5 Hz search band
    (the skirt of slow motion, not a peak). Started from the most significant peak over
    the floor it ends inside the band, where that peak is."""
    result = analyze_accelerometer(_imu(samples_dir, "010"))
    window = next(w for w in result.windows if w.start_s == pytest.approx(13.0))
    assert window.dominant_frequency_hz is not None
    assert 1.6 < window.dominant_frequency_hz < 9.4
    assert window.quality.detection_limit_mm is not None


@pytest.mark.parametrize("name", ["SSX70065.IDE", "SSX66115.IDE"])
def test_bench_recordings_without_a_person_are_not_tremor(samples_dir, name):
    """Slam Stick bench files: a 100 Hz vibration and rest, no person. Never a tremor."""
    summary = analyze_accelerometer_file(samples_dir / "slamstick" / name, "ide").summary
    assert summary.verdict in ("no_tremor", "not_measurable"), summary.verdict_reasons
    assert summary.dominant_frequency_hz is None and summary.peak_to_peak_mm is None
    assert summary.detection_limit_mm is not None
    mid = next(b for b in summary.detection_limit_by_band if b.low_hz == 3.0)
    assert mid.detection_limit_mm is not None and mid.detection_limit_mm < 2.0
