"""The accelerometer's clock on the color frames' clock, by the voluntary shake, without
the skeleton's latency.

The model is :mod:`app.analysis.alignment`'s, ``t_acc = offset_s + t * (1 + drift_ppm *
1e-6)`` with ``t`` the color frames' time (s from the first frame). A body tracker shows
the wrist 30-250 ms late, and a tremor repeats every 80-330 ms: an offset found on the
skeleton, or refined on the tremor from it, is early by the latency or slips by whole
tremor periods. Here nothing periodic and nothing from the skeleton sets the offset.

1. **Coarse** (:func:`align_on_shake`): the envelope (norm over axes, low-passed at
   :data:`~app.analysis.alignment.ENVELOPE_CUTOFF_HZ`) of the arm's acceleration in the
   color frames (:mod:`app.analysis.color_motion`: the running sum of the mean flow over
   the shake, differentiated twice) is matched against the accelerometer's envelope at
   every lag the record allows, and must stand clearly above every other match
   (:func:`~app.analysis.alignment.curve_lock`). Where it does not, the fine match
   (step 2) is run at each of the coarse curve's close peaks, and the one whose fine
   peak is clear and stands clearly above every other candidate's, by the same rule
   on the fine match's ``N_eff``, is kept; else no offset is given.
2. **Fine, on the shake's transient**: the shake is where the color frames' acceleration
   is a burst (1 s blocks above twice the median block's energy, and their neighbours:
   the rule of :func:`~app.analysis.alignment.burst_free`); only those samples are
   correlated, so the shake's broadband waveform, not the tremor's periodic part,
   decides; where the tremor still carries :data:`MAX_TREMOR_SHARE` or more of the
   shake's variance (:func:`tremor_share`), its frequency and harmonic are stopped out
   of both signals first. The correlation is rotation-free: at each lag the orthonormal map from the
   image's ``(u, v)`` into the sensor frame that fits best is used (its value is the
   nuclear norm of the 3 x 2 cross-covariance, orthogonal Procrustes), for lags within
   :data:`FINE_HALF_WIDTH_S` of the coarse lag (the envelope's resolution cell), on the
   200 Hz grid with a parabola through the peak. This curve too must hold one clear
   peak, with ``N_eff`` twice the band's width times the seconds correlated, and a peak
   NCC of at least :data:`MIN_FINE_NCC`: else no offset is given. Where the peak is
   not clear only because other lobes come close (a period the tremor or the
   stop-bands repeat), the shake's envelope, which has no carrier to repeat, decides
   between them (:func:`envelope_pick`) or the match is refused.
   Both signals are weighted, band by band, by the two views' own coherence at the
   curve's peak (:func:`coherence_weight`, zero-phase, so no lag moves), and once the
   peak has locked the lag is placed inside its lobe with each 0.5 s block weighted by
   its own agreement (:func:`block_scale`): bands and stretches where the flow's noise
   or smear outweighs the arm's motion do not scatter the lag.
   The lag's standard error (:func:`offset_sd_s`) has two parts: what the samples
   themselves say of its scatter (:func:`jackknife_lag_sd`, on the same weights, read
   with the Student quantile of its few blocks) and an error common to every block,
   which no resampling of blocks sees (:data:`COMMON_LAG_ERROR_S`); an offset whose
   95 % bound exceeds :data:`MAX_OFFSET_ERROR_S` is refused.
3. **Drift** (:func:`drift_on_track`): for sessions of at least
   :data:`~app.analysis.alignment.MIN_DRIFT_SPAN_S`, from the lag of an early and a late
   part of a lag-free track (POFF's windows), each searched within half a tremor period
   of the shake's offset, so it holds while the drift moves the clock by less than half
   a period over the session (50 ppm over 600 s is 30 ms; half a period is 42-170 ms).
4. **The skeleton's latency** (:func:`skeleton_lag`), reported, never used for the
   offset: the skeleton's wrist acceleration matched on the same shake samples for
   latencies from :data:`SKELETON_LEAD_S` early to :data:`MAX_SKELETON_LAG_S` late; at
   its lag the skeleton also gives the camera-to-sensor rotation (Kabsch, 3-D) that
   carries the forearm normal into the sensor frame.

Every refusal is an :class:`~app.analysis.alignment.AlignmentNotLocked` whose message
says why in words; a refused alignment gives no offset at all.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.accelerometer import ACCEL_RATE_HZ, resample_accel
from app.analysis.alignment import (
    BURST_BLOCK_S,
    BURST_ENERGY_RATIO,
    ENVELOPE_CUTOFF_HZ,
    LOCK_SIGMAS,
    MIN_DRIFT_SPAN_S,
    AlignmentNotLocked,
    CoarseLock,
    burst_free,
    coarse_curve,
    coarse_lag,
    curve_lock,
    envelope,
    fisher_z,
    kinect_acceleration,
    parabola_vertex,
    peak_lobe,
    pieces_frequency_hz,
    procrustes,
    segment_acceleration,
)
from app.analysis.color_motion import ColorMotion
from app.analysis.errors import InvalidRecording, InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ, DEFAULT_ORDER, bandpass, validate_band
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import AccelRecording

if TYPE_CHECKING:
    from scipy import interpolate, signal, stats
    from scipy.interpolate import CubicSpline
else:
    signal = lazy_module("scipy.signal")
    interpolate = lazy_module("scipy.interpolate")
    stats = lazy_module("scipy.stats")

__all__ = [
    "FINE_HALF_WIDTH_S",
    "MAX_SKELETON_LAG_S",
    "MAX_TREMOR_SHARE",
    "MAX_OFFSET_ERROR_S",
    "MIN_FINE_NCC",
    "SKELETON_LEAD_S",
    "ShakeAlignment",
    "SkeletonLag",
    "align_on_shake",
    "block_scale",
    "coherence_weight",
    "drift_on_track",
    "envelope_pick",
    "image_axis",
    "jackknife_blocks",
    "jackknife_lag_sd",
    "offset_bound_s",
    "offset_sd_s",
    "skeleton_lag",
    "tremor_share",
    "weighted",
]

#: Half-width of the fine search around the coarse lag, s: the envelope is low-passed at
#: 2 Hz, so its match cannot place the shake better than its resolution cell, 1 / (2 x
#: 2 Hz); the true lag lies inside it when the coarse peak locked.
FINE_HALF_WIDTH_S = 1.0 / (2.0 * ENVELOPE_CUTOFF_HZ)
#: The fine match's lowest NCC peak: at least half the variance of the two shakes
#: shared (a lower peak, however clear, is a poor match of two views of one motion).
MIN_FINE_NCC = 0.5
#: The skeleton's latency is searched from this much early (its estimate's own noise, so
#: that a latency of 0 lies inside the search, not at its edge) ...
SKELETON_LEAD_S = 0.1
#: ... to this much late: twice the largest latency reported for body trackers (250 ms,
#: ``app/analysis/phantom/_params.py``).
MAX_SKELETON_LAG_S = 0.5
#: Half-width of the stop-band laid over the tremor's frequency (and its harmonic, twice
#: as wide) before the shake is matched, Hz: real tremor wanders by about ±0.5 Hz within
#: a recording (``app/analysis/phantom/_params.py``), and the frequency is read off
#: 4 s Welch segments (0.25 Hz bins); ±1 Hz holds both with room. Zero-phase, so it
#: moves no lag.
TREMOR_STOP_HALF_WIDTH_HZ = 1.0
#: The tremor's share of the shake's variance (:func:`tremor_share`) from which its band
#: is stopped out of the fine match. A tremor that carries a share ``s`` of the samples
#: correlated puts at most about ``s`` of NCC at a lag of one period beside the shake's
#: peak (0.9 and more on a clear shake): below a tenth it cannot compete, and stopping
#: its band would cost more, since the stop-bands cut the shake's own 2-8 Hz into
#: islands whose correlation rings at the islands' frequencies (side lobes of 0.9 at a
#: quarter second on a 4 Hz tremor's phantom). First principles, not tuned.
MAX_TREMOR_SHARE = 0.1
#: Welch segment for the tremor's frequency in the accelerometer record, s (median
#: averaging, so the few segments holding the shake do not set the peak).
TREMOR_SEGMENT_S = 4.0
#: Blocks the fine lag's standard error is measured on, s (delete-one-block jackknife,
#: :func:`jackknife_lag_sd`): a block holds a full period of the shake's lowest
#: frequency (2 Hz, ``app/analysis/phantom/_motion.py``; real shakes carry 2-8 Hz) and
#: the correlated span of 4-6 s gives 8-12 blocks, enough for the spread. First
#: principles, not tuned.
JACKKNIFE_BLOCK_S = 0.5
#: The largest error a served offset may carry, s (issue 20's goal: every served offset
#: within 5 ms of the truth) ...
MAX_OFFSET_ERROR_S = 5e-3
#: ... at this many standard errors of the fine lag (two-sided 95 %): an offset whose
#: 95 % bound exceeds :data:`MAX_OFFSET_ERROR_S` is refused, not served.
OFFSET_BOUND_SIGMAS = 1.96
#: The part of the fine lag's error common to all the shake's blocks, s: a delete-block
#: jackknife sees only what differs between blocks, so an error every block shares
#: (from the flow, the stop-bands or the weights, the same over the whole shake) is
#: missing from it. Measured on the design phantoms (``bench/alignment_latency.py``,
#: seeds 3000-3099 and 6000-6099, 198 sessions aligned): the errors' mean square
#: exceeds the jackknife's mean variance by 0.41 ms², most plainly where the jackknife
#: is smallest (its lowest quarter, 0.44-0.48 ms, holds errors of 0.73-0.84 ms rms),
#: while longer blocks (1-1.5 s) cover the errors worse, not better. The square root of
#: that excess, 0.64 ms, is this term: a moment estimate, not a value chosen for the
#: coverage it gives.
COMMON_LAG_ERROR_S = 0.64e-3
#: Welch segment of the fine match's coherence weight (:func:`coherence_weight`), s: one
#: second resolves 1 Hz, the tremor's stop-band half-width and its wander, and the
#: shake's 4-6 s correlated give 7-11 half-overlapping segments. First principles, not
#: tuned.
COHERENCE_SEGMENT_S = 1.0
#: Seconds kept beyond the shake's burst blocks on each side (the band-pass's ringing and
#: the shake's own rise and fall) and cut at the color track's ends (the spline's and
#: band-pass's edges).
EDGE_S = 0.5


@dataclass(frozen=True)
class ShakeAlignment:
    """The accelerometer's clock by the shake in the color frames (module docstring).

    ``offset_s``: accelerometer time of the first color frame; ``drift_ppm`` (``None``
    until :func:`drift_on_track` gives one); ``ncc_peak``: the fine match's interpolated
    peak; ``lag_s`` / ``ncc``: the fine curve; ``coarse`` / ``fine``: each match's lock;
    ``shake_s``: the color-frame times the fine match used (first, last);
    ``image_to_sensor``: (3, 2), the orthonormal map of image ``(u, v)`` directions into
    the sensor frame at the fine lag; ``tremor_hz``: the record's tremor peak;
    ``tremor_share``: the tremor's variance over the shake's (:func:`tremor_share`), and
    ``tremor_stopped``: whether the tremor's band was stopped out of the fine match (when
    the share reaches :data:`MAX_TREMOR_SHARE`); ``offset_sd_s``: the fine lag's
    standard error (:func:`offset_sd_s`).
    """

    offset_s: float
    drift_ppm: float | None
    ncc_peak: float
    lag_s: np.ndarray
    ncc: np.ndarray
    coarse: CoarseLock
    fine: CoarseLock
    shake_s: tuple[float, float]
    image_to_sensor: np.ndarray
    tremor_hz: float
    tremor_share: float = float("nan")
    tremor_stopped: bool = True
    offset_sd_s: float = float("nan")

    @property
    def shake_centre_s(self) -> float:
        return 0.5 * (self.shake_s[0] + self.shake_s[1])


@dataclass(frozen=True)
class SkeletonLag:
    """How late the skeleton shows the wrist, s (``None`` with ``reason`` when its match
    is not clear), its match's lock and NCC, and the camera-to-sensor rotation at its lag
    (``None`` without a lag)."""

    lag_s: float | None
    ncc_peak: float
    lock: CoarseLock | None
    rotation: np.ndarray | None
    reason: str | None


def tremor_peak_hz(a: np.ndarray, fs_hz: float, band_hz: tuple[float, float]) -> float:
    """The accelerometer record's tremor frequency: the peak, inside ``band_hz``, of the
    median-averaged Welch spectrum (:data:`TREMOR_SEGMENT_S` segments) summed over axes."""
    nper = min(a.shape[0], int(TREMOR_SEGMENT_S * fs_hz))
    f, p = signal.welch(a, fs=fs_hz, nperseg=nper, axis=0, average="median")
    p = p.reshape(f.size, -1).sum(axis=1)
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    return float(f[band][np.argmax(p[band])])


def tremor_share(ta: np.ndarray, a: np.ndarray, shake_acc_s: tuple[float, float]) -> float:
    """The tremor's variance over the shake's: the band-passed acceleration ``a`` (n, 3)
    at times ``ta`` away from the shake (more than :data:`EDGE_S` outside
    ``shake_acc_s``, accelerometer times), where only the tremor and the sensor's noise
    move it, over the variance inside the shake. ``inf`` when either side is empty."""
    inside = (ta >= shake_acc_s[0]) & (ta <= shake_acc_s[1])
    calm = (ta < shake_acc_s[0] - EDGE_S) | (ta > shake_acc_s[1] + EDGE_S)
    if inside.sum() < 2 or calm.sum() < 2:
        return float("inf")
    burst = float(np.mean(np.sum(a[inside] ** 2, axis=1)))
    return float(np.mean(np.sum(a[calm] ** 2, axis=1))) / burst if burst > 0 else float("inf")


def stop_tremor(x: np.ndarray, fs_hz: float, tremor_hz: float, band_hz: tuple[float, float],
                order: int = DEFAULT_ORDER) -> np.ndarray:
    """``x`` (n, p) with the tremor's periodic part taken out: zero-phase Butterworth
    band-stops of ±:data:`TREMOR_STOP_HALF_WIDTH_HZ` around ``tremor_hz`` and of twice that
    around its harmonic, where they fall inside ``band_hz``."""
    out = np.asarray(x, dtype=float)
    for k in (1, 2):
        lo = k * (tremor_hz - TREMOR_STOP_HALF_WIDTH_HZ)
        hi = k * (tremor_hz + TREMOR_STOP_HALF_WIDTH_HZ)
        lo, hi = max(lo, 0.5 * band_hz[0]), min(hi, 0.45 * fs_hz)
        if lo >= band_hz[1] or hi <= lo:
            continue
        sos = signal.butter(order, (lo, hi), btype="bandstop", output="sos", fs=fs_hz)
        out = signal.sosfiltfilt(sos, out, axis=0)
    return out


def _free_ncc(k: np.ndarray, a: np.ndarray) -> tuple[float, np.ndarray]:
    """NCC of ``k`` (n, p) with ``a`` (n, 3) under the orthonormal map Q (3 x p) that fits
    best: ``max_Q sum <Q k_i, a_i> = ||a^T k||_*`` over ``sqrt(sum |k|^2 sum |a|^2)``."""
    h = a.T @ k
    den = math.sqrt(float(np.sum(k * k)) * float(np.sum(a * a)))
    if not den > 0:
        return 0.0, np.zeros((3, k.shape[1]))
    return float(np.linalg.svd(h, compute_uv=False).sum()) / den, h


def _free_ncc_curve(k: np.ndarray, t_k: np.ndarray, spline: CubicSpline, lags_s: np.ndarray,
                    scale: np.ndarray | None = None) -> np.ndarray:
    """:func:`_free_ncc` of ``k`` at times ``t_k`` against the spline at ``t_k + lag``."""
    out = np.empty(lags_s.size)
    for j, lag in enumerate(lags_s):
        a = spline(t_k + lag)
        if scale is not None:
            a = a * scale[:, None]
        out[j] = _free_ncc(k, np.where(np.isfinite(a), a, 0.0))[0]
    return out


def jackknife_lag_sd(k: np.ndarray, t_k: np.ndarray, spline: CubicSpline, lag_s: float,
                     fs_hz: float, block_s: float = JACKKNIFE_BLOCK_S,
                     scale: np.ndarray | None = None) -> float:
    """Standard error of the fine lag, s, by the delete-one-block jackknife.

    ``k`` (n, p) at times ``t_k`` is cut into consecutive blocks of ``block_s``; with
    each block left out in turn, the rotation-free NCC (:func:`_free_ncc`) is evaluated
    on the 200 Hz grid within 3 samples of ``lag_s`` and its peak placed by the same
    parabola; the spread of those lags, ``sqrt((m - 1) / m * sum (lag_i - mean)^2)``
    over ``m`` blocks, is the lag's standard error. It measures what the samples
    themselves say about the lag's scatter, whatever the noise's colour (the flow's
    errors are neither white nor independent of the motion). ``scale`` (n,): the
    per-sample weight ``k`` already carries (:func:`block_scale`), laid on the
    accelerometer's samples too; each block's weight comes from that block alone, so
    leaving a block out leaves the others' weights as they are. ``inf`` with fewer
    than 3 blocks."""
    n_block = max(1, round(block_s * fs_hz))
    m = k.shape[0] // n_block
    if m < 3:
        return float("inf")
    k = k[: m * n_block]
    lags = lag_s + np.arange(-3, 4) / fs_hz
    a = np.stack([spline(t_k[: m * n_block] + lag) for lag in lags])
    if scale is not None:
        a = a * scale[: m * n_block][None, :, None]
    a = np.where(np.isfinite(a), a, 0.0)
    kb = k.reshape(m, n_block, -1)
    ab = a.reshape(lags.size, m, n_block, -1)
    h_b = np.einsum("lbni,bnj->lbij", ab, kb)
    kk_b = np.sum(kb * kb, axis=(1, 2))
    aa_b = np.sum(ab * ab, axis=(2, 3))
    h, kk, aa = h_b.sum(axis=1), kk_b.sum(), aa_b.sum(axis=1)
    out = np.empty(m)
    for b in range(m):
        hd = h - h_b[:, b]
        den = np.sqrt((kk - kk_b[b]) * (aa - aa_b[:, b]))
        ncc = np.linalg.svd(hd, compute_uv=False).sum(axis=1) / np.where(den > 0, den, np.inf)
        j = int(np.argmax(ncc))
        out[b] = lags[j] + parabola_vertex(ncc, j)[0] / fs_hz
    return float(math.sqrt((m - 1) / m * float(np.sum((out - out.mean()) ** 2))))


def jackknife_blocks(n_samples: int, fs_hz: float, block_s: float = JACKKNIFE_BLOCK_S) -> int:
    """How many blocks :func:`jackknife_lag_sd` cuts ``n_samples`` at ``fs_hz`` into."""
    return n_samples // max(1, round(block_s * fs_hz))


def offset_sd_s(jackknife_sd_s: float, n_blocks: int,
                common_s: float = COMMON_LAG_ERROR_S) -> float:
    """The fine lag's standard error, s, from its delete-one-block jackknife
    (:func:`jackknife_lag_sd`, ``n_blocks`` blocks) and the error all blocks share.

    A jackknife over ``m`` blocks estimates the spread with ``m - 1`` degrees of
    freedom, so the lag over it follows Student's t, whose 97.5 % quantile (2.31 at 9
    blocks, 2.23 at 11) is above :data:`OFFSET_BOUND_SIGMAS`: the jackknife's part is
    widened by their ratio, so that the 95 % bound (:func:`offset_bound_s`) stays
    :data:`OFFSET_BOUND_SIGMAS` standard errors. The common part ``common_s``
    (:data:`COMMON_LAG_ERROR_S`) adds in quadrature. ``inf`` with fewer than 3 blocks."""
    if n_blocks < 3 or not math.isfinite(jackknife_sd_s):
        return float("inf")
    widen = float(stats.t.ppf(0.975, n_blocks - 1)) / OFFSET_BOUND_SIGMAS
    return math.hypot(widen * jackknife_sd_s, common_s)


def offset_bound_s(sd_s: float) -> float:
    """The 95 % bound of an offset whose standard error is ``sd_s``, s."""
    return OFFSET_BOUND_SIGMAS * sd_s


def _envelope_ncc(env_k: np.ndarray, t_k: np.ndarray, env_spline: CubicSpline, lag_s: float
                  ) -> float:
    """Mean-removed NCC of the template envelope ``env_k`` (times ``t_k``) with the
    accelerometer's envelope (its spline) at ``t_k + lag_s``."""
    e = env_spline(t_k + lag_s)
    ok = np.isfinite(e)
    if ok.sum() < 2:
        return 0.0
    x, e = env_k[ok] - env_k[ok].mean(), e[ok] - e[ok].mean()
    den = math.sqrt(float(x @ x) * float(e @ e))
    return float(x @ e) / den if den > 0 else 0.0


