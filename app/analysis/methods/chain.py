"""The window chain every method shares: each window's displacement resampled to uniform
time and through the spectral chain (:func:`~app.analysis.window_metrics.analyse_window`),
its quality (:mod:`~app.analysis.quality`), the report's window, the method's summary
and its trace stitched from the windows' band-passed segments.

Two entries: :func:`analyse_windows` for a method measured on the camera's clock from
the skeleton's windows (its stationary windows only, quality with the skeleton's
evidence), :func:`analyse_record_windows` for a record with a clock and metrics of its
own (the wrist IMU: every window, quality from the wrist's travel and the peak alone).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from app.analysis.detection import Detection, NoTremorPeak
from app.analysis.errors import AnalysisError
from app.analysis.methods.context import (
    SessionContext,
    WindowFacts,
    WindowOutcome,
    WindowSignal,
)
from app.analysis.quality import peak_evidence, stationarity_reason, summarize, window_quality
from app.analysis.report import (
    AnalysisParameters,
    MethodResult,
    Psd,
    Trace,
    WindowQuality,
    WindowResult,
)
from app.analysis.tracking import resample_uniform
from app.analysis.window_metrics import (
    WindowMetrics,
    analyse_window,
    undo_expected_exposure,
    undo_exposure,
)
from app.analysis.windows import WindowSpan

#: Frequencies kept in the report's PSDs (the band of interest and some context).
PSD_MAX_HZ = 20.0

#: A method's windows: the report's result and the typed outcome of each window.
Windows = tuple[MethodResult, tuple[WindowOutcome, ...]]


class NotCovered(Exception):
    """A record does not cover a window; the message is the window's reason, verbatim."""


def spectral(signal: WindowSignal, fs_hz: float, params: AnalysisParameters
             ) -> tuple[WindowMetrics, float]:
    """Resample a window's displacement to uniform time at ``fs_hz`` and run the spectral
    chain; returns the metrics and the time of the first trimmed sample."""
    grid, x = resample_uniform(signal.times_s, signal.displacement_mm, fs_hz)
    m = analyse_window(x, fs_hz, band_hz=params.band_hz, trim_s=params.trim_s,
                       burg_order=params.burg_order, nfft=params.nfft,
                       default_estimator=params.default_estimator)
    return m, float(grid[0] + m.trimmed_time_offset_s)


def _psd(m: WindowMetrics) -> Psd:
    # The displacement density (window_metrics.displacement_psd): tapered periodograms
    # averaged (multitaper), not a Burg model: it carries no AR order.
    keep = m.psd_frequency_hz <= PSD_MAX_HZ
    return Psd(frequency_hz=m.psd_frequency_hz[keep].tolist(), power=m.psd_power[keep].tolist(),
               estimator="periodogram", ar_order=None)


def window_result(span: WindowSpan, m: WindowMetrics | None, quality: WindowQuality
                  ) -> WindowResult:
    """The report's window: the metrics (none when the window was not measured) and the
    quality; usable when no reason stands against it."""
    return WindowResult(
        start_s=span.start_s, duration_s=span.duration_s,
        dominant_frequency_hz=None if m is None else m.dominant_frequency_hz,
        burg_frequency_hz=None if m is None else m.burg_frequency_hz,
        lsq_frequency_hz=None if m is None else m.lsq_frequency_hz,
        peak_to_peak_mm=None if m is None else m.peak_to_peak_mm,
        rms_mm=None if m is None else m.rms_mm,
        usable=not quality.reasons and m is not None,
        quality=quality,
        psd=None if m is None else _psd(m),
    )


def stitch(pieces: list[tuple[float, np.ndarray, float]]) -> Trace | None:
    """One trace from windows' band-passed segments ``(t0, values, fs)``, each sample
    taken from the first window that covers its time."""
    times: list[float] = []
    values: list[float] = []
    for t0, x, fs in sorted(pieces, key=lambda p: p[0]):
        t = t0 + np.arange(x.size) / fs
        keep = t > (times[-1] + 0.5 / fs) if times else np.ones(t.size, bool)
        times.extend(np.round(t[keep], 6).tolist())
        values.extend(x[keep].tolist())
    return Trace(time_s=times, displacement_mm=values) if times else None


@dataclass(frozen=True)
class _Step:
    """What measuring one window gave: the signal and metrics (with the time of the
    first trimmed sample), the peak test, why there is no peak (``no_peak``), or why
    the window was not measured (``failure``: the reason; ``error``: as raised)."""

    signal: WindowSignal | None = None
    metrics: WindowMetrics | None = None
    trace_start_s: float = 0.0
    detection: Detection | None = None
    no_peak: str | None = None
    failure: str | None = None
    error: str | None = None


