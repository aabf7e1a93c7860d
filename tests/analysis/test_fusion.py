"""The camera + IMU Kalman fusion: the filter against closed forms, and the fused
displacement against its inputs on synthetic recordings with known truth."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.accelerometer import integrate_displacement_m
from app.analysis.detection import NoTremorPeak
from app.analysis.filters import bandpass
from app.analysis.fusion import (
    CLOCK_SIGMA_S,
    FusionNoise,
    Measurement,
    camera_sigma_m,
    clock_lag,
    filter_smooth,
    fuse_axis,
    kalman_rts,
    leak_prior,
    nis_check,
    white_sigma,
)
from app.analysis.imu_track import imu_axis_track, turning_axis
from app.analysis.recording import AccelRecording
from app.analysis.window_metrics import analyse_window

G = 9.80665
BAND = (1.0, 10.0)
#: A sensor warming up: 0.01 g per minute of bias drift.
BIAS_RAMP_MS2_PER_S = 0.01 * G / 60.0


# --------------------------------------------------------------------------- the filter
def _linear(f: np.ndarray, u: np.ndarray, q: np.ndarray):
    def predict(s: np.ndarray):
        return f @ s + u, f, q
    return predict


def _spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def test_smoother_equals_the_batch_least_squares_solution_on_a_linear_problem():
    """Linear Gaussian model: the RTS smoother's means are the minimiser of the batch
    cost (prior + process + measurement terms, each weighted by its inverse covariance)
    and its covariances the inverse of that cost's Hessian."""
    rng = np.random.default_rng(4)
    n, n_states = 3, 9
    x0, p0 = rng.normal(size=n), _spd(rng, n, 0.5)
    fs = [np.eye(n) + 0.3 * rng.normal(size=(n, n)) for _ in range(n_states - 1)]
    us = [rng.normal(size=n) for _ in range(n_states - 1)]
    qs = [_spd(rng, n, 0.1) for _ in range(n_states - 1)]
    meas: list[Measurement | None] = []
    for k in range(n_states):
        if k % 3 == 1:
            meas.append(None)
            continue
        m = 1 + k % 2
        meas.append(Measurement(rng.normal(size=(m, n)), rng.normal(size=m), _spd(rng, m, 0.2)))
    xs, ps = kalman_rts(x0, p0, [_linear(f, u, q) for f, u, q in zip(fs, us, qs, strict=True)],
                        meas)

    # Batch: stack all states, build the normal equations of the quadratic cost.
    size = n * n_states
    hess, grad = np.zeros((size, size)), np.zeros(size)

    def add(rows: np.ndarray, resid_const: np.ndarray, weight: np.ndarray) -> None:
        # a term (rows @ X - resid_const)' W (rows @ X - resid_const)
        hess[:] += rows.T @ weight @ rows
        grad[:] += rows.T @ weight @ resid_const

    e = np.zeros((n, size))
    e[:, :n] = np.eye(n)
    add(e, x0, np.linalg.inv(p0))
    for k in range(n_states - 1):
        rows = np.zeros((n, size))
        rows[:, n * (k + 1):n * (k + 2)] = np.eye(n)
        rows[:, n * k:n * (k + 1)] = -fs[k]
        add(rows, us[k], np.linalg.inv(qs[k]))
    for k, m in enumerate(meas):
        if m is None:
            continue
        rows = np.zeros((m.h.shape[0], size))
        rows[:, n * k:n * (k + 1)] = m.h
        add(rows, m.z, np.linalg.inv(m.r))
    batch = np.linalg.solve(hess, grad).reshape(n_states, n)
    cov = np.linalg.inv(hess)
    np.testing.assert_allclose(xs, batch, rtol=1e-8, atol=1e-10)
    for k in range(n_states):
        np.testing.assert_allclose(ps[k], cov[n * k:n * (k + 1), n * k:n * (k + 1)],
                                   rtol=1e-7, atol=1e-12)


