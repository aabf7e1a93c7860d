"""Spectral estimators of the dominant tremor frequency.

Two estimators run on every band-passed, trimmed window:

* :func:`burg_psd` — the thesis's Burg autoregressive PSD, compatible with MATLAB's
  ``pburg(x, order, nfft, fs)`` (no demeaning inside Burg, one-sided PSD with
  MATLAB's scaling), and :func:`peak_frequency_hz` reading its peak in the tremor
  band with parabolic interpolation.
* :func:`lsq_sinusoid` — a zero-padded periodogram peak refined by nonlinear least
  squares of ``offset + b cos(2πft) + c sin(2πft)``: the maximum-likelihood
  frequency of a tone in white noise, which reaches the Cramér-Rao bound on 2 s
  windows where Burg floors near 0.03 Hz (see ``bench/spectra.py``).

:func:`spectral_snr_db` measures how much the peak stands out of the band. It integrates
the Burg model's analytic PSD (:class:`ArModel`, :meth:`ArModel.band_power`) exactly
rather than summing the display grid's bins: on a clean tone the AR peak is far narrower
than a bin of any practical ``nfft`` (a pole within 1e-4..1e-6 of the unit circle), so a
bin sum misses or over-counts most of the peak's power depending on where the bins fall
(an 8 mm phantom window read -4.9 dB at nfft 1024, -0.1 dB at 4096, 15.6 dB at 65536,
against a 20.1 dB least-squares tone-to-residual ratio).

**Peaks, not edges.** Displacement from slow voluntary motion (and from twice-integrated
acceleration) has power falling steeply with frequency, tens of dB above a mild tremor
just below the 1 Hz band edge; the Butterworth skirt attenuates it only gradually
(zero-phase gain 0.04 at 0.7 Hz, 0.5 at 1 Hz), so the band-passed spectrum of such a
window is largest at or just below the lower edge and falls from there. The largest
value in the band is then the filter's skirt, not an oscillation of the limb. Both
estimators therefore take the largest *local maximum* (higher than the bins on either
side, those outside the band included; :func:`peak_frequency_hz`), and
:func:`resolvable_band_hz` keeps the search one resolution cell (1/T for T seconds
analysed) inside each edge, where the main lobe of content beyond the edge still
reaches. :func:`lsq_sinusoid` locates its start on a Hann-tapered periodogram so
that the sidelobes of that leaked content (-13 dB and a comb every 1/T with no
taper, -31 dB with Hann) do not pose as peaks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.errors import InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ, validate_band, validate_fs
from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    from scipy import optimize
else:
    optimize = lazy_module("scipy.optimize")

__all__ = [
    "ArModel",
    "DEFAULT_BURG_ORDER",
    "DEFAULT_NFFT",
    "MIN_NFFT",
    "SinusoidFit",
    "burg_ar",
    "burg_model",
    "burg_psd",
    "cramer_rao_frequency_std_hz",
    "fixed_frequency_fit",
    "hann_psd_at",
    "lsq_sinusoid",
    "on_bound",
    "peak_frequency_hz",
    "resolvable_band_hz",
    "spectral_snr_db",
]

#: Default AR order of the Burg PSD. Chosen on 2 s windows (60 samples at 30 Hz)
#: of band-passed tones in noise by ``bench/spectra.py``; see docs/benchmarks.md.
DEFAULT_BURG_ORDER = 12
DEFAULT_NFFT = 1024
MIN_NFFT = 256


def _as_signal(x: np.ndarray, min_samples: int, what: str = "signal") -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise InvalidSignal(f"{what} must be one-dimensional, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        n_bad = int(np.count_nonzero(~np.isfinite(x)))
        raise InvalidSignal(f"{what} has {n_bad} non-finite sample(s) (NaN or inf)")
    if x.size < min_samples:
        raise InvalidSignal(f"{what} has {x.size} samples; at least {min_samples} are needed")
    return x


@dataclass(frozen=True)
class ArModel:
    """An autoregressive model ``x_t = sum_i phi_i x_{t-i} + e_t``, ``var(e) = sigma2``,
    of a signal sampled at ``fs_hz`` (as fitted by :func:`burg_model`).

    Its power spectral density is analytic,
    ``S(f) = sigma2 / (fs |A(e^{j2πf/fs})|²)`` with ``A(z) = 1 - sum_i phi_i z^-i``;
    one-sided (doubled) it integrates over 0..fs/2 to the model's variance, which for
    Burg's fit equals ``mean(x²)`` of the data. :meth:`psd_grid` samples it for display
    (MATLAB ``pburg``); :meth:`band_power` integrates it exactly, whatever the grid.
    """

    phi: np.ndarray
    sigma2: float
    fs_hz: float

    def poles(self) -> np.ndarray:
        """Roots of ``A(z)`` (inside the unit circle for a Burg fit with ``|k| < 1``)."""
        return np.roots(np.concatenate(([1.0], -np.asarray(self.phi, dtype=float))))

    def psd_grid(self, nfft: int = DEFAULT_NFFT) -> tuple[np.ndarray, np.ndarray]:
        """The one-sided PSD on ``nfft`` points of the unit circle (``nfft // 2 + 1``
        bins, 0 to fs/2 in steps of fs / nfft), doubled except at DC and (even ``nfft``)
        Nyquist, as MATLAB's ``pburg``. Unit: the signal's unit² per Hz."""
        if isinstance(nfft, bool) or int(nfft) != nfft or nfft < MIN_NFFT:
            raise InvalidSignal(f"nfft must be an integer >= {MIN_NFFT}, got {nfft!r}")
        nfft = int(nfft)
        a = np.concatenate(([1.0], -np.asarray(self.phi, dtype=float)))
        big_a = np.fft.rfft(a, n=nfft)
        psd = self.sigma2 / (self.fs_hz * np.maximum(np.abs(big_a) ** 2, np.finfo(float).tiny))
        if nfft % 2 == 0:
            psd[1:-1] *= 2.0
        else:
            psd[1:] *= 2.0
        return np.arange(psd.size) * self.fs_hz / nfft, psd

    def psd_bins(self, step_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """The one-sided PSD as the mean density over bins of ``step_hz`` (centres 0,
        step, 2 step, ... up to fs/2; each bin spans half a step either side, clipped to
        0..fs/2): the model's exact power in the bin (:meth:`band_powers`) divided by the
        bin's width. Unit: the signal's unit² per Hz.

        Unlike the point samples of :meth:`psd_grid`, which miss or over-count a peak
        narrower than a bin (a clean tone's pole within 1e-4 of the unit circle), these
        values integrate over any run of bins to the model's power there: summed times
        the widths over 0..fs/2 they give the model's variance.
        """
        nyquist = 0.5 * self.fs_hz
        step = float(step_hz)
        if not (math.isfinite(step) and 0 < step <= nyquist):
            raise InvalidSignal(f"PSD bin step must be in (0, fs/2], got {step_hz!r}")
        centres = np.arange(int(math.floor(nyquist / step + 1e-9)) + 1) * step
        edges = np.clip(np.concatenate((centres - 0.5 * step, [centres[-1] + 0.5 * step])),
                        0.0, nyquist)
        return centres, self.band_powers(edges) / np.diff(edges)

    def band_power(self, low_hz: float, high_hz: float) -> float:
        """Power of the model between ``low_hz`` and ``high_hz`` (the one-sided PSD
        integrated over frequency, the signal's unit²), ``0 <= low <= high <= fs/2``;
        see :meth:`band_powers`."""
        return float(self.band_powers((low_hz, high_hz))[0])

    def band_powers(self, edges_hz) -> np.ndarray:
        """Power of the model between consecutive ``edges_hz`` (non-decreasing, within
        0..fs/2): the one-sided PSD integrated over frequency, the signal's unit².

        Why not a grid: near a pole ``p = r e^{jθ}`` the PSD is a Lorentzian of half-width
        ``1 - r`` rad/sample, and on clean tones ``1 - r`` is 1e-4..1e-6, far below the
        bin of any display grid. The integral (trapezoid rule) is taken on the union of a
        uniform grid (4096 intervals over 0..fs/2, for broad features), the edges, and,
        for every pole sharper than 0.05 rad, the nodes ``θ + w sinh(s)`` with
        ``w = 1 - r`` and ``s`` in steps of 0.02 out to ``±π``: spacing ``0.02 w`` in the
        core and a geometric progression (ratio 1.02) along the tails, so a Lorentzian
        of any width is resolved with a few thousand nodes at most. ``A`` itself is
        evaluated from its coefficients as on the display grid (the poles only place the
        nodes; near-repeated roots are found inaccurately, the polynomial is not); at
        ``1 - r >= 1e-9`` its relative precision next to the pole is still better than
        1e-4. Over 0..fs/2 the result reproduces the model's variance (``mean(x²)`` for
        a Burg fit) to about 1e-4 (tests).

        Well-posed for data with any noise: the model's total power is finite
        (``mean(x²)``), so however close a pole comes to the unit circle its peak's
        power is bounded and the integral converges. Only a noise-free tone (``|k| = 1``,
        ``sigma2`` floored by :func:`burg_model`) is degenerate: the model is then exact
        at order 2 and the higher orders place further poles on the circle arbitrarily,
        so the split of power between them is not defined (a pure 5.2 Hz tone at
        200 Hz, order 20, reads 15 dB; with noise of 1e-7 of its amplitude, 59 dB).
        """
        fs = float(self.fs_hz)
        nyquist = 0.5 * fs
        edges = np.asarray(edges_hz, dtype=float)
        if edges.ndim != 1 or edges.size < 2 or not np.all(np.isfinite(edges)):
            raise InvalidSignal(f"band edges must be >= 2 finite frequencies, got {edges_hz!r}")
        if edges[0] < 0 or edges[-1] > nyquist * (1 + 1e-12) or np.any(np.diff(edges) < 0):
            raise InvalidSignal(
                f"band edges must be non-decreasing within 0..fs/2 = {nyquist:g} Hz, "
                f"got {edges.tolist()}")
        w_edges = 2.0 * math.pi * np.minimum(edges, nyquist) / fs
        poles = self.poles()
        radius = np.abs(poles)
        nodes = [np.linspace(0.0, math.pi, 4097), w_edges]
        # a conjugate pair peaks at the same |θ|
        for r, th in zip(radius, np.abs(np.angle(poles)), strict=True):
            width = max(abs(1.0 - float(r)), 1e-12)
            if width < 0.05:  # broader peaks are resolved by the uniform grid
                s_max = math.asinh(math.pi / width)
                nodes.append(
                    th + width * np.sinh(np.linspace(-s_max, s_max, 2 * int(s_max / 0.02) + 1))
                )
        omega = np.concatenate(nodes)
        omega = np.unique(omega[(omega >= w_edges[0]) & (omega <= w_edges[-1])])
        # A(e^jω) = sum_k a_k e^{-jωk} by Horner in z^-1, exactly the display grid's formula.
        a = np.concatenate(([1.0], -np.asarray(self.phi, dtype=float)))
        z_inv = np.exp(-1j * omega)
        big_a = np.full(omega.shape, a[-1], dtype=complex)
        for coef in a[-2::-1]:
            big_a = big_a * z_inv + coef
        a2 = np.abs(big_a) ** 2
        # S_one(f) df = 2 sigma2 / (fs |A|²) * fs / (2π) dω = sigma2 / (π |A|²) dω
        density = self.sigma2 / (math.pi * np.maximum(a2, np.finfo(float).tiny))
        cumulative = np.concatenate(
            ([0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(omega)))
        )
        at_edges = cumulative[np.searchsorted(omega, w_edges)]
        return np.diff(at_edges)


def burg_model(x: np.ndarray, fs_hz: float, order: int = DEFAULT_BURG_ORDER) -> ArModel:
    """Burg AR model of ``x`` (:func:`burg_ar`, no demeaning, as MATLAB ``arburg``).

    A nearly noise-free oversampled tone drives a reflection coefficient to ``|k| = 1``:
    ``sigma2 -> 0`` and ``A(e^jw) -> 0`` at the tone, and 0/0 would make the PSD NaN.
    ``sigma2`` is floored at round-off level (``eps · mean(x²)``) so the peak stays finite
    and in place (and :meth:`ArModel.psd_grid` floors ``|A|²``).
    """
    fs = validate_fs(fs_hz)
    if isinstance(order, bool) or int(order) != order or order < 1:
        raise InvalidSignal(f"Burg order must be an integer >= 1, got {order!r}")
    order = int(order)
    x = _as_signal(x, order + 2)
    if not np.any(x != x[0]):
        raise InvalidSignal("signal is constant; its Burg spectrum is undefined")
    ar_phi, sigma2 = burg_ar(x, order)
    sigma2 = max(float(sigma2), np.finfo(float).eps * float(np.dot(x, x)) / x.size)
    return ArModel(phi=ar_phi, sigma2=sigma2, fs_hz=fs)


def burg_psd(
    x: np.ndarray, fs_hz: float, order: int = DEFAULT_BURG_ORDER, nfft: int = DEFAULT_NFFT
) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Burg AR power spectral density, as MATLAB's ``pburg(x, order, nfft, fs)``.

    The AR coefficients ``a`` (``A(z) = 1 + a1 z^-1 + ... + ap z^-p``) and the
    prediction-error variance ``sigma2`` come from Burg's method *without* removing
    the mean first, as MATLAB's ``arburg`` (:func:`burg_model`, :func:`burg_ar`; equal
    to statsmodels ``burg(x, order, demean=False)`` where that is numerically sound).
    Then ``S(f) = sigma2 / (fs |A(e^{j2πf/fs})|²)``, evaluated on ``nfft`` points of
    the unit circle and folded to one side: doubled except at DC and (even
    ``nfft``) Nyquist, so that the PSD integrates over 0..fs/2 to the AR model's
    variance (:meth:`ArModel.psd_grid`). This grid is for display and peak picking;
    band powers come from :meth:`ArModel.band_power`, which does not depend on it.

    Parameters
    ----------
    x : ndarray, shape (N,)
        Uniformly sampled signal (any unit u); N > order.
    fs_hz : float
        Sample rate, Hz.
    order : int
        AR model order, 1 <= order < N.
    nfft : int
        FFT length, >= 256 (the issue's bound; MATLAB's default is 256).

    Returns
    -------
    frequency_hz : ndarray, shape (nfft // 2 + 1,)
        0 to fs/2 (even nfft) in steps of fs / nfft.
    psd : ndarray
        u²/Hz.
    """
    return burg_model(x, fs_hz, order).psd_grid(nfft)


def burg_ar(x: np.ndarray, order: int) -> tuple[np.ndarray, float]:
    """Burg AR fit without demeaning, as MATLAB ``arburg(x, order)``.

    Returns ``(phi, sigma2)`` with ``x_t = sum_i phi_i x_{t-i} + e_t`` (so MATLAB's
    ``a = [1, -phi]``) and ``sigma2 = mean(x²) · prod(1 - k_i²)`` over the reflection
    coefficients ``k_i`` (MATLAB's and Marple's noise variance).

    Each reflection coefficient is computed from the forward and backward
    prediction errors directly (``k = -2 <eb, ef> / (|ef|² + |eb|²)``, so
    ``|k| <= 1`` by Cauchy-Schwarz), as MATLAB and Marple do. This gives the same
    coefficients as statsmodels ``burg(x, order, demean=False)`` on ordinary
    windows, but statsmodels updates the denominator recursively, which loses
    precision on oversampled, nearly deterministic signals (a clean tremor at
    200 Hz) until ``|k| > 1`` and the PSD turns negative or infinite; and its
    ``sigma2`` divides each stage's error energy by ``N - k`` instead of MATLAB's
    recursion.
    """
    if isinstance(order, bool) or int(order) != order or order < 1:
        raise InvalidSignal(f"Burg order must be an integer >= 1, got {order!r}")
    order = int(order)
    x = _as_signal(x, order + 2)
    ef = x.copy()
    eb = x.copy()
    a = np.array([1.0])
    sigma2 = float(np.dot(x, x) / x.size)
    for _ in range(order):
        efp, ebp = ef[1:], eb[:-1]
        den = float(np.dot(efp, efp) + np.dot(ebp, ebp))
        k = 0.0 if den <= 0 else -2.0 * float(np.dot(ebp, efp)) / den
        ef, eb = efp + k * ebp, ebp + k * efp
        a_ext = np.concatenate((a, [0.0]))
        a = a_ext + k * a_ext[::-1]
        sigma2 *= 1.0 - k * k
    return -a[1:], sigma2


def _band_indices(frequency_hz: np.ndarray, band_hz: tuple[float, float]) -> np.ndarray:
    low, high = float(band_hz[0]), float(band_hz[1])
    if not (0 <= low < high):
        raise InvalidSignal(f"band must satisfy 0 <= low < high, got ({low:g}, {high:g}) Hz")
    idx = np.flatnonzero((frequency_hz >= low) & (frequency_hz <= high))
    if idx.size == 0:
        raise InvalidSignal(
            f"no PSD bin lies in the band ({low:g}, {high:g}) Hz "
            f"(PSD covers {frequency_hz[0]:g} to {frequency_hz[-1]:g} Hz)"
        )
    return idx


def _local_maxima(p: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Indices in ``idx`` whose value rises from the bin below and does not fall to the
    bin above (the first bin of a flat top counts). The ends of the array have a
    neighbour on one side only and are never peaks."""
    k = idx[(idx > 0) & (idx < p.size - 1)]
    return k[(p[k] > p[k - 1]) & (p[k] >= p[k + 1])]


def peak_frequency_hz(
    frequency_hz: np.ndarray, psd: np.ndarray, band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    near_hz: float | None = None,
) -> float:
    """Frequency of the largest spectral peak in ``band_hz``, refined by a parabola
    (with ``near_hz``: of the peak nearest that frequency instead).

    A peak is a local maximum of the PSD, judged against the neighbouring bins even
    where they lie outside the band. A largest value at the band's edge that still
    rises beyond it is the skirt of content outside the band (slow voluntary motion
    leaking through the band-pass below 1 Hz), not a tremor peak, and is passed over
    for the largest true peak inside. Raises :class:`InvalidSignal` when the band
    holds no local maximum at all.

    The parabola goes through the log power (dB) of the peak bin and its two
    neighbours — on a log scale a spectral peak is close to a parabola, so the vertex
    is less biased than on linear power; the result is clipped to the band.
    Uniformly spaced frequency bins are assumed.
    """
    f = np.asarray(frequency_hz, dtype=float)
    p = np.asarray(psd, dtype=float)
    if f.ndim != 1 or f.shape != p.shape or f.size < 3:
        raise InvalidSignal(
            f"frequency and PSD must be equal 1-D arrays of >= 3 bins, "
            f"got {f.shape} and {p.shape}"
        )
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise InvalidSignal("PSD must be finite and non-negative")
    idx = _band_indices(f, band_hz)
    peaks = _local_maxima(p, idx)
    if peaks.size == 0:
        edge = f[idx[np.argmax(p[idx])]]
        raise InvalidSignal(
            f"no spectral peak in the band ({band_hz[0]:g}, {band_hz[1]:g}) Hz: the spectrum is "
            f"largest at its edge ({edge:.3g} Hz) and keeps rising beyond it "
            "(motion outside the band)"
        )
    if near_hz is None:
        k = int(peaks[np.argmax(p[peaks])])
    else:
        k = int(peaks[np.argmin(np.abs(f[peaks] - float(near_hz)))])
    y0, y1, y2 = np.log(np.maximum(p[k - 1 : k + 2], np.finfo(float).tiny))
    denom = y0 - 2.0 * y1 + y2
    delta = 0.0 if denom >= 0 else 0.5 * (y0 - y2) / denom
    delta = float(np.clip(delta, -0.5, 0.5))
    step = f[k + 1] - f[k]
    return float(np.clip(f[k] + delta * step, band_hz[0], band_hz[1]))


def resolvable_band_hz(band_hz: tuple[float, float], duration_s: float) -> tuple[float, float]:
    """The part of ``band_hz`` where a peak of a ``duration_s`` window can be told from
    content beyond the band's edges: one resolution cell, ``1 / duration_s`` (the
    half-width of the untapered window's main lobe), inside each edge.

    Within that cell of the 1 Hz edge the main lobe of the sub-band motion the
    band-pass lets through (gain 0.5 at the edge) peaks as readily as a tremor would.
    For the default 2 s analysed (4 s windows, 1 s trims) this is 1.5-9.5 Hz; for 6 s,
    1.17-9.83 Hz. Raises :class:`InvalidSignal` when nothing is left.
    """
    low, high = float(band_hz[0]), float(band_hz[1])
    d = float(duration_s)
    if not (math.isfinite(d) and d > 0):
        raise InvalidSignal(f"window duration must be > 0 s, got {duration_s!r}")
    cell = 1.0 / d
    if not low + cell < high - cell:
        raise InvalidSignal(
            f"a {d:.3g} s window resolves {cell:.3g} Hz: "
            f"nothing of the band ({low:g}, {high:g}) Hz "
            "lies one resolution cell inside both edges; use longer windows"
        )
    return low + cell, high - cell


def spectral_snr_db(
    model: ArModel,
    peak_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    half_width_hz: float = 0.5,
) -> float:
    """Spectral SNR of the peak, dB: power within ``peak ± half_width_hz`` over the power
    in the rest of ``band_hz``, both integrated exactly over the AR model's PSD
    (:meth:`ArModel.band_power`), so the value does not depend on a display grid's
    ``nfft``.

    For a tone in band-limited noise this approximates the tone's power (plus the noise
    within the peak's ±half-width) over the in-band noise power outside it, a
    time-domain SNR. +inf when the rest of the band holds no power; -inf when the peak
    region holds none.
    """
    low, high = float(band_hz[0]), float(band_hz[1])
    if not (0 <= low < high):
        raise InvalidSignal(f"band must satisfy 0 <= low < high, got ({low:g}, {high:g}) Hz")
    hw = float(half_width_hz)
    if not (math.isfinite(hw) and hw > 0):
        raise InvalidSignal(f"half_width_hz must be > 0, got {half_width_hz!r}")
    peak = float(peak_hz)
    p_lo = min(max(peak - hw, low), high)
    p_hi = max(min(peak + hw, high), low)
    below, signal_power, above = model.band_powers((low, p_lo, p_hi, high))
    noise_power = float(below + above)
    signal_power = float(signal_power)
    if noise_power <= 0:
        return math.inf
    if signal_power <= 0:
        return -math.inf
    return 10.0 * math.log10(signal_power / noise_power)


@dataclass(frozen=True)
class SinusoidFit:
    """Least-squares sinusoid ``offset + amplitude * cos(2π f t + phase)``.

    ``t`` is seconds from the first sample; ``amplitude`` (> 0) and ``offset`` are in
    the input's unit; ``phase`` in radians, in (-π, π]. ``residual_rms`` is the RMS of
    the fit residual (the input's unit).
    """

    frequency_hz: float
    amplitude: float
    phase: float
    offset: float
    residual_rms: float = float("nan")


def _linear_fit(x: np.ndarray, t: np.ndarray, f_hz: float) -> tuple[np.ndarray, np.ndarray]:
    w = 2.0 * math.pi * f_hz
    design = np.column_stack((np.ones_like(t), np.cos(w * t), np.sin(w * t)))
    coef, *_ = np.linalg.lstsq(design, x, rcond=None)
    return coef, x - design @ coef


def fixed_frequency_fit(x: np.ndarray, fs_hz: float, frequency_hz: float) -> SinusoidFit:
    """Linear least-squares ``offset + b cos + c sin`` at a given frequency (no search)."""
    fs = validate_fs(fs_hz)
    x = _as_signal(x, 4)
    t = np.arange(x.size) / fs
    t_mid = 0.5 * (t[0] + t[-1])
    (a, b, c), resid = _linear_fit(x, t - t_mid, frequency_hz)
    return _make_fit(frequency_hz, a, b, c, t_mid, resid)


def _make_fit(
    f_hz: float, a: float, b: float, c: float, t_mid: float, resid: np.ndarray
) -> SinusoidFit:
    phase_mid = math.atan2(-c, b)
    phase0 = phase_mid - 2.0 * math.pi * f_hz * t_mid
    phase0 = math.atan2(math.sin(phase0), math.cos(phase0))
    return SinusoidFit(
        frequency_hz=float(f_hz),
        amplitude=float(math.hypot(b, c)),
        phase=float(phase0),
        offset=float(a),
        residual_rms=float(np.sqrt(np.mean(resid**2))),
    )


def lsq_sinusoid(
    x: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    zero_pad: int = 16,
    start_hz: float | None = None,
) -> SinusoidFit:
    """Frequency, amplitude and phase of the dominant sinusoid by nonlinear least squares.

    1. Start: the largest peak (:func:`peak_frequency_hz`) in ``band_hz`` of the
       Hann-tapered periodogram of ``x - mean(x)``, zero padded to ``zero_pad * N``
       points (at least 4096), refined by a parabola on log power — inside the main
       lobe of the true tone. The taper keeps the sidelobes of strong content outside
       the band (slow motion below 1 Hz) from posing as peaks; the refinement below
       does not use it, so the estimate stays the untapered maximum-likelihood one.
       ``start_hz`` given (a peak chosen by another rule, e.g. the most significant one
       of :func:`app.analysis.detection.detect_tone`), the search starts there instead.
    2. Refine: :func:`scipy.optimize.least_squares` of
       ``offset + b cos(2πf t) + c sin(2πf t) - x`` over ``(f, offset, b, c)`` with
       the analytic Jacobian and ``f`` bounded to the band; time is centred on the
       window for conditioning.
    3. Refuse a fit that ends on a bound (:class:`InvalidSignal`): the residual still
       falls beyond the band's edge, so the best tone is outside it and the bound is
       not a peak.

    For one real tone in white Gaussian noise this is the maximum-likelihood
    estimate: its variance reaches the Cramér-Rao bound
    (:func:`cramer_rao_frequency_std_hz`) at moderate SNR.

    Parameters
    ----------
    x : ndarray, shape (N,)
        Uniformly sampled signal, N >= 8.
    fs_hz : float
        Sample rate, Hz.
    band_hz : (float, float)
        Search band, Hz, ``0 < low < high < fs/2``.
    """
    fs = validate_fs(fs_hz)
    low, high = validate_band(band_hz, fs)
    x = _as_signal(x, 8)
    n = x.size
    t = np.arange(n) / fs
    t_mid = 0.5 * (t[0] + t[-1])
    tc = t - t_mid

    if start_hz is None:
        nfft = max(4096, int(zero_pad) * n)
        spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(n), n=nfft)) ** 2
        freqs = np.fft.rfftfreq(nfft, d=1.0 / fs)
        f0 = (peak_frequency_hz(freqs, spec, (low, high)) if np.any(spec > 0)
              else 0.5 * (low + high))
    else:
        f0 = float(start_hz)
    f0 = float(np.clip(f0, low, high))
    (a0, b0, c0), _ = _linear_fit(x, tc, f0)

    def residual(p: np.ndarray) -> np.ndarray:
        w = 2.0 * math.pi * p[0]
        return p[1] + p[2] * np.cos(w * tc) + p[3] * np.sin(w * tc) - x

    def jacobian(p: np.ndarray) -> np.ndarray:
        w = 2.0 * math.pi * p[0]
        cw, sw = np.cos(w * tc), np.sin(w * tc)
        df = 2.0 * math.pi * tc * (-p[2] * sw + p[3] * cw)
        return np.column_stack((df, np.ones_like(tc), cw, sw))

    # Keep the start strictly inside the bounds least_squares requires.
    eps = 1e-9 * (high - low)
    start = np.array([min(max(f0, low + eps), high - eps), a0, b0, c0])
    result = optimize.least_squares(
        residual,
        start,
        jac=jacobian,
        bounds=([low, -np.inf, -np.inf, -np.inf], [high, np.inf, np.inf, np.inf]),
        method="trf",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=200,
    )
    f_hat, a_hat, b_hat, c_hat = result.x
    if result.active_mask[0] != 0 or on_bound(float(f_hat), (low, high)):
        raise InvalidSignal(
            f"the least-squares fit ran onto the search bound ({f_hat:.2f} Hz of "
            f"{low:.2f}-{high:.2f} Hz): its best tone lies outside the band, no peak inside")
    return _make_fit(float(f_hat), a_hat, b_hat, c_hat, t_mid, result.fun)


def on_bound(frequency_hz: float, band_hz: tuple[float, float]) -> bool:
    """True when ``frequency_hz`` sits on an edge of ``band_hz`` (to 1e-9 of its width):
    an estimate clipped or bounded there has its optimum outside the band."""
    low, high = float(band_hz[0]), float(band_hz[1])
    tol = 1e-9 * (high - low)
    return frequency_hz <= low + tol or frequency_hz >= high - tol


def cramer_rao_frequency_std_hz(amplitude: float, noise_std: float, n: int, fs_hz: float) -> float:
    """Cramér-Rao bound (as a standard deviation, Hz) for the frequency of one real tone
    of ``amplitude`` in white Gaussian noise of ``noise_std``, from ``n`` samples at ``fs_hz``:

    ``var(f) >= 12 fs² / ((2π)² SNR N (N² - 1))`` with ``SNR = A² / (2 σ²)``.
    """
    snr = amplitude**2 / (2.0 * noise_std**2)
    var = 12.0 * fs_hz**2 / ((2.0 * math.pi) ** 2 * snr * n * (n**2 - 1))
    return math.sqrt(var)


def hann_psd_at(x: np.ndarray, fs_hz: float, frequency_hz: np.ndarray) -> np.ndarray:
    """One-sided Hann-tapered periodogram of ``x - mean(x)`` at the given frequencies,
    the signal's unit² per Hz (``scipy.signal.periodogram(x, fs, "hann")`` at those
    frequencies, evaluated as a direct DFT so that any grid is exact): ``2 |Σ w x
    e^{-2πift}|² / (fs Σ w²)``. A tone of peak amplitude ``A`` exactly at ``f`` reads
    ``A² T / 3`` there; noise of PSD ``S`` reads ``S`` on average; the integral over
    ``f ± 2/T`` (the main lobe) of a tone is ``A² / 2``, its power."""
    from scipy import signal

    fs = validate_fs(fs_hz)
    x = _as_signal(x, 4)
    w = signal.get_window("hann", x.size)
    f = np.asarray(frequency_hz, dtype=float)
    phase = np.exp(-2j * math.pi * np.multiply.outer(f, np.arange(x.size)) / fs)
    spectrum = phase @ ((x - x.mean()) * w)
    return 2.0 * np.abs(spectrum) ** 2 / (fs * float(np.sum(w * w)))
