"""One analysis window through the whole spectral chain: THE function every method calls.

POFF, the Kinect baseline and the accelerometer ground truth each produce a raw
(un-filtered), uniformly sampled displacement for a window and hand it to
:func:`analyse_window`, which applies the thesis's steps in one place:

1. zero-phase Butterworth band-pass (default 1-10 Hz, order 4, SOS);
2. drop ``trim_s`` (1 s) at each end, where the filter transients are;
3. the window's most significant peak against its own noise floor
   (:func:`~app.analysis.detection.detect_tone`): detected or not, and the smallest
   tremor the window could have shown; a window without a peak in the search band (one
   resolution cell, 1/T, inside the band's edges, T the analysed seconds:
   :func:`~app.analysis.spectra.resolvable_band_hz`) is refused with its limit;
4. Burg AR PSD (MATLAB ``pburg`` compatible) and the least-squares sinusoid fit (the
   Cramér-Rao-efficient second estimator), each refining the tested peak (Burg: its
   local maximum nearest the peak; the fit: started there); an estimate that ends on a
   bound of the search band is refused (its optimum lies outside the band);
5. the dominant frequency from the default estimator; peak-to-peak (twice the
   fitted sinusoid amplitude) corrected for the band-pass gain there
   (:mod:`app.analysis.amplitude`); the spectral SNR of the peak
   (the Burg model's PSD integrated exactly, independent of ``nfft``);
6. ``rms_mm`` (:func:`band_power_mm2`): the Burg model's power in the band, scaled to
   the window's power and corrected for the gain; the PSD served
   (:func:`displacement_psd`): a multitaper estimate of the displacement's density
   before the band-pass, the filter's response divided out, the band's edges masked.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING, Literal

import numpy as np

from app.analysis.amplitude import (
    amplitude_metrics,
    expected_exposure_response,
    exposure_response,
    mean_sinc,
)
from app.analysis.detection import Detection, NoTremorPeak, detect_tone
from app.analysis.errors import InvalidSignal
from app.analysis.filters import (
    DEFAULT_BAND_HZ,
    DEFAULT_ORDER,
    bandpass,
    bandpass_gain,
    trim_edges,
    validate_band,
    validate_fs,
)
from app.analysis.lazy_module import lazy_module
from app.analysis.spectra import (
    DEFAULT_BURG_ORDER,
    DEFAULT_NFFT,
    ArModel,
    SinusoidFit,
    burg_model,
    lsq_sinusoid,
    on_bound,
    peak_frequency_hz,
    resolvable_band_hz,
    spectral_snr_db,
)

if TYPE_CHECKING:
    from scipy import signal
else:
    signal = lazy_module("scipy.signal")

__all__ = ["DEFAULT_ESTIMATOR", "MIN_TRIMMED_SAMPLES", "PSD_STEP_HZ", "DisplacementPsd",
           "WindowMetrics", "analyse_window", "band_power_mm2", "displacement_psd",
           "undo_expected_exposure", "undo_exposure"]

Estimator = Literal["lsq", "burg"]

#: Chosen by ``bench/spectra.py`` (frequency MAE on 2 s windows; see docs/benchmarks.md).
DEFAULT_ESTIMATOR: Estimator = "lsq"
#: Width of the served PSD's bins, Hz: one grid for every method (30 Hz Kinect clock,
#: 200 Hz accelerometer), fine enough that a reader's linear integral over the band
#: stays within a few per cent of the exact band power where the filter's skirt makes
#: the density steep at the 1 Hz edge, and 1 and 10 Hz fall on bin centres.
PSD_STEP_HZ = 1.0 / 32.0
#: Fewest samples left after trimming (also at least ``2 * burg_order``).
MIN_TRIMMED_SAMPLES = 16


@dataclass(frozen=True)
class WindowMetrics:
    """Spectral and amplitude results of one window.

    Frequencies in Hz; amplitudes in the input's unit (mm). ``psd_power`` is the
    displacement PSD served for the window (mm²/Hz, :func:`displacement_psd`) at the bin
    centres ``psd_frequency_hz`` (steps of :data:`PSD_STEP_HZ`). ``filtered`` is the
    band-passed, trimmed displacement (mm, not gain-corrected); its first sample is
    ``trimmed_time_offset_s`` after the first input sample. ``burg_frequency_hz`` or
    ``lsq_frequency_hz`` is None when that estimator (not the default one) found no peak
    inside the search band. ``detection`` is the most significant peak against the window's
    noise floor (:func:`~app.analysis.detection.detect_tone`; always set by
    :func:`analyse_window`).
    """

    dominant_frequency_hz: float
    burg_frequency_hz: float | None
    lsq_frequency_hz: float | None
    peak_to_peak_mm: float
    rms_mm: float
    snr_db: float
    psd_frequency_hz: np.ndarray
    psd_power: np.ndarray
    filtered: np.ndarray
    trimmed_time_offset_s: float
    estimator: Estimator = DEFAULT_ESTIMATOR
    burg_order: int = DEFAULT_BURG_ORDER
    fs_hz: float = float("nan")
    band_gain: float = float("nan")
    detection: Detection | None = None


@dataclass(frozen=True)
class DisplacementPsd:
    """A window's served PSD (:func:`displacement_psd`): ``power_mm2_hz`` at the bin
    centres ``frequency_hz`` (the resolvable band, edges masked)."""

    frequency_hz: np.ndarray
    power_mm2_hz: np.ndarray


#: Time-half-bandwidth and number of Slepian tapers of the served PSD: NW = 1.5 gives a
#: resolution of ± 0.75 Hz on a 2 s window and two tapers with almost no leakage; on
#: synthetic white and f^-2 noise (tests/analysis/test_window_metrics.py) its mean is
#: within 10 % of the true density over 1.5-9.5 Hz, where NW = 2 (three tapers) reads
#: f^-2 noise 16 % low at 1.5 Hz.
PSD_TAPER_NW = 1.5
PSD_TAPERS = 2
#: Frequency points of the fine grid the filter's response is integrated on.
_RESPONSE_POINTS = 8192


@lru_cache(maxsize=32)
def _psd_design(n: int, fs_hz: float, band_hz: tuple[float, float], order: int,
                step_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For an ``n``-sample window: the served grid, the tapers, the DFT matrix on the
    grid and the estimator's expected reading there for noise of unit one-sided density
    before the band-pass (what it divides by)."""
    tapers = np.atleast_2d(signal.windows.dpss(n, PSD_TAPER_NW, PSD_TAPERS))
    tapers = tapers / np.sqrt(np.sum(tapers**2, axis=1, keepdims=True))
    k = np.arange(int(math.floor(0.5 * fs_hz / step_hz + 1e-9)) + 1)
    f = k * step_hz
    lo, hi = resolvable_band_hz(band_hz, n / fs_hz)
    f = f[(f >= lo - 1e-9) & (f <= hi + 1e-9)]
    # Autocovariance of unit-density noise through the zero-phase filter (gain G, power
    # G²), lag m samples: r(m) = ∫_0^{fs/2} G(ν)² cos(2πνm/fs) dν.
    nu = np.linspace(0.0, 0.5 * fs_hz, _RESPONSE_POINTS)
    g2 = np.asarray(bandpass_gain(nu, fs_hz, band_hz, order)) ** 2
    lags = np.arange(n)
    r = np.trapezoid(g2[:, None] * np.cos(2 * np.pi * np.outer(nu, lags) / fs_hz), nu, axis=0)
    # Expected multitaper reading (2/fs) mean_t Σ_m c_t(m) r(m) e^{-2πifm/fs}, c_t the
    # taper's autocorrelation (unit energy).
    c = np.mean([np.correlate(t, t, mode="full")[n - 1:] for t in tapers], axis=0)
    weight = c * r * np.where(lags == 0, 1.0, 2.0)
    expected = (2.0 / fs_hz) * (np.cos(2 * np.pi * np.outer(f, lags) / fs_hz) @ weight)
    dft = np.exp(-2j * np.pi * np.outer(f, lags) / fs_hz)
    return f, tapers, dft, expected


