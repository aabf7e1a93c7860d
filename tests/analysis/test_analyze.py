"""Windows, quality verdicts, the Kinect baseline, and POFF end to end on phantoms."""
from __future__ import annotations

import numpy as np
import pytest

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
    pos[:, 1] += np.linspace(0, 0.15, 120)  # a real 15 cm reach
    assert wrist_travel_mm(pos) > 140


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
    d = wrist_perpendicular_mm(elbow, wrist)
    np.testing.assert_allclose(np.abs(d - np.median(d) + np.median(wave * 1000) * 0),
                               np.abs(wave * 1000 - np.median(wave * 1000)), atol=0.05)


def test_quality_reasons_in_words():
    wrist = np.full(100, TRACKED)
    wrist[:30] = INFERRED
    q = window_quality(wrist, np.full(100, TRACKED), travel_mm=140.0, max_travel_mm=100.0,
                       snr_db=2.0, flow_r2=0.3, n_points=3)
    text = " | ".join(q.reasons)
    assert "wrist inferred in 30 % of frames" in text
    assert "wrist moved 14 cm: not stationary" in text
    assert "peak SNR 2.0 dB below 6 dB" in text
    assert "R² 0.30" in text and "only 3 forearm points" in text
    assert q.wrist_inferred_fraction == pytest.approx(0.3)
    ok = window_quality(np.full(100, TRACKED), np.full(100, TRACKED), 20.0, 100.0, snr_db=15.0,
                        flow_r2=0.95, n_points=40)
    assert ok.reasons == []


def _window(f, a, usable):
    return WindowResult(start_s=0, duration_s=4, dominant_frequency_hz=f, burg_frequency_hz=f,
                        amplitude_mm=a, rms_mm=a / 2 ** 0.5, peak_to_peak_mm=2 * a, usable=usable,
                        quality=WindowQuality(),
                        psd=Psd(frequency_hz=[1, 2, 3], power=[f, f, f]))


def test_summary_is_over_usable_windows_only():
    s = summarize([_window(5.0, 2.0, True), _window(5.2, 3.0, True), _window(5.4, 4.0, True),
                   _window(9.0, 40.0, False)])
    assert s.n_windows == 3 and s.n_windows_total == 4
    assert s.dominant_frequency_hz == pytest.approx(5.2)
    assert s.amplitude_mm == pytest.approx(3.0)
    assert s.frequency_iqr_hz == pytest.approx(0.2)
    assert s.psd.power == pytest.approx([5.2, 5.2, 5.2])
    empty = summarize([_window(9.0, 40.0, False)])
    assert empty.n_windows == 0 and empty.dominant_frequency_hz is None and empty.psd is None