def envelope_pick(ncc: np.ndarray, lags_s: np.ndarray, required: float, env_k: np.ndarray,
                  t_k: np.ndarray, env_spline: CubicSpline) -> tuple[int | None, str]:
    """Which of the fine curve's close peaks the shake's envelope decides for.

    The candidates are the fine curve's local maxima that are not clearly below its best
    (within ``required`` in Fisher's z, the fine lock's margin): lobes a periodic part
    (the tremor, or the ringing of the stop-bands) repeats. The envelope of the shake's
    broadband acceleration has no carrier to repeat: its NCC (``env_k`` at times ``t_k``
    against ``env_spline``, the coarse match's signals) is evaluated at each candidate's
    lag, and the candidate whose envelope match stands :data:`~app.analysis.alignment.
    LOCK_SIGMAS` standard errors (Fisher's z, ``N_eff = 2 x ENVELOPE_CUTOFF_HZ x
    seconds``) above every other one's is chosen. Returns its index into ``ncc`` (or
    ``None``) and the words for the reason."""
    best = float(np.max(ncc))
    interior = np.flatnonzero((ncc[1:-1] >= ncc[:-2]) & (ncc[1:-1] >= ncc[2:])) + 1
    cands = [int(i) for i in interior if fisher_z(best) - fisher_z(float(ncc[i])) < required]
    if len(cands) < 2:
        return None, "no second lobe to tell apart"
    env = np.array([_envelope_ncc(env_k, t_k, env_spline, float(lags_s[i])) for i in cands])
    n_env = 2.0 * ENVELOPE_CUTOFF_HZ * float(t_k[-1] - t_k[0])
    need = LOCK_SIGMAS * math.sqrt(2.0 / max(n_env - 3.0, 1.0))
    order = np.argsort(env)[::-1]
    gap = fisher_z(float(env[order[0]])) - fisher_z(float(env[order[1]]))
    words = ", ".join(f"{env[i]:.3f} at {lags_s[cands[i]]:.3f} s" for i in range(len(cands)))
    if gap >= need:
        return cands[int(order[0])], (f"the shake's envelope decides (NCC {words}; apart by "
                                       f"{gap:.2f} in Fisher's z, at least {need:.2f})")
    return None, (f"nor does the shake's envelope tell the lobes apart (NCC {words}; apart by "
                  f"{gap:.2f} in Fisher's z, at least {need:.2f} is needed)")