def test_random_walk_reaches_the_closed_form_steady_state():
    """x' = x + w (q), z = x + e (r): the filter's steady-state prediction variance solves
    the scalar Riccati equation, ``P_pred = (q + sqrt(q² + 4 q r)) / 2``, its filtered one
    is ``P_f = P_pred r / (P_pred + r)``; far from both ends the smoothed variance joins
    the past (``P_f``) and the future (by the walk's time symmetry, ``P_pred``):
    ``1 / (1 / P_f + 1 / P_pred)``."""
    q, r, n_states = 0.3, 2.0, 200
    predict = _linear(np.eye(1), np.zeros(1), np.array([[q]]))
    meas = [Measurement(np.eye(1), np.zeros(1), np.array([[r]])) for _ in range(n_states)]
    _, ps = kalman_rts(np.zeros(1), np.array([[100.0]]), [predict] * (n_states - 1), meas)
    p_pred = (q + np.sqrt(q * q + 4 * q * r)) / 2
    p_filt = p_pred * r / (p_pred + r)
    # the middle state: information from the past (p_filt) and from the future (the
    # backward filter's prediction, p_pred by symmetry of the random walk)
    assert ps[n_states // 2, 0, 0] == pytest.approx(1.0 / (1.0 / p_filt + 1.0 / p_pred), rel=1e-9)


def test_the_innovations_of_a_true_model_are_chi_squared():
    """A random walk observed in white noise, the filter told the true noise: the summed
    normalised innovations squared over 400 scalar measurements average their degrees of
    freedom (χ²: mean 1 per measurement, sd sqrt(2 / 400) = 0.07), and a measurement
    noise told 3 x too small makes them about 9 x larger."""
    rng = np.random.default_rng(8)
    q, r, n_states = 0.3, 2.0, 400
    predict = _linear(np.eye(1), np.zeros(1), np.array([[q]]))
    means = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        x = np.cumsum(rng.normal(0.0, np.sqrt(q), n_states))
        z = x + rng.normal(0.0, np.sqrt(r), n_states)
        meas = [Measurement(np.eye(1), z[k:k + 1], np.array([[r]])) for k in range(n_states)]
        out = filter_smooth(np.zeros(1), np.array([[100.0]]), [predict] * (n_states - 1), meas)
        assert out.nis_dof == n_states
        means.append(out.nis / out.nis_dof)
    assert np.mean(means) == pytest.approx(1.0, abs=0.05)
    meas = [Measurement(np.eye(1), z[k:k + 1], np.array([[r / 9]])) for k in range(n_states)]
    low = filter_smooth(np.zeros(1), np.array([[100.0]]), [predict] * (n_states - 1), meas)
    assert low.nis / low.nis_dof > 4.0


def test_white_sigma_reads_a_white_noise_rms_and_camera_sigma_its_floor():
    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 0.3, 20000)
    assert white_sigma(x, 200.0, (25.0, 90.0)) == pytest.approx(0.3, rel=0.05)
    density = 2 * 0.3 ** 2 / 200.0  # that noise's one-sided density read as mm²/Hz
    assert camera_sigma_m(density, 200.0) == pytest.approx(0.3e-3, rel=1e-9)


# --------------------------------------------------------------------------- the model
def _band_rms_error_mm(t: np.ndarray, x_m: np.ndarray, truth_m: np.ndarray, fs: float) -> float:
    err = bandpass(x_m, fs, BAND) - bandpass(truth_m, fs, BAND)
    keep = (t > t[0] + 1.0) & (t < t[-1] - 1.0)
    return float(np.sqrt(np.mean(err[keep] ** 2)) * 1e3)


