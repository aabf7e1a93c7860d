"""POFF, the clinical method: pose and optical flow (thesis chapter 3).

One pass over the video (each frame decoded once, even where windows overlap): dense
flow between consecutive frames, on the union of the active windows' forearm ROIs
(``roi`` mode) or on the whole frame (``full`` mode); forearm points placed from the
skeleton's elbow and wrist, advanced by the flow, and the rigid-limb fit read at the
wrist (:mod:`~app.analysis.tracking`); each frame then registered to its window's first
frame under the forearm's rotation about the elbow, on the forearm's own pixels, from the
flow's step (:mod:`~app.analysis.flow_rigid`): that registration is the displacement POFF
reports where the flow's track and its own both show a tremor peak (the flow, with the
forearm's outline in it, has the lower noise floor and decides the peak test); a window
where it fails (does not converge, disagrees with the flow by more than a gain could) or
shows no peak reports the flow's track and says why (``quality.displacement``);
pixels to mm by the window's median wrist depth over ``fx`` (:func:`wrist_mm`, where a
window's displacement is produced). A Farneback request is checked against DIS on one
probe window (:func:`track_with_probe`). The summary's amplitude interval carries the
depth's and the gain's uncertainty (the registration's, or the flow's where a window
reports the flow) (:func:`app.analysis.amplitude.poff_scale_sd`). A frame shows the
motion's mean over its exposure (``sinc(f T)`` of a sinusoid): where the manifest states
the exposure (``color_exposure_us``) each window's amplitudes are divided by it and its
uncertainty joins the interval; where it does not, the exposure is only known to lie
within the frame interval: the amplitudes are divided by the response's mean over an
exposure uniform on that range, and the interval reaches from no exposure to one of a
whole frame interval.
"""
from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from app.analysis.amplitude import (
    FLOW_GAIN_SD,
    REGISTRATION_GAIN_SD,
    expected_exposure_response,
    exposure_loss,
    poff_scale_sd,
)
from app.analysis.detection import NoTremorPeak
from app.analysis.errors import AnalysisError, InvalidSignal
from app.analysis.filters import bandpass, trim_edges
from app.analysis.flow import DenseFlow, flow_after_probe
from app.analysis.flow_rigid import RigidRegistration
from app.analysis.limb import LimbAtFrames
from app.analysis.methods.chain import analyse_windows, spectral
from app.analysis.methods.context import (
    MethodRun,
    Progress,
    SessionContext,
    WindowSignal,
    no_progress,
)
from app.analysis.methods.registry import MethodSpec, Stage
from app.analysis.quality import motion_codec_caveat
from app.analysis.recording import Recording
from app.analysis.report import AnalysisParameters
from app.analysis.tracking import PointTracker, RigidFit, fit_rigid_limb, place_forearm_points
from app.analysis.windows import Roi, WindowSpan, forearm_roi

NAME = "poff"
#: Forearm points: along elbow→wrist, and lines across.
N_ALONG, N_ACROSS = 15, 3
#: Extra room around the forearm's joints in the ROI: this share of the forearm length,
#: and at least this many pixels (tremor, joint noise, DIS patch borders).
ROI_MARGIN_FRACTION, ROI_MIN_MARGIN_PX = 0.2, 24.0
#: The registration is reported unless its band-passed track differs from the flow's by
#: more than this share of the flow's RMS plus this many pixels RMS. The flow's gain
#: against what the frames show spans 0.92-1.03 on the phantom's degradations
#: (docs/benchmarks.md), a difference of a tenth of its RMS; half is no gain error but a
#: registration that slipped to another texture minimum. The 0.05 px lets two tracks of
#: a window without tremor differ at their noise (a 1 mm tremor at 4 m is 0.27 px
#: peak-to-peak, 0.1 px RMS).
AGREE_SHARE, AGREE_FLOOR_PX = 0.5, 0.05
#: ``quality.displacement`` of a window POFF measured by the registration, and of one
#: whose flow track shows no tremor peak (:func:`_window_signal`).
REGISTERED = "registration"
FLOW_NO_PEAK = "flow: no tremor peak in the flow's track"


@dataclass
class _PoffWindow:
    span: WindowSpan
    roi: Roi
    tracker: PointTracker
    joints: tuple[np.ndarray, np.ndarray]
    registration: RigidRegistration | None = None
    #: the flow's wrist (rigid line at ``along = 1``) in the previous frame, px
    flow_wrist: list[float] = field(default_factory=lambda: [0.0])


