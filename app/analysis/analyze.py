"""One session in, one report out: POFF, the Kinect baseline, the accelerometer and the
camera + IMU fusion.

Steps (thesis chapter 3; see each module):

1. windows of ``window_s`` every ``hop_s`` (:mod:`~app.analysis.windows`), analysed when
   the wrist travels less than ``max_travel_mm``;
2. POFF: one pass over the video (each frame decoded once, even where windows overlap);
   dense flow between consecutive frames, on the union of the active windows' forearm
   ROIs (``roi`` mode) or on the whole frame (``full`` mode); forearm points advanced
   by it and the rigid-limb fit read at the wrist (:mod:`~app.analysis.tracking`);
   pixels to mm by the wrist depth over ``fx``;
3. the Kinect baseline: the skeleton's wrist along the forearm normal, on the body
   frames' own timestamps (:mod:`~app.analysis.kinect`); every method measures along
   the one normal of :mod:`~app.analysis.geometry`, with the same sign;
4. both resampled to uniform time (POFF at the video's median frame rate, the Kinect
   at the body frames' median rate) and passed through
   :func:`~app.analysis.window_metrics.analyse_window`;
5. the accelerometer, when the bundle has one: its clock aligned on the Kinect wrist
   track and refined on POFF's displacement (no skeleton latency), its displacement
   measured along the forearm normal rotated into the sensor frame (gravity removed
   along the sensor's orientation when it has a gyroscope:
   ``session.accelerometer_gyroscope``), then windowed on the same starts as POFF;
6. the green-marker baseline, when the manifest declares a marker
   (:mod:`~app.analysis.marker`): the marker segmented by LDA in the color frames of the
   stationary windows, its centroid along the same forearm normal, on the color frames'
   times;
7. the camera + IMU fusion, when the accelerometer's clock locked: per window an
   extended Kalman filter and smoother (:mod:`~app.analysis.fusion`) predicted with the
   IMU along the same axis and corrected with POFF's displacement, then the same
   spectral chain as POFF (research only: the clinical summary is POFF's);
8. quality and summaries (:mod:`~app.analysis.quality`).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.analysis.detection import Detection, NoTremorPeak
from app.analysis.errors import (
    AnalysisError,
    InvalidRecording,
    InvalidSignal,
    NothingToAnalyse,
    Problem,
)
from app.analysis.filters import bandpass, trim_edges
from app.analysis.flow import DenseFlow, flow_after_probe
from app.analysis.geometry import forearm_normal_m
from app.analysis.io.accel import validate_accel, validate_gyro
from app.analysis.io.body import interpolate_joint, limb_joints
from app.analysis.io.calibration import joints_to_color_px, nominal_extrinsics_notes
from app.analysis.io.video import iter_gray_frames, iter_gray_roi_frames
from app.analysis.kinect import wrist_perpendicular_mm
from app.analysis.quality import (
    compression_warning,
    motion_codec_caveat,
    peak_evidence,
    stationarity_reason,
    summarize,
    window_quality,
)
from app.analysis.recording import TRACKED, AccelRecording, SessionRecording
from app.analysis.report import (
    Alignment,
    AnalysisParameters,
    MethodResult,
    Methods,
    Psd,
    Report,
    SessionFacts,
    Trace,
    WindowQuality,
    WindowResult,
)
from app.analysis.tracking import (
    PointTracker,
    RigidFit,
    fit_rigid_limb,
    place_forearm_points,
    resample_uniform,
)
from app.analysis.window_metrics import WindowMetrics, analyse_window
from app.analysis.windows import Roi, WindowSpan, forearm_roi, plan_windows, wrist_travel_mm

#: Stored with every report. 1.1.0 (2026-12-13): the spectral peak is a local maximum one
#: resolution cell inside the band (no edge artefacts from sub-band motion), tracked
#: points advance perpendicular to the forearm only, the spectral SNR integrates the
#: Burg model exactly; the same bundle can read otherwise than under 1.0.0. 1.2.0: every
#: method measures along one forearm normal with one sign (the Kinect baseline on its body
#: frames' own timestamps, the accelerometer along the normal rotated into its frame), the
#: clock offset is refined on POFF, joints are projected through depth-to-color extrinsics.
#: 1.3.0: the green-marker baseline and the camera + IMU fusion are reported where the
#: session supports them; with a gyroscope the accelerometer's gravity follows the sensor's
#: orientation (POFF and the Kinect baseline read as under 1.2.0).
ALGORITHM_VERSION = "poff-1.3.0"

#: Below this normalised cross-correlation peak the accelerometer clock is not trusted.
MIN_ALIGNMENT_NCC = 0.5

Progress = Callable[[str, float], None]

#: Frequencies kept in the report's PSDs (the band of interest and some context).
PSD_MAX_HZ = 20.0
#: Forearm points: along elbow→wrist, and lines across.
N_ALONG, N_ACROSS = 15, 3
#: Extra room around the forearm's joints in the ROI: this share of the forearm length,
#: and at least this many pixels (tremor, joint noise, DIS patch borders).
ROI_MARGIN_FRACTION, ROI_MIN_MARGIN_PX = 0.2, 24.0
#: Where a hand joint is missing the hand is taken to reach this far past the wrist
#: (share of the forearm length).
HAND_EXTENT_FRACTION = 0.6


@dataclass(frozen=True)
class BodyTrack:
    """The analysed limb's elbow and wrist on the body frames' own timestamps."""

    times_s: np.ndarray
    wrist_m: np.ndarray
    elbow_m: np.ndarray

    @property
    def rate_hz(self) -> float:
        """Median body frame rate (about 30 Hz on the Kinect v2)."""
        return float(1.0 / np.median(np.diff(self.times_s)))

    def between(self, t0_s: float, t1_s: float) -> slice:
        """The body frames with ``t0_s <= t <= t1_s``."""
        i0 = np.searchsorted(self.times_s, t0_s, side="left")
        i1 = np.searchsorted(self.times_s, t1_s, side="right")
        return slice(int(i0), int(i1))


@dataclass(frozen=True)
class LimbAtFrames:
    """The analysed limb's joints resampled at the color frame times (``body``: the
    elbow and wrist at their own body frames, which the Kinect baseline analyses)."""

    times_s: np.ndarray
    wrist_m: np.ndarray
    wrist_px: np.ndarray
    wrist_state: np.ndarray
    elbow_m: np.ndarray
    elbow_px: np.ndarray
    elbow_state: np.ndarray
    hand_px: np.ndarray
    body: BodyTrack
    side: str


def _noop(stage: str, fraction: float) -> None:
    return None


# --------------------------------------------------------------------------- checks
def _joint_at_frames(rec: SessionRecording, name: str, times_s: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    track = rec.skeleton.joint(name)
    bad = ~np.isfinite(track.position_m).all(axis=1)
    if bad.any():
        raise InvalidRecording(Problem(
            rec.manifest.body_file,
            f"{name} has NaN positions in {int(bad.sum())} of "
            f"{bad.size} body frames (first at {track.times_s[bad][0]:.3f} s)"))
    pos, px, state = interpolate_joint(track, times_s)
    missing = ~np.isfinite(px).all(axis=1) & np.isfinite(pos).all(axis=1)
    if missing.any():  # unmappable or no color coordinates: project with the calibration
        px[missing] = joints_to_color_px(pos[missing], rec.calibration)
    return pos, px, state


def _projection_notes(rec: SessionRecording) -> list[str]:
    """The nominal-extrinsics warning when a long-layout limb joint had to be projected
    (the wide layout always is, and its reader says so; an Azure Kinect capture carries
    its extrinsics)."""
    kinect = rec.manifest.kinect
    if kinect is None or kinect.body_format != "long":
        return []
    _, elbow_name, wrist_name = limb_joints(rec.side)
    for name in (elbow_name, wrist_name, f"Hand{rec.side}"):
        track = rec.skeleton.joints.get(name)
        if track is not None and (~np.isfinite(track.color_px).all(axis=1)
                                  & np.isfinite(track.position_m).all(axis=1)).any():
            return nominal_extrinsics_notes(rec.calibration, kinect.calibration)
    return []


def limb_at_frames(rec: SessionRecording) -> LimbAtFrames:
    """Elbow, wrist (and hand) of the manifest's limb at the color frame times.

    Raises :class:`InvalidRecording` when a joint is missing or holds NaN positions, and
    when the skeleton and the video do not overlap in time.
    """
    side = rec.side
    _, elbow_name, wrist_name = limb_joints(side)
    times = rec.video.frame_times_s
    wrist_track = rec.skeleton.joint(wrist_name)
    rec.skeleton.joint(elbow_name)
    if times.size < 2:
        raise InvalidRecording(Problem(
            rec.manifest.video_file,
            f"the video has {times.size} frame(s); at least 2 are needed"))
    overlap_s = min(times[-1], wrist_track.times_s[-1]) - max(times[0], wrist_track.times_s[0])
    if overlap_s <= 0:
        raise InvalidRecording(Problem(
            rec.manifest.body_file,
            f"skeleton ({wrist_track.times_s[0]:.2f} to "
            f"{wrist_track.times_s[-1]:.2f} s) and video ({times[0]:.2f} "
            f"to {times[-1]:.2f} s) do not overlap in time"))
    wrist_m, wrist_px, wrist_state = _joint_at_frames(rec, wrist_name, times)
    elbow_m, elbow_px, elbow_state = _joint_at_frames(rec, elbow_name, times)
    hand_name = f"Hand{side}"
    if hand_name in rec.skeleton.joints:
        _, hand_px, _ = _joint_at_frames(rec, hand_name, times)
    else:
        hand_px = wrist_px + HAND_EXTENT_FRACTION * (wrist_px - elbow_px)
    return LimbAtFrames(times, wrist_m, wrist_px, wrist_state, elbow_m, elbow_px, elbow_state,
                        hand_px, _body_track(rec, elbow_name, wrist_name), side)


def _body_track(rec: SessionRecording, elbow_name: str, wrist_name: str) -> BodyTrack:
    """Elbow and wrist at the wrist's body frames (the elbow interpolated only where a
    layout gives it other frames)."""
    wrist = rec.skeleton.joint(wrist_name)
    elbow = rec.skeleton.joint(elbow_name)
    if elbow.times_s.shape == wrist.times_s.shape and np.array_equal(elbow.times_s,
                                                                     wrist.times_s):
        elbow_m = elbow.position_m
    else:
        elbow_m = interpolate_joint(elbow, wrist.times_s)[0]
    return BodyTrack(wrist.times_s, wrist.position_m, elbow_m)


# --------------------------------------------------------------------------- POFF
@dataclass
class _PoffWindow:
    span: WindowSpan
    roi: Roi
    tracker: PointTracker


def _window_roi(limb: LimbAtFrames, span: WindowSpan, width: int, height: int) -> Roi:
    sl = slice(span.i0, span.i1)
    length = np.nanmedian(np.hypot(*(limb.wrist_px[sl] - limb.elbow_px[sl]).T))
    margin = max(ROI_MIN_MARGIN_PX, ROI_MARGIN_FRACTION * float(length))
    pts = np.concatenate([limb.elbow_px[sl], limb.wrist_px[sl], limb.hand_px[sl]])
    return forearm_roi(pts, width, height, margin)


def _start_points(limb: LimbAtFrames, span: WindowSpan):
    """Points on the forearm from the Kinect's elbow and wrist at the window's first frame.

    The joints are smoothed by the median of the window's first 5 frames, which keeps a
    single noisy skeleton frame from misplacing the whole point set.
    """
    k = slice(span.i0, min(span.i0 + 5, span.i1))
    elbow = np.nanmedian(limb.elbow_px[k], axis=0)
    wrist = np.nanmedian(limb.wrist_px[k], axis=0)
    return place_forearm_points(elbow, wrist, limb.side, n_along=N_ALONG, n_across=N_ACROSS)


def track_forearm(rec: SessionRecording, limb: LimbAtFrames, spans: list[WindowSpan],
                  mode: str = "roi", flow_method: str = "farneback",
                  progress: Progress = _noop, band_hz: tuple[float, float] = (1.0, 10.0)
                  ) -> dict[int, RigidFit]:
    """POFF steps 2-4 for the given windows in one pass over the video.

    Returns the rigid-limb fit (wrist displacement in pixels per frame) per window index.
    """
    if mode not in ("roi", "full"):
        raise ValueError(f"mode must be 'roi' or 'full', got {mode!r}")
    if not spans:
        return {}
    video = rec.video
    windows = [_PoffWindow(s, _window_roi(limb, s, video.width, video.height),
                           PointTracker(_start_points(limb, s))) for s in spans]
    flow = DenseFlow(flow_method)
    lo = 0 if mode == "full" else min(s.i0 for s in spans)
    hi = video.n_frames if mode == "full" else max(s.i1 for s in spans)
    n_pairs = max(hi - lo - 1, 1)
    prev = None
    report_every = max(1, n_pairs // 50)
    name = rec.manifest.video_file
    if mode == "full":
        frames = iter_gray_frames(video.path, lo, hi, name=name)
    else:  # only the union of the windows' ROIs is decoded (partial JPEG decode for MJPEG)
        region = windows[0].roi
        for w in windows[1:]:
            region = region.union(w.roi)
        frames = iter_gray_roi_frames(video.path, (region.x0, region.y0, region.x1, region.y1),
                                      lo, hi, name=name)
    for i, gray in enumerate(frames, start=lo):
        if prev is not None:
            active = [w for w in windows if w.span.i0 <= i - 1 and i < w.span.i1]
            if mode == "full":
                field = flow(prev, gray)
                for w in active:
                    w.tracker.advance(field)
            elif active:
                roi = active[0].roi
                for w in active[1:]:
                    roi = roi.union(w.roi)
                local = Roi(roi.x0 - region.x0, roi.y0 - region.y0,
                            roi.x1 - region.x0, roi.y1 - region.y0)
                field = flow(local.crop(prev), local.crop(gray))
                for w in active:
                    w.tracker.advance(field, roi.origin_px)
            if (i - lo) % report_every == 0:
                progress("flow", (i - lo) / n_pairs)
        prev = gray
    progress("flow", 1.0)
    fits = {}
    for w in windows:
        try:
            fits[w.span.index] = fit_rigid_limb(w.tracker.perpendicular_px(),
                                                w.tracker.points.along,
                                                fs_hz=float(video.fps), band_hz=band_hz)
        except ValueError:
            continue
    return fits


# --------------------------------------------------------------------------- windows
def _psd(m: WindowMetrics) -> Psd:
    keep = m.psd_frequency_hz <= PSD_MAX_HZ
    return Psd(frequency_hz=m.psd_frequency_hz[keep].tolist(), power=m.psd_power[keep].tolist(),
               estimator="burg", ar_order=m.burg_order)


def _metrics(x_mm: np.ndarray, times_s: np.ndarray, fs_hz: float, params: AnalysisParameters
             ) -> tuple[WindowMetrics, float]:
    """Resample to uniform time and run the spectral chain; returns metrics and the
    time of the first trimmed sample."""
    grid, x = resample_uniform(times_s, x_mm, fs_hz)
    m = analyse_window(x, fs_hz, band_hz=params.band_hz, trim_s=params.trim_s,
                       burg_order=params.burg_order, nfft=params.nfft,
                       default_estimator=params.default_estimator)
    return m, float(grid[0] + m.trimmed_time_offset_s)


def _window_result(span: WindowSpan, m: WindowMetrics | None, quality) -> WindowResult:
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


def _stitch(pieces: list[tuple[float, np.ndarray, float]]) -> Trace | None:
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
class _SpanFacts:
    span: WindowSpan
    travel_mm: float
    stationary: bool


def _analyse_method(facts: list[_SpanFacts], limb: LimbAtFrames, fs_hz: float,
                    params: AnalysisParameters, signal_of,
                    absence_caveat: str | None = None) -> MethodResult:
    """Windows of one Kinect-clock method; ``signal_of(span)`` gives ``(x_mm, times_s,
    r2, n_points)`` or raises ``ValueError`` with the reason. ``absence_caveat``: why
    this method cannot tell that a tremor is absent (see :func:`summarize`)."""
    results, pieces = [], []
    for f in facts:
        sl = slice(f.span.i0, f.span.i1)
        m = failure = no_peak = None
        detection: Detection | None = None
        r2 = n_points = None
        if f.stationary:
            try:
                x_mm, t_s, r2, n_points = signal_of(f.span)
                m, t_first = _metrics(x_mm, t_s, fs_hz, params)
                pieces.append((t_first, m.filtered, fs_hz))
                detection = m.detection
            except NoTremorPeak as exc:
                detection, no_peak = exc.detection, str(exc)
            except (ValueError, AnalysisError) as exc:
                failure = f"not analysed: {exc}"
        q = window_quality(limb.wrist_state[sl], limb.elbow_state[sl], f.travel_mm,
                           params.max_travel_mm, snr_db=None if m is None else m.snr_db,
                           flow_r2=r2, n_points=n_points, failure=failure,
                           detection=detection, no_peak=no_peak)
        results.append(_window_result(f.span, m, q))
    return MethodResult(windows=results, summary=summarize(results, absence_caveat),
                        trace=_stitch(pieces))


def _segments(spans: list[WindowSpan], signal_of) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(times_s, x_mm)`` of every window ``signal_of`` can measure."""
    pieces = []
    for span in spans:
        try:
            x_mm, t_s, _, _ = signal_of(span)
        except ValueError:
            continue
        pieces.append((t_s, x_mm))
    return pieces


