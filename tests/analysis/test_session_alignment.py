"""The session's clock alignment on phantom bundles: the offset from the shake in the
color frames whatever the skeleton's latency, the latency reported beside it, a session
without a shake refused with its reason."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.analysis.alignment import AlignmentNotLocked
from app.analysis.analyze import limb_at_frames
from app.analysis.geometry import forearm_normal_m
from app.analysis.io.bundle import open_bundle
from app.analysis.phantom import SimulationParams, simulate_bundle
from app.analysis.phantom._params import TREMOR_AM_RATIO, TREMOR_FM_DEPTH_HZ
from app.analysis.session_alignment import align_session, image_direction

pytestmark = pytest.mark.slow


def _aligned(tmp_path, **kw):
    params = dict(seconds=12.0, width=640, height=360, distance_m=2.5,
                  tremor_fm_depth_hz=TREMOR_FM_DEPTH_HZ, tremor_am_ratio=TREMOR_AM_RATIO)
    params.update(kw)
    sim = simulate_bundle(tmp_path, SimulationParams(**params))
    truth = json.loads((tmp_path / "truth.json").read_text())
    with open_bundle(sim.bundle_dir) as rec:
        limb = limb_at_frames(rec)
        normal = forearm_normal_m(limb.elbow_m, limb.wrist_m, limb.side)
        return align_session(rec, limb, normal, []), truth, normal


@pytest.mark.parametrize("latency_s, freq_hz, seed", [(2 / 30, 4.5, 21), (0.25, 7.0, 22)])
def test_the_offset_holds_whatever_the_skeleton_lags(tmp_path, latency_s, freq_hz, seed):
    (a, notes), truth, normal = _aligned(tmp_path, skeleton_lag_s=latency_s, freq_hz=freq_hz,
                                         peak_to_peak_mm=3.0, seed=seed)
    assert a.reference == "color"
    assert a.offset_s == pytest.approx(truth["accelerometer"]["offset_s"], abs=5e-3)
    assert a.skeleton_lag_note is None and not notes
    assert a.skeleton_lag_s == pytest.approx(latency_s, abs=10e-3)
    assert a.shake_s is not None and a.shake_s[0] < 2.0 < a.shake_s[1]
    assert a.axis_sensor is not None and np.linalg.norm(a.axis_sensor) == pytest.approx(1.0)
    assert a.axis_camera == pytest.approx(np.round(normal, 6).tolist())
    assert a.offset_sd_s is not None and 0.0 < 1.96 * a.offset_sd_s <= 5e-3


def test_the_browser_tests_small_phantom_aligns_by_the_shakes_envelope(tmp_path):
    # the dashboard's first visit (480x270 H.264, 10 s, 14 mm at 5.8 Hz, a 2 s shake): its
    # waveform match holds two lobes a fifth of a second apart (NCC 0.85 and 0.78), which
    # the shake's envelope tells apart; the envelope rule was made on this phantom
    from datetime import UTC, datetime

    from app.dashboard.demo import DemoVisit, phantom_params

    visit = DemoVisit(days_ago=42, limb_side="right", freq_hz=5.8, peak_to_peak_mm=14.0,
                      seconds=10.0)
    params = phantom_params(visit, station_id="st", external_id="MRN-1001", seed=1000,
                            acquired_at=datetime(2026, 12, 1, tzinfo=UTC), width_px=480,
                            height_px=270)
    sim = simulate_bundle(tmp_path, params)
    truth = json.loads((tmp_path / "truth.json").read_text())
    with open_bundle(sim.bundle_dir) as rec:
        limb = limb_at_frames(rec)
        a, _ = align_session(rec, limb, forearm_normal_m(limb.elbow_m, limb.wrist_m, limb.side),
                             [])
    assert a.offset_s == pytest.approx(truth["accelerometer"]["offset_s"], abs=5e-3)
    assert a.offset_sd_s is not None and 1.96 * a.offset_sd_s <= 5e-3


def test_a_session_without_a_shake_gives_no_offset(tmp_path):
    with pytest.raises(AlignmentNotLocked, match="no clear match of the shake"):
        _aligned(tmp_path, shake_s=0.0, peak_to_peak_mm=3.0, seed=23)


def test_image_direction_follows_the_projection():
    # u = cx + fx x / z, v = cy - fy y / z: x moves u, y moves v the other way
    np.testing.assert_allclose(image_direction([1.0, 0.0, 0.0]), [1.0, 0.0])
    np.testing.assert_allclose(image_direction([0.0, 1.0, 0.0]), [0.0, -1.0])
    np.testing.assert_allclose(image_direction([0.0, 0.0, 1.0]), [0.0, 0.0])
