"""One session in, one report out: every measurement method that applies to it.

Steps (thesis chapter 3; see each module):

1. the limb's joints at the color frame times (:mod:`~app.analysis.limb`); every method
   measures along the one forearm normal of :mod:`~app.analysis.geometry`, with the
   same sign;
2. windows of ``window_s`` every ``hop_s`` (:mod:`~app.analysis.windows`), analysed when
   the wrist travels less than ``max_travel_mm``;
3. the methods of :mod:`app.analysis.methods`, in their run order, each where it applies
   (POFF and the Kinect baseline always; the accelerometer with an IMU, the marker when
   the manifest declares one, the fusion when the accelerometer's clock locked), each
   given a :class:`~app.analysis.methods.context.SessionContext` with the runs of the
   methods before it, each window through the shared chain
   (:mod:`~app.analysis.methods.chain`);
4. the report: every method's result, its warnings, the clock alignment, quality and
   summaries (:mod:`~app.analysis.quality`).

Progress stages, in the order they happen: ``decode`` (the bundle read), then the
methods' own (:func:`~app.analysis.methods.analysis_stages`: ``flow``, ``spectra``,
``marker``, ``alignment``, ``accelerometer``, ``fusion``).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from app.analysis.errors import NothingToAnalyse
from app.analysis.limb import LimbAtFrames, limb_at_frames, projection_notes
from app.analysis.methods import clinical, in_run_order, registered
from app.analysis.methods.accelerometer import (
    analyze_accelerometer,
    analyze_accelerometer_file,
)
from app.analysis.methods.context import (
    Method,
    MethodRun,
    Progress,
    SessionContext,
    no_progress,
    window_facts,
)
from app.analysis.quality import compression_warning
from app.analysis.recording import TRACKED, Recording
from app.analysis.report import AnalysisParameters, Methods, Report, SessionFacts
from app.analysis.windows import plan_windows

__all__ = ["ALGORITHM_VERSION", "analyze_accelerometer", "analyze_accelerometer_file",
           "analyze_bundle", "analyze_session"]

#: Stored with every report. 1.1.0 (2026-12-13): the spectral peak is a local maximum one
#: resolution cell inside the band (no edge artefacts from sub-band motion), tracked
#: points advance perpendicular to the forearm only, the spectral SNR integrates the
#: Burg model exactly; the same bundle can read otherwise than under 1.0.0. 1.2.0: every
#: method measures along one forearm normal with one sign (the Kinect baseline on its body
#: frames' own timestamps, the accelerometer along the normal rotated into its frame), the
#: clock offset is refined on POFF, joints are projected through depth-to-color extrinsics.
#: 1.3.0: the green-marker baseline and the camera + IMU fusion are reported where the
#: session supports them; with a gyroscope the accelerometer's gravity follows the sensor's
#: orientation (POFF and the Kinect baseline read as under 1.2.0). 2.0.0: report schema 3
#: (amplitude intervals, band detection limits, constancy, advice); each window tests its
#: most significant peak against a simulated-null threshold and the session verdict is a
#: binomial test over windows; the accelerometer's clock comes from the shake in the color
#: frames (the skeleton's lag reported apart); fusion only on a clock it can verify; POFF
#: reports the forearm's rigid registration where it and the flow agree on a tremor.
#: 2.1.0: a session's detection limits are the peak-to-peak called ``tremor`` with
#: probability 0.95 (0.9 under 2.0.0), from a floor fitted without the tremor's lobes,
#: harmonics and skirts; verdicts are unchanged.
#: The shake's offset carries its standard error (``offset_sd_s``: Student's quantile on
#: the jackknife's blocks and an error common to all blocks) and is refused where its
#: 95 % bound exceeds 5 ms; close candidates of the coarse match are decided by the fine
#: match, each band and block weighted by its coherence; close lobes of the shake's
#: waveform match are told apart by the shake's envelope.
#: Where the manifest states the color frames' exposure (``color_exposure_us``)
#: POFF divides each window's amplitudes and PSD by the exposure's ``sinc(f T)`` and its
#: interval carries the exposure's uncertainty; where it states none, by the mean of
#: ``sinc(f T)`` over an exposure uniform within the frame interval, and the interval
#: spans no exposure to one of a whole frame interval.
ALGORITHM_VERSION = "poff-2.1.0"


def _session_facts(rec: Recording, limb: LimbAtFrames) -> SessionFacts:
    m, v = rec.manifest, rec.video
    z = limb.wrist_m[:, 2]
    acc = rec.accelerometer
    return SessionFacts(
        acquired_at=m.acquired_at, station_id=m.station_id, limb=m.limb, pose=m.pose,
        clothing=m.clothing,
        duration_s=float(v.frame_times_s[-1] - v.frame_times_s[0] + 1.0 / v.fps),
        n_frames=v.n_frames, fps=float(v.fps), video_width=v.width, video_height=v.height,
        video_codec=v.codec, body_id=str(rec.skeleton.body_id),
        wrist_depth_m=float(np.nanmedian(z)) if np.isfinite(z).any() else None,
        accelerometer_device=None if m.accelerometer is None else m.accelerometer.device,
        accelerometer_rate_hz=None if acc is None else float(acc.rate_hz),
    )


def _session_warnings(rec: Recording, limb: LimbAtFrames, runs: dict[str, MethodRun]
                      ) -> list[str]:
    """The session's own warnings after the methods': the video's compression, no usable
    window of the clinical method, a wrist the skeleton rarely tracked."""
    warnings = []
    warning = compression_warning(rec.video)
    if warning:
        warnings.append(warning)
    main = clinical()
    result = runs[main.name].result
    if result is not None and result.summary.n_windows == 0 \
            and result.summary.verdict != "no_tremor":
        warnings.append(f"no usable {main.short} window: see each window's reasons")
    wrist_tracked = float(np.mean(limb.wrist_state == TRACKED))
    if wrist_tracked < 0.5:
        warnings.append(f"the wrist is tracked in only {100 * wrist_tracked:.0f} % of frames")
    return warnings


def _report(rec: Recording, limb: LimbAtFrames, params: AnalysisParameters,
            runs: dict[str, MethodRun], warnings: list[str]) -> Report:
    """The report of the methods' runs (in run order: their warnings in that order)."""
    timings: dict[str, float] = {}
    facts: dict[str, object] = {}
    for r in runs.values():
        warnings.extend(r.warnings)
        facts.update(r.session)
        for stage, seconds in r.timings_s.items():
            timings[stage] = timings.get(stage, 0.0) + seconds
    warnings.extend(_session_warnings(rec, limb, runs))
    alignment = next((r.alignment for r in runs.values() if r.alignment is not None), None)
    flow_used = next((r.flow_used for r in runs.values() if r.flow_used is not None), None)
    return Report(algorithm_version=ALGORITHM_VERSION,
                  session=_session_facts(rec, limb).model_copy(update=facts),
                  parameters=params,
                  methods=Methods(**{name: r.result for name, r in runs.items()}),
                  alignment=alignment, warnings=warnings, flow_used=flow_used,
                  timings_s={k: round(v, 3) for k, v in timings.items()})