# --------------------------------------------------------------------------- marker
def _marker(rec: SessionRecording, limb: LimbAtFrames, facts: list[_SpanFacts],
            still: list[WindowSpan], params: AnalysisParameters, warnings: list[str],
            progress: Progress) -> MethodResult | None:
    """The green-marker baseline (:mod:`~app.analysis.marker`) on the stationary windows'
    frames, when the manifest declares a marker; ``None`` otherwise. A frame where the
    marker is not found makes its window not usable, with the reason."""
    if rec.manifest.marker is None:
        return None
    from app.analysis.io.video import iter_color_frames
    from app.analysis.marker import (
        MarkerNotFound,
        marker_displacement_mm,
        track_marker,
        train_on_frame,
        window_marker_depth_m,
    )

    video = rec.video
    lo, hi = min(s.i0 for s in still), max(s.i1 for s in still)
    z_m = limb.wrist_m[:, 2].astype(np.float64)
    z_m = np.where(np.isfinite(z_m) & (z_m > 0), z_m, np.nanmedian(z_m))
    px_per_mm = rec.calibration.color.fx / (z_m * 1000.0)
    n = max(hi - lo, 1)
    progress("marker", 0.0)
    # trained where the wrist is stillest (see app.analysis.marker, step 1)
    train_at = min((f for f in facts if f.stationary), key=lambda f: f.travel_mm).span.i0
    name = rec.manifest.video_file
    try:
        frame = next(iter(iter_color_frames(video.path, train_at, train_at + 1, name=name)))
        model, _ = train_on_frame(frame, train_at, limb.wrist_px, px_per_mm, video.width,
                                  video.height)
        track = track_marker(iter_color_frames(video.path, lo, hi, name=name), lo,
                             limb.wrist_px, px_per_mm, limb.times_s, video.width, video.height,
                             progress=lambda k: progress("marker", k / n), model=model)
        lost_reason = None
    except MarkerNotFound as exc:
        track, lost_reason = None, f"no {rec.manifest.marker.color} marker: {exc}"
        warnings.append(f"the manifest declares a {rec.manifest.marker.color} marker but the "
                        f"training frame shows none ({exc}): no marker results")
    progress("marker", 1.0)
    if track is not None and not track.found.all():
        n_lost = int((~track.found).sum())
        warnings.append(f"the marker was not found in {n_lost} of {track.found.size} tracked "
                        "frames: windows holding them are not usable for the marker")
    marker_z = _marker_depth(rec, track, z_m)
    sources: dict[int, str | None] = {}

    def marker_signal(span: WindowSpan):
        if track is None:
            raise ValueError(lost_reason)
        sl = slice(span.i0, span.i1)
        centroid, found = track.at(span.i0, span.i1)
        if not found.all():
            first = float(limb.times_s[span.i0 + int(np.argmin(found))])
            raise ValueError(f"the marker was not found in {int((~found).sum())} of "
                             f"{found.size} frames (first at {first:.2f} s)")
        depth_m, why_not = (float("nan"), "the bundle has no depth frames") if marker_z is None \
            else window_marker_depth_m(marker_z, span.i0, span.i1)
        sources[span.i0] = why_not
        if why_not is not None:
            depth_m = float(np.nanmedian(limb.wrist_m[sl, 2]))
        x_mm = marker_displacement_mm(centroid, depth_m, rec.calibration.color,
                                      limb.elbow_m[sl], limb.wrist_m[sl], limb.elbow_px[sl],
                                      limb.wrist_px[sl], limb.side,
                                      rec.calibration.depth_to_color)
        return x_mm, limb.times_s[sl], None, None

    result = _analyse_method(facts, limb, float(video.fps), params, marker_signal)
    if marker_z is not None:
        warnings.extend(_marker_depth_notes(sources))
    return result


