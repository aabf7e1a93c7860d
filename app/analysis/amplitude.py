"""Tremor amplitude of a band-passed, trimmed displacement window.

Definitions (all in the displacement's unit, mm in this project)
----------------------------------------------------------------
``peak_to_peak_mm``
    The clinical amplitude: the peak-to-peak excursion of the dominant oscillation,
    sinusoid-equivalent. Twice the amplitude ``sqrt(b² + c²)`` of the linear
    least-squares fit ``offset + b cos(2πft) + c sin(2πft)`` at the dominant frequency
    ``f``, divided by the zero-phase band-pass gain ``|H(f)|²``
    (:func:`app.analysis.filters.bandpass_gain`), so that a pure tone of peak amplitude
    ``A`` at any frequency inside the band reads ``2 A``. Unlike ``max - min`` it is
    barely inflated by broadband noise (noise adds only its share at ``f``). When ``f``
    is the LSQ estimator's frequency the fit is that estimator's own.

The window's ``rms_mm`` (:func:`app.analysis.window_metrics.band_power_mm2`) is the
square root of the Burg model's power in the band, scaled to the window's power and
corrected by the same gain. Dividing by the gain at the dominant
frequency treats the window as dominated by that oscillation, which is what the
usable-window quality gate checks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.analysis.errors import InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ, DEFAULT_ORDER, bandpass_gain
from app.analysis.spectra import fixed_frequency_fit

__all__ = ["AmplitudeInterval", "AmplitudeMetrics", "amplitude_metrics", "exposure_correction_sd",
           "exposure_response", "expected_exposure_response", "mean_sinc", "measurement_sd",
           "median_interval", "poff_scale_sd", "single_interval"]

#: Below this band-pass gain the correction would amplify noise more than tenfold.
MIN_GAIN = 0.1


@dataclass(frozen=True)
class AmplitudeMetrics:
    """``peak_to_peak_mm`` as defined in the module doc; ``band_gain`` is the zero-phase
    band-pass amplitude gain at the dominant frequency (dimensionless)."""

    peak_to_peak_mm: float
    band_gain: float


def amplitude_metrics(
    filtered_mm: np.ndarray,
    fs_hz: float,
    frequency_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
) -> AmplitudeMetrics:
    """Peak-to-peak of a band-passed, trimmed window and the gain behind it (module doc).

    Parameters
    ----------
    filtered_mm : ndarray, shape (N,)
        The window after :func:`~app.analysis.filters.bandpass` (same ``band_hz`` and
        ``order``) and :func:`~app.analysis.filters.trim_edges`, mm.
    fs_hz : float
        Sample rate, Hz.
    frequency_hz : float
        The dominant frequency found in the window, Hz.
    """
    x = np.asarray(filtered_mm, dtype=float)
    if x.ndim != 1 or x.size < 4:
        raise InvalidSignal(f"amplitude needs a 1-D window of >= 4 samples, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InvalidSignal("amplitude window has non-finite samples (NaN or inf)")
    gain = float(bandpass_gain(frequency_hz, fs_hz, band_hz, order))
    if gain < MIN_GAIN:
        raise InvalidSignal(
            f"band-pass gain at {frequency_hz:.3g} Hz is {gain:.3g} < {MIN_GAIN}: "
            f"the frequency lies "
            f"outside the band ({band_hz[0]:g}, {band_hz[1]:g}) Hz "
            f"and its amplitude cannot be corrected"
        )
    fit = fixed_frequency_fit(x, fs_hz, frequency_hz)
    return AmplitudeMetrics(
        peak_to_peak_mm=2.0 * fit.amplitude / gain,
        band_gain=gain,
    )


# ------------------------------------------------------------------------ the interval
#: The Hann taper's ``(Σw)² / (N Σw²)``, as :mod:`app.analysis.detection` tapers.
HANN_TONE_FACTOR = 2.0 / 3.0
#: Two-sided 95 % quantile of the standard normal.
Z_95 = 1.959963984540054
#: Relative standard error of a sample median over that of the mean for normal data
#: (``sqrt(π / 2)``, the median's asymptotic efficiency).
MEDIAN_SE_FACTOR = math.sqrt(math.pi / 2.0)


#: A wrist joint's depth is uncertain by about the wrist's radius, m: the surface the
#: flow tracks lies that far in front of the joint centre, and trackers place the joint
#: within the limb (first principles; POFF's mm scale is the joint's depth over fx).
JOINT_DEPTH_SD_M = 0.02
#: Relative spread of the dense flow's gain over the phantom's degradations (flow over
#: what the frames show, MJPEG and FFV1, ``bench/amplitude_video.py``: 0.92-1.03, sd
#: 0.033 over 10 sessions, rounded up for so few; weak texture and defocus read low,
#: docs/benchmarks.md).
FLOW_GAIN_SD = 0.04
#: The same for the forearm's registration (:mod:`app.analysis.flow_rigid`, what POFF
#: reports where it registers): registration over shown on the same 10 sessions,
#: 0.971-1.028, sd 0.017, rounded up (it also holds the 3-window sessions' spread).
REGISTRATION_GAIN_SD = 0.02


def poff_scale_sd(depth_m: float, gain_sd: float = FLOW_GAIN_SD) -> float:
    """POFF's relative mm-scale uncertainty at a wrist depth: :data:`JOINT_DEPTH_SD_M`
    over the depth with the gain's ``gain_sd`` (:data:`FLOW_GAIN_SD` for the flow's
    track, :data:`REGISTRATION_GAIN_SD` for the registration's; the gain alone when the
    depth is unknown)."""
    depth = JOINT_DEPTH_SD_M / depth_m if depth_m > 0 and math.isfinite(depth_m) else 0.0
    return math.hypot(depth, gain_sd)


@dataclass(frozen=True)
class AmplitudeInterval:
    """A 95 % interval of a peak-to-peak, mm, and the log-scale standard deviations it
    combines (``window``: the windows' spread or their own measurement error; ``scale``:
    the depth and flow-gain scale); ``exposure_loss``: where the recording does not state
    its exposure, the largest share of the motion a frame's exposure can have hidden at
    the tremor's frequency, an exposure of one frame interval (0: stated, or none)."""

    low_mm: float
    high_mm: float
    window_sd: float
    scale_sd: float
    exposure_loss: float