def displacement_psd(filtered_mm: np.ndarray, fs_hz: float,
                     band_hz: tuple[float, float] = DEFAULT_BAND_HZ, order: int = DEFAULT_ORDER,
                     step_hz: float = PSD_STEP_HZ) -> DisplacementPsd:
    """The one-sided PSD of the displacement before the band-pass, mm²/Hz, from a
    band-passed, trimmed window of T seconds, on the bins of ``step_hz`` inside the
    resolvable band (one resolution cell, 1/T, inside the band's edges:
    :func:`~app.analysis.spectra.resolvable_band_hz`).

    1. Multitaper periodogram of the window (:data:`PSD_TAPERS` Slepian tapers of
       time-half-bandwidth :data:`PSD_TAPER_NW`, mean removed, unit²/Hz).
    2. Divided, frequency by frequency, by what that estimator reads on average for
       noise of unit density before the filter: the band-pass's power gain smoothed by
       the tapers' spectral window (from the filter's autocovariance and the tapers'
       autocorrelation, exact). Where the true density is locally flat the result is
       unbiased; the tapers' ± NW/T smoothing is the only bias left.
    3. The band's edges are masked: within a resolution cell of them the smoothing
       reaches where the filter has removed most of the motion, and dividing by its
       small gain there would amplify the skirt of slow motion below the band.

    A tone reads its power ``A² / 2`` integrated over its ± NW/T lobe. Burg's model and
    the least-squares fit stay for the peak's frequency and ``rms_mm``
    (:func:`band_power_mm2`): they resolve a tone far finer than this estimate, but
    their density is no estimate of the signal's.
    """
    x = np.asarray(filtered_mm, dtype=float)
    f, tapers, dft, expected = _psd_design(x.size, float(fs_hz), tuple(band_hz), int(order),
                                           float(step_hz))
    spectra = (x - x.mean())[None, :] * tapers
    power = (2.0 / float(fs_hz)) * np.mean(np.abs(spectra @ dft.T) ** 2, axis=0)
    return DisplacementPsd(frequency_hz=f, power_mm2_hz=power / expected)


