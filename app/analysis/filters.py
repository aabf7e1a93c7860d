"""Band-pass filtering and edge trimming of tremor displacement signals.

The thesis band-passes every displacement trace to the tremor band (1-10 Hz by
default) with a Butterworth filter applied forwards and backwards (zero phase), then
drops one second at each end, where the filter's start-up transients live.

All functions take the sample rate in Hz and work in second-order sections (SOS),
which stay numerically sound for narrow bands at high sample rates (200 Hz
accelerometer data) where the transfer-function form does not.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.errors import InvalidSignal
from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    from scipy import signal
else:
    signal = lazy_module("scipy.signal")

__all__ = [
    "DEFAULT_BAND_HZ",
    "DEFAULT_ORDER",
    "bandpass",
    "bandpass_gain",
    "bandpass_sos",
    "trim_edges",
    "validate_band",
    "validate_fs",
]

DEFAULT_BAND_HZ: tuple[float, float] = (1.0, 10.0)
DEFAULT_ORDER = 4


def validate_fs(fs_hz: float) -> float:
    """Return ``fs_hz`` as a float; raise :class:`InvalidSignal` unless finite and > 0."""
    try:
        fs = float(fs_hz)
    except (TypeError, ValueError):
        raise InvalidSignal(f"sample rate must be a number in Hz, got {fs_hz!r}") from None
    if not math.isfinite(fs) or fs <= 0:
        raise InvalidSignal(f"sample rate must be a positive finite number of Hz, got {fs_hz!r}")
    return fs


def validate_band(band_hz: tuple[float, float], fs_hz: float) -> tuple[float, float]:
    """Return ``(low, high)``; raise unless ``0 < low < high < fs/2`` (Hz)."""
    fs = validate_fs(fs_hz)
    try:
        low, high = (float(v) for v in band_hz)
    except (TypeError, ValueError):
        raise InvalidSignal(f"band must be a pair (low_hz, high_hz), got {band_hz!r}") from None
    if not (0.0 < low < high < fs / 2.0):
        raise InvalidSignal(
            f"band must satisfy 0 < low < high < fs/2 = {fs / 2.0:g} Hz, got ({low:g}, {high:g}) Hz"
        )
    return low, high


def _validate_order(order: int) -> int:
    if isinstance(order, bool) or int(order) != order or int(order) < 1:
        raise InvalidSignal(f"filter order must be an integer >= 1, got {order!r}")
    return int(order)


def bandpass_sos(
    fs_hz: float, band_hz: tuple[float, float] = DEFAULT_BAND_HZ, order: int = DEFAULT_ORDER
) -> np.ndarray:
    """Butterworth band-pass in second-order sections.

    Parameters
    ----------
    fs_hz : float
        Sample rate, Hz.
    band_hz : (float, float)
        Pass band edges (-3 dB points of one pass), Hz; ``0 < low < high < fs/2``.
    order : int
        Order ``N`` as in :func:`scipy.signal.butter`; the band-pass has ``2N`` poles.

    Returns
    -------
    sos : ndarray, shape (N, 6)
    """
    low, high = validate_band(band_hz, fs_hz)
    order = _validate_order(order)
    return signal.butter(order, (low, high), btype="bandpass", output="sos", fs=float(fs_hz))


def bandpass(
    x: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
) -> np.ndarray:
    """Zero-phase Butterworth band-pass (``sosfiltfilt``) along the last axis.

    The filter runs forwards then backwards, so the phase is zero and the magnitude
    response is ``|H|²`` (see :func:`bandpass_gain`). Input samples must be finite
    and uniformly spaced at ``fs_hz``.
    """
    x = np.asarray(x, dtype=float)
    sos = bandpass_sos(fs_hz, band_hz, order)
    if x.ndim == 0 or x.shape[-1] == 0:
        raise InvalidSignal("cannot band-pass an empty signal")
    if not np.all(np.isfinite(x)):
        n_bad = int(np.count_nonzero(~np.isfinite(x)))
        raise InvalidSignal(
            f"signal has {n_bad} non-finite sample(s) (NaN or inf); "
            "band-pass needs finite samples"
        )
    # sosfiltfilt's default odd padding needs more than padlen samples.
    padlen = 3 * (
        2 * sos.shape[0] + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    )
    if x.shape[-1] <= padlen:
        raise InvalidSignal(
            f"signal has {x.shape[-1]} samples; "
            f"the order-{order} band-pass needs more than {padlen}"
        )
    return signal.sosfiltfilt(sos, x, axis=-1)


def bandpass_gain(
    freq_hz: float | np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
) -> float | np.ndarray:
    """Magnitude gain of :func:`bandpass` at ``freq_hz``: ``|H(f)|²``.

    ``sosfiltfilt`` applies the filter twice, so a steady sinusoid at ``f`` leaves the
    zero-phase filter scaled by ``|H(f)|²`` and unshifted. Divide a measured amplitude
    by this gain to undo the band-pass (the edges, 1 and 10 Hz, have gain 0.5).
    """
    sos = bandpass_sos(fs_hz, band_hz, order)
    f = np.asarray(freq_hz, dtype=float)
    _, h = signal.sosfreqz(sos, worN=np.atleast_1d(f).ravel(), fs=float(fs_hz))
    gain = (np.abs(h) ** 2).reshape(f.shape)
    return float(gain) if gain.ndim == 0 else gain


def trim_edges(x: np.ndarray, fs_hz: float, trim_s: float = 1.0) -> np.ndarray:
    """Drop ``trim_s`` seconds (``round(trim_s * fs_hz)`` samples) at each end of the last axis.

    Raises :class:`InvalidSignal` when nothing (or fewer than 2 samples) would remain.
    """
    x = np.asarray(x)
    fs = validate_fs(fs_hz)
    if not math.isfinite(float(trim_s)) or trim_s < 0:
        raise InvalidSignal(f"trim_s must be >= 0 s, got {trim_s!r}")
    n_trim = int(round(float(trim_s) * fs))
    n = x.shape[-1]
    if n - 2 * n_trim < 2:
        raise InvalidSignal(
            f"signal of {n} samples ({n / fs:.3g} s) is too short to trim {trim_s:g} s at each end"
        )
    return x[..., n_trim : n - n_trim] if n_trim else x.copy()