def measurement_sd(peak_over_floor_db: float | None,
                   tone_factor: float = HANN_TONE_FACTOR) -> float | None:
    """Relative standard deviation of one window's least-squares amplitude from its peak
    over the noise floor ``R`` (:mod:`app.analysis.detection`: the tapered periodogram
    over the floor, ``E[R] = 1 + A² T c / (2 S)`` with the taper's ``c``). Each
    quadrature coefficient of the (untapered) fit has variance ``S / T``, so
    ``σ_A / A = 1 / sqrt(A² T / S) = sqrt(c / (2 (R - 1)))``, with ``R - 1`` taken as at
    least 1 (a window that passed the test is far above). None when not tested."""
    if peak_over_floor_db is None or not math.isfinite(peak_over_floor_db):
        return None
    excess = max(10.0 ** (peak_over_floor_db / 10.0) - 1.0, 1.0)
    return math.sqrt(tone_factor / (2.0 * excess))


def exposure_response(frequency_hz: float, exposure_s: float) -> float:
    """``sinc(f T) = sin(π f T) / (π f T)``: the share of a sinusoid's amplitude at
    ``frequency_hz`` that a frame exposed uniformly over ``exposure_s`` shows (the frame
    holds the motion's mean over its exposure). 1 for no exposure."""
    if exposure_s <= 0 or not math.isfinite(frequency_hz):
        return 1.0
    return float(np.sinc(frequency_hz * exposure_s))


def exposure_loss(frequency_hz: float, exposure_max_s: float) -> float:
    """``1 - sinc(f T)``: the share of a sinusoid's amplitude at ``frequency_hz`` that a
    frame exposed over ``exposure_max_s`` at most hides (how far a recording that does
    not say how long its frames were exposed can read below the motion)."""
    return 1.0 - exposure_response(frequency_hz, exposure_max_s)


