"""The wrist accelerometer, ground truth of validation sessions.

In a session its clock is aligned on the voluntary shake as the color frames show it,
which has no skeleton latency and no tremor period to slip by; the skeleton's latency is
measured on the same shake and reported beside it (:func:`align`, by
:func:`~app.analysis.session_alignment.align_session`); its displacement is measured
along the forearm normal rotated into the sensor frame (gravity removed along the
sensor's orientation when it has a gyroscope), then windowed on the same starts as the
camera's methods. Alone (:func:`analyze_accelerometer`) its windows run on its own
clock. Both go through the shared chain's
:func:`~app.analysis.methods.chain.analyse_record_windows`.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from app.analysis.accelerometer import (
    AccelDisplacement,
    accelerometer_displacement_mm,
    accelerometer_windows,
)
from app.analysis.errors import AnalysisError, InvalidRecording, NothingToAnalyse
from app.analysis.geometry import forearm_normal_m
from app.analysis.io.accel import validate_accel, validate_gyro
from app.analysis.methods import poff
from app.analysis.methods.chain import NotCovered, analyse_record_windows
from app.analysis.methods.context import (
    MethodRun,
    Progress,
    SessionContext,
    WindowFacts,
    no_progress,
)
from app.analysis.methods.registry import MethodSpec, Stage
from app.analysis.recording import AccelRecording, Recording
from app.analysis.report import Alignment, AnalysisParameters, MethodResult
from app.analysis.window_metrics import WindowMetrics
from app.analysis.windows import WindowSpan

NAME = "accelerometer"
#: Below this normalised cross-correlation peak the accelerometer clock is not trusted.
MIN_ALIGNMENT_NCC = 0.5
UNCOVERED = "the accelerometer record does not cover this window"


def check(rec: Recording) -> None:
    """The reader's checks of the accelerometer, for recordings built in memory."""
    acc = rec.accelerometer
    if acc is None:
        return
    name = rec.manifest.accelerometer.file if rec.manifest.accelerometer else NAME
    problems = validate_accel(acc.times_s, acc.accel_ms2, name)
    if acc.gyro_rad_s is not None and acc.gyro_times_s is not None:
        problems += validate_gyro(acc.gyro_times_s, acc.gyro_rad_s, name)
    if problems:
        raise InvalidRecording(problems)


def applies(ctx: SessionContext) -> bool:
    """The session has a wrist accelerometer."""
    return ctx.rec.accelerometer is not None


def _metrics_of(disp: AccelDisplacement, params: AnalysisParameters, offset_s: float,
                drift_ppm: float | None):
    """One window's metrics on the Kinect time base (:func:`accelerometer_windows` one
    window at a time, so that one window the spectral chain refuses is reported, not
    fatal)."""

    def metrics_of(span: WindowSpan) -> WindowMetrics:
        m = accelerometer_windows(disp, [span.start_s], params.window_s, offset_s=offset_s,
                                  drift_ppm=drift_ppm, band_hz=params.band_hz,
                                  trim_s=params.trim_s, nfft=params.nfft,
                                  default_estimator=params.default_estimator)[0]
        if m is None:
            raise NotCovered(UNCOVERED)
        return m

    return metrics_of


def _session_normal_m(ctx: SessionContext) -> np.ndarray:
    """The forearm normal over the stationary windows' frames (camera space, (3,))."""
    limb = ctx.limb
    idx = np.concatenate([np.arange(s.i0, s.i1) for s in ctx.still])
    return forearm_normal_m(limb.elbow_m[idx], limb.wrist_m[idx], limb.side)


def align(ctx: SessionContext, acc: AccelRecording) -> tuple[Alignment, list[str]]:
    """The clock alignment (:func:`~app.analysis.session_alignment.align_session`): the
    offset from the shake in the color frames, the skeleton's latency beside it, the
    drift from POFF's stationary windows. Returns the alignment and its warnings; raises
    :class:`AnalysisError` when no offset can be given (an unclear lock says why)."""
    from app.analysis.session_alignment import align_session

    camera = ctx.run_of(poff.NAME)
    segments = [(o.signal.times_s, o.signal.displacement_mm)
                for o in (camera.windows if camera is not None else ()) if o.signal is not None]
    return align_session(ctx.rec, ctx.limb, _session_normal_m(ctx), segments,
                         band_hz=ctx.params.band_hz)