def _marker_depth(rec: SessionRecording, track, wrist_z_m: np.ndarray):
    """The marker's depth per tracked frame from the bundle's depth frames (a
    :class:`~app.analysis.marker.MarkerDepth`), or None without depth frames."""
    if track is None or rec.depth_dir is None or rec.calibration.depth is None:
        return None
    from app.analysis.io.depth import DepthFrames
    from app.analysis.marker import marker_depths_m

    kinect = rec.manifest.kinect
    frames = DepthFrames(rec.depth_dir, rec.calibration.depth,
                         name=kinect.depth if kinect is not None and kinect.depth else "depth")
    return marker_depths_m(track, frames.read_mm, wrist_z_m, rec.calibration)


def _marker_depth_notes(sources: dict[int, str | None]) -> list[str]:
    """What the marker's windows took their depth from, in words."""
    fallback = {i0: why for i0, why in sources.items() if why is not None}
    if not sources:
        return []
    head = (f"the marker's depth: the median depth of its pixels in the depth frames in "
            f"{len(sources) - len(fallback)} of {len(sources)} windows")
    if not fallback:
        return [head]
    first = next(iter(fallback.values()))
    return [f"{head}; the skeleton's wrist depth in {len(fallback)} ({first}"
            + (", and others" if len(fallback) > 1 else "") + ")"]