#: Relative standard deviation of an exposure the recording states (the Kinect v2 SDK's
#: ``ColorCameraSettings.ExposureTime``, a manual exposure set on an Azure Kinect): the
#: stated value is the sensor's integration setting, and no calibration of it against the
#: shutter's effective box length (its rise and fall, a rolling shutter's rows) is
#: available, so a tenth is taken (first principles, not fitted). At 1/30 s and 7 Hz it
#: moves the correction by 1.8 % (:func:`exposure_correction_sd`).
EXPOSURE_REL_SD = 0.10


def exposure_correction_sd(frequency_hz: float, exposure_s: float,
                           exposure_rel_sd: float = EXPOSURE_REL_SD) -> float:
    """Relative standard deviation of ``1 / sinc(f T)`` when ``T`` is known to a
    relative ``exposure_rel_sd``: ``|d ln sinc(x) / d ln x| = |1 - π x cot(π x)|`` at
    ``x = f T`` (about ``(π x)² / 3`` for small ``x``), times ``exposure_rel_sd``."""
    x = frequency_hz * exposure_s if math.isfinite(frequency_hz) else 0.0
    if x <= 0.0 or x >= 1.0:
        return 0.0 if x <= 0.0 else math.inf
    px = math.pi * x
    return abs(1.0 - px / math.tan(px)) * exposure_rel_sd


def mean_sinc(x: np.ndarray) -> np.ndarray:
    """``(1 / x) ∫_0^x sinc(u) du = Si(π x) / (π x)`` elementwise (1 at ``x = 0``): the mean
    of ``sinc`` over ``[0, x]``, with ``Si`` the sine integral (closed form)."""
    from scipy.special import sici

    px = np.pi * np.abs(np.asarray(x, float))
    safe = np.where(px > 0, px, 1.0)
    return np.where(px > 0, sici(safe)[0] / safe, 1.0)


def expected_exposure_response(frequency_hz: float, exposure_max_s: float) -> float:
    """``E[sinc(f T)]`` for an exposure ``T`` uniform on ``[0, exposure_max_s]``
    (:func:`mean_sinc` at ``f · exposure_max_s``): what a recording that does not state
    its exposure is divided by. A frame cannot integrate longer than its frame interval,
    and nothing inside that range is known, so the exposure is taken as uniform over it
    (first principles, not fitted on any recording). 1 without an exposure."""
    if not (exposure_max_s > 0 and math.isfinite(exposure_max_s * frequency_hz)):
        return 1.0
    return float(mean_sinc(np.asarray(frequency_hz * exposure_max_s)))


def _exposure_terms(scale_sd: float, frequency_hz: float | None, exposure_max_s: float,
                    exposure_s: float | None) -> tuple[float, float, float, float]:
    """The scale's sd with a stated exposure's correction uncertainty; for an unstated
    one (values divided by :func:`expected_exposure_response`) the log distances from a
    corrected value down to the motion at no exposure (``-ln E``) and up to it at one
    frame interval (``ln(E / sinc(f T_max))``), and the share such a frame hides."""
    if not frequency_hz:
        return scale_sd, 0.0, 0.0, 0.0
    if exposure_s is not None:
        sd = math.hypot(scale_sd, exposure_correction_sd(frequency_hz, exposure_s))
        return sd, 0.0, 0.0, 0.0
    if not (exposure_max_s > 0 and math.isfinite(exposure_max_s)):
        return scale_sd, 0.0, 0.0, 0.0
    mean = expected_exposure_response(frequency_hz, exposure_max_s)
    at_longest = exposure_response(frequency_hz, exposure_max_s)
    up = math.log(mean / at_longest) if at_longest > 0 else math.inf
    return scale_sd, -math.log(mean), up, 1.0 - at_longest


def _bounds(value_mm: float, half: float, down: float, up: float
            ) -> tuple[float, float]:
    """``value_mm`` times ``exp(∓ half)`` moved out by the unstated exposure's log
    distances ``down`` and ``up`` on their side. The exposure is a bound, not a random
    error: added to the 95 % half-width (not in quadrature, which at an extreme exposure
    would hold the truth only about half the time when the bound dominates) each side
    keeps its 97.5 % for every exposure within the frame interval, the two extremes
    included."""
    return value_mm * math.exp(-(half + down)), value_mm * math.exp(half + up)


