"""The verdict's rates measured, not computed: tremor-free records of every length say
``no_tremor``, a tone at a record's own reported limit says ``tremor``, and recorded
accelerometer noise at rest (the Slam Stick files) passes the window test at its nominal
rate. The chain's windows and the batched scan are ``bench/verdict_mc.py``'s, whose
full run (more sessions, with Wilson intervals) is in docs/benchmarks.md."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.analysis.detection import WINDOW_FALSE_ALARM
from app.analysis.io.accel import read_ide
from app.analysis.verdict import LIMIT_PROBABILITY, method_verdict
from bench.sensor_rest import SLAMSTICK_DIR, at_rest_stretches, rest_sources
from bench.verdict_mc import (
    IMU_HZ,
    detection_recorded,
    detection_white,
    no_tremor_rows,
    poff_windows,
    recorded,
    scan_windows,
    session,
    synthetic,
)

pytestmark = pytest.mark.skipif(not SLAMSTICK_DIR.is_dir(), reason="shared samples absent")


def test_the_at_rest_stretches_are_before_the_shaker_run():
    """SSX66115 shakes at 100 Hz from about 2 s to 12 s, SSX70065 from about 1.5 s to
    11.5 s: the stretches found lie before, last at least 1 s, and are quiet (at most a
    few tenths of m/s² at the native rate, a few quantisation steps; the shaker's 10 g
    is 70 m/s² RMS)."""
    for name, end_s in (("SSX66115.IDE", 2.05), ("SSX70065.IDE", 1.55)):
        acc = read_ide(SLAMSTICK_DIR / name)
        stretches = at_rest_stretches(acc)
        assert stretches, name
        for t, a in stretches:
            assert t[-1] - t[0] >= 0.99 and t[-1] <= end_s, (name, t[0], t[-1])
            assert np.all(a.std(axis=0) < 0.5), (name, a.std(axis=0))


@pytest.mark.slow  # 400 windows per device through the accelerometer chain: about 10 s
def test_recorded_sensor_noise_at_rest_passes_at_the_nominal_rate():
    """The accelerometer chain on bootstrapped recorded sensor noise at rest (not a still
    arm): per window the rate is 5 % within three binomial standard deviations."""
    noises = rest_sources(IMU_HZ)
    for k, noise in enumerate(noises):
        y = recorded([noise])(np.random.default_rng(40 + k), 10, 82.0)
        detected, _ = scan_windows(y, IMU_HZ)
        n = detected.size
        sd = math.sqrt(WINDOW_FALSE_ALARM * (1 - WINDOW_FALSE_ALARM) / n)
        assert n == 400
        assert abs(detected.mean() - WINDOW_FALSE_ALARM) <= 3 * sd, (noise.source, detected.sum())


@pytest.mark.slow  # 200 records of 30 s, 100 of 600 s (30 000 windows, batched)
def test_tremor_free_records_are_no_tremor_at_every_length():
    """P(no_tremor | no tremor) >= 95 % at 30 and 600 s on f^-2 noise: the rule does not
    fall with the record's length (zero detections in every window gave 0.95^n: 0.49 at
    30 s, 2e-7 at 600 s); an end-to-end check of the batched rule on the first 20."""
    rows = no_tremor_rows([("f^-2 30 Hz", 30.0, synthetic(30.0, 2.0), {30.0: 200, 600.0: 100})],
                          seed=5)
    assert [r["windows"] for r in rows] == [14, 299]
    for r in rows:
        assert r["rate"] >= 0.95, r


@pytest.mark.slow  # 60 sessions per tone, each analysed twice: about 15 s
@pytest.mark.parametrize("f_hz", [3.0, 8.0])
def test_a_tone_at_the_reported_limit_is_a_tremor(f_hz):
    """A record's own limit for the tone's part of the band (designed at
    LIMIT_PROBABILITY = 0.95, a lower bound), the tone added to the same white noise:
    ``tremor`` in at least 90 % of 60 sessions."""
    hits, limits = detection_white(f_hz, 60, 30.0, np.random.default_rng(int(f_hz)))
    assert LIMIT_PROBABILITY >= 0.9 and all(v > 0 for v in limits)
    assert hits >= 54, hits


@pytest.mark.slow  # 40 sessions of recorded noise through the accelerometer chain
def test_a_tone_at_the_limit_of_recorded_sensor_noise_is_a_tremor():
    """The same at 200 Hz on recorded sensor noise at rest, the tone added to the
    acceleration along the axis the chain measures: at least 36 of 40 sessions."""
    hits, limits = detection_recorded(5.0, 40, 30.0, np.random.default_rng(9),
                                      rest_sources(IMU_HZ))
    assert all(0 < v < 1.0 for v in limits), limits
    assert hits >= 36, hits


@pytest.mark.slow  # 2.1 s on the idle machine (fast tier: under 1 s a test)
def test_a_tone_well_below_the_limit_is_rarely_a_tremor():
    """The other side, so the tests above can fail: a tone at a fifth of the limit is
    no louder than noise for the rule (a tremor in at most 3 of 20 sessions)."""
    rng = np.random.default_rng(12)
    fs, hits = 30.0, 0
    for _ in range(20):
        x = rng.standard_normal(int(30 * fs))
        noise_only = method_verdict(session(poff_windows(x, fs), fs))
        limit = next(b.detection_limit_mm for b in noise_only.detection_limit_by_band
                     if b.low_hz == 3.0)
        assert limit is not None
        tone = 0.1 * limit * np.sin(2 * np.pi * 5.0 * np.arange(x.size) / fs)
        hits += method_verdict(session(poff_windows(x + tone, fs), fs)).verdict == "tremor"
    assert hits <= 3, hits