def band_power_mm2(model: ArModel, filtered_mm: np.ndarray, band_gain: float,
                   band_hz: tuple[float, float] = DEFAULT_BAND_HZ) -> float:
    """The window's power in the band, mm² (the square of ``rms_mm``).

    The Burg model's power between the band's edges, integrated exactly
    (:meth:`ArModel.band_power`), the model scaled so that its integral over 0..fs/2 is
    the window's power ``mean(x²)`` (Parseval: Burg's model only approximates the
    data's power, and on a clean, oversampled tone badly), divided by ``band_gain²``,
    the band-pass gain at the dominant frequency squared, as ``peak_to_peak_mm`` is
    (:mod:`app.analysis.amplitude`). Motion the filter's skirts let through below and
    above the band (slow voluntary motion under 1 Hz) is not counted. A pure tone of
    peak amplitude ``A`` in the band reads ``A² / 2``.
    """
    f_hz, density = model.psd_bins(PSD_STEP_HZ)
    edges = np.clip(np.concatenate((f_hz - 0.5 * PSD_STEP_HZ, [f_hz[-1] + 0.5 * PSD_STEP_HZ])),
                    0.0, 0.5 * model.fs_hz)
    model_power = float(np.sum(density * np.diff(edges)))
    x = np.asarray(filtered_mm, dtype=float)
    scale = float(np.mean(x * x)) / model_power if model_power > 0 else 0.0
    return scale / float(band_gain) ** 2 * model.band_power(*band_hz)


