"""Numbers in the analysis's quality reasons read as words: true minus, no negative zero."""
from __future__ import annotations

import math

import numpy as np

from app.analysis.detection import Detection
from app.analysis.quality import (
    MINUS,
    level_over_floor_in_words,
    no_peak_reason,
    number_in_words,
    window_quality,
)
from app.analysis.recording import TRACKED


def test_numbers_have_a_true_minus_and_no_negative_zero():
    assert number_in_words(-5.25, 1) == f"{MINUS}5.2"
    assert number_in_words(-0.04, 1) == "0.0"
    assert number_in_words(-0.0, 2) == "0.00"
    assert number_in_words(4.96, 1) == "5.0"


def test_a_peak_is_over_under_or_level_with_the_floor():
    assert level_over_floor_in_words(8.04) == "8.0 dB over the floor"
    assert level_over_floor_in_words(-3.21) == "3.2 dB under the floor"
    assert level_over_floor_in_words(-0.04) == "level with the floor"
    assert level_over_floor_in_words(-math.inf) == "far under the floor"


def _detection(level_db: float) -> Detection:
    return Detection(frequency_hz=5.0, peak_over_floor_db=level_db, threshold_db=14.0,
                     floor_mm2_per_hz=1e-4, detection_limit_mm=0.25, n_floor_bins=20)


def test_no_peak_reason_has_no_signed_decibels():
    text = no_peak_reason(_detection(-5.3))
    assert text == ("no tremor peak above the noise floor (peak 5.3 dB under the floor, "
                    "14.0 dB needed); a tremor of 0.25 mm peak-to-peak would have shown")
    assert "-" not in text.replace("peak-to-peak", "")
    assert "(peak level with the floor," in no_peak_reason(_detection(-0.01))


def test_a_negative_fit_quality_is_written_with_a_minus():
    state = np.full(10, TRACKED)
    q = window_quality(state, state, travel_mm=5.0, max_travel_mm=100.0, flow_r2=-0.351)
    assert q.reasons == [f"forearm points do not move as one limb (R² {MINUS}0.35 below 0.50)"]
    q = window_quality(state, state, travel_mm=5.0, max_travel_mm=100.0, flow_r2=-0.001)
    assert q.reasons == ["forearm points do not move as one limb (R² 0.00 below 0.50)"]
