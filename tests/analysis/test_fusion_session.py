"""The fusion through :func:`app.analysis.analyze.analyze_session` with a gyroscope.

The phantom's IMU records the forearm's turn about the elbow with a gyroscope (its own
bias and white noise); the fusion propagates the sensor's tilt with it.
"""
from __future__ import annotations

import pytest

from app.analysis.analyze import analyze_session
from app.analysis.io.bundle import open_bundle
from app.analysis.phantom import SimulationParams, simulate_bundle

pytestmark = pytest.mark.slow

PHANTOM = SimulationParams(seconds=12.0, width=640, height=360, distance_m=2.5,
                           peak_to_peak_mm=5.0, freq_hz=4.2, seed=17, gyroscope=True)


def test_a_session_with_a_gyroscope_is_fused_with_it(tmp_path):
    simulate_bundle(tmp_path, PHANTOM)
    with open_bundle(tmp_path / "bundle") as rec:
        acc = rec.accelerometer
        assert acc is not None and acc.gyro_rad_s is not None
        stages: list[str] = []
        report = analyze_session(rec, progress=lambda s, f: stages.append(s))
    assert report.session.accelerometer_gyroscope is True
    fusion = report.methods.fusion
    assert fusion is not None and "fusion" in stages
    assert fusion.summary.verdict == "tremor"
    assert fusion.summary.dominant_frequency_hz == pytest.approx(PHANTOM.freq_hz, abs=0.1)
    steady = [w for w in fusion.windows
              if w.usable and w.start_s >= PHANTOM.shake_start_s + PHANTOM.shake_s]
    assert steady
    for w in steady:
        assert w.peak_to_peak_mm == pytest.approx(PHANTOM.peak_to_peak_mm, rel=0.1), w.start_s