# --------------------------------------------------------------------------- accelerometer
@dataclass(frozen=True)
class _AccelWindow:
    """One accelerometer window: its metrics, or why there are none (``failure``), or
    the peak test of a window without a peak (``no_peak`` says why)."""

    metrics: WindowMetrics | None
    failure: str | None = None
    no_peak: NoTremorPeak | None = None


def _accel_method(windows: list[_AccelWindow], spans: list[WindowSpan],
                  travel_mm: list[float] | None, params: AnalysisParameters) -> MethodResult:
    """Accelerometer windows as a :class:`MethodResult` (the twins of POFF's windows).

    A window is usable when the record covers it, its peak stands above its noise floor
    and, where the Kinect says so (``travel_mm``), the limb was still.
    """
    results, pieces = [], []
    for k, (span, w) in enumerate(zip(spans, windows, strict=True)):
        m = w.metrics
        reasons = []
        travel = None if travel_mm is None else travel_mm[k]
        if travel is not None and np.isfinite(travel) and travel >= params.max_travel_mm:
            reasons.append(stationarity_reason(travel, params.max_travel_mm))
        if m is None and w.no_peak is None:
            reasons.append(w.failure or "the accelerometer record does not cover this window")
        if w.no_peak is not None:
            evidence, peak_reason = peak_evidence(w.no_peak.detection, str(w.no_peak))
        else:
            evidence, peak_reason = peak_evidence(None if m is None else m.detection)
        if peak_reason:
            reasons.append(peak_reason)
        if m is not None:
            pieces.append((span.start_s + m.trimmed_time_offset_s, m.filtered, m.fs_hz))
        q = WindowQuality(wrist_travel_mm=None if travel is None or not np.isfinite(travel)
                          else float(travel),
                          snr_db=None if m is None else float(np.clip(m.snr_db, -200, 200)),
                          reasons=reasons, **evidence)
        results.append(_window_result(span, m, q))
    return MethodResult(windows=results, summary=summarize(results), trace=_stitch(pieces))


