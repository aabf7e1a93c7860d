"""The lag-free clock alignment on the shake: synthetic color-frame motion (the arm's true
image-plane path at the color frames' times), a skeleton that lags, an accelerometer on
its own clock with a known offset and drift."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from app.analysis.alignment import AlignmentNotLocked
from app.analysis.color_motion import ColorMotion, color_motion
from app.analysis.shake_alignment import (
    COMMON_LAG_ERROR_S,
    OFFSET_BOUND_SIGMAS,
    align_on_shake,
    block_scale,
    coherence_weight,
    drift_on_track,
    envelope_pick,
    image_axis,
    offset_sd_s,
    skeleton_lag,
    weighted,
)
from app.analysis.windows import Roi
from tests.analysis.synthetic_motion import Motion, accelerometer, kinect_track, rotation_xyz

OFFSET_S, DRIFT_PPM = 2.3717, 40.0
CAMERA_DEG = (5.0, 160.0, -10.0)  # kinect_track's camera rotation
FX_PX = 1081.37


def _camera_m(m: Motion, t: np.ndarray) -> np.ndarray:
    return m.position_m(t) @ rotation_xyz(*CAMERA_DEG).T + np.array([-0.2, 0.1, 2.5])


def _color(m: Motion, seconds: float = 10.0, noise_px: float = 0.05, seed: int = 3
           ) -> ColorMotion:
    """The arm's image-plane path (u right, v down) at jittered 30 Hz frame times, with a
    little white noise: what the mean flow's running sum gives, up to scale."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 30)
    t = (np.arange(n) + np.r_[0.0, rng.uniform(-0.1, 0.1, n - 1)]) / 30.0
    p = _camera_m(m, t)
    uv = FX_PX * np.column_stack([p[:, 0] / p[:, 2], -p[:, 1] / p[:, 2]])
    uv = 0.3 * (uv - uv[0]) + noise_px * rng.standard_normal(uv.shape)
    return ColorMotion(times_s=t, position_px=uv, roi=Roi(0, 0, 64, 64))


def _session(seconds: float = 30.0, *, shake_s: float = 4.0, amplitude_mm: float = 2.0,
             freq_hz: float = 5.3, seed: int = 0):
    m = Motion(shake_s=shake_s, amplitude_mm=amplitude_mm, freq_hz=freq_hz)
    acc = accelerometer(m, seconds, offset_s=OFFSET_S, drift_ppm=DRIFT_PPM, seed=seed)
    return m, acc


@pytest.mark.parametrize("latency_s", [0.0, 0.15, 0.25])
def test_the_shake_in_the_color_frames_gives_the_offset_and_the_skeleton_its_latency(latency_s):
    m, acc = _session()
    found = align_on_shake(_color(m), acc)
    assert found.offset_s == pytest.approx(OFFSET_S, abs=2e-3)
    assert found.coarse.locked and found.fine.locked and found.ncc_peak > 0.9
    assert found.drift_ppm is None
    t, p = kinect_track(m, 30.0, noise_mm=1.0, white_mm=0.2, seed=5)
    lag = skeleton_lag(t + latency_s, p, acc, found)
    assert lag.reason is None
    assert lag.lag_s == pytest.approx(latency_s, abs=5e-3)
    assert lag.rotation is not None and lag.rotation.shape == (3, 3)


def test_the_image_map_carries_the_tremor_direction_into_the_sensor():
    m, acc = _session(shake_s=4.0)
    found = align_on_shake(_color(m), acc)
    # the sensor frame is kinect_track's world frame turned by the accelerometer's tilt
    tilt = rotation_xyz(25.0, -15.0, 40.0)  # synthetic_motion.accelerometer's sensor -> world
    shake_world = np.array([1.0, -0.6, 0.3]) / np.linalg.norm([1.0, -0.6, 0.3])
    shake_camera = rotation_xyz(*CAMERA_DEG) @ shake_world
    shake_px = np.array([shake_camera[0], -shake_camera[1]])
    axis = image_axis(found, shake_px)
    expected = tilt.T @ shake_world
    # the depth part of the shake is not in the image: the map is close, not exact
    assert abs(float(axis @ expected)) > 0.95


@pytest.mark.slow  # 1.1 s on the idle machine (fast tier: under 1 s a test)
def test_no_shake_is_refused_with_its_reason():
    m, acc = _session(shake_s=0.0, amplitude_mm=3.0)
    with pytest.raises(AlignmentNotLocked, match="no clear match of the shake"):
        align_on_shake(_color(m), acc)