def _window(seed: int, *, tremor_m: float, f_hz: float = 4.0, accel_sigma: float = 0.3,
            camera_sigma_m_: float = 0.5e-3, leak: float = 5.0, length_m: float = 0.3,
            camera_drift_m_s: float = 0.002, sway_m: float = 0.0, camera_gain: float = 1.0):
    """4 s of a rigid forearm turning about the elbow: the accelerometer reads the wrist's
    acceleration, a bias drifting linearly and gravity leaking in with the turn (``leak`` m/s²/rad),
    plus white noise; the camera reads the displacement (times ``camera_gain``) plus white
    noise and a slow drift. ``sway_m``: a slow postural sway at 0.4 Hz on top."""
    rng = np.random.default_rng(seed)
    ti = np.arange(0.0, 4.0, 1 / 200.0)
    tc = np.arange(0.0, 3.99, 1 / 30.0) + 0.004
    w = 2 * np.pi * f_hz

    ws = 2 * np.pi * 0.4

    def x(t: np.ndarray) -> np.ndarray:
        return tremor_m * np.sin(w * t + 0.3) + sway_m * np.sin(ws * t)

    def xdd(t: np.ndarray) -> np.ndarray:
        return -w * w * tremor_m * np.sin(w * t + 0.3) - ws * ws * sway_m * np.sin(ws * t)

    accel = (xdd(ti) + 0.2 + BIAS_RAMP_MS2_PER_S * ti + leak * x(ti) / length_m
             + rng.normal(0.0, accel_sigma, ti.size))
    camera = (camera_gain * x(tc) + rng.normal(0.0, camera_sigma_m_, tc.size)
              + camera_drift_m_s * tc)
    gyro = w * tremor_m / length_m * np.cos(w * ti + 0.3)
    return ti, accel, tc, camera, x, gyro


def test_fusion_beats_both_inputs_where_each_is_weak_in_its_own_band():
    """A noisy IMU (0.3 m/s² rms: twice integrated it is strong near the band's low
    edge) and a noisy camera (0.5 mm rms, flat over the band): the filter weights each
    where it is good, so the fused tremor band is closer to the truth than either."""
    fused_err, camera_err, imu_err = [], [], []
    for seed in range(5):
        ti, accel, tc, camera, x, _ = _window(seed, tremor_m=1e-3)
        track = fuse_axis(ti, accel, tc, camera, FusionNoise(0.3, 0.5e-3), 0.3)
        fused_err.append(_band_rms_error_mm(tc, track.displacement_m, x(tc), 30.0))
        camera_err.append(_band_rms_error_mm(tc, camera, x(tc), 30.0))
        imu = integrate_displacement_m(accel - accel.mean(), 200.0)
        imu_err.append(_band_rms_error_mm(ti, imu, x(ti), 200.0))
    assert np.mean(fused_err) < 0.75 * np.mean(camera_err)
    assert np.mean(fused_err) < 0.75 * np.mean(imu_err)


def test_gravity_leakage_and_the_camera_gain_are_estimated_not_assumed():
    """A forearm 30° above the horizontal leaks g sin 30° per radian of turn, the camera
    reads 8 % short; with the tremor and a slow sway (two frequencies, which tell the
    leakage from the gain) both estimates settle near the truth, from a prior that
    knows neither."""
    leak = G * np.sin(np.radians(30.0))
    ti, accel, tc, camera, _, _ = _window(7, tremor_m=4e-3, f_hz=2.0, accel_sigma=0.02,
                                          camera_sigma_m_=0.2e-3, leak=leak,
                                          camera_drift_m_s=0.0, sway_m=3e-3, camera_gain=0.92)
    track = fuse_axis(ti, accel, tc, camera, FusionNoise(0.02, 0.2e-3), 0.3)
    assert track.leak_ms2_per_rad[-1] == pytest.approx(leak, abs=1.5)
    assert track.camera_gain[-1] == pytest.approx(0.92, abs=0.03)
    assert track.bias_ms2[-1] == pytest.approx(0.2 + BIAS_RAMP_MS2_PER_S * tc[-1], abs=0.05)


def test_leak_prior_follows_the_forearm_elevation():
    up = np.array([0.0, 1.0, 0.0])
    assert leak_prior(np.array([1.0, 0.0, 0.0]), up, 10.0) == pytest.approx(
        (0.0, G * np.sin(np.radians(10.0))))
    mean, _ = leak_prior(np.array([np.cos(0.5), np.sin(0.5), 0.0]), up, 10.0)
    assert mean == pytest.approx(-G * np.sin(0.5))