def analyze_session(rec: Recording, params: AnalysisParameters | None = None,
                    progress: Progress | None = None) -> Report:
    """Analyse one read session: every method that applies, per window and summarised.

    Raises
    ------
    InvalidRecording
        No wrist or elbow joint for the limb, NaN joint positions, video and skeleton
        that do not overlap in time, an accelerometer below 50 Hz.
    NothingToAnalyse
        No window in which the wrist stays within ``max_travel_mm``.
    """
    params = params or AnalysisParameters()
    progress = progress or no_progress
    warnings: list[str] = list(rec.notes)
    method: Method
    for method in registered():
        if method.check is not None:
            method.check(rec)
    limb = limb_at_frames(rec)
    warnings += projection_notes(rec)
    spans = plan_windows(limb.times_s, params.window_s, params.hop_s)
    if not spans:
        raise NothingToAnalyse(f"the video lasts {limb.times_s[-1] - limb.times_s[0]:.1f} s, "
                               f"shorter than one {params.window_s:g} s window")
    windows = window_facts(limb, spans, params.max_travel_mm)
    if not any(f.stationary for f in windows):
        travels = [f.travel_mm for f in windows
                   if f.travel_mm is not None and np.isfinite(f.travel_mm)]
        least = min(travels) if travels else float("nan")
        raise NothingToAnalyse(
            f"no stationary window: the wrist moved at least {least / 10:.1f} cm "
            f"in every {params.window_s:g} s window (limit "
            f"{params.max_travel_mm / 10:.0f} cm)")
    runs: dict[str, MethodRun] = {}
    for method in in_run_order():
        ctx = SessionContext(rec, limb, windows, params, progress, dict(runs))
        if method.applies is None or method.applies(ctx):
            runs[method.name] = method.run(ctx)
    return _report(rec, limb, params, runs, warnings)


def analyze_bundle(path: Path | str, params: AnalysisParameters | None = None,
                   progress: Progress | None = None, *, verify_hashes: bool = True) -> Report:
    """Open a bundle (directory or archive) and analyse it (see :func:`analyze_session`).

    ``verify_hashes=False`` skips re-hashing the files against the manifest, for a caller
    that has just checked every file's SHA-256 itself (the pipeline's materialisation).
    """
    from app.analysis.io.bundle import open_bundle

    progress = progress or no_progress
    t0 = time.perf_counter()
    progress("decode", 0.0)
    with open_bundle(path, verify_hashes=verify_hashes) as rec:
        read_s = time.perf_counter() - t0
        progress("decode", 1.0)
        report = analyze_session(rec, params, progress)
    report.timings_s["read"] = round(read_s, 3)
    return report