@dataclass
class _TwoShakes(Motion):
    """The accelerometer runs on: the same shake happens again 12 s later."""

    def position_m(self, tau):
        return super().position_m(tau) + super().position_m(tau - 12.0) - super().position_m(
            tau - 1e6)


def test_a_shake_the_record_holds_twice_is_refused_not_guessed():
    one = Motion(shake_s=4.0, amplitude_mm=2.0)
    two = _TwoShakes(shake_s=4.0, amplitude_mm=2.0)
    acc = accelerometer(two, 30.0, offset_s=OFFSET_S, drift_ppm=DRIFT_PPM, seed=2)
    with pytest.raises(AlignmentNotLocked):
        align_on_shake(_color(one), acc)


@dataclass
class _ShakeAndLookAlike(Motion):
    """12 s after the shake, a burst with the shake's envelope and sweep but its carrier a
    quarter cycle on: the envelopes match as well as the shake's own, the waveforms do
    not."""

    def position_m(self, tau):
        p = super().position_m(tau)
        u = tau - 12.0
        env = np.where((u > 0) & (u < self.shake_s), np.sin(np.pi * u / self.shake_s) ** 2, 0.0)
        phase = 2 * np.pi * (2.5 * u + 1.0 * u**2 / self.shake_s) + 0.5 * np.pi
        b = self.shake_amplitude_mm * 1e-3 * env * np.sin(phase)
        return p + np.column_stack((b, -0.6 * b, 0.3 * b))


def test_an_unclear_coarse_match_is_decided_by_the_fine_match_at_its_candidates():
    one = Motion(shake_s=4.0, amplitude_mm=2.0)
    look_alike = _ShakeAndLookAlike(shake_s=4.0, amplitude_mm=2.0)
    acc = accelerometer(look_alike, 30.0, offset_s=OFFSET_S, drift_ppm=DRIFT_PPM, seed=2)
    found = align_on_shake(_color(one), acc)
    # the envelope alone did not lock: its runner-up is the look-alike, 12 s on
    assert found.coarse.margin is not None
    assert found.coarse.margin < found.coarse.required_margin
    assert found.coarse.runner_up_lag_s == pytest.approx(OFFSET_S + 12.0, abs=0.3)
    assert found.offset_s == pytest.approx(OFFSET_S, abs=2e-3)
    assert found.coarse.locked and found.coarse.lag_s == pytest.approx(OFFSET_S, abs=2e-3)


def test_the_coherence_weight_drops_the_band_only_one_view_moves_in():
    rng = np.random.default_rng(1)
    fs, n = 200.0, 1200
    t = np.arange(n) / fs
    common = np.column_stack([np.convolve(rng.standard_normal(n), np.ones(8) / 8, "same")
                              for _ in range(2)])
    only_k = 3.0 * np.column_stack([np.sin(2 * np.pi * 9.0 * t + p) for p in (0.2, 1.4)])
    k = common + only_k + 0.01 * rng.standard_normal((n, 2))
    a = common + 0.01 * rng.standard_normal((n, 2))
    f, w = coherence_weight(k, a, fs, (1.0, 10.0))
    assert np.all(w[(f < 1.0) | (f > 10.0)] == 0.0)
    assert w[np.argmin(np.abs(f - 9.0))] < 0.2 * np.median(w[(f >= 2.0) & (f <= 6.0)])
    # zero-phase: the weighted signals keep their lag (7 samples here)
    x = rng.standard_normal((n, 1))
    y = np.roll(x, 7, axis=0)
    wx, wy = weighted(x, fs, f, w), weighted(y, fs, f, w)
    xc = [float(wx[50:-50, 0] @ np.roll(wy, -s, axis=0)[50:-50, 0]) for s in range(15)]
    assert int(np.argmax(xc)) == 7


def test_a_block_where_the_views_disagree_weighs_less_whatever_its_energy():
    rng = np.random.default_rng(2)
    fs, n_block = 200.0, 100
    k = rng.standard_normal((6 * n_block, 2))
    a = np.column_stack([k, np.zeros(k.shape[0])]) + 0.1 * rng.standard_normal((k.shape[0], 3))
    # block 2: four times the energy, but the accelerometer sees mostly something else
    k[2 * n_block: 3 * n_block] *= 2.0
    a[2 * n_block: 3 * n_block] = 0.5 * a[2 * n_block: 3 * n_block] + 2.0 * rng.standard_normal(
        (n_block, 3))
    scale = block_scale(k, a, fs, (1.0, 10.0))
    assert scale.shape == (k.shape[0],) and float(scale.max()) == pytest.approx(1.0)
    assert np.all(scale[2 * n_block: 3 * n_block] < 0.5)
    clean = np.r_[0:2 * n_block, 3 * n_block:6 * n_block]
    assert np.allclose(scale[clean], 1.0)  # agreeing blocks: all at the cap, equal