def analyse_window(
    x_mm: np.ndarray,
    fs_hz: float,
    *,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    trim_s: float = 1.0,
    order: int = DEFAULT_ORDER,
    burg_order: int = DEFAULT_BURG_ORDER,
    nfft: int = DEFAULT_NFFT,
    default_estimator: Estimator = DEFAULT_ESTIMATOR,
    prefiltered: bool = False,
) -> WindowMetrics:
    """Frequency and amplitude of the tremor in one window of raw displacement.

    Parameters
    ----------
    x_mm : ndarray, shape (N,)
        Raw (not yet filtered) displacement of one window, mm, uniformly sampled at
        ``fs_hz`` (resample uneven frames to uniform time first). Its mean and slow
        drift are removed by the band-pass.
    fs_hz : float
        Sample rate, Hz.
    band_hz : (float, float)
        Tremor band, Hz (``0 < low < high < fs/2``).
    trim_s : float
        Seconds dropped at each end after filtering.
    order : int
        Butterworth order (``scipy.signal.butter``'s N).
    burg_order : int
        AR order of the Burg PSD.
    nfft : int
        FFT length of the PSD (>= 256).
    default_estimator : "lsq" or "burg"
        Which frequency becomes ``dominant_frequency_hz`` (and drives the amplitude
        and the SNR).
    prefiltered : bool
        True when ``x_mm`` was cut out of a longer record already band-passed by
        :func:`~app.analysis.filters.bandpass` with the same ``band_hz`` and ``order``
        (the accelerometer chain does this to keep filter transients out of its
        windows): the band-pass is then not applied again, but the amplitude is still
        corrected for its gain, and ``trim_s`` still applies (pass 0 to keep all).

    Raises
    ------
    InvalidSignal
        NaN/inf samples, a window too short after trimming, a bad rate, band or
        estimator, a window with no motion in the band, or one too short to estimate
        its noise floor.
    NoTremorPeak
        (an :class:`InvalidSignal`) The default estimator found no peak inside the
        resolvable band (the spectrum only rises towards an edge, or the fit ran onto a
        bound); it carries the window's detection limit.
    """
    if default_estimator not in ("lsq", "burg"):
        raise InvalidSignal(f"default_estimator must be 'lsq' or 'burg', got {default_estimator!r}")
    fs = validate_fs(fs_hz)
    band = validate_band(band_hz, fs)
    x = np.asarray(x_mm, dtype=float)
    if x.ndim != 1:
        raise InvalidSignal(f"window must be one-dimensional, got shape {x.shape}")
    n_bad = int(np.count_nonzero(~np.isfinite(x)))
    if n_bad:
        raise InvalidSignal(
            f"window has {n_bad} of {x.size} samples NaN or inf; fill or drop them before analysis"
        )
    if not math.isfinite(float(trim_s)) or trim_s < 0:
        raise InvalidSignal(f"trim_s must be >= 0 s, got {trim_s!r}")
    n_trim = int(round(float(trim_s) * fs))
    n_needed = max(MIN_TRIMMED_SAMPLES, 2 * int(burg_order))
    if x.size - 2 * n_trim < n_needed:
        raise InvalidSignal(
            f"window of {x.size} samples ({x.size / fs:.3g} s at {fs:g} Hz) leaves "
            f"{max(x.size - 2 * n_trim, 0)} after trimming {trim_s:g} s at each end; "
            f"at least {n_needed} are needed (Burg order {burg_order})"
        )

    filtered = trim_edges(x if prefiltered else bandpass(x, fs, band, order), fs, trim_s)
    scale = float(np.max(np.abs(filtered)))
    if not scale > 1e-12 * max(float(np.max(np.abs(x))), 1e-300):
        raise InvalidSignal("window shows no motion in the band: the band-passed signal is zero")

    search = resolvable_band_hz(band, filtered.size / fs)
    served = displacement_psd(filtered, fs, band, order)
    # The most significant peak (over its own floor) is the one tested, and the one the
    # estimators refine: not the largest displacement, which over a floor falling with
    # frequency is often a noise bump near the band's low edge.
    detection = detect_tone(filtered, fs, search, band, order)
    if not detection.has_peak:
        raise NoTremorPeak("the spectrum has no peak inside the search band "
                           f"({search[0]:.2f}-{search[1]:.2f} Hz)", detection,
                           (served.frequency_hz, served.power_mm2_hz))
    model = burg_model(filtered, fs, burg_order)
    psd_f, psd_p = model.psd_grid(nfft)
    # Each estimator may find no peak inside the search band (its spectrum only rises
    # towards an edge); the second one then reports none, the default one refuses the window.
    problems: dict[str, InvalidSignal] = {}
    try:
        burg_peak = peak_frequency_hz(psd_f, psd_p, search, near_hz=detection.frequency_hz)
        if on_bound(burg_peak, search):
            raise InvalidSignal(f"the Burg peak lies on the search bound ({burg_peak:.2f} Hz of "
                                f"{search[0]:.2f}-{search[1]:.2f} Hz): no peak inside")
        burg_f: float | None = burg_peak
    except InvalidSignal as exc:
        burg_f, problems["burg"] = None, exc
    try:
        fit: SinusoidFit | None = lsq_sinusoid(filtered, fs, search,
                                               start_hz=detection.frequency_hz)
    except InvalidSignal as exc:
        fit, problems["lsq"] = None, exc
    if default_estimator in problems:
        raise NoTremorPeak(str(problems[default_estimator]), detection,
                           (served.frequency_hz, served.power_mm2_hz))
    # The default estimator found its peak (else its problem was raised just above).
    dominant = fit.frequency_hz if default_estimator == "lsq" and fit is not None else burg_f
    assert dominant is not None
    amp = amplitude_metrics(filtered, fs, dominant, band, order)
    # Integrated over the analytic AR PSD, not the nfft grid (which is for display).
    snr = spectral_snr_db(model, dominant, band)
    return WindowMetrics(
        dominant_frequency_hz=float(dominant),
        burg_frequency_hz=None if burg_f is None else float(burg_f),
        lsq_frequency_hz=None if fit is None else float(fit.frequency_hz),
        peak_to_peak_mm=amp.peak_to_peak_mm,
        rms_mm=math.sqrt(band_power_mm2(model, filtered, amp.band_gain, band)),
        snr_db=float(snr),
        psd_frequency_hz=served.frequency_hz,
        psd_power=served.power_mm2_hz,
        filtered=filtered,
        trimmed_time_offset_s=n_trim / fs,
        estimator=default_estimator,
        burg_order=int(burg_order),
        fs_hz=fs,
        band_gain=amp.band_gain,
        detection=detection,
    )