def test_a_scale_true_imu_corrects_the_camera_gain():
    """The camera reads 10 % short (a wrong depth, a flow under-reading) with little
    noise; a quiet accelerometer is scale-true: the fused tremor's amplitude is the
    truth's, not the camera's."""
    ratios = []
    for seed in range(3):
        ti, accel, tc, camera, x, _ = _window(20 + seed, tremor_m=3e-3, f_hz=5.0,
                                              accel_sigma=0.05, camera_sigma_m_=0.1e-3,
                                              leak=0.0, camera_gain=0.9)
        track = fuse_axis(ti, accel, tc, camera, FusionNoise(0.05, 0.1e-3), 0.3,
                          leak_prior_ms2_per_rad=(0.0, 1.7))
        keep = (tc > 1.0) & (tc < 3.0)
        fused = bandpass(track.displacement_m, 30.0, BAND)[keep]
        truth = bandpass(x(tc), 30.0, BAND)[keep]
        ratios.append(float(np.std(fused) / np.std(truth)))
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.03)


def test_the_gyroscope_path_propagates_the_tilt_and_fuses_as_well():
    rng = np.random.default_rng(3)
    ti, accel, tc, camera, x, gyro = _window(11, tremor_m=2e-3, leak=G * 0.5)
    gyro = gyro + 0.01 + rng.normal(0.0, 0.005, ti.size)
    noise = FusionNoise(0.3, 0.5e-3, gyro_sigma_rad_s=0.005)
    with_gyro = fuse_axis(ti, accel, tc, camera, noise, 0.3, gyro_rad_s=gyro)
    without = fuse_axis(ti, accel, tc, camera, noise, 0.3)
    err_gyro = _band_rms_error_mm(tc, with_gyro.displacement_m, x(tc), 30.0)
    err_plain = _band_rms_error_mm(tc, without.displacement_m, x(tc), 30.0)
    assert err_gyro < 0.75 * _band_rms_error_mm(tc, camera, x(tc), 30.0)
    assert err_gyro < 1.1 * err_plain
    with pytest.raises(ValueError, match="gyro_sigma"):
        fuse_axis(ti, accel, tc, camera, FusionNoise(0.3, 0.5e-3), 0.3, gyro_rad_s=gyro)


def test_a_noisy_imu_does_not_inflate_a_small_tremor():
    """A 0.5 mm peak-to-peak tremor, a 0.03 g IMU and a scale-true camera: the IMU cannot
    tell the camera's gain here, so it is not estimated (a biased gain would read the
    tremor larger), and the fused amplitude stays the truth's."""
    ratios = []
    for seed in range(6):
        ti, accel, tc, camera, x, _ = _window(seed, tremor_m=0.25e-3, f_hz=5.0, accel_sigma=0.3,
                                              camera_sigma_m_=0.1e-3, leak=0.0,
                                              camera_drift_m_s=0.0)
        track = fuse_axis(ti, accel, tc, camera, FusionNoise(0.3, 0.1e-3), 0.3,
                          leak_prior_ms2_per_rad=(0.0, 1.7))
        assert track.camera_gain[-1] == pytest.approx(1.0, abs=0.01)
        keep = (tc > 1.0) & (tc < 3.0)
        fused = bandpass(track.displacement_m, 30.0, BAND)[keep]
        ratios.append(float(np.std(fused) / np.std(bandpass(x(tc), 30.0, BAND)[keep])))
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.06)


@pytest.mark.slow  # 1.5 s on the idle machine (fast tier: under 1 s a test)
def test_a_still_camera_and_a_noisy_imu_invent_no_tremor():
    """No motion: the camera reads its noise, the IMU its noise and a drifting bias.
    The fused windows show no peak above their noise floor."""
    detected = 0
    for seed in range(10):
        ti, accel, tc, camera, _, _ = _window(100 + seed, tremor_m=0.0, accel_sigma=0.05,
                                              camera_sigma_m_=0.2e-3)
        track = fuse_axis(ti, accel, tc, camera, FusionNoise(0.05, 0.2e-3), 0.3)
        try:
            m = analyse_window(track.displacement_m * 1e3, 30.0, band_hz=BAND)
        except NoTremorPeak:
            continue
        detected += bool(m.detection is not None and m.detection.detected)
    # the detection rule's 5 % false-alarm rate on 10 windows: 4 or more happen with
    # probability 0.001 (binomial), 2 with 0.075
    assert detected <= 3


