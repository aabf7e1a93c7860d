"""Per-window quality evidence, the ``usable`` verdict in words, and method summaries.

A window is usable when the limb was still, the skeleton saw the wrist, (for POFF) the
forearm's points moved as one rigid limb, and its dominant peak stands above the
window's own noise floor (:mod:`app.analysis.detection`: noise alone passes with
probability 0.05). Every rejection is a sentence a clinician can read. The method's
verdict over its windows is :func:`app.analysis.verdict.method_verdict`.
"""
from __future__ import annotations

import math

import numpy as np

from app.analysis.amplitude import measurement_sd, median_interval, single_interval
from app.analysis.detection import Detection
from app.analysis.recording import INFERRED, TRACKED, ColorVideo
from app.analysis.report import MethodSummary, NoiseFloor, Psd, WindowQuality, WindowResult
from app.analysis.verdict import method_verdict

#: A window whose wrist is Inferred (or not tracked) in more frames than this is unusable.
MAX_INFERRED_FRACTION = 0.25
#: Lowest R² of the rigid-limb fit (POFF).
MIN_FLOW_R2 = 0.5
#: Fewest forearm points left after outlier rejection (POFF).
MIN_KEPT_POINTS = 6

#: Below these bits per pixel per frame the codec has likely erased sub-pixel motion.
#: H.264 at CRF 18 on a mostly static clinic scene is about 0.05 bpp at 1080p30;
#: MJPEG at quality 90 is above 1 bpp. Lossless codecs are never flagged. OpenCV reports
#: every MPEG-4 part 2 stream as ``FMP4``, whatever its container's tag.
LOW_BPP = {"h264": 0.02, "avc1": 0.02, "hevc": 0.015, "hev1": 0.015, "hvc1": 0.015,
           "mp4v": 0.05, "mpeg4": 0.05, "xvid": 0.05, "fmp4": 0.05, "mjpg": 0.8,
           "mjpeg": 0.8}

#: Lossy codecs that predict each frame from others (motion compensation) and code only
#: the residual above their quantiser: sub-pixel motion below it is erased, the noise
#: with it, so a quiet POFF window does not show that a tremor was absent (the phantom's
#: 0.5 mm peak-to-peak at 3 m in H.264 at CRF 18 showed in 0 of 9 windows at 1080p).
#: Intra-frame (MJPEG) and lossless (FFV1) codecs keep each frame's sub-pixel content.
INTER_FRAME_CODECS = frozenset({"h264", "avc1", "x264", "hevc", "hev1", "hvc1", "h265",
                                "mp4v", "mpeg4", "fmp4", "xvid", "divx", "vp8", "vp9", "av01"})


def motion_codec_caveat(video: ColorVideo) -> str | None:
    """Why POFF cannot tell that a tremor is absent from this video (an inter-frame
    lossy codec, :data:`INTER_FRAME_CODECS`), else None."""
    codec = (video.codec or "").strip().lower()
    if codec not in INTER_FRAME_CODECS:
        return None
    return (f"the video is {codec.upper()}, which can erase sub-pixel motion: that no peak "
            "shows does not mean there is no tremor")


#: The minus sign of numbers in words: a hyphen before a number reads as a dash or as
#: the join of a range ("-5.3--4.7") once similar reasons are merged.
MINUS = "\u2212"


def number_in_words(value: float, digits: int) -> str:
    """``value`` with ``digits`` decimals, a true minus sign (:data:`MINUS`) and no
    negative zero (a value that rounds to zero has no sign): ``-0.04`` → ``0.0``,
    ``-5.25`` → ``−5.2``."""
    text = f"{value:.{digits}f}"
    if float(text) == 0.0:
        return text.lstrip("-")
    return text.replace("-", MINUS)