def _divide_response(m: WindowMetrics, gain: float, psd_gain: np.ndarray) -> WindowMetrics:
    return replace(m, peak_to_peak_mm=m.peak_to_peak_mm / gain, rms_mm=m.rms_mm / gain,
                   psd_power=np.asarray(m.psd_power, float) / psd_gain)


def undo_exposure(m: WindowMetrics, exposure_s: float) -> WindowMetrics:
    """A window's metrics with a stated frame exposure ``exposure_s`` undone: a frame
    shows the motion's mean over its exposure, ``sinc(f T)`` of a sinusoid at ``f``
    (:func:`~app.analysis.amplitude.exposure_response`), so the peak-to-peak and the RMS
    are divided by it at the dominant frequency and the PSD by its square at each
    frequency. ``filtered`` stays what the frames show."""
    if exposure_s <= 0:
        return m
    gain = exposure_response(m.dominant_frequency_hz, exposure_s)
    return _divide_response(m, gain,
                            np.sinc(np.asarray(m.psd_frequency_hz, float) * exposure_s) ** 2)


def undo_expected_exposure(m: WindowMetrics, exposure_max_s: float) -> WindowMetrics:
    """A window's metrics divided as :func:`undo_exposure` does, by the exposure's
    response averaged over an exposure uniform on ``[0, exposure_max_s]``
    (:func:`~app.analysis.amplitude.expected_exposure_response`; its square for the PSD):
    the recording does not state its exposure, and a frame can have been exposed for
    anything up to its frame interval."""
    if not (exposure_max_s > 0 and math.isfinite(exposure_max_s)):
        return m
    gain = expected_exposure_response(m.dominant_frequency_hz, exposure_max_s)
    f = np.asarray(m.psd_frequency_hz, float)
    return _divide_response(m, gain, mean_sinc(f * exposure_max_s) ** 2)
