"""The fusion through :func:`app.analysis.analyze.analyze_session` with a gyroscope.

The phantom writes no gyroscope; its forearm's turn is known (``truth.json``: the
wrist's displacement perpendicular to the forearm at every frame, the sensor's
orientation on the forearm, its clock), so the gyroscope a sensor rigid with the
forearm would read is built from it, with a bias and white noise, and added to the
recording the analysis reads.
"""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from app.analysis.analyze import analyze_session
from app.analysis.io.bundle import open_bundle
from app.analysis.phantom import SimulationParams, simulate_bundle

pytestmark = pytest.mark.slow

PHANTOM = SimulationParams(seconds=12.0, width=640, height=360, distance_m=2.5,
                           peak_to_peak_mm=5.0, freq_hz=4.2, seed=17)


def _gyroscope(truth: dict, times_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Angular rate in the sensor frame at the accelerometer's sample times, rad/s."""
    acc = truth["accelerometer"]
    t_k = (times_s - acc["offset_s"]) / (1.0 + acc["drift_ppm"] * 1e-6)
    frames_s = np.asarray(truth["frames"]["time_s"])
    theta = np.asarray(truth["frames"]["wrist_perp_mm"]) * 1e-3 / truth["forearm"]["length_m"]
    rate = CubicSpline(frames_s, theta).derivative()(np.clip(t_k, frames_s[0], frames_s[-1]))
    # the turn is about w = u x n; the sensor's axes are the orientation's columns in the
    # forearm frame (u, n, w), so w in the sensor frame is the orientation's last row
    w_sensor = np.asarray(acc["orientation_in_forearm_frame"])[2]
    return (rate[:, None] * w_sensor[None, :] + rng.normal(0.0, 0.01, 3)
            + rng.normal(0.0, 0.003, (times_s.size, 3)))


def test_a_session_with_a_gyroscope_is_fused_with_it(tmp_path):
    simulate_bundle(tmp_path, PHANTOM)
    truth = json.loads((tmp_path / "truth.json").read_text())
    with open_bundle(tmp_path / "bundle") as rec:
        acc = rec.accelerometer
        assert acc is not None and acc.gyro_rad_s is None
        gyro = _gyroscope(truth, acc.times_s, np.random.default_rng(2))
        with_gyro = replace(rec, accelerometer=replace(acc, gyro_times_s=acc.times_s,
                                                       gyro_rad_s=gyro))
        stages: list[str] = []
        report = analyze_session(with_gyro, progress=lambda s, f: stages.append(s))
    fusion = report.methods.fusion
    assert fusion is not None and "fusion" in stages
    assert fusion.summary.verdict == "tremor"
    assert fusion.summary.dominant_frequency_hz == pytest.approx(PHANTOM.freq_hz, abs=0.1)
    steady = [w for w in fusion.windows
              if w.usable and w.start_s >= PHANTOM.shake_start_s + PHANTOM.shake_s]
    assert steady
    for w in steady:
        assert w.peak_to_peak_mm == pytest.approx(PHANTOM.peak_to_peak_mm, rel=0.1), w.start_s