def level_over_floor_in_words(level_db: float) -> str:
    """Where a peak stands against the noise floor, without signed decibels:
    ``8.0 dB over the floor``, ``3.2 dB under the floor``, ``level with the floor``."""
    if not math.isfinite(level_db):  # no power beside the peak, or none at it
        return f"far {'over' if level_db > 0 else 'under'} the floor"
    size = number_in_words(abs(level_db), 1)
    if float(size) == 0.0:
        return "level with the floor"
    return f"{size} dB {'over' if level_db > 0 else 'under'} the floor"


def _fraction(mask: np.ndarray) -> float:
    return float(np.mean(mask)) if mask.size else 0.0


def stationarity_reason(travel_mm: float, max_travel_mm: float) -> str:
    """The words for a window whose wrist travelled ``travel_mm`` (>= the limit)."""
    return (f"wrist moved {travel_mm / 10:.0f} cm: not stationary "
            f"(limit {max_travel_mm / 10:.0f} cm)")


def no_peak_reason(detection: Detection, no_peak: str | None = None) -> str:
    """The words for a window whose peak does not stand above its noise floor (or that
    has no peak at all: ``no_peak`` says why)."""
    limit = f"a tremor of {detection.detection_limit_mm:.2f} mm peak-to-peak would have shown"
    if no_peak:
        return f"no tremor peak ({no_peak}); {limit}"
    level = level_over_floor_in_words(detection.peak_over_floor_db)
    return (f"no tremor peak above the noise floor (peak {level}, "
            f"{number_in_words(detection.threshold_db, 1)} dB needed); {limit}")


def noise_floor(detection: Detection) -> NoiseFloor | None:
    """The floor a window's peak was tested against, for the session's limit (None when
    the test carried none)."""
    if not detection.floor_grid_hz or not math.isfinite(detection.duration_s):
        return None
    return NoiseFloor(frequency_hz=list(detection.floor_grid_hz),
                      floor_mm2_per_hz=list(detection.floor_grid_mm2_per_hz),
                      log_sigma=list(detection.floor_grid_log_sigma),
                      duration_s=float(detection.duration_s),
                      log_threshold=float(detection.log_threshold),
                      log_threshold_strict=float(detection.log_threshold_strict),
                      tone_factor=float(detection.tone_factor))


def peak_evidence(detection: Detection | None, no_peak: str | None = None
                  ) -> tuple[dict, str | None]:
    """The :class:`WindowQuality` fields of a window's peak test, and the reason (if any)
    it fails. A window without a test (``detection`` None) gets no fields and no reason
    here: whatever stopped the test is a reason of its own."""
    if detection is None:
        return {}, None
    detected = detection.detected and not no_peak
    fields = dict(tremor_detected=detected,
                  peak_over_floor_db=(None if no_peak else
                                      float(np.clip(detection.peak_over_floor_db, -200, 200))),
                  detection_threshold_db=float(detection.threshold_db),
                  detection_limit_mm=float(detection.detection_limit_mm),
                  peak_p_value=1.0 if no_peak else float(detection.p_value),
                  noise_floor=noise_floor(detection))
    return fields, None if detected else no_peak_reason(detection, no_peak)


