"""A session's detection limit is the noise's, not the tremor's: a detected tremor does not
raise it (app.analysis.detection's floor carried for limits, app.analysis.verdict)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.analysis.verdict import LIMIT_BANDS_HZ, session_limits
from bench.limit_floors import phantom_tremor, record_windows
from bench.verdict_mc import coloured, session

FS = 30.0
#: Times the noise-only limit of its part of the band: a tremor the session clearly
#: detects, within the 2-30 times the real wrist recordings' tremors stand above theirs.
TIMES_LIMIT = 30.0


def _worst_sigma(windows, lo_hz: float, hi_hz: float) -> float:
    """The largest log-error of one window's floor over ``lo_hz``-``hi_hz``."""
    return max(s for w in windows
               for f, s in zip(w.quality.noise_floor.frequency_hz, w.quality.noise_floor.log_sigma,
                               strict=True)
               if lo_hz - 1e-9 <= f <= hi_hz + 1e-9)


@pytest.mark.parametrize(("tone_hz", "seed"), [(5.0, 3), (7.0, 5)])
def test_a_detected_tremor_does_not_raise_the_limit(tone_hz, seed):
    """60 s of white noise, then the same noise with the phantom's modulated tremor (2nd
    harmonic, frequency and amplitude wander) at 30 times its part's limit: each part's
    limit rises by at most X. The limit goes as the square root of the pooled floor, the
    mean log of n windows' floors; with the tremor each window's floor is fitted from
    fewer bins, a nested least squares whose difference from the fit to every bin has a
    variance below the smaller fit's own, σ² (the windows' ``log_sigma``). Three standard
    deviations of the pooled difference on the limit: X = exp(1.5 σ / sqrt(n)). The floor
    fitted without the tested peak's main lobe alone let the 6-9.5 Hz limit rise 2.1 and
    1.4 times here (X 1.30)."""
    x = coloured(np.random.default_rng(seed), int(60 * FS), FS, 0.0)
    alone = session(record_windows(x, FS), FS)
    base = session_limits(alone)[1]
    part = next(i for i, (lo, hi) in enumerate(LIMIT_BANDS_HZ) if lo <= tone_hz < hi)
    t = np.arange(x.size) / FS
    tremor = phantom_tremor(tone_hz, TIMES_LIMIT * base[part].detection_limit_mm, True).eval(t)
    with_tremor = session(record_windows(x + tremor, FS), FS)
    assert all(w.usable for w in with_tremor)
    n = len(alone)
    for b0, b1 in zip(base, session_limits(with_tremor)[1], strict=True):
        bound = math.exp(1.5 * _worst_sigma(alone, b0.low_hz, b0.high_hz) / math.sqrt(n))
        ratio = b1.detection_limit_mm / b0.detection_limit_mm
        assert ratio <= bound, (b0.low_hz, round(ratio, 2), round(bound, 2))