def run(ctx: SessionContext) -> MethodRun:
    """Align the accelerometer's clock (:func:`align`), then analyse its windows on the
    same starts as POFF (Kinect time base) along ``alignment.axis_sensor``. When the
    alignment fails or is weak the accelerometer is left out with a warning, never
    reported on its own clock next to the others."""
    acc, params, progress = ctx.rec.accelerometer, ctx.params, ctx.progress
    assert acc is not None
    t0 = time.perf_counter()
    progress("alignment", 0.0)
    try:
        alignment, warnings = align(ctx, acc)
    except AnalysisError as exc:
        return MethodRun(None, warnings=(
            f"the accelerometer could not be aligned to the Kinect clock ({exc}): "
            "accelerometer results omitted",), timings_s={NAME: time.perf_counter() - t0})
    progress("alignment", 1.0)
    if not alignment.ncc_peak >= MIN_ALIGNMENT_NCC:
        warnings.append(f"the accelerometer could not be aligned to the Kinect clock (NCC peak "
                        f"{alignment.ncc_peak:.2f} below {MIN_ALIGNMENT_NCC:.2f}; was the wrist "
                        "shaken at the start?): accelerometer results omitted")
        return MethodRun(None, warnings=tuple(warnings), alignment=alignment,
                         timings_s={NAME: time.perf_counter() - t0})
    progress(NAME, 0.0)
    disp = accelerometer_displacement_mm(acc, band_hz=params.band_hz, trim_s=params.trim_s,
                                         axis=alignment.axis_sensor)
    warnings.extend(disp.notes)
    progress(NAME, 0.5)
    result, windows = analyse_record_windows(
        ctx.windows, _metrics_of(disp, params, alignment.offset_s, alignment.drift_ppm), params)
    progress(NAME, 1.0)
    return MethodRun(result, windows, warnings=tuple(warnings), alignment=alignment,
                     session={"accelerometer_gyroscope": disp.gyroscope},
                     timings_s={NAME: time.perf_counter() - t0})


def analyze_accelerometer(acc: AccelRecording, params: AnalysisParameters | None = None,
                          progress: Progress | None = None, *, use_gyroscope: bool = True
                          ) -> MethodResult:
    """The accelerometer method alone on one recording, windows on its own clock.

    Windows of ``params.window_s`` every ``params.hop_s`` start ``trim_s`` after the
    record's first sample (the displacement's own trim). ``start_s`` values are seconds
    on the record's clock. A window the spectral chain refuses is reported with its
    reason, not fatal. Raises :class:`NothingToAnalyse` for a record too short for one
    window. ``use_gyroscope=False`` ignores the recording's gyroscope (gravity removed
    as one constant vector).
    """
    params = params or AnalysisParameters()
    progress = progress or no_progress
    progress(NAME, 0.0)
    disp = accelerometer_displacement_mm(acc, band_hz=params.band_hz, trim_s=params.trim_s,
                                         use_gyroscope=use_gyroscope)
    t0, t1 = float(disp.time_s[0]), float(disp.time_s[-1])
    spans: list[WindowSpan] = []
    while t0 + len(spans) * params.hop_s + params.window_s <= t1 + 1e-9:
        start = t0 + len(spans) * params.hop_s
        spans.append(WindowSpan(len(spans), start, params.window_s, 0, 0))
    if not spans:
        raise NothingToAnalyse(f"the accelerometer record covers {t1 - t0:.1f} s after trimming, "
                               f"shorter than one {params.window_s:g} s window")
    progress(NAME, 1.0)
    progress("spectra", 0.0)
    result, _ = analyse_record_windows([WindowFacts(s, None, True) for s in spans],
                                       _metrics_of(disp, params, 0.0, None), params)
    progress("spectra", 1.0)
    return result


def analyze_accelerometer_file(path: Path | str, format: str, units: str | None = None,
                               time_unit: str | None = None, channel: int | None = None,
                               params: AnalysisParameters | None = None,
                               progress: Progress | None = None, *,
                               gyroscope_channel: int | None = None,
                               gyroscope_units: str | None = None) -> MethodResult:
    """The accelerometer method alone on one file (:func:`analyze_accelerometer` after
    :func:`~app.analysis.io.accel.read_accel`).

    Raises :class:`InvalidRecording` for an unreadable file, a rate below 50 Hz, or a
    record too short for one window.
    """
    from app.analysis.io.accel import read_accel

    progress = progress or no_progress
    progress("decode", 0.0)
    acc = read_accel(Path(path), format, channel=channel, units=units, time_unit=time_unit,
                     gyroscope_channel=gyroscope_channel, gyroscope_units=gyroscope_units)
    progress("decode", 1.0)
    return analyze_accelerometer(acc, params, progress)


METHOD = MethodSpec(
    name=NAME, label="Accelerometer (ground truth)", short="Accelerometer",
    legend="Accelerometer (ground truth)", order=30, run_order=40,
    colour="bluish_green", dash="dot", symbol="diamond",
    fhir_text="Wrist accelerometer", fhir_device="wrist accelerometer",
    stages=(Stage("alignment", "aligning the clocks", 4.0),
            Stage(NAME, "processing the accelerometer", 6.0)),
    reference=True, check=check, applies=applies, run=run,
)