def window_quality(wrist_state: np.ndarray, elbow_state: np.ndarray, travel_mm: float,
                   max_travel_mm: float, snr_db: float | None = None,
                   flow_r2: float | None = None, n_points: int | None = None,
                   failure: str | None = None, detection: Detection | None = None,
                   no_peak: str | None = None) -> WindowQuality:
    """Collect a window's evidence and the reasons (if any) it is not usable.

    ``failure`` is a message from a step that could not run (it becomes a reason);
    ``detection`` is the peak test (:func:`peak_evidence`), ``no_peak`` why the window
    had no peak to test.
    """
    wrist_state = np.asarray(wrist_state)
    elbow_state = np.asarray(elbow_state)
    reasons: list[str] = []
    wrist_inferred = _fraction(wrist_state < TRACKED)
    if not np.isfinite(travel_mm):
        reasons.append("wrist position unknown in this window")
    elif travel_mm >= max_travel_mm:
        reasons.append(stationarity_reason(travel_mm, max_travel_mm))
    if wrist_inferred > MAX_INFERRED_FRACTION:
        reasons.append(f"wrist inferred in {100 * wrist_inferred:.0f} % of frames "
                       f"(limit {100 * MAX_INFERRED_FRACTION:.0f} %)")
    if failure:
        reasons.append(failure)
    evidence, peak_reason = peak_evidence(detection, no_peak)
    if peak_reason:
        reasons.append(peak_reason)
    # The rigid-limb fit judges an oscillation; where the window shows none, its R² (of
    # noise) says nothing, and the window still measured the absence of a tremor.
    if flow_r2 is not None and flow_r2 < MIN_FLOW_R2 and not peak_reason:
        reasons.append(f"forearm points do not move as one limb (R² {number_in_words(flow_r2, 2)} "
                       f"below {MIN_FLOW_R2:.2f})")
    if n_points is not None and n_points < MIN_KEPT_POINTS:
        reasons.append(f"only {n_points} forearm points tracked (need {MIN_KEPT_POINTS})")
    return WindowQuality(
        wrist_tracked_fraction=_fraction(wrist_state == TRACKED),
        wrist_inferred_fraction=_fraction(wrist_state == INFERRED),
        elbow_inferred_fraction=_fraction(elbow_state == INFERRED),
        wrist_travel_mm=None if not np.isfinite(travel_mm) else float(travel_mm),
        snr_db=None if snr_db is None else float(np.clip(snr_db, -200.0, 200.0)),
        flow_consistency=None if flow_r2 is None else float(flow_r2),
        n_points=n_points,
        reasons=reasons,
        **evidence,
    )


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def _iqr(values: list[float]) -> float | None:
    if len(values) < 2:
        return None
    q1, q3 = np.percentile(values, [25, 75])
    return float(q3 - q1)


def mean_psd(psds: list[Psd]) -> Psd | None:
    """Mean of PSDs, mm²/Hz (on the first one's frequency grid; others are interpolated):
    the Welch-like average of the windows' displacement densities."""
    if not psds:
        return None
    f = np.asarray(psds[0].frequency_hz)
    stack = [np.interp(f, p.frequency_hz, p.power) for p in psds]
    return Psd(frequency_hz=f.tolist(), power=np.mean(stack, axis=0).tolist(),
               estimator=psds[0].estimator, ar_order=psds[0].ar_order)