@dataclass(frozen=True)
class WristTrack:
    """One window's wrist track: the flow's rigid fit (its evidence, ``r2`` and points),
    the displacement POFF reports (px along the normal per frame) and what that is:
    :data:`REGISTERED`, or ``"flow: <why the registration is not used>"``."""

    fit: RigidFit
    wrist_px: np.ndarray
    source: str


def window_roi(limb: LimbAtFrames, span: WindowSpan, width: int, height: int) -> Roi:
    """The forearm's region in one window: elbow, wrist and hand over its frames, with
    a margin."""
    sl = slice(span.i0, span.i1)
    length = np.nanmedian(np.hypot(*(limb.wrist_px[sl] - limb.elbow_px[sl]).T))
    margin = max(ROI_MIN_MARGIN_PX, ROI_MARGIN_FRACTION * float(length))
    pts = np.concatenate([limb.elbow_px[sl], limb.wrist_px[sl], limb.hand_px[sl]])
    return forearm_roi(pts, width, height, margin)


def _start_joints(limb: LimbAtFrames, span: WindowSpan) -> tuple[np.ndarray, np.ndarray]:
    """The Kinect's elbow and wrist at the window's first frame, px: the median of the
    window's first 5 frames, which keeps a single noisy skeleton frame from misplacing
    the whole point set."""
    k = slice(span.i0, min(span.i0 + 5, span.i1))
    return np.nanmedian(limb.elbow_px[k], axis=0), np.nanmedian(limb.wrist_px[k], axis=0)


def _start_points(limb: LimbAtFrames, span: WindowSpan):
    """Points on the forearm from the window's first elbow and wrist (:func:`_start_joints`)."""
    elbow, wrist = _start_joints(limb, span)
    return place_forearm_points(elbow, wrist, limb.side, n_along=N_ALONG, n_across=N_ACROSS)


def _flow_wrist_px(tracker: PointTracker, row: np.ndarray) -> float:
    """The flow's wrist in one frame: the least-squares line through the points'
    displacements ``row`` along the forearm, at the wrist (``along = 1``)."""
    along = tracker.points.along
    b, a = np.polyfit(along, row, 1)
    return float(a + b)


def _register(windows: list[_PoffWindow], i: int, gray: np.ndarray, region: Roi | None
              ) -> None:
    """Register frame ``i`` in every window that holds it: a window's first frame becomes
    its reference, a later one is registered from the previous frame's registration plus
    the flow's step of the wrist between the two frames."""
    origin = (0.0, 0.0) if region is None else region.origin_px
    for w in windows:
        if not w.span.i0 <= i < w.span.i1:
            continue
        if i == w.span.i0:
            elbow, wrist = w.joints
            try:
                w.registration = RigidRegistration(gray, elbow, wrist, w.tracker.points.normal,
                                                   origin)
            except ValueError:
                w.registration = None
            continue
        if w.registration is None:
            continue
        now = _flow_wrist_px(w.tracker, w.tracker.last_px())
        guess = w.registration.wrist_px[-1] + now - w.flow_wrist[-1]
        w.flow_wrist.append(now)
        w.registration.measure(gray, guess, origin)


def _bandpassed(x_px: np.ndarray, fs_hz: float, band_hz: tuple[float, float]) -> np.ndarray:
    return trim_edges(bandpass(np.asarray(x_px, float), fs_hz, band_hz), fs_hz)


def _track(w: _PoffWindow, fit: RigidFit, fs_hz: float, band_hz: tuple[float, float]
           ) -> WristTrack:
    """What a window reports: the registration where every frame registered and it agrees
    with the flow to within :data:`AGREE_SHARE` and :data:`AGREE_FLOOR_PX`, else the
    flow's track with the reason."""
    reg = w.registration
    if reg is None:
        return WristTrack(fit, fit.wrist_px, "flow: the forearm is too short to register")
    if len(reg.wrist_px) != fit.wrist_px.size:
        return WristTrack(fit, fit.wrist_px, "flow: the registration did not cover the window")
    failed = len(reg.converged) - sum(reg.converged)
    if failed:
        return WristTrack(fit, fit.wrist_px, f"flow: the registration did not converge in "
                                             f"{failed} of {len(reg.converged)} frames")
    reg_px = np.asarray(reg.wrist_px, float)
    try:
        x_reg, x_flow = _bandpassed(reg_px, fs_hz, band_hz), _bandpassed(fit.wrist_px, fs_hz,
                                                                          band_hz)
    except (ValueError, InvalidSignal):
        return WristTrack(fit, reg_px, REGISTERED)
    diff = float(np.sqrt(np.mean((x_reg - x_flow) ** 2)))
    flow_rms = float(np.sqrt(np.mean(x_flow ** 2)))
    if diff > AGREE_SHARE * flow_rms + AGREE_FLOOR_PX:
        return WristTrack(fit, fit.wrist_px,
                          f"flow: the registration differs from it by {diff:.3f} px RMS "
                          f"(flow {flow_rms:.3f} px RMS)")
    return WristTrack(fit, reg_px, REGISTERED)