def test_inputs_that_cannot_be_fused_are_refused():
    ti, accel, tc, camera, _, _ = _window(0, tremor_m=1e-3)
    noise = FusionNoise(0.3, 0.5e-3)
    with pytest.raises(ValueError, match="does not cover"):
        fuse_axis(ti[ti > 1.0], accel[ti > 1.0], tc, camera, noise, 0.3)
    with pytest.raises(ValueError, match="increase"):
        fuse_axis(ti, accel, tc[::-1], camera, noise, 0.3)
    with pytest.raises(ValueError, match="positive"):
        FusionNoise(0.0, 1e-3)


# --------------------------------------------------------------------------- IMU track
def test_imu_track_projects_on_the_axis_maps_the_clock_and_signs_the_gyroscope():
    """A sensor whose x axis is the measured axis and whose z axis is the turning axis,
    on a clock 2 s ahead and 50 ppm fast: the track is on the Kinect clock, the gyro
    rate is signed so that it leads the acceleration along the axis (a = L θ'')."""
    rng = np.random.default_rng(5)
    fs, f, length = 200.0, 5.0, 0.3
    t_acc = 2.0 + np.arange(0.0, 12.0, 1 / fs)
    theta = 0.004 * np.sin(2 * np.pi * f * t_acc)
    dtheta = 0.004 * 2 * np.pi * f * np.cos(2 * np.pi * f * t_acc)
    ddtheta = -(2 * np.pi * f) ** 2 * theta
    accel = np.column_stack([length * ddtheta, np.full(t_acc.size, G),
                             np.zeros(t_acc.size)]) + rng.normal(0.0, 0.05, (t_acc.size, 3))
    gyro = np.column_stack([np.zeros(t_acc.size), np.zeros(t_acc.size), -dtheta])
    gyro += rng.normal(0.0, 0.002, gyro.shape)
    acc = AccelRecording(t_acc, accel, "synthetic", gyro_times_s=t_acc, gyro_rad_s=gyro)
    track = imu_axis_track(acc, (1.0, 0.0, 0.0), offset_s=2.0, drift_ppm=50.0, band_hz=BAND)
    assert track.time_s[0] == pytest.approx(0.0, abs=1e-6)
    assert track.time_s[-1] == pytest.approx((t_acc[-1] - 2.0) / (1 + 50e-6), abs=1e-6)
    assert track.accel_sigma_ms2 == pytest.approx(0.05, rel=0.15)
    assert track.gyro_rad_s is not None and track.gyro_sigma_rad_s is not None
    assert np.corrcoef(track.gyro_rad_s, dtheta[:track.gyro_rad_s.size])[0, 1] > 0.9
    assert track.gyro_sigma_rad_s == pytest.approx(0.002, rel=0.25)
    axis = turning_axis(gyro, accel[:, 0], fs, BAND)
    np.testing.assert_allclose(axis, [0.0, 0.0, -1.0], atol=0.05)


# --------------------------------------------------------------------------- the clock
def _clock_window(seed: int, delta_s: float, *, tremor_m: float, f_hz: float,
                  accel_sigma: float, camera_sigma: float):
    """:func:`_window`'s forearm with the camera's clock ``delta_s`` late: the sample
    stamped ``t`` shows the wrist at ``t - delta_s``."""
    ti, accel, tc, _, x, _ = _window(seed, tremor_m=tremor_m, f_hz=f_hz, accel_sigma=accel_sigma,
                                     camera_sigma_m_=camera_sigma, leak=0.0,
                                     camera_drift_m_s=0.0)
    rng = np.random.default_rng(1000 + seed)
    camera = x(tc - delta_s) + rng.normal(0.0, camera_sigma, tc.size)
    return ti, accel, tc, camera, x


