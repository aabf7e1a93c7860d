"""Clock alignment of the accelerometer against the Kinect by normalised cross-correlation.

The two clocks are not synchronised and may drift by tens of ppm. The model is

    t_acc = offset_s + t_kinect * (1 + drift_ppm * 1e-6)

where ``t_kinect`` counts from the first color frame and ``t_acc`` is the
accelerometer file's own clock: ``offset_s`` is the accelerometer time of the first
color frame.

Method (:func:`align_clocks`):

1. The Kinect wrist track is interpolated to uniform time (about its median rate),
   differentiated twice (second difference), resampled to 200 Hz
   (``resample_poly``) and band-passed (1-10 Hz); the accelerometer is resampled to
   200 Hz by :func:`app.analysis.accelerometer.resample_accel` and band-passed, which
   removes gravity and bias.
2. Coarse lag, orientation-free: the envelope (norm over axes, low-passed at 2 Hz)
   of both accelerations, correlated over the shake at the session start
   (``shake_window_s``) against every lag the accelerometer record allows. A
   steady tremor alone repeats every period and cannot be aligned; the shake's
   envelope can. The best match must stand clearly above every other
   (:class:`CoarseLock`, :data:`LOCK_SIGMAS`), else :class:`AlignmentNotLocked` is
   raised and no offset is given (no shake, or a shake the record holds twice).
3. Orientation: the rotation from camera space to the sensor frame that best maps
   the Kinect acceleration onto the accelerometer's at that lag (orthogonal
   Procrustes / Kabsch, proper rotation).
4. Fine lag: the 3-D NCC ``sum <R k(t), a(t + L)> / sqrt(sum |k|² sum |a|²)`` for
   lags within ± half a tremor period of the coarse lag, on the 200 Hz grid, with a
   parabola through the peak for the sub-sample lag; the rotation is re-estimated
   at the refined lag and the search repeated once.
5. Drift: the fine lag of an early and a late segment (the first and last 40 % of
   the overlap), each at its energy-weighted centre time, gives ``drift_ppm``
   (``None`` when the overlap is shorter than ``MIN_DRIFT_SPAN_S``); the offset is
   the lag line's value at Kinect t = 0.

A 1-D track (e.g. POFF's displacement perpendicular to the forearm, mm or m) is
accepted too: then step 3 finds the sensor axis that best matches it.

Refinement (:func:`refine_on_track`): a Kinect skeleton lags its color frames (tens of
milliseconds), so the offset found on it is early by that latency. The session analysis
therefore refines the offset on POFF's displacement, which comes from the color frames:
its acceleration against the accelerometer's along the same direction
(:func:`sensor_axis`: the forearm normal rotated into the sensor frame by step 3's
rotation), over one tremor period from :data:`MAX_REFERENCE_LEAD_S` before the
skeleton's offset. The shift it finds is the skeleton's latency.
Caveat: a real sensor that rotates during the shake also sees gravity swing between
its axes, which the Kinect track does not show; the coarse envelope tolerates it,
and the fine lag comes mostly from the steady tremor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.accelerometer import ACCEL_RATE_HZ, resample_accel
from app.analysis.errors import InvalidRecording, InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ, DEFAULT_ORDER, bandpass, validate_band
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import AccelRecording

if TYPE_CHECKING:
    from scipy import interpolate, signal
else:
    signal = lazy_module("scipy.signal")
    interpolate = lazy_module("scipy.interpolate")

__all__ = [
    "DEFAULT_SHAKE_WINDOW_S",
    "LOCK_SIGMAS",
    "MIN_DRIFT_SPAN_S",
    "AlignmentNotLocked",
    "AlignmentResult",
    "CoarseLock",
    "Refinement",
    "align_clocks",
    "kinect_acceleration",
    "refine_on_track",
    "sensor_axis",
]

DEFAULT_SHAKE_WINDOW_S = 10.0
MIN_DRIFT_SPAN_S = 30.0
CURVE_HALF_WIDTH_S = 0.5
ENVELOPE_CUTOFF_HZ = 2.0
#: The coarse envelope peak must stand this many standard errors above every other
#: match, compared in Fisher's z (``atanh`` of the NCC, standard error
#: ``1 / sqrt(N_eff - 3)`` for each of the two, so ``sqrt(2 / (N_eff - 3))`` for their
#: difference), with ``N_eff = 2 · ENVELOPE_CUTOFF_HZ · template_s`` independent samples
#: in the low-passed envelope. Two standard errors: a runner-up that close could as
#: well be the true match.
LOCK_SIGMAS = 2.0
# NCC values are clipped below 1 before atanh.
_MAX_NCC_FOR_Z = 1.0 - 1e-9
#: Seconds cut from each end of a reference segment's acceleration: the band-pass
#: rings there for about a period of its lower edge (1 s at 1 Hz), as in the spectral
#: chain's own trim.
SEGMENT_EDGE_S = 1.0
#: How far the lag-free reference may put the offset before the skeleton-referenced one.
#: A body frame is computed from a depth frame at or before its timestamp and filtered
#: afterwards, so the skeleton lags the color frames and the refined offset lies after
#: the skeleton's; 10 ms of lead covers the skeleton-referenced offset's own error
#: (within 1.5 ms on the synthetic sessions of the tests) several times over. With the
#: search one tremor period wide, from this lead on, it holds exactly one period's
#: peak: the true one, for a skeleton latency up to a period minus this lead.
MAX_REFERENCE_LEAD_S = 0.010
#: Bursts of the accelerometer record left out of the refinement: blocks of this length
#: whose band-passed energy exceeds this many times the median block's (the rule
#: :func:`app.analysis.accelerometer.tremor_axis` leaves the shake out by, on blocks of
#: 1 s rather than 2 s, so that a burst takes less of a short reference with it).
BURST_BLOCK_S, BURST_ENERGY_RATIO = 1.0, 2.0


class AlignmentNotLocked(InvalidSignal):
    """The coarse search found no match clearly better than the others: no offset."""


@dataclass(frozen=True)
class CoarseLock:
    """The envelope search's best match and the best match outside its peak.

    ``runner_up`` is the largest NCC outside the chosen peak's lobe (between the
    nearest local minima on either side), ``None`` when the lobe covers every lag;
    ``margin`` is how far the peak stands above it in Fisher's z (``atanh``) and
    ``required_margin`` :data:`LOCK_SIGMAS` standard errors of that difference.
    ``reason`` says in words why the search did not lock, ``None`` when it did.
    """

    lag_s: float
    peak: float
    runner_up: float | None
    runner_up_lag_s: float | None
    required_margin: float
    reason: str | None

    @property
    def locked(self) -> bool:
        return self.reason is None

    @property
    def margin(self) -> float | None:
        if self.runner_up is None:
            return None
        return fisher_z(self.peak) - fisher_z(self.runner_up)


def fisher_z(r: float) -> float:
    return math.atanh(min(max(r, -_MAX_NCC_FOR_Z), _MAX_NCC_FOR_Z))


@dataclass(frozen=True)
class AlignmentResult:
    """Accelerometer clock against the Kinect clock (see the module docstring).

    ``lag_s`` / ``ncc``: the fine 3-D NCC over the whole overlap for lags within
    ± 0.5 s of the whole-overlap lag (200 Hz steps; that lag equals ``offset_s`` up to
    the drift times the overlap's centre time); ``ncc_peak`` is its interpolated
    maximum. ``rotation`` maps Kinect camera-space vectors into the sensor frame
    (3 x 3), or is the sensor axis matching a 1-D track (3 x 1).
    ``coarse_offset_s``: the envelope lag, ``lock`` how clearly it stands above the
    other matches; ``tremor_frequency_hz``: the spectral peak that set the ± half-period
    fine search; ``overlap_s``: Kinect seconds correlated.
    """

    offset_s: float
    ncc_peak: float
    drift_ppm: float | None
    lag_s: np.ndarray
    ncc: np.ndarray
    coarse_offset_s: float
    rotation: np.ndarray
    tremor_frequency_hz: float
    overlap_s: float
    lock: CoarseLock


def _rational(fs_out_hz: float, fs_in_hz: float) -> tuple[int, int]:
    ratio = Fraction(fs_out_hz / fs_in_hz).limit_denominator(64)
    return max(ratio.numerator, 1), max(ratio.denominator, 1)


def kinect_acceleration(
    kinect_t_s: np.ndarray, track: np.ndarray, fs_out_hz: float = ACCEL_RATE_HZ
) -> tuple[np.ndarray, np.ndarray]:
    """Second derivative of a (possibly unevenly sampled) track on a uniform ``fs_out_hz`` grid.

    The track is interpolated by a cubic spline onto a uniform grid near its median
    rate, differentiated by the second difference, then resampled by
    ``resample_poly``. Rows with a non-finite time or coordinate, and repeated
    times, are dropped. Returns ``(time_s, accel)``
    with ``accel`` of shape (M, p) in the track's unit per s².
    """
    t = np.asarray(kinect_t_s, dtype=float)
    x = np.asarray(track, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] != t.size or x.shape[1] not in (1, 2, 3):
        raise InvalidSignal(
            f"a track must be (N,), (N, 2) or (N, 3) with N = {t.size} times, got {x.shape}"
        )
    keep = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
    t, x = t[keep], x[keep]
    if t.size < 32:
        raise InvalidRecording(
            f"Kinect track has {t.size} usable samples; at least 32 are needed to align"
        )
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    distinct = np.r_[True, np.diff(t) > 0]
    t, x = t[distinct], x[distinct]
    fs_native = 1.0 / float(np.median(np.diff(t)))
    up, down = _rational(fs_out_hz, fs_native)
    fs_grid = fs_out_hz * down / up
    n_grid = int(math.floor((t[-1] - t[0]) * fs_grid)) + 1
    t_grid = t[0] + np.arange(n_grid) / fs_grid
    t_grid = t_grid[t_grid <= t[-1]]
    # smoother than linear between jittered frames
    grid = interpolate.CubicSpline(t, x, axis=0)(t_grid)
    acc = np.zeros_like(grid)
    acc[1:-1] = (grid[2:] - 2.0 * grid[1:-1] + grid[:-2]) * fs_grid**2
    acc[0], acc[-1] = acc[1], acc[-2]
    out = acc if up == down == 1 else signal.resample_poly(acc, up, down, axis=0, padtype="line")
    n_out = min(out.shape[0], int(math.floor((t[-1] - t[0]) * fs_out_hz)) + 1)
    return t[0] + np.arange(n_out) / fs_out_hz, out[:n_out]


def envelope(x: np.ndarray, fs_hz: float) -> np.ndarray:
    mag = np.linalg.norm(x, axis=1)
    sos = signal.butter(2, ENVELOPE_CUTOFF_HZ, btype="lowpass", output="sos", fs=fs_hz)
    return signal.sosfiltfilt(sos, mag)


def parabola_vertex(y: np.ndarray, k: int) -> tuple[float, float]:
    """Sub-sample vertex offset (samples) and value of a parabola through y[k-1:k+2]."""
    if k <= 0 or k >= y.size - 1:
        return 0.0, float(y[k])
    y0, y1, y2 = float(y[k - 1]), float(y[k]), float(y[k + 1])
    denom = y0 - 2.0 * y1 + y2
    if denom >= 0:
        return 0.0, y1
    delta = float(np.clip(0.5 * (y0 - y2) / denom, -0.5, 0.5))
    return delta, y1 - 0.25 * (y0 - y2) * delta


def peak_lobe(ncc: np.ndarray, j: int) -> tuple[int, int]:
    """Indices bounding the peak at ``j``: the nearest local minima on either side."""
    lo = j
    while lo > 0 and ncc[lo - 1] <= ncc[lo]:
        lo -= 1
    hi = j
    while hi < ncc.size - 1 and ncc[hi + 1] <= ncc[hi]:
        hi += 1
    return lo, hi


def curve_lock(ncc: np.ndarray, j: int, lag_s: float, lag_of, n_eff: float,
               edge: str = "the lags the accelerometer record allows") -> CoarseLock:
    """Judge whether the best match of a correlation curve, at index ``j``, stands clearly
    alone: :data:`LOCK_SIGMAS` standard errors of a difference of two NCCs in Fisher's z,
    ``sqrt(2 / (n_eff - 3))``, between it and the best match outside its lobe (between
    the nearest local minima on either side), and not at the curve's edge. ``n_eff``:
    the independent samples behind each NCC (twice the bandwidth times the duration);
    ``edge``: what bounds the curve, for the reason's words."""
    required = LOCK_SIGMAS * math.sqrt(2.0 / max(n_eff - 3.0, 1.0))
    peak = float(ncc[j])
    lo, hi = peak_lobe(ncc, j)
    outside = np.ones(ncc.size, bool)
    outside[lo:hi + 1] = False
    runner_up = runner_lag = None
    if outside.any():
        k = int(np.flatnonzero(outside)[np.argmax(ncc[outside])])
        runner_up, runner_lag = float(ncc[k]), float(lag_of(k))
    reason = None
    if j == 0 or j == ncc.size - 1:
        reason = (f"the best match (NCC {peak:.2f}) lies at the edge of {edge}: the true "
                  "one may lie beyond it")
    elif runner_up is not None and fisher_z(peak) - fisher_z(runner_up) < required:
        reason = (f"the best match (NCC {peak:.2f} at {lag_s:.3f} s) is not clearly above "
                  f"the next one (NCC {runner_up:.2f} at {runner_lag:.3f} s; apart by "
                  f"{fisher_z(peak) - fisher_z(runner_up):.2f} in Fisher's z, at least "
                  f"{required:.2f} is needed)")
    return CoarseLock(lag_s=lag_s, peak=peak, runner_up=runner_up, runner_up_lag_s=runner_lag,
                      required_margin=required, reason=reason)


def coarse_lag(env_k: np.ndarray, tk0: float, env_a: np.ndarray, ta0: float,
               fs: float) -> CoarseLock:
    """Lag (t_acc - t_kinect) maximising the NCC of the template ``env_k`` in ``env_a``,
    and whether it stands clearly above every other match (:func:`curve_lock`)."""
    ncc = coarse_curve(env_k, env_a)
    j = int(np.argmax(ncc))
    delta, _ = parabola_vertex(ncc, j)
    return curve_lock(ncc, j, ta0 + (j + delta) / fs - tk0, lambda k: ta0 + k / fs - tk0,
                      2.0 * ENVELOPE_CUTOFF_HZ * env_k.size / fs)


def coarse_curve(env_k: np.ndarray, env_a: np.ndarray) -> np.ndarray:
    """Mean-removed NCC of the template ``env_k`` at every start sample of ``env_a``
    (index ``j``: lag ``ta0 + j / fs - tk0``)."""
    m = env_k.size
    if env_a.size < m:
        raise InvalidRecording(
            "accelerometer record is shorter than the Kinect shake window: cannot align"
        )
    tmpl = env_k - env_k.mean()
    tnorm = float(np.sqrt(np.dot(tmpl, tmpl)))
    num = signal.correlate(env_a, tmpl, mode="valid", method="fft")
    c1 = np.concatenate(([0.0], np.cumsum(env_a)))
    c2 = np.concatenate(([0.0], np.cumsum(env_a**2)))
    s1 = c1[m:] - c1[:-m]
    s2 = c2[m:] - c2[:-m]
    var = np.maximum(s2 - s1**2 / m, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ncc = np.where(var > 0, num / (tnorm * np.sqrt(var)), 0.0)
    if not tnorm > 0 or not np.any(ncc > 0):
        raise InvalidSignal(
            "no motion in the shake window: the Kinect or accelerometer acceleration is flat"
        )
    return np.asarray(ncc, dtype=float)


def procrustes(k: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Orthonormal map Q (3 x p) maximising sum <Q k_i, a_i>; a proper rotation when p = 3."""
    h = a.T @ k  # (3, p)
    u, _, vt = np.linalg.svd(h, full_matrices=False)
    q = u @ vt
    if q.shape == (3, 3) and np.linalg.det(q) < 0:
        u = u.copy()
        u[:, -1] *= -1
        q = u @ vt
    return q


class _Aligner:
    """Holds the band-passed signals and evaluates the fine NCC for lags."""

    def __init__(self, tk: np.ndarray, k: np.ndarray, ta: np.ndarray, a: np.ndarray, fs: float):
        self.tk, self.k, self.fs = tk, k, fs
        self.ta = ta
        self.spline = interpolate.CubicSpline(ta, a, axis=0, extrapolate=False)

    def overlap(self, lag_s: float, margin_s: float) -> np.ndarray:
        """Kinect sample indices whose shifted times stay inside the accelerometer record."""
        t = self.tk + lag_s
        return np.flatnonzero((t >= self.ta[0] + margin_s) & (t <= self.ta[-1] - margin_s))

    def centre_s(self, idx: np.ndarray) -> float:
        """Energy-weighted centre time of a segment: the time its NCC lag belongs to
        (a shake in the early segment pulls its lag towards the shake's time)."""
        w = np.sum(self.k[idx] ** 2, axis=1)
        return float(np.sum(w * self.tk[idx]) / np.sum(w))

    def rotation(self, idx: np.ndarray, lag_s: float) -> np.ndarray:
        return procrustes(self.k[idx], self.spline(self.tk[idx] + lag_s))

    def ncc_curve(self, idx: np.ndarray, lag0_s: float, half_width_s: float, q: np.ndarray):
        """NCC for lags ``lag0 + j / fs``, |j / fs| <= half_width, on samples ``idx`` (contiguous)."""  # noqa: E501
        n_lag = int(math.ceil(half_width_s * self.fs))
        i0, i1 = int(idx[0]), int(idx[-1]) + 1
        kk = self.k[i0:i1] @ q.T  # Kinect acceleration in the sensor frame
        t_eval = self.tk[i0] + lag0_s + np.arange(-n_lag, (i1 - i0) + n_lag) / self.fs
        a = self.spline(t_eval)
        a = np.where(np.isfinite(a), a, 0.0)
        kn = float(np.sum(kk**2))
        m = i1 - i0
        lags = lag0_s + np.arange(-n_lag, n_lag + 1) / self.fs
        ncc = np.empty(lags.size)
        for j in range(lags.size):
            seg = a[j : j + m]
            den = math.sqrt(kn * float(np.sum(seg**2)))
            ncc[j] = float(np.sum(kk * seg)) / den if den > 0 else 0.0
        return lags, ncc

    def fine_lag(
        self, idx: np.ndarray, lag0_s: float, half_width_s: float, q: np.ndarray
    ) -> tuple[float, float]:
        lags, ncc = self.ncc_curve(idx, lag0_s, half_width_s, q)
        j = int(np.argmax(ncc))
        delta, peak = parabola_vertex(ncc, j)
        return float(lags[j] + delta / self.fs), float(peak)


def _tremor_frequency_hz(a: np.ndarray, fs: float, band_hz: tuple[float, float]) -> float:
    """Peak of the summed per-axis Welch spectrum of the band-passed acceleration."""
    nper = min(a.shape[0], int(4 * fs))
    f, p = signal.welch(a, fs=fs, nperseg=nper, axis=0)
    p = p.sum(axis=1)
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    return float(f[band][np.argmax(p[band])])


def align_clocks(
    kinect_t_s: np.ndarray,
    kinect_wrist_m: np.ndarray,
    accel: AccelRecording,
    *,
    shake_window_s: float | None = None,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
    fs_hz: float = ACCEL_RATE_HZ,
) -> AlignmentResult:
    """Offset (and drift) of the accelerometer clock against the Kinect clock.

    Parameters
    ----------
    kinect_t_s : ndarray, shape (N,)
        Kinect times, s from the first color frame (uneven steps allowed).
    kinect_wrist_m : ndarray, shape (N, 3) or (N,)
        The wrist in camera space, m (or a 1-D displacement track); NaN rows skipped.
    accel : AccelRecording
        The accelerometer, m/s², gravity included, on its own clock.
    shake_window_s : float, optional
        Kinect seconds from t = 0 holding the shake for the coarse lag; default
        ``min(10 s, track duration)``.
    band_hz, order : band-pass applied to both accelerations.
    fs_hz : the common rate, Hz (the accelerometer chain's 200 Hz).

    Raises
    ------
    InvalidRecording
        The accelerometer does not cover the shake window, or too little overlap.
    InvalidSignal
        No motion to correlate.
    AlignmentNotLocked
        The shake's envelope matches no lag clearly better than every other
        (:class:`CoarseLock`): no offset is given.
    """
    if not isinstance(accel, AccelRecording):
        raise TypeError(
            "align_clocks needs the AccelRecording itself (3 axes, gravity included, own clock), "
            f"not {type(accel).__name__}: the displacement has lost the axes the alignment uses"
        )
    validate_band(band_hz, fs_hz)
    tk, k_raw = kinect_acceleration(kinect_t_s, kinect_wrist_m, fs_hz)
    ta, a_raw = resample_accel(accel, fs_hz)
    k = bandpass(k_raw.T, fs_hz, band_hz, order).T
    a = bandpass(a_raw.T, fs_hz, band_hz, order).T

    # 2. coarse lag from the shake's envelope
    shake = DEFAULT_SHAKE_WINDOW_S if shake_window_s is None else float(shake_window_s)
    if not shake > 0:
        raise InvalidSignal(f"shake_window_s must be > 0 s, got {shake_window_s!r}")
    t_end = min(max(0.0, float(tk[0])) + shake, float(tk[-1]))
    sel = np.flatnonzero((tk >= max(0.0, float(tk[0]))) & (tk <= t_end))
    if sel.size < int(2 * fs_hz):
        raise InvalidRecording(
            f"the Kinect shake window holds {sel.size / fs_hz:.3g} s of track; "
            "at least 2 s are needed"
        )
    env_k = envelope(k, fs_hz)[sel]
    env_a = envelope(a, fs_hz)
    lock = coarse_lag(env_k, float(tk[sel[0]]), env_a, float(ta[0]), fs_hz)
    if not lock.locked:
        raise AlignmentNotLocked(f"no clear match of the shake: {lock.reason}")
    coarse = lock.lag_s

    aligner = _Aligner(tk, k, ta, a, fs_hz)
    margin = 0.6
    idx = aligner.overlap(coarse, margin)
    if idx.size < int(4 * fs_hz):
        raise InvalidRecording(
            f"the Kinect track and the accelerometer overlap by {idx.size / fs_hz:.3g} s "
            "at the coarse offset; "
            "at least 4 s are needed"
        )
    tremor_hz = _tremor_frequency_hz(
        a[(ta >= tk[idx[0]] + coarse) & (ta <= tk[idx[-1]] + coarse)], fs_hz, band_hz
    )
    half_period = 0.5 / tremor_hz

    # 3-4. rotation, fine lag, once more
    lag = coarse
    for _ in range(2):
        q = aligner.rotation(idx, lag)
        lag, _ = aligner.fine_lag(idx, lag, half_period, q)
        idx = aligner.overlap(lag, margin)
    q = aligner.rotation(idx, lag)
    lag, _ = aligner.fine_lag(idx, lag, half_period, q)
    overlap_s = idx.size / fs_hz

    # 5. drift from early and late segments
    drift_ppm: float | None = None
    offset = lag
    if overlap_s >= MIN_DRIFT_SPAN_S:
        n_seg = int(0.4 * idx.size)
        early, late = idx[:n_seg], idx[-n_seg:]
        lag_e, _ = aligner.fine_lag(early, lag, half_period, q)
        lag_l, _ = aligner.fine_lag(late, lag, half_period, q)
        t_e, t_l = aligner.centre_s(early), aligner.centre_s(late)
        slope = (lag_l - lag_e) / (t_l - t_e)
        drift_ppm = slope * 1e6
        offset = lag_e - slope * t_e
    else:
        # without a drift estimate, the whole-overlap lag is the best offset
        offset = lag

    lags, ncc = aligner.ncc_curve(idx, lag, CURVE_HALF_WIDTH_S, q)
    j = int(np.argmax(ncc))
    _, peak = parabola_vertex(ncc, j)
    return AlignmentResult(
        offset_s=float(offset),
        ncc_peak=float(peak),
        drift_ppm=None if drift_ppm is None else float(drift_ppm),
        lag_s=lags,
        ncc=ncc,
        coarse_offset_s=float(coarse),
        lock=lock,
        rotation=q,
        tremor_frequency_hz=tremor_hz,
        overlap_s=overlap_s,
    )


# --------------------------------------------------------------------------- refinement
@dataclass(frozen=True)
class Refinement:
    """The offset refined on a reference track without skeleton latency.

    ``offset_s``: accelerometer time of the first color frame (the drift of the
    starting alignment kept); ``ncc_peak`` its interpolated 1-D NCC; ``lag_s`` /
    ``ncc``: the NCC against candidate offsets within ± 0.5 s (200 Hz steps);
    ``shift_s``: refined minus starting offset (the reference's lead over the track
    the starting alignment used, e.g. the skeleton's latency); ``centre_s``: the
    energy-weighted Kinect time of the reference samples; ``overlap_s``: reference
    seconds correlated.
    """

    offset_s: float
    ncc_peak: float
    lag_s: np.ndarray
    ncc: np.ndarray
    shift_s: float
    centre_s: float
    overlap_s: float


def sensor_axis(rotation: np.ndarray, axis_camera: np.ndarray) -> np.ndarray:
    """A camera-space direction in the sensor frame, by the alignment's rotation.

    Parameters
    ----------
    rotation : (3, 3)
        :attr:`AlignmentResult.rotation` of an alignment on the 3-D wrist track
        (camera space to sensor frame).
    axis_camera : (3,)
        The direction in camera space, e.g. the forearm normal.

    Returns
    -------
    (3,) unit vector in the sensor frame.
    """
    q = np.asarray(rotation, dtype=float)
    if q.shape != (3, 3):
        raise InvalidSignal(f"a camera-to-sensor rotation is 3 x 3, got {q.shape}: align on the "
                            "3-D wrist track to rotate a camera direction into the sensor")
    v = q @ np.asarray(axis_camera, dtype=float).reshape(3)
    norm = float(np.linalg.norm(v))
    if not norm > 0:
        raise InvalidSignal("the camera direction to rotate is zero")
    return v / norm


def segment_acceleration(segments, fs_hz: float, band_hz: tuple[float, float], order: int
                          ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Band-passed acceleration (m/s²) of contiguous displacement pieces (mm), their
    edges cut by :data:`SEGMENT_EDGE_S`, each time taken from the first piece holding it."""
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    last = -math.inf
    min_s = 2 * SEGMENT_EDGE_S + 1.0 / band_hz[0]  # at least a slowest period kept
    for t_s, x_mm in sorted(segments, key=lambda seg: float(np.asarray(seg[0])[0])):
        t_s = np.asarray(t_s, dtype=float)
        if t_s.size < 32 or t_s[-1] - t_s[0] < min_s:
            continue
        tk, k = kinect_acceleration(t_s, np.asarray(x_mm, dtype=float) * 1e-3, fs_hz)
        kb = bandpass(k[:, 0], fs_hz, band_hz, order)
        keep = (tk >= tk[0] + SEGMENT_EDGE_S) & (tk <= tk[-1] - SEGMENT_EDGE_S) & (tk > last)
        if keep.sum() >= 2:
            pieces.append((tk[keep], kb[keep]))
            last = float(tk[keep][-1])
    if not pieces:
        raise InvalidSignal(f"no reference segment of at least {min_s:g} s to refine the offset on")
    return pieces


def burst_free(ta: np.ndarray, a: np.ndarray, t_query: np.ndarray, fs_hz: float) -> np.ndarray:
    """Which query times (accelerometer clock) fall outside bursts of the record.

    The rule of :func:`app.analysis.accelerometer.tremor_axis`: the band-passed record
    is cut into :data:`BURST_BLOCK_S` blocks, and a block whose energy exceeds
    :data:`BURST_ENERGY_RATIO` times the median block's is a burst (the shake, which a
    reference that is still, such as POFF, does not follow), and so are its two
    neighbours (a burst's rise and fall straddle the block edges)."""
    n_block = max(1, round(BURST_BLOCK_S * fs_hz))
    n_blocks = a.size // n_block
    if n_blocks < 3:
        return np.ones(t_query.size, bool)
    energy = np.sum(a[: n_blocks * n_block].reshape(n_blocks, n_block) ** 2, axis=1)
    burst = energy > BURST_ENERGY_RATIO * np.median(energy)
    burst[1:] |= burst[:-1].copy()  # a burst's edges fall in its neighbours too
    burst[:-1] |= burst[1:].copy()
    block = np.floor((t_query - ta[0]) * fs_hz / n_block).astype(int)
    inside = (block >= 0) & (block < n_blocks)
    return ~(inside & burst[np.clip(block, 0, n_blocks - 1)])


def pieces_frequency_hz(pieces: list[tuple[np.ndarray, np.ndarray]], fs_hz: float,
                         band_hz: tuple[float, float]) -> float:
    """Peak of the summed periodograms (Hann, 0.05 Hz bins or finer) of the pieces."""
    nfft = max(int(2 ** math.ceil(math.log2(fs_hz / 0.05))), max(p[1].size for p in pieces))
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    total = np.zeros(f.size)
    for _, values in pieces:
        total += signal.periodogram(values, fs=fs_hz, window="hann", nfft=nfft)[1]
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    return float(f[band][np.argmax(total[band])])


def refine_on_track(
    segments: list[tuple[np.ndarray, np.ndarray]],
    accel: AccelRecording,
    start: AlignmentResult,
    axis_sensor: np.ndarray,
    *,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
    fs_hz: float = ACCEL_RATE_HZ,
    min_ncc: float = 0.0,
) -> Refinement:
    """Refine an alignment's offset on a 1-D track that has no skeleton latency.

    The skeleton of a Kinect lags its color frames, so an offset found on the wrist's
    skeleton track is early by that latency. POFF's wrist displacement comes from the
    color frames themselves: its acceleration is correlated with the accelerometer's
    acceleration along ``axis_sensor`` (the track's direction in the sensor frame) for
    offsets from :data:`MAX_REFERENCE_LEAD_S` before ``start.offset_s`` to one tremor
    period later (the start's drift kept; the period of the reference's own spectral
    peak, so that a shake in the accelerometer record does not set it): a steady tremor
    matches once per period, and this one-period search holds the true match while the
    skeleton latency is below a period minus that lead (a latency is never negative). A
    parabola through the peak gives the sub-sample offset. Reference samples that fall
    in a burst of the record (:func:`burst_free`: the shake, which a still-limb
    reference does not follow) are left out.

    Parameters
    ----------
    segments : list of ``(times_s, displacement_mm)``
        Contiguous pieces of the reference track on the Kinect time base (e.g. one per
        analysed POFF window), displacement along the camera direction that
        ``axis_sensor`` expresses in the sensor frame, with the same sign.
    accel : the accelerometer recording (m/s², its own clock).
    start : the alignment to refine (:func:`align_clocks`).
    axis_sensor : (3,) the reference's direction in the sensor frame (:func:`sensor_axis`).
    min_ncc : the lowest NCC peak accepted: below it the track shows no motion the
        sensor shares (e.g. a limb without tremor), and the refinement is refused.

    Raises
    ------
    InvalidSignal
        No segment long enough, no overlap with the record, a best offset at the edge
        of the one-period search (no interior peak), or an NCC peak below ``min_ncc``:
        the refinement is refused.
    """
    ta, a_raw = resample_accel(accel, fs_hz)
    axis = np.asarray(axis_sensor, dtype=float).reshape(3)
    a = bandpass(a_raw.T, fs_hz, band_hz, order).T @ (axis / np.linalg.norm(axis))
    rate = 1.0 + (start.drift_ppm or 0.0) * 1e-6
    pieces = []
    for t_piece, k_piece in segment_acceleration(segments, fs_hz, band_hz, order):
        calm = burst_free(ta, a, start.offset_s + t_piece * rate, fs_hz)
        if calm.sum() >= 2:
            pieces.append((t_piece[calm], k_piece[calm]))
    if not pieces:
        raise InvalidSignal("every reference segment falls in a burst of the accelerometer "
                            "record (the shake): nothing to refine the offset on")
    period_s = 1.0 / pieces_frequency_hz(pieces, fs_hz, band_hz)
    tk = np.concatenate([p[0] for p in pieces])
    k = np.concatenate([p[1] for p in pieces])
    spline = interpolate.CubicSpline(ta, a, extrapolate=False)
    n_curve = math.ceil(CURVE_HALF_WIDTH_S * fs_hz)
    offsets = start.offset_s + np.arange(-n_curve, n_curve + 1) / fs_hz
    t_acc = offsets[:, None] + tk[None, :] * rate
    inside = np.all((t_acc >= ta[0]) & (t_acc <= ta[-1]), axis=0)
    min_s = 1.0 / band_hz[0]  # a period of the slowest frequency analysed
    if inside.sum() < min_s * fs_hz:
        raise InvalidSignal(f"the reference track and the accelerometer record overlap by less "
                            f"than {min_s:g} s: the offset cannot be refined")
    tk, k, t_acc = tk[inside], k[inside], t_acc[:, inside]
    seg = spline(t_acc)
    ncc = (seg @ k) / np.sqrt(float(k @ k) * np.sum(seg**2, axis=1))
    lo = n_curve - round(MAX_REFERENCE_LEAD_S * fs_hz)
    hi = min(lo + round(period_s * fs_hz), ncc.size - 1)
    j = lo + int(np.argmax(ncc[lo:hi + 1]))
    if j in (lo, hi):
        shift_ms = (offsets[j] - start.offset_s) * 1e3
        raise InvalidSignal(f"the reference's best match lies {shift_ms:+.0f} ms from the "
                            "starting offset, at the edge of the one-period search: no clear "
                            "peak to refine on")
    delta, peak = parabola_vertex(ncc, j)
    if not peak >= min_ncc:
        raise InvalidSignal(f"the reference's best match has an NCC peak of {peak:.2f}, below "
                            f"{min_ncc:.2f}: it shows no motion the accelerometer shares")
    offset = float(offsets[j] + delta / fs_hz)
    w = k**2
    return Refinement(offset_s=offset, ncc_peak=float(peak), lag_s=offsets, ncc=ncc,
                      shift_s=offset - start.offset_s, centre_s=float(np.sum(w * tk) / np.sum(w)),
                      overlap_s=tk.size / fs_hz)
