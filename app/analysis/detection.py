"""Is there a tremor peak in this window, and how small a tremor could it have shown?

A window's band-passed displacement is a tone (the tremor, if any) plus noise whose
spectrum is smooth but coloured: white-ish for optical flow, correlated for a skeleton,
falling steeply with frequency for twice-integrated acceleration. The test:

1. **Spectrum.** The Hann-tapered periodogram of the window (one-sided, mm²/Hz), divided
   by the band-pass power gain ``|H(f)|⁴`` (the zero-phase amplitude gain squared), on
   a grid :data:`SCAN_OVERSAMPLING` times finer than the Fourier bins ``k / T``.
2. **Noise floor.** Its log on the Fourier bins of the whole band (1-10 Hz: more bins
   give a surer floor near the search band's edges), leaving out the tested peak's main
   lobe (``± 2 / T``), fitted by a quadratic in log frequency (a power law with a bend,
   which follows white, ``f⁻²`` and ``f⁻⁴`` noise and the knee of correlated noise;
   log-periodogram regression). A periodogram bin of noise of PSD ``S`` is ``S · E``
   with ``E`` exponential, whose log has mean ``-γ`` (Euler's constant): the floor is
   ``exp(fit + γ)``.
3. **The most significant peak.** The ratio ``R(f)`` of the spectrum to the floor at
   every frequency of the search band; the tested peak is the largest local maximum of
   ``R`` (a peak, not the skirt of content beyond the band's edge): the
   :data:`CANDIDATES` local maxima standing highest over the floor fitted to the whole
   band, each judged against the floor refitted without its own main lobe (a straight
   power law where that leaves the candidate beyond the floor's bins, at an edge). Not
   the largest displacement: over a floor that falls with frequency a noise bump at 2 Hz
   can outweigh a tremor at 8 Hz that stands far higher over its own floor.
4. **Threshold.** (The earlier Davies upcrossing bound assumed a rectangular taper's
   frequency resolution and bounded the exceedance from above; Hann's wider lobe means
   fewer independent frequencies, so that test held white noise to 2.6 %, not 5 %.)
   The ratio noise alone exceeds at the tested peak with probability
   :data:`WINDOW_FALSE_ALARM`, calibrated by running this very test (the same window
   length, rate, band, taper, grid and floor fit) on :data:`NULL_DRAWS` windows of
   stationary Gaussian noise with the band-pass's own spectrum
   (:func:`null_distribution`, computed once per window shape and cached). The scan's
   multiplicity, the taper's correlation of neighbouring frequencies and the floor fit's
   own error are all in it; no bound or asymptotic formula stands in for them. The
   p-value of a peak is the null's survival function there, with an exponential tail
   fitted to the null's largest 2 % beyond them.
5. **Detection limit.** A tone of peak amplitude ``A`` at ``f`` raises the periodogram
   there by ``A² T c / 2`` (``c = (Σw)² / (N Σw²)``, 2/3 for Hann), so the ratio is
   ``|Z + m|²`` with ``Z`` unit complex Gaussian and ``|m|² = A² T c / (2 S(f))``: twice it
   is non-central χ² with 2 degrees of freedom (:func:`detection_probability`, the
   floor's log-error averaged by Gauss-Hermite quadrature, that error as the floor
   refitted without the tone's own lobe has it). This is a lower bound: the tested peak
   is the highest point of the tone's lobe, which noise lifts above the value at the
   tone's frequency (at the modelled 0.9, white-noise windows detect 0.97-0.99,
   tests/analysis/test_detection.py), so the limit errs on the safe side. The window's limit is the
   peak-to-peak detected with probability :data:`DETECTION_PROBABILITY` at the search
   band's least sensitive frequency; :class:`Detection` also carries the floor on a grid
   of the search band so that a session can compute its own limit (for a window with a
   detected tremor, fitted without the bins the tremor's own power stands in:
   its lobe, its harmonics' and its skirts, :func:`_tremor_free_coef`)
   (:mod:`app.analysis.verdict`).

All constants are first principles or chosen on synthetic noise; none on recordings.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.polynomial.hermite_e import hermegauss

from app.analysis.errors import InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ, DEFAULT_ORDER, bandpass_gain
from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    from scipy import signal, special, stats
else:
    signal = lazy_module("scipy.signal")
    special = lazy_module("scipy.special")
    stats = lazy_module("scipy.stats")

__all__ = ["DETECTION_PROBABILITY", "FLOOR_GRID_STEP_HZ", "STRICT_FALSE_ALARM",
           "WINDOW_FALSE_ALARM", "Detection",
           "NoTremorPeak", "NullDistribution", "detect_tone", "detection_probability",
           "null_distribution", "peak_to_peak_for_tone_power", "significant_peaks_hz",
           "threshold_ratio", "tone_power_for_probability"]

#: Probability that a window of noise alone shows a peak above the threshold: the
#: conventional 5 % test level. A session combines its windows
#: (:mod:`app.analysis.verdict`) so that its own rates do not depend on its length.
WINDOW_FALSE_ALARM = 0.05
#: The stricter level a single window must reach to stand for a session on its own
#: (:data:`app.analysis.verdict.SESSION_FALSE_ALARM`).
STRICT_FALSE_ALARM = 0.01
#: The detection limit is the peak-to-peak detected with at least this probability.
DETECTION_PROBABILITY = 0.9
#: Half-width of the Hann window's main lobe, in Fourier bins (1/T): the bins left out
#: of the floor around the tested peak.
MAIN_LOBE_BINS = 2
#: Fewest floor bins for the three-parameter fit with at least two degrees of freedom left.
MIN_FLOOR_BINS = 5
#: Degree of the polynomial in log frequency fitted to the log periodogram: 2 follows the
#: knee of correlated noise and the roll-off of averaged noise, which a straight power
#: law (degree 1) misses (synthetic noise, tests/analysis/test_detection.py).
FLOOR_DEGREE = 2
#: Scan points per Fourier bin: a tone between two points loses at most 0.03 dB to the
#: Hann main lobe's curvature at 1/16 of a bin.
SCAN_OVERSAMPLING = 8
#: Noise windows behind the threshold: the 5 % point is then known to ± 0.15 % (one
#: binomial standard deviation), well inside the 4-6 % the test is held to.
NULL_DRAWS = 20_000
#: The null's noise is drawn at no more than this rate (:func:`null_distribution`).
NULL_RATE_HZ = 64.0
#: Seed of the null's noise: the threshold is a fixed function of the window's shape.
NULL_SEED = 20_260_501
#: The null's survival function is empirical down to this probability, and an
#: exponential tail fitted to the draws beyond it extrapolates further.
TAIL_FROM = 0.02
#: Frequency step of the floor carried by every window (:attr:`Detection.floor_grid_hz`).
FLOOR_GRID_STEP_HZ = 0.25
#: Local maxima (those standing highest over the floor fitted to the whole band) judged
#: each against the floor refitted without its own lobe: a tone, noise's largest bumps
#: and a spare. On synthetic windows (tests/analysis/test_detection.py) the most
#: significant peak was always among the first three.
CANDIDATES = 3
_EULER_GAMMA = 0.5772156649015329
_NODES, _WEIGHTS = hermegauss(16)
_WEIGHTS = _WEIGHTS / _WEIGHTS.sum()
# The detection probability averages a smooth function over the floor's error: 8 nodes
# reproduce 16 to 1e-3.
_POWER_NODES, _POWER_WEIGHTS = hermegauss(8)
_POWER_WEIGHTS = _POWER_WEIGHTS / _POWER_WEIGHTS.sum()


@dataclass(frozen=True)
class Detection:
    """The outcome of :func:`detect_tone` for one window.

    ``frequency_hz`` is the tested peak (on the scan grid; None-free: a window without a
    peak reports the search band's centre), ``peak_over_floor_db`` and ``threshold_db``
    power ratios (dB) of the spectrum over the noise floor there; ``floor_mm2_per_hz``
    that floor (one-sided, gain-corrected displacement PSD); ``detection_limit_mm`` the
    peak-to-peak detected with probability :data:`DETECTION_PROBABILITY` at the search
    band's least sensitive frequency; ``p_value`` the probability that noise alone shows
    a peak this significant. ``floor_grid_hz`` / ``floor_grid_mm2_per_hz`` /
    ``floor_grid_log_sigma`` sample the floor and the standard deviation of its log over
    the search band; ``duration_s`` is the analysed length T, ``log_threshold`` the
    test's level as a log local p-value (:meth:`NullDistribution.log_threshold`) and
    ``tone_factor`` the taper's ``c``.
    """

    frequency_hz: float
    peak_over_floor_db: float
    threshold_db: float
    floor_mm2_per_hz: float
    detection_limit_mm: float
    n_floor_bins: int
    p_value: float = 1.0
    floor_grid_hz: tuple[float, ...] = ()
    floor_grid_mm2_per_hz: tuple[float, ...] = ()
    floor_grid_log_sigma: tuple[float, ...] = ()
    log_threshold: float = math.log(WINDOW_FALSE_ALARM)
    log_threshold_strict: float = math.log(STRICT_FALSE_ALARM)
    duration_s: float = float("nan")
    tone_factor: float = 2.0 / 3.0
    has_peak: bool = True
    detected_at_level: bool | None = None
    floor_coef: tuple[float, ...] = ()
    floor_centre: float = 0.0

    @property
    def detected(self) -> bool:
        """The peak passed the test (``detected_at_level``; for a result built without
        it, its power ratio against the threshold)."""
        if self.detected_at_level is None:
            return self.peak_over_floor_db >= self.threshold_db
        return self.detected_at_level

    def floor_at(self, frequency_hz) -> np.ndarray:
        """The noise floor (mm²/Hz) at any frequency: the fitted polynomial in log
        frequency (extrapolated beyond the band it was fitted on)."""
        f = np.asarray(frequency_hz, dtype=float)
        d = np.vander(np.log(np.maximum(f, 1e-9)).ravel() - self.floor_centre,
                      len(self.floor_coef))
        return np.exp(d @ np.asarray(self.floor_coef) + _EULER_GAMMA).reshape(f.shape)


class NoTremorPeak(InvalidSignal):
    """The window's spectrum holds no peak to test (none inside the search band, or the
    fit ran onto its bound); ``detection`` still says how small a tremor could have
    shown (``tremor_detected`` is False), and ``psd`` (when the chain got that far) is
    the window's displacement PSD, ``(frequency_hz, mm²/Hz)``."""

    def __init__(self, message: str, detection: Detection,
                 psd: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        super().__init__(message)
        self.detection = detection
        self.psd = psd


# --------------------------------------------------------------------------- the scan
@dataclass(frozen=True)
class _Grid:
    """Everything of the scan that depends only on the window's shape."""

    n: int
    fs_hz: float
    duration_s: float
    search_hz: tuple[float, float]
    window: np.ndarray
    nfft: int
    density: float            # periodogram scale: 2 / (fs Σw²)
    bin_index: np.ndarray     # rfft indices of the floor's Fourier bins
    bin_hz: np.ndarray
    bin_gain2: np.ndarray
    scan_index: np.ndarray    # rfft indices of the scan: the search band and one point beyond
    scan_hz: np.ndarray
    scan_gain2: np.ndarray
    in_search: np.ndarray     # scan points inside the search band
    design_bins: np.ndarray   # (B, d+1) powers of log f - centre
    design_scan: np.ndarray
    lobe: np.ndarray          # (S, B): floor bins within the main lobe of each scan point
    tone_factor: float        # (Σw)² / (N Σw²)
    log_variance: float       # variance of one bin's log, widened for correlated bins


def _log_correlation_factor(window: np.ndarray) -> float:
    """``π²/6 · (1 + 2 Σ_k r_k)``: the variance of a mean of log-periodogram bins, per
    bin, under ``window``. Bins ``k`` apart have power correlation ``ρ_k²`` (``ρ_k`` the
    window's normalised spectral correlation), and the logs of two such exponentials
    correlate by ``Li₂(ρ_k²) / Li₂(1)``."""
    w2 = window**2
    n = np.arange(window.size)
    total = 0.0
    for k in (1, 2, 3):
        rho2 = abs(np.sum(w2 * np.exp(-2j * math.pi * k * n / window.size)) / w2.sum()) ** 2
        total += float(special.spence(1.0 - rho2)) / (math.pi**2 / 6.0)
    return math.pi**2 / 6.0 * (1.0 + 2.0 * total)


@lru_cache(maxsize=64)
def _grid(n: int, fs_hz: float, band_hz: tuple[float, float], order: int,
          search_hz: tuple[float, float], filter_fs_hz: float | None = None) -> _Grid:
    """The scan of an ``n``-sample window at ``fs_hz``, band-passed at ``filter_fs_hz``
    (default: the same rate; the null's noise is drawn at a lower one)."""
    duration_s = n / fs_hz
    window = signal.get_window("hann", n)
    nfft = SCAN_OVERSAMPLING * n
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    lo_band, hi_band = band_hz
    k = np.arange(0, f.size, SCAN_OVERSAMPLING)
    bins = k[(f[k] >= lo_band - 1e-9) & (f[k] <= hi_band + 1e-9) & (f[k] > 0)]
    lo, hi = search_hz
    inside = np.flatnonzero((f >= lo - 1e-9) & (f <= hi + 1e-9))
    if inside.size < 3 or bins.size < MIN_FLOOR_BINS:
        raise InvalidSignal(f"only {bins.size} spectral bins in the band for the noise floor "
                            f"(need {MIN_FLOOR_BINS}): use longer windows")
    scan = np.arange(max(inside[0] - 1, 1), min(inside[-1] + 2, f.size))
    gain = np.asarray(bandpass_gain(f, filter_fs_hz or fs_hz, band_hz, order))
    bin_hz, scan_hz = f[bins], f[scan]
    centre = float(np.mean(np.log(bin_hz)))
    design_bins = np.vander(np.log(bin_hz) - centre, FLOOR_DEGREE + 1)
    design_scan = np.vander(np.log(scan_hz) - centre, FLOOR_DEGREE + 1)
    lobe = np.abs(scan_hz[:, None] - bin_hz[None, :]) <= MAIN_LOBE_BINS / duration_s + 1e-9
    return _Grid(n=n, fs_hz=fs_hz, duration_s=duration_s, search_hz=(lo, hi), window=window,
                 nfft=nfft, density=2.0 / (fs_hz * float(np.sum(window**2))),
                 bin_index=bins, bin_hz=bin_hz, bin_gain2=gain[bins] ** 2,
                 scan_index=scan, scan_hz=scan_hz, scan_gain2=gain[scan] ** 2,
                 in_search=(scan_hz >= lo - 1e-9) & (scan_hz <= hi + 1e-9),
                 design_bins=design_bins, design_scan=design_scan, lobe=lobe,
                 tone_factor=float(np.sum(window) ** 2 / (n * np.sum(window**2))),
                 log_variance=_log_correlation_factor(window))


@dataclass(frozen=True)
class _Scan:
    """Batched result of :func:`_scan` (leading axis: the windows)."""

    statistic: np.ndarray    # (M,) log local p-value of the tested peak, 0 without a peak
    log_ratio: np.ndarray    # (M,) log spectrum over floor there, -inf without a peak
    peak: np.ndarray         # (M,) scan index of the tested peak, -1 without one
    coef: np.ndarray         # (M, d+1) the floor's fit (without the peak's lobe)
    cov: np.ndarray          # (M, d+1, d+1) its unscaled covariance
    weights: np.ndarray      # (M, B) floor bins used
    log_spectrum: np.ndarray  # (M, S) log of the gain-corrected spectrum on the scan
    coef_all: np.ndarray     # (M, d+1) the floor fitted to every bin of the band


def log_local_p(log_ratio, log_sigma) -> np.ndarray:
    """Log of the probability that noise alone stands ``exp(log_ratio)`` or more over a
    floor known to a log-error of ``log_sigma`` at one frequency: ``E[exp(-R e^{σε})]``,
    ``ε`` standard normal (a periodogram bin over its true PSD is exponential).
    Arguments broadcast."""
    a = -np.exp(np.asarray(log_ratio, dtype=float)[..., None]
                + np.asarray(log_sigma, dtype=float)[..., None] * _NODES)
    top = np.max(a, axis=-1)
    return top + np.log(np.exp(a - top[..., None]) @ _WEIGHTS)


def _fit(grid: _Grid, y: np.ndarray, w: np.ndarray,
         linear: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares of the log spectrum ``y`` on the floor's design, per row;
    rows flagged ``linear`` fit a straight power law instead (the quadratic term held
    at zero: its coefficient and covariance are 0)."""
    d = grid.design_bins
    a = np.einsum("bi,mb,bj->mij", d, w, d)
    r = np.einsum("bi,mb,mb->mi", d, w, np.where(w > 0, y, 0.0))
    if linear is not None and np.any(linear):
        # Replace the quadratic row and column by the identity and its right-hand side
        # by 0: the solution then has that coefficient 0 and the rest the linear fit.
        a = a.copy()
        r = r.copy()
        a[linear, 0, :] = 0.0
        a[linear, :, 0] = 0.0
        a[linear, 0, 0] = 1.0
        r[linear, 0] = 0.0
    cov = np.linalg.inv(a)
    if linear is not None and np.any(linear):
        cov[linear, 0, 0] = 0.0
    return np.einsum("mij,mj->mi", cov, r), cov


def _tone_floor_sigma(grid: _Grid, frequency_hz: np.ndarray) -> np.ndarray:
    """Standard deviation of the floor's log error at each frequency, for a tone there:
    the floor fitted without that tone's main lobe (a straight power law where that
    leaves the frequency beyond the floor's bins), as :func:`_scan` would judge it."""
    f = np.asarray(frequency_hz, dtype=float)
    idx = np.clip(np.searchsorted(grid.scan_hz, f), 0, grid.scan_hz.size - 1)
    weights = (~grid.lobe[idx]).astype(float)
    used = weights > 0
    linear = ((f < np.where(used, grid.bin_hz, np.inf).min(axis=1))
              | (f > np.where(used, grid.bin_hz, -np.inf).max(axis=1)))
    _, cov = _fit(grid, np.zeros_like(weights), weights, linear)
    d = np.vander(np.log(f) - float(np.mean(np.log(grid.bin_hz))), FLOOR_DEGREE + 1)
    return np.sqrt(np.maximum(grid.log_variance * np.einsum("mi,mij,mj->m", d, cov, d), 0.0))


#: A bin next to the excluded ones is the tremor's too when it stands above the floor by
#: more than noise does with probability :data:`WINDOW_FALSE_ALARM`: a periodogram bin of
#: noise over its PSD is exponential, ``P(E > q) = exp(-q)``, so ``q = -ln 0.05 = 3.0``.
SKIRT_RATIO = -math.log(WINDOW_FALSE_ALARM)
#: Harmonics of a detected tremor whose lobes are left out of the floor carried for
#: limits: a tremor is periodic, not sinusoidal, and its 2nd and 3rd harmonics are the
#: ones a 1-10 Hz band holds for a tremor of 3 Hz or more.
FLOOR_HARMONICS = (2, 3)


def _tremor_free_coef(grid: _Grid, x: np.ndarray, peak: int) -> np.ndarray:
    """The floor of one window with a detected tremor at scan point ``peak``, fitted
    without the bins the tremor's own power stands in: the main lobes (``± 2 / T``) of
    the tremor and of each harmonic (:data:`FLOOR_HARMONICS`) whose nearest bin stands
    more than :data:`SKIRT_RATIO` times above the floor fitted without the tremor's
    lobe (one that does not would only cost the fit its bins), and, bin by bin, each
    bin next to those left out that stands that high above the floor refitted without
    them (a real tremor's frequency and amplitude wander, and a strong one's taper
    leakage, reach beyond the main lobe).
    At least :data:`MIN_FLOOR_BINS` bins are kept (a harmonic or a step that would leave
    fewer is not taken); where the kept bins do not reach an end of the search band the
    floor is a straight power law, as for a candidate at an edge (step 3)."""
    spec = np.fft.rfft((x - x.mean()) * grid.window, n=grid.nfft)
    power = grid.density * np.abs(spec[grid.bin_index]) ** 2
    y = np.log(np.maximum(power / grid.bin_gain2, np.finfo(float).tiny))
    half_hz = MAIN_LOBE_BINS / grid.duration_s + 1e-9
    f0 = float(grid.scan_hz[peak])
    out = np.abs(grid.bin_hz - f0) <= half_hz

    def refit() -> tuple[np.ndarray, np.ndarray]:
        """The floor without the bins left out, and the bins standing above it."""
        kept = grid.bin_hz[~out]
        # Beyond the kept bins a straight power law, as for a candidate at an edge.
        linear = np.array([kept[0] > grid.search_hz[0] or kept[-1] < grid.search_hz[1]])
        coef = _fit(grid, y[None, :], (~out).astype(float)[None, :], linear)[0][0]
        return coef, y - (grid.design_bins @ coef + _EULER_GAMMA) > math.log(SKIRT_RATIO)

    _, above = refit()
    for k in FLOOR_HARMONICS:
        lobe = np.abs(grid.bin_hz - k * f0) <= half_hz
        nearest = int(np.argmin(np.abs(grid.bin_hz - k * f0)))
        if (lobe[nearest] and above[nearest]
                and np.count_nonzero(~(out | lobe)) >= MIN_FLOOR_BINS):
            out |= lobe
    while True:
        coef, above = refit()
        # The kept bins next to a left-out one.
        edge = ~out & (np.r_[out[1:], False] | np.r_[False, out[:-1]])
        grow = edge & above
        if not grow.any() or np.count_nonzero(~(out | grow)) < MIN_FLOOR_BINS:
            return coef
        out |= grow


def _scan(grid: _Grid, x: np.ndarray) -> _Scan:
    """The most significant local maximum of spectrum over floor, for each row of ``x``.

    The floor is first fitted to every bin of the band; the :data:`CANDIDATES` local
    maxima of the search band standing highest over it are the candidates. Each is then
    judged against the floor refitted without its own main lobe (a strong tone inflates
    the first fit near itself and would otherwise hide behind it), and the candidate with
    the smallest local p-value (:func:`log_local_p`) is the tested peak."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    spec = np.fft.rfft((x - x.mean(axis=1, keepdims=True)) * grid.window, n=grid.nfft, axis=1)
    power = grid.density * np.abs(spec) ** 2
    tiny = np.finfo(float).tiny
    y = np.log(np.maximum(power[:, grid.bin_index] / grid.bin_gain2, tiny))
    valid = (power[:, grid.bin_index] > 0).astype(float)
    log_spec = np.log(np.maximum(power[:, grid.scan_index] / grid.scan_gain2, tiny))
    m = x.shape[0]
    rows = np.arange(m)
    coef_all, _ = _fit(grid, y, valid)
    log_ratio = log_spec - (coef_all @ grid.design_scan.T + _EULER_GAMMA)
    interior = np.zeros_like(log_ratio, dtype=bool)
    interior[:, 1:-1] = ((log_ratio[:, 1:-1] > log_ratio[:, :-2])
                         & (log_ratio[:, 1:-1] >= log_ratio[:, 2:]))
    interior &= grid.in_search
    ranked = np.argsort(np.where(interior, -log_ratio, np.inf), axis=1)[:, :CANDIDATES]
    has = interior[rows[:, None], ranked]
    best_stat = np.full(m, np.inf)
    peak = np.full(m, -1)
    best_coef = np.zeros((m, grid.design_bins.shape[1]))
    best_cov = np.zeros((m, grid.design_bins.shape[1], grid.design_bins.shape[1]))
    best_w = valid.copy()
    best_ratio = np.full(m, -np.inf)
    for c in range(ranked.shape[1]):
        cand = ranked[:, c]
        weights = valid * ~grid.lobe[cand]
        enough = weights.sum(axis=1) >= MIN_FLOOR_BINS
        weights = np.where(enough[:, None], weights, valid)
        # A candidate whose lobe covers a band edge is judged against a floor
        # extrapolated beyond its bins: a straight power law there, whose prediction
        # error grows far less than the quadratic's.
        used = weights > 0
        f_c = grid.scan_hz[cand]
        lowest = np.where(used, grid.bin_hz, np.inf).min(axis=1)
        highest = np.where(used, grid.bin_hz, -np.inf).max(axis=1)
        linear = (f_c < lowest) | (f_c > highest)
        coef_c, cov_c = _fit(grid, y, weights, linear)
        d = grid.design_scan[cand]
        ratio_c = log_spec[rows, cand] - (np.einsum("mi,mi->m", d, coef_c) + _EULER_GAMMA)
        sigma_c = np.sqrt(np.maximum(grid.log_variance * np.einsum(
            "mi,mij,mj->m", d, cov_c, d), 0.0))
        stat_c = np.where(has[:, c], log_local_p(ratio_c, sigma_c), np.inf)
        better = stat_c < best_stat
        best_stat = np.where(better, stat_c, best_stat)
        peak = np.where(better, cand, peak)
        best_coef = np.where(better[:, None], coef_c, best_coef)
        best_cov = np.where(better[:, None, None], cov_c, best_cov)
        best_w = np.where(better[:, None], weights, best_w)
        best_ratio = np.where(better, ratio_c, best_ratio)
    none = peak < 0
    if np.any(none):
        coef0, cov0 = _fit(grid, y, valid)
        best_coef[none], best_cov[none], best_w[none] = coef0[none], cov0[none], valid[none]
    statistic = np.where(none, 0.0, best_stat)
    return _Scan(statistic=statistic, log_ratio=best_ratio, peak=peak, coef=best_coef,
                 cov=best_cov, weights=best_w, log_spectrum=log_spec, coef_all=coef_all)


# --------------------------------------------------------------------------- the null
def _stationary_noise(rng: np.random.Generator, m: int, n: int, fs_hz: float,
                      band_hz: tuple[float, float], order: int,
                      filter_fs_hz: float | None = None) -> np.ndarray:
    """``m`` windows of ``n`` samples at ``fs_hz`` of stationary Gaussian noise whose
    spectrum is the band-pass's own (white noise through the zero-phase filter designed
    for ``filter_fs_hz``, without its edge transients): white noise shaped in the
    frequency domain on a circle of at least four window lengths, of which one window is
    kept."""
    length = 1 << int(math.ceil(math.log2(4 * n)))
    f = np.fft.rfftfreq(length, 1.0 / fs_hz)
    shape = np.asarray(bandpass_gain(f, filter_fs_hz or fs_hz, band_hz, order))
    white = rng.standard_normal((m, length))
    return np.fft.irfft(np.fft.rfft(white, axis=1) * shape, n=length, axis=1)[:, :n]


@dataclass(frozen=True)
class NullDistribution:
    """The test statistic (the tested peak's log local p-value, :func:`log_local_p`) on
    noise alone, for one window shape: ``sorted_statistics`` ascending (most significant
    first; 0 where a noise window had no peak). Beyond its most significant
    :data:`TAIL_FROM` the survival is extrapolated as ``m · p`` (the smallest of ``m``
    nearly independent local p-values), ``m`` matched at that point."""

    sorted_statistics: np.ndarray
    tail_from: float

    def log_threshold(self, false_alarm: float = WINDOW_FALSE_ALARM) -> float:
        """The log local p-value that noise alone reaches with probability ``false_alarm``."""
        if not 0.0 < false_alarm < 1.0:
            raise InvalidSignal(f"false_alarm must be in (0, 1), got {false_alarm!r}")
        if false_alarm < TAIL_FROM:
            return self.tail_from + math.log(false_alarm / TAIL_FROM)
        return float(np.quantile(self.sorted_statistics, false_alarm))

    def p_value(self, statistic: float) -> float:
        """Probability that noise alone shows a tested peak at least this significant."""
        if statistic < self.tail_from:
            return float(TAIL_FROM * math.exp(statistic - self.tail_from))
        below = np.searchsorted(self.sorted_statistics, statistic, side="right")
        return float(min(1.0, max(below / self.sorted_statistics.size, TAIL_FROM)))


@lru_cache(maxsize=64)
def null_distribution(n: int, fs_hz: float, band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                      order: int = DEFAULT_ORDER,
                      search_hz: tuple[float, float] | None = None) -> NullDistribution:
    """The test of :func:`detect_tone` run on :data:`NULL_DRAWS` windows of ``n`` samples
    of noise at ``fs_hz`` (module doc, step 4); ``search_hz`` defaults to the band one
    resolution cell inside each edge.

    Above :data:`NULL_RATE_HZ` the noise is drawn at that rate instead, for the same
    window length and with the filter of ``fs_hz``: the band-passed noise has no power
    left there to alias (a 10 Hz edge of order 4, run both ways, passes 1e-8 of the
    power at 32 Hz), and the Hann periodogram on the band's frequencies is then the same
    Riemann sum of the same taper, so the statistic's law is the same at a fraction of
    the cost.
    """
    if search_hz is None:
        cell = fs_hz / n
        search_hz = (band_hz[0] + cell, band_hz[1] - cell)
    n_null, fs_null = n, float(fs_hz)
    if fs_hz > NULL_RATE_HZ:
        n_null = max(int(round(n * NULL_RATE_HZ / fs_hz)), 8)
        fs_null = n_null * float(fs_hz) / n
    grid = _grid(n_null, fs_null, tuple(band_hz), int(order), tuple(search_hz), float(fs_hz))
    rng = np.random.default_rng(NULL_SEED)
    batch = max(1, min(2000, 2_000_000 // max(n_null, 1)))
    stats_ = []
    for start in range(0, NULL_DRAWS, batch):
        x = _stationary_noise(rng, min(batch, NULL_DRAWS - start), n_null, fs_null, band_hz,
                              order, float(fs_hz))
        stats_.append(_scan(grid, x).statistic)
    z = np.sort(np.concatenate(stats_))
    return NullDistribution(sorted_statistics=z, tail_from=float(np.quantile(z, TAIL_FROM)))


#: Floors known to a log-error up to this are tabulated; a larger error (a floor fitted
#: from a handful of bins far from the peak) is treated as this one.
MAX_LOG_SIGMA = 4.0
_SIGMA_GRID = np.linspace(0.0, MAX_LOG_SIGMA, 101)
_LOG_MU_GRID = np.linspace(-8.0, 14.0, 221)


@lru_cache(maxsize=32)
def _threshold_curve(log_threshold: float) -> np.ndarray:
    """log of the ratio over the floor at which the local p-value reaches
    ``exp(log_threshold)``, on :data:`_SIGMA_GRID` (bisection in log ratio)."""
    lo, hi = np.full(_SIGMA_GRID.shape, -10.0), np.full(_SIGMA_GRID.shape, 40.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        above = log_local_p(mid, _SIGMA_GRID) > log_threshold
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    return hi


def threshold_ratio(log_threshold: float, log_sigma) -> np.ndarray:
    """The ratio over the floor at which a peak's local p-value (:func:`log_local_p`)
    reaches ``exp(log_threshold)``, for a floor of log-error ``log_sigma``."""
    sigma = np.clip(np.asarray(log_sigma, dtype=float), 0.0, MAX_LOG_SIGMA)
    return np.exp(np.interp(sigma, _SIGMA_GRID, _threshold_curve(float(log_threshold))))


def _probability_at(mu: np.ndarray, threshold: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``P(|Z + m|² >= threshold · e^{σε})`` for ``|m|² = mu`` (step 5)."""
    x = 2.0 * threshold[..., None] * np.exp(sigma[..., None] * _POWER_NODES)
    return np.asarray(stats.ncx2.sf(x, 2, 2.0 * mu[..., None]) @ _POWER_WEIGHTS)


@lru_cache(maxsize=32)
def _probability_table(log_threshold: float) -> np.ndarray:
    """Detection probability on (:data:`_LOG_MU_GRID`, :data:`_SIGMA_GRID`), each floor
    error with its own threshold."""
    z = np.exp(_threshold_curve(log_threshold))
    shape = (_LOG_MU_GRID.size, _SIGMA_GRID.size)
    mu = np.broadcast_to(np.exp(_LOG_MU_GRID)[:, None], shape)
    return _probability_at(mu, np.broadcast_to(z, shape), np.broadcast_to(_SIGMA_GRID, shape))


def detection_probability(peak_to_peak_mm, floor_mm2_per_hz, log_sigma, duration_s: float,
                          log_threshold: float, tone_factor: float = 2.0 / 3.0) -> np.ndarray:
    """Probability that a tone of ``peak_to_peak_mm`` over a floor of ``floor_mm2_per_hz``
    (known to a log-error of ``log_sigma``) passes a window's test of level
    ``exp(log_threshold)`` (:meth:`NullDistribution.log_threshold`) in a window of
    ``duration_s`` (module doc, step 5; tabulated, bilinear in log tone power and floor
    error). Array arguments broadcast."""
    pp, floor, sigma = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (
        peak_to_peak_mm, floor_mm2_per_hz, log_sigma)))
    mu = (0.5 * pp) ** 2 * duration_s * tone_factor / (2.0 * floor)
    table = _probability_table(float(log_threshold))
    u = (np.log(np.maximum(mu, 1e-300)) - _LOG_MU_GRID[0]) / (_LOG_MU_GRID[1] - _LOG_MU_GRID[0])
    v = np.clip(sigma, 0.0, MAX_LOG_SIGMA) / (_SIGMA_GRID[1] - _SIGMA_GRID[0])
    u = np.clip(u, 0.0, _LOG_MU_GRID.size - 1.000001)
    v = np.clip(v, 0.0, _SIGMA_GRID.size - 1.000001)
    i, j = u.astype(int), v.astype(int)
    du, dv = u - i, v - j
    return ((1 - du) * (1 - dv) * table[i, j] + du * (1 - dv) * table[i + 1, j]
            + (1 - du) * dv * table[i, j + 1] + du * dv * table[i + 1, j + 1])