@pytest.mark.parametrize("f_hz, tremor_m, accel_sigma, camera_sigma", [
    (5.0, 1e-3, 0.05, 0.1e-3),   # a quiet IMU (0.005 g), a precise camera
    (8.0, 0.5e-3, 0.05, 0.1e-3),  # a fast tremor: the largest velocity error per ms
    (4.0, 1e-3, 0.3, 0.5e-3),    # a noisy IMU (0.03 g) and camera
    (3.0, 1e-3, 0.3, 0.3e-3),    # slow and noisy: the innovations' size alone misses 50 ms
])
@pytest.mark.slow  # 2.7 s on the idle machine (fast tier: under 1 s a test)
def test_a_clock_error_is_refused_or_harmless(f_hz, tremor_m, accel_sigma, camera_sigma):
    """Clock errors 0-70 ms: the fused amplitude is within 5 % of what the same window
    fuses on the true clock, or the innovation test refuses the window with a reason.
    On the true clock the window is fused (the test's 1 % false refusals aside: 3
    seeds)."""
    keep_lo, keep_hi = 1.0, 3.0
    for seed in range(3):
        amplitudes = {}
        for delta_ms in (0.0, 2.0, 5.0, 10.0, 20.0, 33.0, 50.0, 70.0):
            ti, accel, tc, camera, x = _clock_window(seed, delta_ms * 1e-3, tremor_m=tremor_m,
                                                     f_hz=f_hz, accel_sigma=accel_sigma,
                                                     camera_sigma=camera_sigma)
            noise = FusionNoise(accel_sigma, camera_sigma, clock_sigma_s=CLOCK_SIGMA_S)
            track = fuse_axis(ti, accel, tc, camera, noise, 0.3,
                              leak_prior_ms2_per_rad=(0.0, 1.7))
            keep = (tc > keep_lo) & (tc < keep_hi)
            amplitude = float(np.std(bandpass(track.displacement_m, 30.0, BAND)[keep]))
            reason = nis_check(track)
            if delta_ms == 0.0:
                assert reason is None
                amplitudes[0.0] = amplitude
                truth = float(np.std(bandpass(x(tc), 30.0, BAND)[keep]))
                assert amplitude == pytest.approx(truth, rel=0.1)
            elif reason is None:
                assert amplitude == pytest.approx(amplitudes[0.0], rel=0.05), delta_ms
            else:
                assert reason.startswith("the camera and the IMU disagree")
        # the largest error is always seen
        assert reason is not None


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_a_sound_clock_within_the_alignment_error_is_not_refused():
    """A clock off by 2 ms (one CLOCK_SIGMA_S) on a fast tremor: the innovations stay
    consistent in most windows (the test refuses 1 % of consistent ones)."""
    refused = 0
    for seed in range(6):
        ti, accel, tc, camera, _ = _clock_window(seed, 2e-3, tremor_m=0.5e-3, f_hz=8.0,
                                                 accel_sigma=0.05, camera_sigma=0.1e-3)
        track = fuse_axis(ti, accel, tc, camera,
                          FusionNoise(0.05, 0.1e-3, clock_sigma_s=CLOCK_SIGMA_S), 0.3,
                          leak_prior_ms2_per_rad=(0.0, 1.7))
        refused += nis_check(track) is not None
    assert refused <= 1


def test_the_tremor_phase_tells_how_late_the_camera_is():
    """The inputs' own phases at the tremor frequency give the camera's lag within three
    of their standard errors, on either side and past half a period (wrapped, never 0)."""
    for seed, delta_ms in enumerate((-20.0, 0.0, 7.0, 33.0)):
        ti, accel, tc, camera, _ = _clock_window(seed, delta_ms * 1e-3, tremor_m=0.5e-3,
                                                 f_hz=5.0, accel_sigma=0.3, camera_sigma=0.3e-3)
        lag, se = clock_lag(ti, accel, tc, camera, 5.0)
        assert 0 < se < 5e-3
        assert lag == pytest.approx(delta_ms * 1e-3, abs=3 * se)
    ti, accel, tc, camera, _ = _clock_window(9, 0.14, tremor_m=0.5e-3, f_hz=5.0,
                                             accel_sigma=0.05, camera_sigma=0.1e-3)
    lag, _ = clock_lag(ti, accel, tc, camera, 5.0)
    assert lag == pytest.approx(0.14 - 0.2, abs=5e-3)  # 0.7 period reads -0.3 period