def test_a_tremor_as_strong_as_the_shake_does_not_slip_the_offset_by_a_cycle():
    # 12 mm at 5 Hz: 12 m/s² peak, like the shake's; the tremor's stop-band leaves the
    # shake's broadband part to decide
    m, acc = _session(amplitude_mm=12.0, freq_hz=5.0, seed=4)
    try:
        found = align_on_shake(_color(m), acc)
    except AlignmentNotLocked:
        return  # a refusal is allowed; a wrong offset is not
    assert found.offset_s == pytest.approx(OFFSET_S, abs=5e-3)


def test_the_drift_comes_from_a_lag_free_track_over_a_long_session():
    m, acc = _session(seconds=70.0)
    found = align_on_shake(_color(m), acc)
    t, p = kinect_track(m, 70.0, noise_mm=0.0, white_mm=0.0, seed=7)
    direction = rotation_xyz(*CAMERA_DEG) @ (np.asarray(m.direction) / np.linalg.norm(m.direction))
    x_mm = 1000.0 * (_camera_m(m, t) @ direction)
    pieces = [(t[(t >= s) & (t < s + 4.0)], x_mm[(t >= s) & (t < s + 4.0)])
              for s in np.arange(6.0, 66.0, 2.0)]
    tilt = rotation_xyz(25.0, -15.0, 40.0)
    world = rotation_xyz(*CAMERA_DEG).T @ direction
    with_drift, reason = drift_on_track(pieces, acc, found, tilt.T @ world)
    assert reason is None
    assert with_drift.drift_ppm == pytest.approx(DRIFT_PPM, abs=15.0)
    assert with_drift.offset_s == pytest.approx(OFFSET_S, abs=2e-3)
    short, reason = drift_on_track(pieces[:5], acc, found, tilt.T @ world)
    assert short is found and "less than 30 s" in reason


def test_color_motion_sums_the_mean_flow_of_a_moving_texture():
    rng = np.random.default_rng(0)
    texture = (rng.random((96, 96)) * 255).astype(np.uint8)
    texture = np.kron(texture, np.ones((3, 3), np.uint8))  # blobs of 3 px
    n = 40
    t = np.arange(n) / 30.0
    shift = 6.0 * np.sin(2 * np.pi * 2.0 * t)  # px, along u
    frames = []
    for dx in shift:
        m = np.float32([[1, 0, dx], [0, 1, 0]])
        import cv2
        frames.append(cv2.warpAffine(texture, m, (288, 288), borderMode=cv2.BORDER_REFLECT)[
            64:224, 64:224])
    motion = color_motion(iter(frames), t, Roi(64, 64, 224, 224))
    u = motion.position_px[:, 0]
    assert np.corrcoef(u, shift - shift[0])[0, 1] > 0.99
    assert abs(float(np.ptp(u)) / float(np.ptp(shift)) - 1.0) < 0.15
    assert np.max(np.abs(motion.position_px[:, 1])) < 0.5


def _offsets(noise_px: float, seeds: int) -> tuple[np.ndarray, np.ndarray]:
    m, acc = _session(seconds=20.0)
    found = [align_on_shake(_color(m, noise_px=noise_px, seed=seed), acc,
                            max_offset_error_s=math.inf) for seed in range(seeds)]
    return (np.array([f.offset_s for f in found]), np.array([f.offset_sd_s for f in found]))


@pytest.mark.slow  # 1.5 s on the idle machine (fast tier: under 1 s a test)
def test_the_offsets_standard_error_follows_the_scatter_of_the_offset():
    # the same shake seen through independent flow noise only (nothing common to its
    # blocks): the standard error's jackknife part, the common part taken out, is the
    # scatter the offsets show (0.7-2 x their rms error), and grows with the noise
    rms, sd = {}, {}
    for noise_px in (0.03, 0.1):
        offsets, sds = _offsets(noise_px, 12)
        rms[noise_px] = float(np.sqrt(np.mean((offsets - OFFSET_S) ** 2)))
        sd[noise_px] = float(np.median(np.sqrt(sds ** 2 - COMMON_LAG_ERROR_S ** 2)))
        assert 0.7 <= sd[noise_px] / rms[noise_px] <= 2.0, (noise_px, sd, rms)
    assert sd[0.1] > 1.2 * sd[0.03]