def stated_exposure_s(rec: Recording) -> float | None:
    """The color frames' exposure the manifest states (``color_exposure_us``), s, at most
    the median frame interval; None when it states none."""
    us = rec.manifest.color_exposure_us
    if us is None:
        return None
    return min(us * 1e-6, 1.0 / float(rec.video.fps))


def unstated_exposure_note(rec: Recording, frequency_hz: float | None) -> str | None:
    """What POFF assumed of an exposure the manifest does not state, at a tremor of
    ``frequency_hz``: anywhere within the frame interval, None when it is stated, there
    is no tremor frequency or a whole frame interval's exposure hides under 1 %."""
    if rec.manifest.color_exposure_us is not None or frequency_hz is None:
        return None
    frame_s = 1.0 / float(rec.video.fps)
    loss = exposure_loss(frequency_hz, frame_s)
    if not loss >= 0.01:
        return None
    raised = 1.0 / expected_exposure_response(frequency_hz, frame_s) - 1.0
    return (f"the recording does not state its frames' exposure (color_exposure_us): "
            f"{NAME.upper()} assumed it within the frame interval (0-{1e3 * frame_s:.0f} ms) "
            f"and raised the peak-to-peak by {100 * raised:.1f} % at {frequency_hz:.1f} Hz; "
            f"its interval spans no exposure to a whole frame's, which hides "
            f"{100 * loss:.0f} % of the motion")


def _frames(rec: Recording, windows: list[_PoffWindow], mode: str, lo: int, hi: int
            ) -> tuple[Iterator[np.ndarray], Roi | None]:
    """The gray frames ``lo..hi``: whole (``full``), or only the union of the windows' ROIs
    (partial JPEG decode for MJPEG), with that union."""
    from app.analysis.io.video import iter_gray_frames, iter_gray_roi_frames

    video, name = rec.video, rec.manifest.video_file
    if mode == "full":
        return iter_gray_frames(video.path, lo, hi, name=name), None
    region = windows[0].roi
    for w in windows[1:]:
        region = region.union(w.roi)
    return iter_gray_roi_frames(video.path, (region.x0, region.y0, region.x1, region.y1),
                                lo, hi, name=name), region


def _advance(active: list[_PoffWindow], flow: DenseFlow, prev: np.ndarray, gray: np.ndarray,
             region: Roi | None) -> None:
    """Advance the active windows' points by the flow from ``prev`` to ``gray``: on the
    whole frame, or on the union of their ROIs inside the decoded ``region``."""
    if region is None:
        field = flow(prev, gray)
        for w in active:
            w.tracker.advance(field)
        return
    if not active:
        return
    roi = active[0].roi
    for w in active[1:]:
        roi = roi.union(w.roi)
    local = Roi(roi.x0 - region.x0, roi.y0 - region.y0, roi.x1 - region.x0, roi.y1 - region.y0)
    field = flow(local.crop(prev), local.crop(gray))
    for w in active:
        w.tracker.advance(field, roi.origin_px)