def _burst_span(t: np.ndarray, x: np.ndarray, fs_hz: float) -> tuple[float, float] | None:
    """First and last time of the burst blocks of ``x`` (n, p) and their neighbours, plus
    :data:`EDGE_S` (the rule of :func:`~app.analysis.alignment.burst_free`); ``None``
    when no block is a burst (the shake fills the whole track, or there is none)."""
    n_block = max(1, round(BURST_BLOCK_S * fs_hz))
    n_blocks = x.shape[0] // n_block
    if n_blocks < 3:
        return None
    energy = np.sum(x[: n_blocks * n_block].reshape(n_blocks, n_block, -1) ** 2, axis=(1, 2))
    burst = np.flatnonzero(energy > BURST_ENERGY_RATIO * np.median(energy))
    if burst.size == 0:
        return None
    lo = max(int(burst[0]) - 1, 0) * n_block
    hi = min((int(burst[-1]) + 2) * n_block, x.shape[0]) - 1
    return float(t[lo]) - EDGE_S, float(t[hi]) + EDGE_S


def coherence_weight(k: np.ndarray, a: np.ndarray, fs_hz: float, band_hz: tuple[float, float]
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The fine match's per-frequency weight from the two views' own agreement: ``(f_hz,
    weight)``, ``weight = g / (1 - g)`` inside ``band_hz`` (0 outside), ``g`` the
    magnitude-squared coherence of ``k`` (n, p) with ``a`` (n, p, the accelerometer in
    the same axes) pooled over axes (Welch, :data:`COHERENCE_SEGMENT_S` segments, half
    overlap) and capped at ``1 - 1 / segments`` (the estimate's own resolution).

    ``g / (1 - g)`` is the signal-to-noise ratio of a band, the weight the maximum
    likelihood lag estimate gives it (Knapp & Carter 1976, without their whitening, so
    the shake's own spectrum still shapes the correlation): bands where the flow's
    noise outweighs the arm's motion no longer scatter the lag."""
    nper = min(k.shape[0], max(8, round(COHERENCE_SEGMENT_S * fs_hz)))
    f, pkk = signal.welch(k, fs=fs_hz, nperseg=nper, axis=0)
    _, paa = signal.welch(a, fs=fs_hz, nperseg=nper, axis=0)
    _, pka = signal.csd(k, a, fs=fs_hz, nperseg=nper, axis=0)
    den = pkk.sum(axis=1) * paa.sum(axis=1)
    g = np.abs(pka.sum(axis=1)) ** 2 / np.where(den > 0, den, np.inf)
    n_seg = max(1, (k.shape[0] - nper) // (nper // 2) + 1)
    g = np.clip(g, 0.0, 1.0 - 1.0 / max(n_seg, 2))
    weight = np.where((f >= band_hz[0]) & (f <= band_hz[1]), g / (1.0 - g), 0.0)
    return f, weight


def weighted(x: np.ndarray, fs_hz: float, f_hz: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``x`` (n, p) through the zero-phase filter of power gain ``weight`` (at ``f_hz``,
    linear between): applied to both signals, it scales their cross-spectrum by the
    weight and moves no lag. Zero-padded by a quarter of the record on each side."""
    pad = x.shape[0] // 4
    n = x.shape[0] + 2 * pad
    spec = np.fft.rfft(np.pad(x, ((pad, pad), (0, 0))), n=n, axis=0)
    gain = np.sqrt(np.interp(np.fft.rfftfreq(n, 1.0 / fs_hz), f_hz, weight, right=0.0))
    return np.fft.irfft(spec * gain[:, None], n=n, axis=0)[pad: pad + x.shape[0]]


def block_scale(k: np.ndarray, a: np.ndarray, fs_hz: float, band_hz: tuple[float, float],
                block_s: float = JACKKNIFE_BLOCK_S) -> np.ndarray:
    """Per-sample scale (n,) of the fine match that weights each block of ``block_s`` by
    its own signal-to-noise ratio: ``k`` (n, p) and ``a`` (n, 3, the accelerometer at
    the fine lag) both scaled by it multiply a block's share of the cross-covariance by
    ``r / (1 - r)``, ``r`` the block's own rotation-free NCC squared (:func:`_free_ncc`).

    ``r / (1 - r)`` is the block's signal-to-noise ratio, the factor by which its
    samples inform the lag (the delay estimate's Cramér-Rao bound); the block keeps its
    energy, which carries the rest of that information. A block where the two views
    disagree (the flow smeared by the shake's fastest motion) no longer pulls the lag as
    hard as one where they agree. ``r`` is capped at ``1 - 1 / N_eff``, ``N_eff`` twice
    the band's width times ``block_s``: a block's NCC cannot tell agreement better than
    that. The last block takes the remainder. Scaled to a largest value of 1."""
    n_block = max(1, round(block_s * fs_hz))
    m = max(1, k.shape[0] // n_block)
    cap = 1.0 - 1.0 / max(2.0 * (band_hz[1] - band_hz[0]) * block_s, 2.0)
    w = np.zeros(k.shape[0])
    for b in range(m):
        sl = slice(b * n_block, (b + 1) * n_block if b < m - 1 else k.shape[0])
        r = min(max(_free_ncc(k[sl], a[sl])[0], 0.0) ** 2, cap)
        w[sl] = r / (1.0 - r)
    top = float(w.max())
    return np.sqrt(w / top) if top > 0 else np.ones(k.shape[0])


def _block_weighted_lag(m: _Fine, fs_hz: float, band_hz: tuple[float, float]
                        ) -> tuple[float, np.ndarray]:
    """The fine lag re-placed with the blocks weighted by their precision
    (:func:`block_scale`, at ``m.lag_s``): the weighted curve's peak inside the lobe of
    the fine peak that locked, and the scale (for :func:`jackknife_lag_sd`)."""
    a_at = m.spline(m.t_k + m.lag_s)
    scale = block_scale(m.k, np.where(np.isfinite(a_at), a_at, 0.0), fs_hz, band_hz)
    ncc = _free_ncc_curve(m.k * scale[:, None], m.t_k, m.spline, m.lags, scale)
    lo, hi = peak_lobe(m.ncc, int(np.argmin(np.abs(m.lags - m.lag_s))))
    j = lo + int(np.argmax(ncc[lo:hi + 1]))
    return float(m.lags[j] + parabola_vertex(ncc, j)[0] / fs_hz), scale


@dataclass(frozen=True)
class _Fine:
    """The fine match at one coarse lag: its curve, lag and peak, its lock (``reason``
    set when not clear), the samples and spline it correlated, the tremor's share and
    whether its band was stopped."""

    lag_s: float
    peak: float
    lags: np.ndarray
    ncc: np.ndarray
    lock: CoarseLock
    t_k: np.ndarray
    k: np.ndarray
    spline: CubicSpline
    share: float
    stopped: bool
    n_eff: float


@dataclass(frozen=True)
class _Signals:
    """Band-passed color (``k_band``, times ``tk``) and accelerometer (``a_band``, ``ta``)
    accelerations, the same with the tremor stopped, the shake's samples ``sel`` of
    ``tk``, and the envelopes the coarse match used."""

    tk: np.ndarray
    k_band: np.ndarray
    k_stop: np.ndarray
    ta: np.ndarray
    a_band: np.ndarray
    a_stop: np.ndarray
    sel: np.ndarray
    env_k: np.ndarray
    env_spline: CubicSpline


def _fine_match(sig: _Signals, coarse_lag_s: float, band_hz: tuple[float, float],
                fs_hz: float) -> _Fine:
    """The fine match (step 2 of the module docstring) around ``coarse_lag_s``, weighted
    by the two views' coherence at the unweighted curve's peak (:func:`coherence_weight`);
    its lock says whether it is clear, with the envelope deciding between close lobes."""
    tk, ta, sel = sig.tk, sig.ta, sig.sel
    share = tremor_share(ta, sig.a_band, (float(tk[sel][0]) + coarse_lag_s,
                                          float(tk[sel][-1]) + coarse_lag_s))
    stopped = not share < MAX_TREMOR_SHARE
    k, a = (sig.k_stop, sig.a_stop) if stopped else (sig.k_band, sig.a_band)
    n_half = math.ceil(FINE_HALF_WIDTH_S * fs_hz)
    lags = coarse_lag_s + np.arange(-n_half, n_half + 1) / fs_hz
    inside = sel & (tk + lags[0] >= ta[0]) & (tk + lags[-1] <= ta[-1])
    if inside.sum() < int(fs_hz):
        raise InvalidRecording("the accelerometer record covers less than 1 s of the shake "
                               "at the coarse offset")
    t_fine = tk[inside]
    spline = interpolate.CubicSpline(ta, a, axis=0, extrapolate=False)
    ncc = _free_ncc_curve(k[inside], t_fine, spline, lags)
    j = int(np.argmax(ncc))
    lag0 = float(lags[j] + parabola_vertex(ncc, j)[0] / fs_hz)
    a_at = spline(t_fine + lag0)
    a_at = np.where(np.isfinite(a_at), a_at, 0.0)
    f_hz, weight = coherence_weight(k[inside], a_at @ procrustes(k[inside], a_at), fs_hz,
                                    band_hz)
    if np.any(weight > 0):
        k, a = weighted(k, fs_hz, f_hz, weight), weighted(a, fs_hz, f_hz, weight)
        spline = interpolate.CubicSpline(ta, a, axis=0, extrapolate=False)
        ncc = _free_ncc_curve(k[inside], t_fine, spline, lags)
    k_fine = k[inside]
    j = int(np.argmax(ncc))
    delta, peak = parabola_vertex(ncc, j)
    lag = float(lags[j] + delta / fs_hz)
    n_eff = 2.0 * (band_hz[1] - band_hz[0]) * (t_fine[-1] - t_fine[0])
    fine = curve_lock(ncc, j, lag, lambda i: float(lags[i]), n_eff,
                      edge=f"the fine search (± {FINE_HALF_WIDTH_S:g} s of the coarse lag)")
    if not fine.locked and j not in (0, lags.size - 1):
        # close lobes: the broadband envelope, which cannot slip by a cycle, may decide
        pick, words = envelope_pick(ncc, lags, fine.required_margin, sig.env_k, tk,
                                    sig.env_spline)
        if pick is None:
            fine = replace(fine, reason=f"{fine.reason}; {words}")
        else:
            delta, peak = parabola_vertex(ncc, pick)
            lag = float(lags[pick] + delta / fs_hz)
            fine = replace(fine, lag_s=lag, peak=float(ncc[pick]), reason=None)
    return _Fine(lag_s=lag, peak=float(peak), lags=lags, ncc=ncc, lock=fine, t_k=t_fine,
                 k=k_fine, spline=spline, share=share, stopped=stopped, n_eff=n_eff)


def _coarse_candidates(sig: _Signals, env_a: np.ndarray, ta0: float, coarse: CoarseLock,
                       fs_hz: float) -> list[float]:
    """The coarse curve's interior local maxima within its lock's required margin of the
    best (Fisher's z), as lags, best first."""
    ncc = coarse_curve(sig.env_k, env_a)
    if int(np.argmax(ncc)) in (0, ncc.size - 1):
        return []  # the best match at the edge: the true one may lie beyond it
    best = fisher_z(float(np.max(ncc)))
    interior = np.flatnonzero((ncc[1:-1] >= ncc[:-2]) & (ncc[1:-1] > ncc[2:])) + 1
    keep = [int(i) for i in interior if best - fisher_z(float(ncc[i])) < coarse.required_margin]
    keep.sort(key=lambda i: -float(ncc[i]))
    tk0 = float(sig.tk[0])
    return [ta0 + (i + parabola_vertex(ncc, i)[0]) / fs_hz - tk0 for i in keep]


def _fine_decides(sig: _Signals, env_a: np.ndarray, ta0: float, coarse: CoarseLock,
                  band_hz: tuple[float, float], fs_hz: float) -> tuple[_Fine, CoarseLock]:
    """For a coarse match that is not clear: the fine match at each of its close
    candidates (:func:`_coarse_candidates`); the one whose fine peak is clear and stands
    :data:`~app.analysis.alignment.LOCK_SIGMAS` standard errors (Fisher's z, the fine
    match's ``N_eff``) above every other candidate's fine peak is kept, with the coarse
    lock rewritten to its lag. Else :class:`AlignmentNotLocked`."""
    fines = []
    for lag in _coarse_candidates(sig, env_a, ta0, coarse, fs_hz):
        try:
            fines.append(_fine_match(sig, lag, band_hz, fs_hz))
        except InvalidRecording:
            continue
    why = f"no clear match of the shake in the color frames: {coarse.reason}"
    if len(fines) < 2:
        raise AlignmentNotLocked(why)
    fines.sort(key=lambda m: -m.peak)
    best, second = fines[0], fines[1]
    need = LOCK_SIGMAS * math.sqrt(2.0 / max(best.n_eff - 3.0, 1.0))
    gap = fisher_z(best.peak) - fisher_z(second.peak)
    words = ", ".join(f"{m.peak:.3f} at {m.lag_s:.3f} s" for m in fines)
    if not (best.lock.locked and gap >= need):
        raise AlignmentNotLocked(f"{why}; nor does the fine match tell the candidates apart "
                                 f"(NCC {words}; apart by {gap:.2f} in Fisher's z, at least "
                                 f"{need:.2f} is needed, and a clear peak)")
    return best, replace(coarse, lag_s=best.lag_s, reason=None)


def align_on_shake(color: ColorMotion, accel: AccelRecording, *,
                   band_hz: tuple[float, float] = DEFAULT_BAND_HZ, order: int = DEFAULT_ORDER,
                   fs_hz: float = ACCEL_RATE_HZ,
                   max_offset_error_s: float = MAX_OFFSET_ERROR_S) -> ShakeAlignment:
    """Offset of the accelerometer clock by the shake the color frames show (steps 1-2 of
    the module docstring); ``drift_ppm`` is ``None`` (:func:`drift_on_track` adds it).

    Parameters
    ----------
    color : the arm's motion over the shake window (:func:`~app.analysis.color_motion.
        color_motion`), on the color frames' own times.
    accel : the accelerometer recording (m/s², gravity included, its own clock).

    max_offset_error_s : the largest 95 % bound (:func:`offset_bound_s`) an offset
        may carry; ``inf`` only for benchmarks that score the bound itself.

    Raises
    ------
    AlignmentNotLocked
        The coarse or the fine match is not clear, the fine match is poor, or the
        offset's 95 % bound exceeds ``max_offset_error_s``: the message says which and
        why. No offset is given.
    InvalidRecording
        The accelerometer record is shorter than the shake window, or the color track
        too short to correlate.
    """
    validate_band(band_hz, fs_hz)
    tk, k_raw = kinect_acceleration(color.times_s, color.position_px, fs_hz)
    ta, a_raw = resample_accel(accel, fs_hz)
    a_band = bandpass(a_raw.T, fs_hz, band_hz, order).T
    k_band = bandpass(k_raw.T, fs_hz, band_hz, order).T
    tremor_hz = tremor_peak_hz(a_band, fs_hz, band_hz)
    a = stop_tremor(a_band, fs_hz, tremor_hz, band_hz, order)
    k = stop_tremor(k_band, fs_hz, tremor_hz, band_hz, order)
    inner = (tk >= tk[0] + EDGE_S) & (tk <= tk[-1] - EDGE_S)
    if inner.sum() < int(2 * fs_hz):
        raise InvalidRecording(f"the color frames' shake window holds {tk[-1] - tk[0]:.3g} s; "
                               f"at least {2 + 2 * EDGE_S:g} s are needed to align")
    tk, k, k_band = tk[inner], k[inner], k_band[inner]
    env_k, env_a = envelope(k, fs_hz), envelope(a, fs_hz)
    env_spline = interpolate.CubicSpline(ta, env_a, extrapolate=False)
    try:
        coarse = coarse_lag(env_k, float(tk[0]), env_a, float(ta[0]), fs_hz)
    except InvalidSignal as exc:
        raise AlignmentNotLocked(f"no shake to match: {exc}") from exc
    span = _burst_span(tk, k, fs_hz)
    sel = np.ones(tk.size, bool) if span is None else (tk >= span[0]) & (tk <= span[1])
    sig = _Signals(tk=tk, k_band=k_band, k_stop=k, ta=ta, a_band=a_band, a_stop=a, sel=sel,
                   env_k=env_k, env_spline=env_spline)
    if coarse.locked:
        m = _fine_match(sig, coarse.lag_s, band_hz, fs_hz)
    else:  # close coarse candidates: the fine match may tell them apart
        m, coarse = _fine_decides(sig, env_a, float(ta[0]), coarse, band_hz, fs_hz)
    if not m.lock.locked:
        raise AlignmentNotLocked(f"the shake's waveform does not match at one clear lag: "
                                 f"{m.lock.reason}")
    if not m.peak >= MIN_FINE_NCC:
        raise AlignmentNotLocked(f"the shake's waveform matches poorly (NCC peak {m.peak:.2f}, "
                                 f"at least {MIN_FINE_NCC:.2f} is needed)")
    lag, scale = _block_weighted_lag(m, fs_hz, band_hz)
    sd = offset_sd_s(jackknife_lag_sd(m.k * scale[:, None], m.t_k, m.spline, lag, fs_hz,
                                      scale=scale), jackknife_blocks(m.k.shape[0], fs_hz))
    if not offset_bound_s(sd) <= max_offset_error_s:
        raise AlignmentNotLocked(
            f"the shake's lag is not known to {1e3 * max_offset_error_s:g} ms: its standard "
            f"error is {1e3 * sd:.1f} ms (jackknife over {JACKKNIFE_BLOCK_S:g} s blocks of the "
            f"shake, and {1e3 * COMMON_LAG_ERROR_S:g} ms common to them), so its 95 % bound is "
            f"{1e3 * offset_bound_s(sd):.1f} ms")
    a_at = m.spline(m.t_k + lag)
    image_to_sensor = procrustes(m.k, np.where(np.isfinite(a_at), a_at, 0.0))
    return ShakeAlignment(offset_s=lag, drift_ppm=None, ncc_peak=m.peak, lag_s=m.lags,
                          ncc=m.ncc, coarse=coarse, fine=m.lock,
                          shake_s=(float(m.t_k[0]), float(m.t_k[-1])),
                          image_to_sensor=image_to_sensor, tremor_hz=tremor_hz,
                          tremor_share=m.share, tremor_stopped=m.stopped, offset_sd_s=sd)


def image_axis(alignment: ShakeAlignment, axis_px: Sequence[float] | np.ndarray) -> np.ndarray:
    """An image direction ``(u, v)`` in the sensor frame by the shake's map, unit (3,)."""
    v = alignment.image_to_sensor @ np.asarray(axis_px, dtype=float).reshape(2)
    norm = float(np.linalg.norm(v))
    if not norm > 0:
        raise InvalidSignal("the image direction to carry into the sensor frame is zero")
    return v / norm


def skeleton_lag(kinect_t_s: np.ndarray, wrist_m: np.ndarray, accel: AccelRecording,
                 alignment: ShakeAlignment, *, band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                 order: int = DEFAULT_ORDER, fs_hz: float = ACCEL_RATE_HZ) -> SkeletonLag:
    """How late the skeleton shows the wrist (step 4 of the module docstring).

    The skeleton's 3-D wrist acceleration over the shake samples of ``alignment`` is
    correlated rotation-free with the accelerometer's for offsets from
    ``alignment.offset_s - MAX_SKELETON_LAG_S`` to ``+ SKELETON_LEAD_S``; a clear peak
    (:func:`~app.analysis.alignment.curve_lock`) gives the latency ``offset_s - peak``
    and, at it, the rotation from camera space into the sensor frame fitted over the
    whole overlap. Never raises for an unclear match: the result says why instead.
    """
    tk, k_raw = kinect_acceleration(kinect_t_s, wrist_m, fs_hz)
    ta, a_raw = resample_accel(accel, fs_hz)
    k = bandpass(k_raw.T, fs_hz, band_hz, order).T
    a = bandpass(a_raw.T, fs_hz, band_hz, order).T
    if alignment.tremor_stopped:
        k = stop_tremor(k, fs_hz, alignment.tremor_hz, band_hz, order)
        a = stop_tremor(a, fs_hz, alignment.tremor_hz, band_hz, order)
    spline = interpolate.CubicSpline(ta, a, axis=0, extrapolate=False)
    lo_s, hi_s = alignment.shake_s
    sel = (tk >= lo_s) & (tk <= hi_s)
    lags = alignment.offset_s + np.arange(-round(MAX_SKELETON_LAG_S * fs_hz),
                                          round(SKELETON_LEAD_S * fs_hz) + 1) / fs_hz
    sel &= (tk + lags[0] >= ta[0]) & (tk + lags[-1] <= ta[-1])
    if sel.sum() < int(fs_hz):
        return SkeletonLag(None, float("nan"), None, None,
                           "the skeleton covers less than 1 s of the shake")
    ncc = _free_ncc_curve(k[sel], tk[sel], spline, lags)
    j = int(np.argmax(ncc))
    delta, peak = parabola_vertex(ncc, j)
    lag_at = float(lags[j] + delta / fs_hz)
    n_eff = 2.0 * (band_hz[1] - band_hz[0]) * (hi_s - lo_s)
    lock = curve_lock(ncc, j, lag_at, lambda i: float(lags[i]), n_eff,
                      edge=f"the latencies searched (-{SKELETON_LEAD_S:g} to "
                           f"{MAX_SKELETON_LAG_S:g} s)")
    if not lock.locked:
        return SkeletonLag(None, float(peak), lock, None,
                           f"the skeleton's shake does not match at one clear lag: {lock.reason}")
    whole = (tk + lag_at >= ta[0]) & (tk + lag_at <= ta[-1])
    a_at = spline(tk[whole] + lag_at)
    rotation = procrustes(k[whole], np.where(np.isfinite(a_at), a_at, 0.0))
    return SkeletonLag(alignment.offset_s - lag_at, float(peak), lock, rotation, None)


def _local_lag(tk: np.ndarray, k: np.ndarray, spline: CubicSpline, centre_s: float,
               half_width_s: float, fs_hz: float) -> tuple[float, float, bool]:
    """1-D NCC lag of ``k`` at times ``tk`` within ``half_width_s`` of ``centre_s``:
    ``(lag, peak, interior)``."""
    n_half = max(2, math.ceil(half_width_s * fs_hz))
    lags = centre_s + np.arange(-n_half, n_half + 1) / fs_hz
    ncc = np.empty(lags.size)
    kn = float(k @ k)
    for j, lag in enumerate(lags):
        seg = spline(tk + lag)
        seg = np.where(np.isfinite(seg), seg, 0.0)
        den = math.sqrt(kn * float(seg @ seg))
        ncc[j] = float(seg @ k) / den if den > 0 else 0.0
    j = int(np.argmax(ncc))
    delta, peak = parabola_vertex(ncc, j)
    return float(lags[j] + delta / fs_hz), float(peak), 0 < j < ncc.size - 1


def drift_on_track(segments: list[tuple[np.ndarray, np.ndarray]], accel: AccelRecording,
                   alignment: ShakeAlignment, axis_sensor: Sequence[float] | np.ndarray, *,
                   band_hz: tuple[float, float] = DEFAULT_BAND_HZ, order: int = DEFAULT_ORDER,
                   fs_hz: float = ACCEL_RATE_HZ, min_ncc: float = MIN_FINE_NCC
                   ) -> tuple[ShakeAlignment, str | None]:
    """``alignment`` with the clock's drift from a lag-free track (step 3), or unchanged
    with the reason there is none.

    ``segments``: ``(times_s, displacement_mm)`` pieces of a track along the camera
    direction that ``axis_sensor`` gives in the sensor frame (POFF's windows). The
    first and last 40 % of their samples (after the band-pass's edges and the record's
    bursts are cut, as :func:`~app.analysis.alignment.refine_on_track` does) each give
    a lag within half a period of their own spectral peak around ``alignment.offset_s``;
    the line through them is the drift, and the offset at the first color frame is the
    shake's lag carried back along it. Needs the pieces to span
    :data:`~app.analysis.alignment.MIN_DRIFT_SPAN_S` and both lags to be interior
    peaks of at least ``min_ncc``.
    """
    try:
        pieces = segment_acceleration(segments, fs_hz, band_hz, order)
    except InvalidSignal as exc:
        return alignment, f"no lag-free track to measure the drift on ({exc})"
    tk = np.concatenate([p[0] for p in pieces])
    k = np.concatenate([p[1] for p in pieces])
    if tk[-1] - tk[0] < MIN_DRIFT_SPAN_S:
        return alignment, (f"the lag-free track spans {tk[-1] - tk[0]:.0f} s, less than "
                           f"{MIN_DRIFT_SPAN_S:g} s: no drift estimate")
    ta, a_raw = resample_accel(accel, fs_hz)
    axis = np.asarray(axis_sensor, dtype=float).reshape(3)
    a = bandpass(a_raw.T, fs_hz, band_hz, order).T @ (axis / np.linalg.norm(axis))
    calm = burst_free(ta, a, alignment.offset_s + tk, fs_hz)
    tk, k = tk[calm], k[calm]
    spline = interpolate.CubicSpline(ta, a, extrapolate=False)
    half_period_s = 0.5 / pieces_frequency_hz(pieces, fs_hz, band_hz)
    n_part = int(0.4 * tk.size)
    fits = []
    for part in (slice(0, n_part), slice(tk.size - n_part, tk.size)):
        lag, peak, interior = _local_lag(tk[part], k[part], spline, alignment.offset_s,
                                         half_period_s, fs_hz)
        if not (interior and peak >= min_ncc):
            return alignment, (f"the lag-free track's tremor does not give a clear lag for the "
                               f"drift (NCC peak {peak:.2f})")
        w = k[part] ** 2
        fits.append((float(np.sum(w * tk[part]) / np.sum(w)), lag))
    (t_e, lag_e), (t_l, lag_l) = fits
    slope = (lag_l - lag_e) / (t_l - t_e)
    offset = alignment.offset_s - slope * alignment.shake_centre_s
    return replace(alignment, offset_s=float(offset), drift_ppm=float(slope * 1e6)), None