def _delete_one_sd(lags: np.ndarray) -> np.ndarray:
    """The delete-one-block jackknife's spread (as :func:`jackknife_lag_sd` takes it) of
    the mean of each row's block lags."""
    m = lags.shape[1]
    reps = (lags.sum(axis=1, keepdims=True) - lags) / (m - 1)
    return np.sqrt((m - 1) / m * np.sum((reps - reps.mean(axis=1, keepdims=True)) ** 2, axis=1))


@pytest.mark.parametrize("n_blocks", [9, 11])
def test_the_95_percent_bound_covers_95_percent_of_the_errors(n_blocks):
    # synthetic scatter of the kind the shake's lag shows: per session, 9 or 11 blocks
    # each placing the lag with its own noise (0.5-4 ms, the session's), and an error
    # every block shares (COMMON_LAG_ERROR_S rms). The jackknife alone, at 1.96, covers
    # too few; with Student's quantile for its blocks and the common part, 95 %.
    rng = np.random.default_rng(20)
    n = 4000
    block_sd_s = rng.uniform(0.5e-3, 4e-3, n)[:, None]
    common_s = rng.normal(0.0, COMMON_LAG_ERROR_S, n)
    blocks = common_s[:, None] + rng.normal(0.0, 1.0, (n, n_blocks)) * block_sd_s
    err = blocks.mean(axis=1)
    jk = _delete_one_sd(blocks)
    old = np.mean(np.abs(err) <= OFFSET_BOUND_SIGMAS * jk)
    sd = np.array([offset_sd_s(s, n_blocks) for s in jk])
    new = np.mean(np.abs(err) <= OFFSET_BOUND_SIGMAS * sd)
    assert old < 0.90, old
    assert 0.935 <= new <= 0.965, new
    # without the common error, Student's quantile alone holds 95 %
    err0 = (blocks - common_s[:, None]).mean(axis=1)
    sd0 = np.array([offset_sd_s(s, n_blocks, common_s=0.0) for s in jk])
    assert 0.935 <= np.mean(np.abs(err0) <= OFFSET_BOUND_SIGMAS * sd0) <= 0.965
    assert np.mean(np.abs(err0) <= OFFSET_BOUND_SIGMAS * jk) < 0.935


def test_a_jackknife_of_too_few_blocks_bounds_nothing():
    assert offset_sd_s(1e-3, 2) == math.inf
    assert offset_sd_s(math.inf, 9) == math.inf
    assert offset_sd_s(0.0, 9) == pytest.approx(COMMON_LAG_ERROR_S)


def test_an_offset_whose_bound_exceeds_the_limit_is_refused_not_served():
    m, acc = _session(seconds=20.0)
    color = _color(m, noise_px=0.1, seed=1)
    served = align_on_shake(color, acc)  # the 5 ms default: a bound of about 1 ms passes
    assert 0.0 < 1.96 * served.offset_sd_s < 5e-3
    limit = 0.5 * 1.96 * served.offset_sd_s
    with pytest.raises(AlignmentNotLocked, match="95 % bound"):
        align_on_shake(color, acc, max_offset_error_s=limit)


def _bump(t: np.ndarray, centre_s: float) -> np.ndarray:
    return np.exp(-0.5 * ((t - centre_s) / 0.4) ** 2)


def test_the_shakes_envelope_picks_the_lobe_the_waveform_cannot():
    # two fine peaks a period apart, nearly equal; the envelope of the shake (a burst at
    # 3 s in the color frames, at 3 s + 2.37 s in the accelerometer) decides for 2.37 s
    lags = 2.2 + np.arange(0, 101) / 200.0
    ncc = 0.85 - 8.0 * np.minimum((lags - 2.37) ** 2, (lags - 2.57) ** 2 + 0.0012)
    t_k = np.arange(0.0, 10.0, 1 / 200.0)
    t_a = np.arange(-1.0, 20.0, 1 / 200.0)
    spline = CubicSpline(t_a, _bump(t_a, 3.0 + 2.37), extrapolate=False)
    pick, words = envelope_pick(ncc, lags, 0.37, _bump(t_k, 3.0), t_k, spline)
    assert pick is not None and lags[pick] == pytest.approx(2.37, abs=0.006)
    assert "envelope decides" in words
    # a flat envelope (no burst) tells nothing: no pick, and the reason says so
    rng = np.random.default_rng(0)
    flat = CubicSpline(t_a, 1.0 + 0.01 * rng.standard_normal(t_a.size), extrapolate=False)
    pick, words = envelope_pick(ncc, lags, 0.37, _bump(t_k, 3.0), t_k, flat)
    assert pick is None and "nor does the shake's envelope" in words