def _accel_kwargs(params: AnalysisParameters) -> dict:
    return dict(band_hz=params.band_hz, trim_s=params.trim_s, nfft=params.nfft,
                default_estimator=params.default_estimator)


def _session_normal_m(limb: LimbAtFrames, facts: list[_SpanFacts]) -> np.ndarray:
    """The forearm normal over the stationary windows' frames (camera space, (3,))."""
    idx = np.concatenate([np.arange(f.span.i0, f.span.i1) for f in facts if f.stationary])
    return forearm_normal_m(limb.elbow_m[idx], limb.wrist_m[idx], limb.side)


def _align(acc: AccelRecording, limb: LimbAtFrames, facts: list[_SpanFacts],
           poff_segments: list[tuple[np.ndarray, np.ndarray]], params: AnalysisParameters,
           warnings: list[str]) -> Alignment:
    """The clock alignment: coarse and fine on the skeleton's wrist (3-D, which also gives
    the sensor's rotation), then the offset refined on POFF's displacement, which has no
    skeleton latency. Raises :class:`AnalysisError` when no offset can be given."""
    from app.analysis.alignment import align_clocks, refine_on_track, sensor_axis

    found = align_clocks(limb.body.times_s, limb.body.wrist_m, acc, band_hz=params.band_hz)
    normal = _session_normal_m(limb, facts)
    axis = sensor_axis(found.rotation, normal)
    common = dict(drift_ppm=None if found.drift_ppm is None else float(found.drift_ppm),
                  coarse_margin=found.lock.margin, axis_camera=np.round(normal, 6).tolist(),
                  axis_sensor=np.round(axis, 6).tolist())
    try:
        ref = refine_on_track(poff_segments, acc, found, axis, band_hz=params.band_hz,
                              min_ncc=MIN_ALIGNMENT_NCC)
    except AnalysisError as exc:
        warnings.append(f"the accelerometer's clock offset could not be refined on POFF ({exc}): "
                        "it is referenced to the skeleton, which lags the color frames")
        return Alignment(offset_s=float(found.offset_s), ncc_peak=float(found.ncc_peak),
                         reference="kinect", lag_s=np.round(found.lag_s, 6).tolist(),
                         ncc=np.round(found.ncc, 6).tolist(), **common)
    return Alignment(offset_s=ref.offset_s, ncc_peak=ref.ncc_peak, reference="poff",
                     lag_s=np.round(ref.lag_s, 6).tolist(), ncc=np.round(ref.ncc, 6).tolist(),
                     skeleton_lag_s=round(ref.shift_s, 6), **common)