def track_forearm(rec: Recording, limb: LimbAtFrames, spans: list[WindowSpan],
                  mode: str = "roi", flow_method: str = "farneback",
                  progress: Progress = no_progress, band_hz: tuple[float, float] = (1.0, 10.0),
                  register: bool = True) -> dict[int, WristTrack]:
    """The forearm's points through the given windows in one pass over the video, and
    (``register``) each frame's registration (:func:`_register`).

    Returns each window's wrist track (:class:`WristTrack`; without ``register``, the
    flow's) per window index.
    """
    if mode not in ("roi", "full"):
        raise ValueError(f"mode must be 'roi' or 'full', got {mode!r}")
    if not spans:
        return {}
    video = rec.video
    windows = [_PoffWindow(s, window_roi(limb, s, video.width, video.height),
                           PointTracker(_start_points(limb, s)), _start_joints(limb, s))
               for s in spans]
    flow = DenseFlow(flow_method)
    lo = 0 if mode == "full" else min(s.i0 for s in spans)
    hi = video.n_frames if mode == "full" else max(s.i1 for s in spans)
    n_pairs = max(hi - lo - 1, 1)
    report_every = max(1, n_pairs // 50)
    frames, region = _frames(rec, windows, mode, lo, hi)
    prev = None
    for i, gray in enumerate(frames, start=lo):
        if prev is not None:
            _advance([w for w in windows if w.span.i0 <= i - 1 and i < w.span.i1], flow, prev,
                     gray, region)
        if register:
            _register(windows, i, gray, region)
            if (i - lo) % report_every == 0:
                progress("flow", (i - lo) / n_pairs)
        prev = gray
    progress("flow", 1.0)
    tracks = {}
    fs_hz = float(video.fps)
    for w in windows:
        try:
            fit = fit_rigid_limb(w.tracker.perpendicular_px(), w.tracker.points.along,
                                 fs_hz=fs_hz, band_hz=band_hz)
        except ValueError:
            continue
        tracks[w.span.index] = (_track(w, fit, fs_hz, band_hz) if register
                                else WristTrack(fit, fit.wrist_px, "flow"))
    return tracks


def wrist_mm(limb: LimbAtFrames, span: WindowSpan, wrist_px: np.ndarray, fx: float
             ) -> np.ndarray:
    """A wrist displacement in mm: pixels scaled by the window's median wrist depth over
    ``fx``. Raises ``ValueError`` when the depth is unknown."""
    depth_mm = float(np.nanmedian(limb.wrist_m[span.i0:span.i1, 2])) * 1000.0
    if not depth_mm > 0:
        raise ValueError("wrist depth unknown")
    return np.asarray(wrist_px, float) * depth_mm / fx


def _wrist_amplitude_mm(rec: Recording, limb: LimbAtFrames, span: WindowSpan,
                        track: WristTrack | None, band_hz: tuple[float, float]) -> float:
    """A window's wrist amplitude by one flow's rigid fit (the flow's own track, which
    is what the probe compares): sqrt(2) x the RMS of its
    band-passed, edge-trimmed displacement, mm (the peak of a sinusoid of that RMS);
    ``nan`` when the fit or the wrist depth is missing or the window is too short."""
    if track is None:
        return float("nan")
    fs_hz = float(rec.video.fps)
    try:
        x_mm = trim_edges(bandpass(wrist_mm(limb, span, track.fit.wrist_px,
                                            rec.calibration.color.fx),
                                   fs_hz, band_hz), fs_hz)
    except (ValueError, InvalidSignal):
        return float("nan")
    return float(np.sqrt(2.0 * np.mean(x_mm ** 2)))


def track_with_probe(rec: Recording, limb: LimbAtFrames, still: list[WindowSpan],
                     params: AnalysisParameters, progress: Progress
                     ) -> tuple[dict[int, WristTrack], str]:
    """Track the forearm with the requested flow; a Farneback request also runs DIS on
    one probe window (the one Farneback reads smallest, where an under-read shows most;
    a window without tremor reads noise by both flows, well within the tolerance) and
    the whole session again with DIS when :func:`~app.analysis.flow.flow_after_probe`
    says so.

    Returns the wrist tracks per window index and the flow that started them (the probe
    itself is not registered: it compares two flows).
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
    dis_fit = track_forearm(rec, limb, [probe], params.mode, "dis", no_progress,
                            params.band_hz, register=False).get(probe.index)
    dis_amp = _wrist_amplitude_mm(rec, limb, probe, dis_fit, params.band_hz)
    flow = flow_after_probe(params.flow, finite[probe.index], dis_amp)
    if flow == params.flow:
        return fits, flow
    return track_forearm(rec, limb, still, params.mode, flow, progress, params.band_hz), flow


def _window_signal(limb: LimbAtFrames, span: WindowSpan, track: WristTrack | None,
                   fx: float, fs_hz: float, params: AnalysisParameters) -> WindowSignal:
    """A window's displacement as POFF reports it: the registration where the flow's
    track shows a tremor peak by the chain's own test (:func:`~app.analysis.methods.chain.
    spectral`) and the registration's does too, else the flow's. The flow's track decides
    whether there is a peak, so the per-window test keeps the flow's false-alarm rate and
    its detection limit (the registration, on the forearm's inner band only, has about
    twice the flow's noise floor on the phantom without tremor); the registration gives
    the amplitude where it sees the peak too. Raises ``ValueError`` with the reason when
    there is no track or no depth."""
    if track is None:
        raise ValueError("too few forearm points could be tracked")
    times = limb.times_s[span.i0:span.i1]
    flow_mm = wrist_mm(limb, span, track.fit.wrist_px, fx)

    def signal(x_mm: np.ndarray, source: str) -> WindowSignal:
        return WindowSignal(x_mm, times, flow_r2=track.fit.r2, n_points=track.fit.n_kept,
                            displacement=source)

    flow_sig = signal(flow_mm, track.source)
    if track.source != REGISTERED:
        return flow_sig
    try:
        if not _peaked(flow_sig, fs_hz, params):
            return signal(flow_mm, FLOW_NO_PEAK)
    except (ValueError, AnalysisError):
        return flow_sig
    reg_sig = signal(wrist_mm(limb, span, track.wrist_px, fx), REGISTERED)
    try:
        if not _peaked(reg_sig, fs_hz, params):
            return signal(flow_mm, "flow: the registration shows no tremor peak above its "
                                   "floor")
    except (ValueError, AnalysisError):
        return signal(flow_mm, "flow: the registration's track could not be analysed")
    return reg_sig


def _peaked(sig: WindowSignal, fs_hz: float, params: AnalysisParameters) -> bool:
    """Whether the chain's own peak test finds a tremor in ``sig``."""
    try:
        m, _ = spectral(sig, fs_hz, params)
    except NoTremorPeak:
        return False
    return m.detection is not None and m.detection.detected


def run(ctx: SessionContext) -> MethodRun:
    """POFF on the session's stationary windows."""
    rec, limb, progress = ctx.rec, ctx.limb, ctx.progress
    t0 = time.perf_counter()
    fits, flow_used = track_with_probe(rec, limb, ctx.still, ctx.params, progress)
    flow_s = time.perf_counter() - t0
    fx = rec.calibration.color.fx

    signals: dict[int, WindowSignal | str] = {}
    for span in ctx.still:
        try:
            signals[span.index] = _window_signal(limb, span, fits.get(span.index), fx,
                                                 ctx.fs_hz, ctx.params)
        except ValueError as exc:
            signals[span.index] = str(exc)

    def signal_of(span: WindowSpan) -> WindowSignal:
        sig = signals.get(span.index, "too few forearm points could be tracked")
        if isinstance(sig, str):
            raise ValueError(sig)
        return sig

    t0 = time.perf_counter()
    progress("spectra", 0.0)
    z_m = limb.wrist_m[:, 2]
    depth_m = float(np.nanmedian(z_m)) if np.isfinite(z_m).any() else float("nan")
    # the registration's gain spread where every window with a tremor peak reports it,
    # else the flow's
    peaked = [g for g in signals.values() if isinstance(g, WindowSignal)
              and g.displacement != FLOW_NO_PEAK]
    registered = bool(peaked) and all(g.displacement == REGISTERED for g in peaked)
    gain_sd = REGISTRATION_GAIN_SD if registered else FLOW_GAIN_SD
    # Without a stated exposure only physics bounds it: a frame cannot integrate longer
    # than its frame interval (1/fps of the color timestamps), so the windows are
    # corrected for an exposure uniform on [0, 1/fps] and the interval spans both ends
    # (first principles; nothing chosen on the phantom or a recording).
    result, windows = analyse_windows(ctx, signal_of, ctx.fs_hz,
                                      absence_caveat=motion_codec_caveat(rec.video),
                                      scale_sd=poff_scale_sd(depth_m, gain_sd),
                                      exposure_max_s=1.0 / float(rec.video.fps),
                                      exposure_s=stated_exposure_s(rec))
    progress("spectra", 1.0)
    note = unstated_exposure_note(rec, result.summary.dominant_frequency_hz)
    return MethodRun(result, windows, flow_used="dis" if flow_used == "dis" else "farneback",
                     timings_s={"flow": flow_s, "spectra": time.perf_counter() - t0},
                     warnings=() if note is None else (note,))


METHOD = MethodSpec(
    name=NAME, label="POFF (video + pose)", short="POFF", order=10, run_order=10,
    colour="blue", dash="solid", symbol="circle",
    fhir_text="POFF (Pose and Optical Flow Fusion)",
    fhir_device="Kinect v2 color and body stream",
    stages=(Stage("flow", "computing the optical flow", 50.0),
            Stage("spectra", "computing the spectra", 15.0)),
    clinical=True, run=run,
)
