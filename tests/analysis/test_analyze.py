"""Windows, quality verdicts, the Kinect baseline, and POFF end to end on phantoms."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.analysis.detection import Detection
from app.analysis.kinect import wrist_perpendicular_mm
from app.analysis.quality import summarize, window_quality
from app.analysis.recording import INFERRED, TRACKED
from app.analysis.report import Psd, WindowQuality, WindowResult
from app.analysis.windows import Roi, forearm_roi, plan_windows, wrist_travel_mm


def test_plan_windows_on_uneven_frames():
    t = np.arange(0, 10.0, 1 / 30)
    spans = plan_windows(t, 4.0, 2.0)
    assert [s.start_s for s in spans] == [0.0, 2.0, 4.0, 6.0]
    assert all(s.n_frames == 120 for s in spans)
    assert spans[1].i0 == 60 and spans[1].i1 == 180
    dropped = np.concatenate([t[:150], t[150::2]])  # 15 fps after 5 s
    spans = plan_windows(dropped, 4.0, 2.0)
    assert spans[-1].n_frames < 120 and spans[-1].start_s == 4.0
    with pytest.raises(ValueError, match="must be > 0"):
        plan_windows(t, 4.0, 0.0)


def test_travel_ignores_a_single_frame_jump():
    pos = np.zeros((120, 3)) + [0.1, 0.2, 3.0]
    pos[:, 0] += 0.002 * np.sin(np.linspace(0, 30, 120))
    pos[60] += [0.3, 0.0, 0.0]  # one wild skeleton frame
    assert wrist_travel_mm(pos) == pytest.approx(4.0, abs=0.3)
    pos[:, 1] += np.linspace(0, 0.15, 120)  # a real 15 cm reach: 5-95 % of it counts
    assert wrist_travel_mm(pos) == pytest.approx(135.0, abs=1.0)
    shake = pos.copy()
    shake[:, 1] = 0.2 + 0.075 * np.sin(2 * np.pi * 4.3 * np.arange(120) / 30)  # 15 cm p-p shake
    assert wrist_travel_mm(shake) > 135  # not hidden by any smoothing


def test_roi_covers_points_with_margin_and_clips():
    roi = forearm_roi(np.array([[100.0, 50.0], [200.0, 60.0]]), 640, 360, margin_px=20)
    assert (roi.x0, roi.y0, roi.x1, roi.y1) == (80, 30, 220, 80)
    roi = forearm_roi(np.array([[5.0, 5.0], [630.0, 350.0]]), 640, 360, margin_px=20)
    assert (roi.x0, roi.y0, roi.x1, roi.y1) == (0, 0, 640, 360)
    assert Roi(0, 0, 10, 10).union(Roi(5, 5, 20, 12)) == Roi(0, 0, 20, 12)
    with pytest.raises(ValueError, match="no finite"):
        forearm_roi(np.full((3, 2), np.nan), 640, 360, 10)


def test_kinect_baseline_projects_perpendicular_to_the_forearm():
    t = np.arange(120) / 30
    elbow = np.tile([0.0, 0.0, 3.0], (120, 1))
    direction = np.array([np.cos(0.5), np.sin(0.5)])
    normal = np.array([-direction[1], direction[0]])
    wrist = np.tile([0.26 * direction[0], 0.26 * direction[1], 3.0], (120, 1))
    wave = 0.003 * np.sin(2 * np.pi * 5 * t)
    wrist[:, :2] += wave[:, None] * normal + 0.002 * np.sin(2 * np.pi * 3 * t)[:, None] * direction
    d = wrist_perpendicular_mm(elbow, wrist, "right")
    # Signed: along the normal (for the right limb, the forearm direction turned +90
    # degrees in camera (x, y): app.analysis.geometry);
    # the motion along the forearm (3 Hz) is left out.
    np.testing.assert_allclose(d - np.median(d), wave * 1000 - np.median(wave * 1000), atol=0.05)


def test_quality_reasons_in_words():
    wrist = np.full(100, TRACKED)
    wrist[:30] = INFERRED
    weak = Detection(frequency_hz=5.0, peak_over_floor_db=8.0, threshold_db=14.0,
                     floor_mm2_per_hz=1e-4, detection_limit_mm=0.3, n_floor_bins=14)
    q = window_quality(wrist, np.full(100, TRACKED), travel_mm=140.0, max_travel_mm=100.0,
                       snr_db=2.0, flow_r2=0.3, n_points=3, detection=weak)
    text = " | ".join(q.reasons)
    assert "wrist inferred in 30 % of frames" in text
    assert "wrist moved 14 cm: not stationary" in text
    assert ("no tremor peak above the noise floor (peak 8.0 dB over the floor, 14.0 dB "
            "needed); a tremor of 0.30 mm peak-to-peak would have shown") in text
    assert "only 3 forearm points" in text
    assert "R² 0.30" not in text  # no oscillation: nothing for the rigid-limb fit to judge
    assert q.wrist_inferred_fraction == pytest.approx(0.3)
    assert q.tremor_detected is False and q.detection_limit_mm == pytest.approx(0.3)
    strong = Detection(frequency_hz=5.0, peak_over_floor_db=20.0, threshold_db=14.0,
                       floor_mm2_per_hz=1e-4, detection_limit_mm=0.3, n_floor_bins=14)
    ok = window_quality(np.full(100, TRACKED), np.full(100, TRACKED), 20.0, 100.0, snr_db=15.0,
                        flow_r2=0.95, n_points=40, detection=strong)
    assert ok.reasons == [] and ok.tremor_detected is True
    loose = window_quality(np.full(100, TRACKED), np.full(100, TRACKED), 20.0, 100.0,
                           flow_r2=0.3, n_points=40, detection=strong)
    assert loose.reasons == ["forearm points do not move as one limb (R² 0.30 below 0.50)"]
    bound = window_quality(np.full(100, TRACKED), np.full(100, TRACKED), 20.0, 100.0,
                           detection=strong, no_peak="the fit ran onto the search bound")
    assert bound.tremor_detected is False and bound.peak_over_floor_db is None
    assert bound.reasons == ["no tremor peak (the fit ran onto the search bound); a tremor of "
                             "0.30 mm peak-to-peak would have shown"]


def _window(f, a, usable):
    return WindowResult(start_s=0, duration_s=4, dominant_frequency_hz=f, burg_frequency_hz=f,
                        peak_to_peak_mm=2 * a, rms_mm=a / 2 ** 0.5, usable=usable,
                        quality=WindowQuality(),
                        psd=Psd(frequency_hz=[1, 2, 3], power=[f, f, f]))


def test_summary_is_over_usable_windows_only():
    s = summarize([_window(5.0, 2.0, True), _window(5.2, 3.0, True), _window(5.4, 4.0, True),
                   _window(9.0, 40.0, False)])
    assert s.n_windows == 3 and s.n_windows_total == 4
    assert s.dominant_frequency_hz == pytest.approx(5.2)
    assert s.peak_to_peak_mm == pytest.approx(6.0) and s.peak_to_peak_iqr_mm == pytest.approx(2.0)
    assert s.verdict == "tremor" and s.usable_s == pytest.approx(4.0) and s.limited
    assert s.frequency_iqr_hz == pytest.approx(0.2)
    assert s.psd.power == pytest.approx([5.2, 5.2, 5.2])
    empty = summarize([_window(9.0, 40.0, False)])
    assert empty.n_windows == 0 and empty.dominant_frequency_hz is None and empty.psd is None
    assert empty.verdict == "not_measurable" and empty.peak_to_peak_mm is None
    assert empty.usable_s == 0.0 and empty.limited


# --------------------------------------------------------------------------- clear errors
# These recordings are built in memory: each error is raised before any frame is decoded.
from pathlib import Path  # noqa: E402

from app.analysis import analyze_session  # noqa: E402
from app.analysis.errors import InvalidRecording, NothingToAnalyse  # noqa: E402
from app.analysis.io.manifest import Manifest  # noqa: E402
from app.analysis.recording import (  # noqa: E402
    AccelRecording,
    Calibration,
    CameraIntrinsics,
    ColorVideo,
    JointTrack,
    Recording,
    Skeleton,
)

_FX = 540.0
_INTR = CameraIntrinsics(width=960, height=540, fx=_FX, fy=_FX, cx=479.5, cy=269.5)


def _manifest() -> Manifest:
    return Manifest.model_validate({
        "format": "tremor-session", "format_version": 1, "patient": {"external_id": "T-1"},
        "acquired_at": "2026-12-01T10:00:00Z", "station_id": "s1", "limb": "right_forearm",
        "kinect": {"video": "kinect/color.mp4", "frames": "kinect/frames.csv",
                   "body": "kinect/body.csv", "calibration": "kinect/calibration.json"},
        "files": {}})


def _track(name: str, times_s: np.ndarray, xyz: np.ndarray) -> JointTrack:
    px = np.column_stack([_INTR.cx + _FX * xyz[:, 0] / xyz[:, 2],
                          _INTR.cy - _FX * xyz[:, 1] / xyz[:, 2]])
    return JointTrack(name, times_s, xyz, px, np.full(times_s.size, 2, np.int8))


def _recording(seconds=10.0, body_shift_s=0.0, wrist_motion_m=None,
               joints=("ElbowRight", "WristRight"), accel_rate_hz=None) -> Recording:
    t = np.arange(int(seconds * 30)) / 30.0
    tb = t + body_shift_s
    elbow = np.tile([0.0, 0.0, 3.0], (t.size, 1))
    wrist = np.tile([-0.26, 0.0, 3.0], (t.size, 1))
    if wrist_motion_m is not None:
        wrist = wrist + wrist_motion_m(t)
    tracks = {"ElbowRight": _track("ElbowRight", tb, elbow),
              "WristRight": _track("WristRight", tb, wrist)}
    accel = None
    if accel_rate_hz:
        ta = np.arange(int(seconds * accel_rate_hz)) / accel_rate_hz
        accel = AccelRecording(ta, np.tile([0, 0, 9.81], (ta.size, 1)), "csv")
    return Recording(
        root=Path("/nonexistent"), manifest=_manifest(),
        video=ColorVideo(Path("/nonexistent/color.mp4"), t, (t * 1e6).astype(np.int64), 960, 540,
                         "avc1"),
        calibration=Calibration(_INTR), skeleton=Skeleton("1", {j: tracks[j] for j in joints}),
        accelerometer=accel)


def test_error_no_wrist_joint():
    with pytest.raises(InvalidRecording, match="no WristRight joint"):
        analyze_session(_recording(joints=("ElbowRight",)))


def test_error_nan_joint_positions():
    def nan_at_3s(t):
        m = np.zeros((t.size, 3))
        m[90] = np.nan
        return m
    with pytest.raises(InvalidRecording,
                       match="WristRight has NaN positions in 1 of 300 body frames"):
        analyze_session(_recording(wrist_motion_m=nan_at_3s))


def test_error_video_and_skeleton_do_not_overlap():
    with pytest.raises(InvalidRecording, match="do not overlap in time"):
        analyze_session(_recording(body_shift_s=20.0))


def test_error_nothing_stationary():
    def reaching(t):  # 20 cm/s back and forth: never still for 4 s
        return np.column_stack(
            [0.2 * np.sin(2 * np.pi * 0.25 * t), np.zeros_like(t), np.zeros_like(t)]
        )
    with pytest.raises(NothingToAnalyse, match="no stationary window"):
        analyze_session(_recording(wrist_motion_m=reaching))


def test_error_accelerometer_below_50_hz():
    with pytest.raises(InvalidRecording, match="below the minimum of 50 Hz"):
        analyze_session(_recording(accel_rate_hz=40.0))


def test_error_recording_shorter_than_a_window():
    with pytest.raises(NothingToAnalyse, match="shorter than one 4 s window"):
        analyze_session(_recording(seconds=3.0))


# --------------------------------------------------------------------------- end to end
import json  # noqa: E402

from app.analysis import AnalysisParameters, analyze_bundle  # noqa: E402
from app.analysis.phantom import SimulationParams, simulate_bundle  # noqa: E402
from app.analysis.report import Report  # noqa: E402

PHANTOM = SimulationParams(seconds=10.0, width=640, height=360, distance_m=2.0, peak_to_peak_mm=6.0,
                           freq_hz=4.7, seed=3)


@pytest.fixture(scope="module")
def phantom(phantoms):
    result = phantoms.get(PHANTOM)
    return result.bundle_dir, json.loads(result.truth_path.read_text())


@pytest.fixture(scope="module")
def roi_report(phantom):
    stages = []
    report = analyze_bundle(phantom[0], AnalysisParameters(mode="roi"),
                            progress=lambda stage, fraction: stages.append((stage, fraction)))
    return report, stages


@pytest.mark.slow
def test_poff_recovers_the_phantom_tremor(phantom, roi_report):
    _, truth = phantom
    report, _ = roi_report
    assert report.flow_used == "farneback"  # a 3 mm tremor keeps the requested default
    poff = report.methods.poff
    assert poff.summary.n_windows >= 1
    assert poff.summary.dominant_frequency_hz == pytest.approx(truth["frequency_hz"], abs=0.1)
    assert poff.summary.peak_to_peak_mm == pytest.approx(truth["peak_to_peak_mm"], rel=0.25)
    # the limit where this tremor lies (3-6 Hz); one window's floor, extrapolated to the
    # 1.5 Hz edge, leaves the whole band's least sensitive frequency far higher
    mid = next(b for b in poff.summary.detection_limit_by_band if b.low_hz == 3.0)
    assert poff.summary.verdict == "tremor" and mid.detection_limit_mm < 1.0
    assert poff.summary.detection_limit_mm >= mid.detection_limit_mm
    # the shake at the start is not a stationary window, and says so
    first = poff.windows[0]
    assert not first.usable and any("not stationary" in r for r in first.quality.reasons)
    usable = [w for w in poff.windows if w.usable]
    assert all(w.quality.flow_consistency > 0.5 and w.quality.n_points >= 6 for w in usable)
    # the displacement is the forearm's registration, started from the flow
    assert all(w.quality.displacement == "registration" for w in usable)
    assert all(w.psd is not None and max(w.psd.frequency_hz) <= 20.0 for w in usable)
    assert poff.trace is not None and len(poff.trace.time_s) == len(poff.trace.displacement_mm)


@pytest.mark.slow
def test_every_method_serves_displacement_densities(roi_report):
    """Window and summary PSDs of POFF, the Kinect baseline, the accelerometer and the
    fusion are displacement densities (multitaper, the band-pass divided out) on the
    resolvable band, mm²/Hz, peaking at the tremor; the summary's evidence is the union
    of its usable windows."""
    report, _ = roi_report
    for name in ("poff", "kinect", "accelerometer", "fusion"):
        method = getattr(report.methods, name)
        analysed = [w for w in method.windows if w.psd is not None]  # usable or not
        assert analysed, name
        for w in analysed:
            f = np.asarray(w.psd.frequency_hz)
            assert w.psd.estimator == "periodogram" and w.psd.ar_order is None
            assert f[0] >= 1.5 - 1e-9 and f[-1] <= 9.5 + 1e-9
            assert np.all(np.asarray(w.psd.power) > 0), (name, w.start_s)
        usable = [w for w in analysed if w.usable]
        s = method.summary
        assert (s.psd is None) == (not usable)
        if not usable:
            assert s.usable_s == 0.0 and s.limited and s.verdict == "not_measurable"
            continue
        if s.verdict == "tremor":
            peak = s.psd.frequency_hz[int(np.argmax(s.psd.power))]
            assert peak == pytest.approx(s.dominant_frequency_hz, abs=0.75), name
        t = np.arange(0.0, report.session.duration_s + 5.0, 1e-3)
        covered = np.zeros(t.size, bool)
        for w in usable:
            covered |= (t >= w.start_s) & (t < w.start_s + w.duration_s)
        assert s.usable_s == pytest.approx(covered.sum() * 1e-3, abs=0.01)
        assert s.limited == (s.usable_s < 8.0)


@pytest.mark.slow
def test_report_has_the_baseline_the_accelerometer_and_the_alignment(phantom, roi_report):
    _, truth = phantom
    report, stages = roi_report
    assert report.algorithm_version.startswith("poff-")
    assert report.session.n_frames == truth["frames"]["n"]
    assert len(report.methods.kinect.windows) == len(report.methods.poff.windows)
    acc = report.methods.accelerometer
    assert acc is not None and len(acc.windows) == len(report.methods.poff.windows)
    assert [w.start_s for w in acc.windows] == [w.start_s for w in report.methods.poff.windows]
    assert acc.summary.dominant_frequency_hz == pytest.approx(truth["frequency_hz"], abs=0.1)
    assert report.alignment.reference == "color"  # the shake in the color frames: lag-free
    assert report.alignment.offset_s == pytest.approx(truth["accelerometer"]["offset_s"],
                                                      abs=0.005)
    assert report.alignment.skeleton_lag_s == pytest.approx(truth["skeleton"]["lag_s"], abs=0.005)
    fusion = report.methods.fusion
    assert fusion is not None
    assert [w.start_s for w in fusion.windows] == [w.start_s for w in report.methods.poff.windows]
    assert fusion.summary.verdict == "tremor"
    assert fusion.summary.dominant_frequency_hz == pytest.approx(truth["frequency_hz"], abs=0.1)
    assert fusion.summary.peak_to_peak_mm == pytest.approx(truth["peak_to_peak_mm"], rel=0.1)
    assert fusion.trace is not None and "fusion" in report.timings_s
    seen = {s for s, _ in stages}
    assert {"decode", "flow", "spectra", "accelerometer", "alignment", "fusion"} <= seen
    assert all(0.0 <= f <= 1.0 for _, f in stages)
    again = Report.model_validate_json(report.model_dump_json())
    assert again.methods.poff.summary == report.methods.poff.summary


@pytest.mark.slow
def test_a_phantom_without_tremor_is_never_a_tremor(tmp_path):
    """Its own noise only (sensor, codec, skeleton, drift): every method says no tremor
    (or cannot tell), with no frequency, and how small a tremor it could have shown."""
    simulate_bundle(tmp_path, SimulationParams(seconds=14.0, width=640, height=360,
                                               distance_m=3.0, peak_to_peak_mm=0.0, seed=21))
    report = analyze_bundle(tmp_path / "bundle")
    for name in ("poff", "kinect", "accelerometer", "fusion"):
        summary = getattr(report.methods, name).summary
        assert summary.verdict in ("no_tremor", "not_measurable"), (name, summary.verdict_reasons)
        assert summary.dominant_frequency_hz is None and summary.peak_to_peak_mm is None
        assert summary.detection_limit_mm is not None and summary.verdict_reasons
    mid = next(b for b in report.methods.poff.summary.detection_limit_by_band if b.low_hz == 3.0)
    assert mid.detection_limit_mm < 1.0
    # no peak in the flow's track: the flow's (lower) floor is the one reported
    tested = [w for w in report.methods.poff.windows if w.quality.displacement is not None]
    assert tested and all(w.quality.displacement == "flow: no tremor peak in the flow's track"
                          for w in tested)


@pytest.mark.slow
def test_a_still_arm_with_micro_motion_and_sway_is_no_tremor(tmp_path):
    """A still arm moves: 0.01 mm RMS of broadband physiological micro-motion and 1 mm
    of postural sway, after the alignment shake.
    POFF and the accelerometer say no_tremor, with a limit per band."""
    simulate_bundle(tmp_path, SimulationParams(seconds=30.0, width=640, height=360,
                                               distance_m=3.0, peak_to_peak_mm=0.0,
                                               micro_motion_mm=0.01, sway_mm=1.0, seed=33))
    report = analyze_bundle(tmp_path / "bundle")
    for name in ("poff", "accelerometer"):
        summary = getattr(report.methods, name).summary
        assert summary.verdict == "no_tremor", (name, summary.verdict_reasons)
        assert summary.rms_mm is None and summary.advice is None
        assert [b.detection_limit_mm is not None for b in summary.detection_limit_by_band] == [
            True, True, True]


@pytest.mark.slow
def test_full_mode_computes_flow_on_whole_frames(tmp_path):
    # full mode costs a whole-frame flow per frame: a tiny phantom keeps the test short
    simulate_bundle(tmp_path, SimulationParams(seconds=6.0, width=320, height=180, distance_m=2.0,
                                               peak_to_peak_mm=12.0, freq_hz=5.5, shake_s=0.0,
                                               accelerometer=False, seed=9))
    truth = json.loads((tmp_path / "truth.json").read_text())
    full = analyze_bundle(tmp_path / "bundle", AnalysisParameters(mode="full"))
    roi = analyze_bundle(tmp_path / "bundle", AnalysisParameters(mode="roi"))
    assert full.parameters.mode == "full" and full.methods.accelerometer is None
    for report in (full, roi):
        assert report.methods.poff.summary.dominant_frequency_hz == pytest.approx(
            truth["frequency_hz"], abs=0.1)
    assert full.methods.poff.summary.peak_to_peak_mm == pytest.approx(
        roi.methods.poff.summary.peak_to_peak_mm, rel=0.1)


def test_usable_seconds_are_the_union_of_the_usable_spans():
    from app.analysis.verdict import usable_seconds

    def w(start, usable=True):
        return WindowResult(start_s=start, duration_s=4.0, dominant_frequency_hz=5.0,
                            burg_frequency_hz=5.0, peak_to_peak_mm=1.0, rms_mm=0.35,
                            usable=usable, quality=WindowQuality())

    assert usable_seconds([w(0.0), w(2.0), w(4.0)]) == pytest.approx(8.0)  # hop 2 s, overlap
    assert usable_seconds([w(0.0), w(10.0)]) == pytest.approx(8.0)  # a gap
    assert usable_seconds([w(0.0), w(2.0, usable=False)]) == pytest.approx(4.0)
    one = summarize([w(0.0), w(2.0, usable=False), w(4.0, usable=False)])
    assert one.usable_s == pytest.approx(4.0) and one.limited  # 1 usable window of 3
    enough = summarize([w(0.0), w(2.0), w(4.0)])
    assert enough.usable_s == pytest.approx(8.0) and not enough.limited


@pytest.mark.slow
@pytest.mark.parametrize(("distance_m", "pp_mm", "freq_hz", "seed"),
                         [(2.0, 4.0, 5.3, 12), (3.0, 1.5, 7.2, 14)])
def test_tremor_summaries_rms_matches_the_peak_to_peak(tmp_path, distance_m, pp_mm, freq_hz,
                                                       seed):
    """A steady tone's RMS is its peak-to-peak / (2√2): over the tremor windows only
    (not the shake, 0.5-3.5 s, nor the window after it that holds its settling), every
    tremor summary (the fusion's too) within 1 ± 0.1, at 2 and 3 m; a summary of any
    other verdict carries no RMS."""
    simulate_bundle(tmp_path, SimulationParams(seconds=20.0, width=640, height=360,
                                               distance_m=distance_m, peak_to_peak_mm=pp_mm,
                                               freq_hz=freq_hz, seed=seed))
    report = analyze_bundle(tmp_path / "bundle")
    tremors = []
    for name in ("poff", "kinect", "accelerometer", "fusion"):
        method = getattr(report.methods, name)
        if method is None:
            continue
        s = method.summary
        if s.verdict != "tremor":
            assert s.rms_mm is None, name
            continue
        tremors.append(name)
        assert s.rms_mm * 2 * math.sqrt(2) / s.peak_to_peak_mm == pytest.approx(1.0, abs=0.1), name
    assert {"poff", "accelerometer"} <= set(tremors), tremors