def _accelerometer(rec: SessionRecording, limb: LimbAtFrames, facts: list[_SpanFacts],
                   poff_segments: list[tuple[np.ndarray, np.ndarray]],
                   params: AnalysisParameters, warnings: list[str], progress: Progress
                   ) -> tuple[MethodResult | None, Alignment | None, bool | None]:
    """Align the accelerometer's clock (:func:`_align`), then analyse its windows on the
    same starts as POFF (Kinect time base), its displacement measured along the forearm
    normal rotated into the sensor frame (``alignment.axis_sensor``). When the alignment
    fails or is weak the accelerometer is left out with a warning, never reported on
    its own clock next to the others. The third value: whether gravity removal
    followed the gyroscope (``None`` without accelerometer results)."""
    acc = rec.accelerometer
    if acc is None:
        return None, None, None
    from app.analysis.accelerometer import accelerometer_displacement_mm

    progress("alignment", 0.0)
    try:
        alignment = _align(acc, limb, facts, poff_segments, params, warnings)
    except AnalysisError as exc:
        warnings.append(f"the accelerometer could not be aligned to the Kinect clock ({exc}): "
                        "accelerometer results omitted")
        return None, None, None
    progress("alignment", 1.0)
    if not alignment.ncc_peak >= MIN_ALIGNMENT_NCC:
        warnings.append(f"the accelerometer could not be aligned to the Kinect clock (NCC peak "
                        f"{alignment.ncc_peak:.2f} below {MIN_ALIGNMENT_NCC:.2f}; was the wrist "
                        "shaken at the start?): accelerometer results omitted")
        return None, alignment, None
    progress("accelerometer", 0.0)
    disp = accelerometer_displacement_mm(acc, band_hz=params.band_hz, trim_s=params.trim_s,
                                         axis=alignment.axis_sensor)
    warnings.extend(disp.notes)
    progress("accelerometer", 0.5)
    spans = [f.span for f in facts]
    windows = _accel_windows(disp, spans, params, alignment.offset_s, alignment.drift_ppm)
    progress("accelerometer", 1.0)
    return (_accel_method(windows, spans, [f.travel_mm for f in facts], params), alignment,
            disp.gyroscope)


def _accel_windows(disp, spans: list[WindowSpan], params: AnalysisParameters, offset_s: float,
                   drift_ppm: float | None) -> list[_AccelWindow]:
    """:func:`accelerometer_windows` one window at a time, so that one window the spectral
    chain refuses (e.g. a clipped or motionless stretch) is reported, not fatal."""
    from app.analysis.accelerometer import accelerometer_windows

    windows: list[_AccelWindow] = []
    for span in spans:
        try:
            m = accelerometer_windows(disp, [span.start_s], params.window_s, offset_s=offset_s,
                                      drift_ppm=drift_ppm, **_accel_kwargs(params))[0]
            windows.append(_AccelWindow(m, None if m is not None
                                        else "the accelerometer record does not cover this window"))
        except NoTremorPeak as exc:
            windows.append(_AccelWindow(None, no_peak=exc))
        except AnalysisError as exc:
            windows.append(_AccelWindow(None, f"not analysed: {exc}"))
    return windows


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

    progress = progress or _noop
    progress("decode", 0.0)
    acc = read_accel(Path(path), format, channel=channel, units=units, time_unit=time_unit,
                     gyroscope_channel=gyroscope_channel, gyroscope_units=gyroscope_units)
    progress("decode", 1.0)
    return analyze_accelerometer(acc, params, progress)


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
    from app.analysis.accelerometer import accelerometer_displacement_mm

    params = params or AnalysisParameters()
    progress = progress or _noop
    progress("accelerometer", 0.0)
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
    progress("spectra", 0.0)
    windows = _accel_windows(disp, spans, params, 0.0, None)
    progress("spectra", 1.0)
    progress("accelerometer", 1.0)
    return _accel_method(windows, spans, None, params)


# --------------------------------------------------------------------------- fusion
#: The vertical in camera space (y up) and how far off it may be: a station's Kinect
#: stands level on its mount to within a few degrees; 10° leaves room.
CAMERA_UP, CAMERA_UP_ERROR_DEG = np.array([0.0, 1.0, 0.0]), 10.0