@lru_cache(maxsize=32)
def _tone_power_curve(log_threshold: float, probability: float) -> np.ndarray:
    """log tone power over the floor detected with ``probability``, on :data:`_SIGMA_GRID`."""
    table = _probability_table(log_threshold)
    out = np.empty(_SIGMA_GRID.size)
    for j in range(_SIGMA_GRID.size):
        column = np.maximum.accumulate(table[:, j]) + np.arange(_LOG_MU_GRID.size) * 1e-12
        out[j] = np.interp(probability, column, _LOG_MU_GRID)
    return out


def tone_power_for_probability(log_threshold: float, log_sigma,
                               probability: float = DETECTION_PROBABILITY) -> np.ndarray:
    """The tone's power over the floor, ``|m|²`` (step 5), that a window's test of level
    ``exp(log_threshold)`` detects with ``probability`` over a floor of log-error
    ``log_sigma``."""
    sigma = np.clip(np.asarray(log_sigma, dtype=float), 0.0, MAX_LOG_SIGMA)
    return np.exp(np.interp(sigma, _SIGMA_GRID,
                            _tone_power_curve(float(log_threshold), float(probability))))


def peak_to_peak_for_tone_power(mu, floor_mm2_per_hz, duration_s: float,
                                tone_factor: float = 2.0 / 3.0) -> np.ndarray:
    """The peak-to-peak (mm) of a tone whose power over the floor is ``mu`` (step 5)."""
    return 2.0 * np.sqrt(2.0 * np.asarray(mu) * np.asarray(floor_mm2_per_hz)
                         / (duration_s * tone_factor))