def _t_quantile(dof: float) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(dof, 1.0)))


def median_interval(values_mm: list[float], window_sds: list[float | None],
                    n_independent: float, scale_sd: float = 0.0,
                    frequency_hz: float | None = None,
                    exposure_max_s: float = 0.0,
                    exposure_s: float | None = None) -> AmplitudeInterval | None:
    """95 % interval of the median of windows' peak-to-peaks.

    On the log scale (the errors are relative), three parts add in quadrature:

    * the windows: the median's standard error, ``sqrt(π/2) s / sqrt(n)`` with ``n`` the
      independent windows (``n_independent``: the usable seconds over one window's
      length, as half-overlapping windows share their noise) and ``s`` the larger of the
      windows' robust spread (1.4826 × MAD of log peak-to-peak; with Student's quantile
      at ``n - 1`` degrees of freedom) and their median own measurement error
      (:func:`measurement_sd`; normal quantile);
    * ``scale_sd``: the relative standard deviation of the mm scale (depth, flow gain);
    * the exposure: where the recording states it (``exposure_s``, the values already
      divided by its :func:`exposure_response`), the correction's own uncertainty
      (:func:`exposure_correction_sd`) joins ``scale_sd``; where it does not, the values
      are already divided by :func:`expected_exposure_response` at ``exposure_max_s``
      (one frame interval) and each bound is moved out by the distance to the motion
      under the extreme on its side (:func:`_bounds`): the lower to no exposure, the
      upper to an exposure of ``exposure_max_s``.

    None when there is no positive value.
    """
    vals = np.asarray([v for v in values_mm if v is not None and v > 0], float)
    if vals.size == 0:
        return None
    n = max(float(n_independent), 1.0)
    med = float(np.median(vals))
    logs = np.log(vals)
    spread = 1.4826 * float(np.median(np.abs(logs - np.median(logs)))) if vals.size >= 3 else 0.0
    own = [s for s in window_sds if s is not None and math.isfinite(s)]
    own_sd = float(np.median(own)) if own else 0.0
    if spread == 0.0 and own_sd == 0.0:
        return None
    if spread >= own_sd:
        window_half = _t_quantile(n - 1.0) * MEDIAN_SE_FACTOR * spread / math.sqrt(n)
        window_sd = MEDIAN_SE_FACTOR * spread / math.sqrt(n)
    else:
        window_sd = MEDIAN_SE_FACTOR * own_sd / math.sqrt(n) if vals.size > 1 else own_sd
        window_half = Z_95 * window_sd
    scale_sd, down, up, loss = _exposure_terms(scale_sd, frequency_hz, exposure_max_s,
                                               exposure_s)
    low, high = _bounds(med, math.hypot(window_half, Z_95 * scale_sd), down, up)
    return AmplitudeInterval(low_mm=low, high_mm=high, window_sd=window_sd, scale_sd=scale_sd,
                             exposure_loss=loss)


def single_interval(value_mm: float, window_sd: float | None, scale_sd: float = 0.0,
                    frequency_hz: float | None = None,
                    exposure_max_s: float = 0.0,
                    exposure_s: float | None = None) -> AmplitudeInterval | None:
    """95 % interval of one window's peak-to-peak: its own measurement error
    (:func:`measurement_sd`) with the scale's and the exposure's (as
    :func:`median_interval`). None without a measurement error or a positive value."""
    if window_sd is None or not value_mm > 0:
        return None
    scale_sd, down, up, loss = _exposure_terms(scale_sd, frequency_hz, exposure_max_s,
                                               exposure_s)
    low, high = _bounds(value_mm, Z_95 * math.hypot(window_sd, scale_sd), down, up)
    return AmplitudeInterval(low_mm=low, high_mm=high, window_sd=window_sd, scale_sd=scale_sd,
                             exposure_loss=loss)