def _fusion(rec: SessionRecording, limb: LimbAtFrames, facts: list[_SpanFacts], fs_hz: float,
            params: AnalysisParameters, alignment: Alignment, poff_signal, warnings: list[str],
            progress: Progress) -> MethodResult | None:
    """The camera + IMU Kalman fusion (:mod:`~app.analysis.fusion`) on POFF's windows.

    Each window is fused on its own: POFF's displacement (its noise from the window's
    own noise floor) corrects the IMU along ``alignment.axis_sensor`` on the aligned
    clock; the smoothed displacement at the frame times then goes through the same
    windows, spectra and quality as POFF. Research only: never the clinical summary.
    """
    from app.analysis.fusion import FusionNoise, camera_sigma_m, fuse_axis, leak_prior
    from app.analysis.imu_track import imu_axis_track

    acc = rec.accelerometer
    if acc is None or alignment.axis_sensor is None:
        return None
    progress("fusion", 0.0)
    try:
        imu = imu_axis_track(acc, alignment.axis_sensor, alignment.offset_s,
                             alignment.drift_ppm, params.band_hz)
    except (ValueError, AnalysisError) as exc:
        warnings.append(f"the camera and the IMU could not be fused ({exc}): fusion omitted")
        return None
    n_done, n_todo = 0, max(1, sum(f.stationary for f in facts))

    def fusion_signal(span: WindowSpan):
        nonlocal n_done
        x_mm, t_s, _, _ = poff_signal(span)
        try:
            detection = _metrics(x_mm, t_s, fs_hz, params)[0].detection
        except NoTremorPeak as exc:
            detection = exc.detection
        if detection is None:
            raise ValueError("POFF's noise floor is unknown in this window")
        floor = detection.floor_mm2_per_hz
        sl = imu.between(float(t_s[0]), float(t_s[-1]), 1.0 / imu.rate_hz)
        forearm = np.nanmedian(limb.wrist_m[span.i0:span.i1] - limb.elbow_m[span.i0:span.i1],
                               axis=0)
        forearm_m = float(np.linalg.norm(forearm))
        noise = FusionNoise(accel_sigma_ms2=imu.accel_sigma_ms2,
                            camera_sigma_m=camera_sigma_m(floor, fs_hz),
                            gyro_sigma_rad_s=imu.gyro_sigma_rad_s)
        track = fuse_axis(imu.time_s[sl], imu.accel_ms2[sl], t_s, x_mm * 1e-3, noise, forearm_m,
                          None if imu.gyro_rad_s is None else imu.gyro_rad_s[sl],
                          leak_prior(forearm, CAMERA_UP, CAMERA_UP_ERROR_DEG))
        n_done += 1
        progress("fusion", n_done / n_todo)
        return track.displacement_m * 1e3, t_s, None, None

    result = _analyse_method(facts, limb, fs_hz, params, fusion_signal)
    progress("fusion", 1.0)
    return result


# --------------------------------------------------------------------------- flow choice
def _wrist_mm(limb: LimbAtFrames, span: WindowSpan, fit: RigidFit, fx: float) -> np.ndarray:
    """The rigid fit's wrist displacement in mm: pixels scaled by the window's median
    wrist depth over ``fx``. Raises ``ValueError`` when the depth is unknown."""
    depth_mm = float(np.nanmedian(limb.wrist_m[span.i0:span.i1, 2])) * 1000.0
    if not depth_mm > 0:
        raise ValueError("wrist depth unknown")
    return fit.wrist_px * depth_mm / fx


def _wrist_amplitude_mm(rec: SessionRecording, limb: LimbAtFrames, span: WindowSpan,
                        fit: RigidFit | None, band_hz: tuple[float, float]) -> float:
    """A window's wrist amplitude by one flow's rigid fit: sqrt(2) x the RMS of its
    band-passed, edge-trimmed displacement, mm (the peak of a sinusoid of that RMS);
    ``nan`` when the fit or the wrist depth is missing or the window is too short."""
    if fit is None:
        return float("nan")
    fs_hz = float(rec.video.fps)
    try:
        x_mm = trim_edges(bandpass(_wrist_mm(limb, span, fit, rec.calibration.color.fx),
                                   fs_hz, band_hz), fs_hz)
    except (ValueError, InvalidSignal):
        return float("nan")
    return float(np.sqrt(2.0 * np.mean(x_mm ** 2)))


def _track_with_probe(rec: SessionRecording, limb: LimbAtFrames, still: list[WindowSpan],
                      params: AnalysisParameters, progress: Progress
                      ) -> tuple[dict[int, RigidFit], str]:
    """Track the forearm with the requested flow; a Farneback request also runs DIS on
    one probe window (the one Farneback reads smallest, where an under-read shows most;
    a window without tremor reads noise by both flows, well within the tolerance) and
    the whole session again with DIS when :func:`flow_after_probe` says so.

    Returns the fits per window index and the flow that produced them.
    """
    fits = track_forearm(rec, limb, still, params.mode, params.flow, progress, params.band_hz)
    if params.flow == "dis" or not fits:
        return fits, params.flow
    by_index = {s.index: s for s in still}
    amps = {i: _wrist_amplitude_mm(rec, limb, by_index[i], f, params.band_hz)
            for i, f in fits.items()}
    finite = {i: a for i, a in amps.items() if np.isfinite(a)}
    if not finite:
        return fits, params.flow
    probe = by_index[min(finite, key=finite.__getitem__)]
    # The probe is one window: its flow is not reported as progress, which would run
    # the "flow" stage from 0 % again after the whole session's pass.
    dis_fit = track_forearm(rec, limb, [probe], params.mode, "dis", _noop,
                            params.band_hz).get(probe.index)
    dis_amp = _wrist_amplitude_mm(rec, limb, probe, dis_fit, params.band_hz)
    flow = flow_after_probe(params.flow, finite[probe.index], dis_amp)
    if flow == params.flow:
        return fits, flow
    return track_forearm(rec, limb, still, params.mode, flow, progress, params.band_hz), flow


# --------------------------------------------------------------------------- session
def _session_facts(rec: SessionRecording, limb: LimbAtFrames) -> SessionFacts:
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