def _pooled_rms(values: list[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if values else None


#: The words of :func:`stationarity_reason` that mark a window the wrist was not still in.
_MOVING = "not stationary"


def _moving(window: WindowResult) -> bool:
    return any(_MOVING in r for r in window.quality.reasons)


def tremor_windows(windows: list[WindowResult]) -> list[WindowResult]:
    """The usable windows a tremor's RMS and PSD are summarised over: those that overlap
    no window the wrist was not still in. The voluntary shake itself fails the
    stationarity gate; the window after it (4 s every 2 s: it shares 2 s with the
    shake's window) holds its deceleration and settling, which pass that gate but are
    not tremor (the accelerometer's summary RMS read 5.79 mm where 0.35 was right)."""
    moving = [(w.start_s, w.start_s + w.duration_s) for w in windows if _moving(w)]
    good = [w for w in windows if w.usable and w.dominant_frequency_hz is not None]
    return [w for w in good
            if not any(w.start_s < stop - 1e-9 and start < w.start_s + w.duration_s - 1e-9
                       for start, stop in moving)]


#: What to do, by the first kind of reason no window could be measured for (matched in
#: the windows' reasons, in this order); :data:`_ADVICE_DEFAULT` otherwise.
_ADVICE: tuple[tuple[str, str], ...] = (
    ("not stationary", "Record again with the arm resting still on a support for the whole "
                       "recording, after any alignment shake."),
    ("inferred", "Record again with the forearm and hand in full view of the camera, "
                 "unoccluded, at 2-4 m."),
    ("wrist position unknown", "Record again with the forearm and hand in full view of the "
                               "camera, unoccluded, at 2-4 m."),
    ("do not move as one limb", "Record again with the forearm bare or in a close-fitting "
                                "sleeve, well lit and in full view."),
    ("forearm points tracked", "Record again with the forearm bare or in a close-fitting "
                               "sleeve, well lit and in full view."),
    ("can erase sub-pixel motion", "Record again with MJPEG or H.264 at CRF 12 or better: "
                                   "this compression can hide a small tremor."),
    ("no window", "Record again for at least 30 s with the forearm in view."),
)
_ADVICE_DEFAULT = "Record again for at least 30 s with the forearm still and in view."


def advice_for(reasons: list[str]) -> str:
    """One sentence of what to do about a ``not_measurable`` verdict, from its reasons."""
    text = " ".join(reasons)
    for key, sentence in _ADVICE:
        if key in text:
            return sentence
    return _ADVICE_DEFAULT


def summarize(windows: list[WindowResult], absence_caveat: str | None = None, *,
              scale_sd: float = 0.0, exposure_max_s: float = 0.0,
              exposure_s: float | None = None) -> MethodSummary:
    """A method over its windows (see :class:`~app.analysis.report.MethodSummary`): the
    verdict (:func:`~app.analysis.verdict.method_verdict`, ``absence_caveat`` passed
    on) with its detection limits; for a ``tremor`` the median frequency and
    peak-to-peak with their interquartile ranges and 95 % intervals over the usable
    windows, the largest window's peak-to-peak with its interval, and the RMS and mean
    PSD over the tremor windows (:func:`tremor_windows`); for a ``not_measurable`` one
    sentence of advice. A verdict other than ``tremor`` carries no frequency, amplitude
    or RMS.

    The intervals (:func:`app.analysis.amplitude.median_interval`,
    :func:`~app.analysis.amplitude.single_interval`) take the windows' spread and own
    measurement error, ``scale_sd`` (the method's relative mm-scale standard deviation:
    for POFF the depth's and the flow gain's) and ``exposure_max_s`` (the longest a video
    frame can have been exposed: 0 for sensors that sample the motion itself), or
    ``exposure_s`` where the recording states the exposure (the windows' amplitudes
    already corrected for it; its uncertainty joins the scale's). Without
    ``exposure_s`` a positive ``exposure_max_s`` means the windows' amplitudes are
    corrected for an exposure uniform up to it and the interval reaches both extremes."""
    verdict = method_verdict(windows, absence_caveat)
    good = [w for w in windows if w.usable and w.dominant_frequency_hz is not None]
    tremor = verdict.verdict == "tremor"
    measured = good if tremor else []
    steady = tremor_windows(windows) if tremor else []
    freq = [f for w in measured if (f := w.dominant_frequency_hz) is not None]
    amp = [w for w in measured if w.peak_to_peak_mm is not None]
    pp = [float(w.peak_to_peak_mm) for w in amp if w.peak_to_peak_mm is not None]
    ci = ci_max = None
    pp_max: float | None = None
    if amp:
        window_s = max(w.duration_s for w in amp)
        n_independent = verdict.usable_s / window_s if window_s > 0 else 1.0
        own = [measurement_sd(w.quality.peak_over_floor_db) for w in amp]
        f_med = _median(freq)
        ci = median_interval(pp, own, n_independent, scale_sd, f_med, exposure_max_s,
                             exposure_s)
        top = int(np.argmax(pp))
        pp_max = pp[top]
        ci_max = single_interval(pp_max, own[top], scale_sd, amp[top].dominant_frequency_hz,
                                 exposure_max_s, exposure_s)
    return MethodSummary(
        verdict=verdict.verdict,
        verdict_reasons=verdict.reasons,
        dominant_frequency_hz=_median(freq),
        peak_to_peak_mm=_median(pp),
        rms_mm=_pooled_rms([v for w in steady if (v := w.rms_mm) is not None]),
        n_windows=len(good),
        n_windows_total=len(windows),
        usable_s=verdict.usable_s,
        limited=verdict.limited,
        frequency_iqr_hz=_iqr(freq),
        peak_to_peak_iqr_mm=_iqr(pp),
        peak_to_peak_ci_mm=None if ci is None else [ci.low_mm, ci.high_mm],
        peak_to_peak_max_mm=pp_max,
        peak_to_peak_max_ci_mm=None if ci_max is None else [ci_max.low_mm, ci_max.high_mm],
        detection_limit_mm=verdict.detection_limit_mm,
        detection_limit_by_band=list(verdict.detection_limit_by_band),
        tremor_time_fraction=verdict.tremor_time_fraction,
        advice=advice_for(verdict.reasons) if verdict.verdict == "not_measurable" else None,
        # The evidence shown: the tremor windows', or the usable windows' where the
        # shake's settling left none.
        psd=mean_psd([w.psd for w in (steady or good) if w.psd is not None]),
    )


#: Inter-frame codecs that lost POFF amplitude on the phantom (bench/accuracy.py,
#: docs/benchmarks.md), with the bitrate (bits per pixel per frame) from which it kept
#: it. H.264 at CRF 18 (0.028 bpp on the phantom's scene) read a 1 mm tremor 0.74-0.90
#: of the truth at 2-4 m and 2-4 mm 0.85-0.99 (median 0.93); at CRF 12 (0.42 bpp) 1 mm
#: read 0.89-0.98, as MJPEG q95 (0.93-1.05). Dead-zone quantisation of the prediction
#: residual erases part of a sub-pixel motion, the more the smaller the motion; a
#: correction would be fitted to the phantom's texture, so the loss is flagged instead.
#: HEVC shares the mechanism and was not measured: always flagged.
AMPLITUDE_LOSS_CODECS: dict[str, tuple[str, float]] = {
    "h264": ("H.264", 0.4), "avc1": ("H.264", 0.4),
    "hevc": ("HEVC", math.inf), "hev1": ("HEVC", math.inf), "hvc1": ("HEVC", math.inf)}


def bits_per_pixel(video: ColorVideo) -> float | None:
    """Mean coded bits per pixel per frame of the color video file (None if unknown)."""
    try:
        size = video.path.stat().st_size
    except OSError:
        return None
    pixels = video.n_frames * video.width * video.height
    return 8.0 * size / pixels if pixels > 0 else None


def compression_warning(video: ColorVideo) -> str | None:
    """A warning when the video's bitrate is low for its codec, or its codec loses
    amplitude below a bitrate (:data:`AMPLITUDE_LOSS_CODECS`), else None."""
    codec = (video.codec or "").strip().lower()
    limit = LOW_BPP.get(codec)
    bpp = bits_per_pixel(video)
    if bpp is not None and math.isnan(bpp):
        bpp = None
    if limit is not None and bpp is not None and bpp < limit:
        return (f"heavy video compression ({codec.upper()} at {bpp:.3f} bits per pixel, below "
                f"{limit:g}): small amplitudes may be underestimated")
    name, safe_bpp = AMPLITUDE_LOSS_CODECS.get(codec, ("", 0.0))
    if not name or (bpp is not None and bpp >= safe_bpp):
        return None
    rate = "" if bpp is None else f" at {bpp:.3f} bits per pixel"
    return (f"{name} video{rate}: this compression erases part of small tremors (on test "
            "recordings at CRF 18 a 1 mm tremor read 10-26 % low, 2-4 mm up to 15 % low); "
            "amplitudes may be underestimated (frequencies read within 0.04 Hz); MJPEG or "
            "H.264 at CRF 12 keep them")