# --------------------------------------------------------------------------- one window
def _floor_grid_hz(search_hz: tuple[float, float]) -> np.ndarray:
    lo, hi = search_hz
    start = math.ceil(lo / FLOOR_GRID_STEP_HZ - 1e-9) * FLOOR_GRID_STEP_HZ
    grid = np.arange(start, hi + 1e-9, FLOOR_GRID_STEP_HZ)
    return np.unique(np.concatenate(([lo], grid, [hi])))


def detect_tone(filtered_mm: np.ndarray, fs_hz: float, search_hz: tuple[float, float],
                band_hz: tuple[float, float] = DEFAULT_BAND_HZ, order: int = DEFAULT_ORDER,
                false_alarm: float = WINDOW_FALSE_ALARM) -> Detection:
    """Test the window's most significant peak against its own noise floor (module doc).

    Parameters
    ----------
    filtered_mm : ndarray, shape (N,)
        The band-passed, trimmed window, mm (not gain-corrected).
    fs_hz : float
        Sample rate, Hz.
    search_hz : (float, float)
        The band the peak is searched in, Hz (the resolvable band).
    band_hz, order
        The band-pass that produced ``filtered_mm`` (its gain is divided out).
    false_alarm : float
        Probability that noise alone passes the test.

    Returns a :class:`Detection`; ``has_peak`` is False when the search band holds no
    local maximum of spectrum over floor (the result then carries the floor and the
    detection limit, at the search band's centre).

    Raises
    ------
    InvalidSignal
        Fewer than :data:`MIN_FLOOR_BINS` Fourier bins in the band for the floor.
    """
    x = np.asarray(filtered_mm, dtype=float)
    fs = float(fs_hz)
    search = (float(search_hz[0]), float(search_hz[1]))
    band = (float(band_hz[0]), float(band_hz[1]))
    grid = _grid(x.size, fs, band, int(order), search)
    null = null_distribution(x.size, fs, band, int(order), search)
    log_threshold = null.log_threshold(false_alarm)
    result = _scan(grid, x[None, :])
    peak = int(result.peak[0])
    coef, cov = result.coef[0], result.cov[0]
    centre = float(np.mean(np.log(grid.bin_hz)))

    def floor_and_sigma(freq_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = np.vander(np.log(freq_hz) - centre, FLOOR_DEGREE + 1)
        var = grid.log_variance * np.einsum("ij,jk,ik->i", d, cov, d)
        return np.exp(d @ coef + _EULER_GAMMA), np.sqrt(np.maximum(var, 0.0))

    grid_hz = _floor_grid_hz(search)
    detected = peak >= 0 and float(result.statistic[0]) <= log_threshold
    # The floor carried for limits: without a detected peak the fit to every bin (the
    # fit without the most significant bump's lobe reads noise 30 % low, a selection
    # bias: tests/analysis/test_detection.py); with one, the fit without the bins the
    # detected tremor's own power stands in (:func:`_tremor_free_coef`).
    # Its error is the one a test of a tone there would have (the floor refitted
    # without that tone's lobe).
    carried = _tremor_free_coef(grid, x, peak) if detected else result.coef_all[0]
    d_grid = np.vander(np.log(grid_hz) - centre, FLOOR_DEGREE + 1)
    floors = np.exp(d_grid @ carried + _EULER_GAMMA)
    sigmas = _tone_floor_sigma(grid, grid_hz)
    limits = peak_to_peak_for_tone_power(tone_power_for_probability(log_threshold, sigmas),
                                         floors, grid.duration_s, grid.tone_factor)
    tested_hz = float(grid.scan_hz[peak]) if peak >= 0 else 0.5 * (search[0] + search[1])
    floor_at, sigma_at = floor_and_sigma(np.array([tested_hz]))
    log_ratio = float(result.log_ratio[0])
    return Detection(
        frequency_hz=tested_hz,
        peak_over_floor_db=10.0 * log_ratio / math.log(10.0) if peak >= 0 else -math.inf,
        threshold_db=10.0 * math.log10(float(threshold_ratio(log_threshold, sigma_at)[0])),
        floor_mm2_per_hz=float(floor_at[0]),
        detection_limit_mm=float(np.max(limits)),
        n_floor_bins=int(np.count_nonzero(result.weights[0])),
        p_value=null.p_value(float(result.statistic[0])) if peak >= 0 else 1.0,
        floor_grid_hz=tuple(float(v) for v in grid_hz),
        floor_grid_mm2_per_hz=tuple(float(v) for v in floors),
        floor_grid_log_sigma=tuple(float(v) for v in sigmas),
        log_threshold=log_threshold,
        log_threshold_strict=null.log_threshold(STRICT_FALSE_ALARM),
        duration_s=grid.duration_s,
        tone_factor=grid.tone_factor,
        has_peak=peak >= 0,
        detected_at_level=detected,
        floor_coef=tuple(float(v) for v in carried),
        floor_centre=centre,
    )


def significant_peaks_hz(filtered_mm: np.ndarray, fs_hz: float, search_hz: tuple[float, float],
                         band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                         order: int = DEFAULT_ORDER,
                         false_alarm: float = WINDOW_FALSE_ALARM) -> list[float]:
    """Every local maximum of spectrum over floor in the search band whose local p-value
    passes the window's threshold, against the floor fitted without the most significant
    peak's lobe (used to tell a harmonic from its fundamental), Hz."""
    x = np.asarray(filtered_mm, dtype=float)
    fs = float(fs_hz)
    search = (float(search_hz[0]), float(search_hz[1]))
    band = (float(band_hz[0]), float(band_hz[1]))
    grid = _grid(x.size, fs, band, int(order), search)
    log_threshold = null_distribution(x.size, fs, band, int(order), search).log_threshold(
        false_alarm)
    result = _scan(grid, x[None, :])
    log_ratio = result.log_spectrum[0] - (result.coef[0] @ grid.design_scan.T + _EULER_GAMMA)
    sigma = np.sqrt(np.maximum(grid.log_variance * np.einsum(
        "si,ij,sj->s", grid.design_scan, result.cov[0], grid.design_scan), 0.0))
    k = np.arange(1, log_ratio.size - 1)
    peaks = k[(log_ratio[k] > log_ratio[k - 1]) & (log_ratio[k] >= log_ratio[k + 1])
              & grid.in_search[k] & (log_local_p(log_ratio[k], sigma[k]) <= log_threshold)]
    return [float(grid.scan_hz[i]) for i in peaks]