def analyze_session(rec: SessionRecording, params: AnalysisParameters | None = None,
                    progress: Progress | None = None) -> Report:
    """Analyse one read session: POFF, the Kinect baseline and (if present) the
    accelerometer, per window and summarised.

    Raises
    ------
    InvalidRecording
        No wrist or elbow joint for the limb, NaN joint positions, video and skeleton
        that do not overlap in time, an accelerometer below 50 Hz.
    NothingToAnalyse
        No window in which the wrist stays within ``max_travel_mm``.
    """
    params = params or AnalysisParameters()
    progress = progress or _noop
    timings: dict[str, float] = {}
    warnings: list[str] = list(rec.notes)
    if rec.accelerometer is not None:  # the reader's checks, for recordings built in memory
        acc = rec.accelerometer
        name = rec.manifest.accelerometer.file if rec.manifest.accelerometer else "accelerometer"
        problems = validate_accel(acc.times_s, acc.accel_ms2, name)
        if acc.gyro_rad_s is not None and acc.gyro_times_s is not None:
            problems += validate_gyro(acc.gyro_times_s, acc.gyro_rad_s, name)
        if problems:
            raise InvalidRecording(problems)
    limb = limb_at_frames(rec)
    warnings += _projection_notes(rec)
    spans = plan_windows(limb.times_s, params.window_s, params.hop_s)
    if not spans:
        raise NothingToAnalyse(f"the video lasts {limb.times_s[-1] - limb.times_s[0]:.1f} s, "
                               f"shorter than one {params.window_s:g} s window")
    facts = []
    for s in spans:
        sl = slice(s.i0, s.i1)
        travel = wrist_travel_mm(limb.wrist_m[sl])
        ok = (np.isfinite(travel) and travel < params.max_travel_mm
              and np.isfinite(limb.wrist_px[s.i0:s.i0 + 5]).all()
              and np.isfinite(limb.elbow_px[s.i0:s.i0 + 5]).all())
        facts.append(_SpanFacts(s, travel, bool(ok)))
    still = [f.span for f in facts if f.stationary]
    if not still:
        travels = [f.travel_mm for f in facts if np.isfinite(f.travel_mm)]
        least = min(travels) if travels else float("nan")
        raise NothingToAnalyse(
            f"no stationary window: the wrist moved at least {least / 10:.1f} cm "
            f"in every {params.window_s:g} s window (limit "
            f"{params.max_travel_mm / 10:.0f} cm)")
    fs_hz = float(rec.video.fps)
    fx = rec.calibration.color.fx

    body = limb.body

    def kinect_signal(span: WindowSpan):
        sl = body.between(limb.times_s[span.i0], limb.times_s[span.i1 - 1])
        x_mm = wrist_perpendicular_mm(body.elbow_m[sl], body.wrist_m[sl], limb.side)
        return x_mm, body.times_s[sl], None, None

    # The Kinect baseline, analysed on the body frames' own times, at their own rate.
    t0 = time.perf_counter()
    kinect = _analyse_method(facts, limb, body.rate_hz, params, kinect_signal)
    timings["spectra"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("decode", 0.0)
    fits, flow_used = _track_with_probe(rec, limb, still, params, progress)
    progress("decode", 1.0)
    timings["flow"] = time.perf_counter() - t0

    def poff_signal(span: WindowSpan):
        fit = fits.get(span.index)
        if fit is None:
            raise ValueError("too few forearm points could be tracked")
        return (_wrist_mm(limb, span, fit, fx), limb.times_s[span.i0:span.i1], fit.r2,
                fit.n_kept)

    t0 = time.perf_counter()
    progress("spectra", 0.0)
    poff = _analyse_method(facts, limb, fs_hz, params, poff_signal,
                           absence_caveat=motion_codec_caveat(rec.video))
    progress("spectra", 1.0)
    timings["spectra"] += time.perf_counter() - t0
    poff_segments = _segments(still, poff_signal)

    t0 = time.perf_counter()
    marker = _marker(rec, limb, facts, still, params, warnings, progress)
    if marker is not None:
        timings["marker"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    accel, alignment, gyroscope = _accelerometer(rec, limb, facts, poff_segments, params,
                                                 warnings, progress)
    timings["accelerometer"] = time.perf_counter() - t0

    fusion = None
    if accel is not None and alignment is not None:  # an IMU whose clock is locked
        t0 = time.perf_counter()
        fusion = _fusion(rec, limb, facts, fs_hz, params, alignment, poff_signal, warnings,
                         progress)
        timings["fusion"] = time.perf_counter() - t0

    warning = compression_warning(rec.video)
    if warning:
        warnings.append(warning)
    if poff.summary.n_windows == 0 and poff.summary.verdict != "no_tremor":
        warnings.append("no usable POFF window: see each window's reasons")
    wrist_tracked = float(np.mean(limb.wrist_state == TRACKED))
    if wrist_tracked < 0.5:
        warnings.append(f"the wrist is tracked in only {100 * wrist_tracked:.0f} % of frames")
    session = _session_facts(rec, limb).model_copy(update={"accelerometer_gyroscope": gyroscope})
    return Report(algorithm_version=ALGORITHM_VERSION, session=session,
                  parameters=params,
                  methods=Methods(poff=poff, kinect=kinect, accelerometer=accel, marker=marker,
                                  fusion=fusion),
                  alignment=alignment, warnings=warnings, flow_used=flow_used,
                  timings_s={k: round(v, 3) for k, v in timings.items()})


def analyze_bundle(path: Path | str, params: AnalysisParameters | None = None,
                   progress: Progress | None = None, *, verify_hashes: bool = True) -> Report:
    """Open a bundle (directory or archive) and analyse it (see :func:`analyze_session`).

    ``verify_hashes=False`` skips re-hashing the files against the manifest, for a caller
    that has just checked every file's SHA-256 itself (the pipeline's materialisation).
    """
    from app.analysis.io.bundle import open_bundle

    progress = progress or _noop
    t0 = time.perf_counter()
    progress("decode", 0.0)
    with open_bundle(path, verify_hashes=verify_hashes) as rec:
        read_s = time.perf_counter() - t0
        report = analyze_session(rec, params, progress)
    report.timings_s["read"] = round(read_s, 3)
    return report