def _chain(windows: Sequence[WindowFacts], measure: Callable[[WindowFacts], _Step],
           quality: Callable[[WindowFacts, _Step], WindowQuality],
           absence_caveat: str | None = None, scale_sd: float = 0.0,
           exposure_max_s: float = 0.0, exposure_s: float | None = None) -> Windows:
    outcomes, pieces = [], []
    for f in windows:
        step = measure(f)
        m = step.metrics
        if m is not None:
            pieces.append((step.trace_start_s, m.filtered, m.fs_hz))
        outcomes.append(WindowOutcome(
            span=f.span, result=window_result(f.span, m, quality(f, step)), signal=step.signal,
            metrics=m, detection=step.detection, error=step.error))
    results = [o.result for o in outcomes]
    summary = summarize(results, absence_caveat, scale_sd=scale_sd,
                        exposure_max_s=exposure_max_s, exposure_s=exposure_s)
    return (MethodResult(windows=results, summary=summary, trace=stitch(pieces)),
            tuple(outcomes))


def analyse_windows(ctx: SessionContext, signal_of: Callable[[WindowSpan], WindowSignal],
                    fs_hz: float, absence_caveat: str | None = None, scale_sd: float = 0.0,
                    exposure_max_s: float = 0.0, exposure_s: float | None = None) -> Windows:
    """A camera-clock method over the session's windows: ``signal_of(span)`` gives the
    displacement of each stationary window (or raises ``ValueError`` or
    :class:`AnalysisError` with the reason), resampled at ``fs_hz`` and analysed.
    ``absence_caveat``: why this method cannot tell that a tremor is absent; ``scale_sd``
    and ``exposure_max_s``: the mm scale's relative uncertainty and the longest exposure
    a frame can have had, for the amplitude's interval (see
    :func:`~app.analysis.quality.summarize`); ``exposure_s``: the frames' exposure where
    the recording states it, undone in each window's amplitudes and PSD
    (:func:`~app.analysis.window_metrics.undo_exposure`) with its uncertainty carried
    into the interval; without it, a positive ``exposure_max_s`` is undone as an
    exposure uniform up to it (:func:`~app.analysis.window_metrics.
    undo_expected_exposure`) and the interval spans its two extremes."""
    params, limb = ctx.params, ctx.limb

    def measure(f: WindowFacts) -> _Step:
        if not f.stationary:
            return _Step()
        signal = None
        try:
            signal = signal_of(f.span)
            m, t_first = spectral(signal, fs_hz, params)
            if exposure_s is not None:
                m = undo_exposure(m, exposure_s)
            elif exposure_max_s > 0:
                m = undo_expected_exposure(m, exposure_max_s)
        except NoTremorPeak as exc:
            return _Step(signal, detection=exc.detection, no_peak=str(exc))
        except (ValueError, AnalysisError) as exc:
            return _Step(signal, failure=f"not analysed: {exc}", error=str(exc))
        return _Step(signal, m, t_first, m.detection)

    def quality(f: WindowFacts, step: _Step) -> WindowQuality:
        sl = slice(f.span.i0, f.span.i1)
        signal, m = step.signal, step.metrics
        travel = float("nan") if f.travel_mm is None else f.travel_mm
        q = window_quality(limb.wrist_state[sl], limb.elbow_state[sl], travel,
                           params.max_travel_mm, snr_db=None if m is None else m.snr_db,
                           flow_r2=None if signal is None else signal.flow_r2,
                           n_points=None if signal is None else signal.n_points,
                           failure=step.failure, detection=step.detection,
                           no_peak=step.no_peak)
        if signal is not None and signal.displacement is not None:
            q = q.model_copy(update={"displacement": signal.displacement})
        return q

    return _chain(ctx.windows, measure, quality, absence_caveat, scale_sd, exposure_max_s,
                  exposure_s)


def analyse_record_windows(windows: Sequence[WindowFacts],
                           metrics_of: Callable[[WindowSpan], WindowMetrics],
                           params: AnalysisParameters) -> Windows:
    """A record with its own metrics per window (the wrist IMU's, on its aligned clock):
    ``metrics_of(span)`` measures each window, or raises :class:`NotCovered` or
    :class:`AnalysisError` with the reason. Every window is measured; one is usable when
    the record covers it, its peak stands above its noise floor and, where the skeleton
    says so (``travel_mm``), the limb was still."""

    def measure(f: WindowFacts) -> _Step:
        try:
            m = metrics_of(f.span)
        except NoTremorPeak as exc:
            return _Step(detection=exc.detection, no_peak=str(exc))
        except NotCovered as exc:
            return _Step(failure=str(exc), error=str(exc))
        except AnalysisError as exc:
            return _Step(failure=f"not analysed: {exc}", error=str(exc))
        return _Step(metrics=m, trace_start_s=f.span.start_s + m.trimmed_time_offset_s,
                     detection=m.detection)

    def quality(f: WindowFacts, step: _Step) -> WindowQuality:
        m, travel = step.metrics, f.travel_mm
        known = travel is not None and bool(np.isfinite(travel))
        reasons = []
        if known and travel is not None and travel >= params.max_travel_mm:
            reasons.append(stationarity_reason(travel, params.max_travel_mm))
        if m is None and step.no_peak is None and step.failure:
            reasons.append(step.failure)
        evidence, peak_reason = peak_evidence(step.detection, step.no_peak)
        if peak_reason:
            reasons.append(peak_reason)
        return WindowQuality(wrist_travel_mm=float(travel) if known and travel is not None
                             else None,
                             snr_db=None if m is None else float(np.clip(m.snr_db, -200, 200)),
                             reasons=reasons, **evidence)

    return _chain(windows, measure, quality)
