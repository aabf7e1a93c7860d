"""Figure builders: traces, peaks, units, palette, bands, on schema-valid reports."""
from __future__ import annotations

import itertools
import json
import math
from datetime import UTC, datetime, timedelta

import cv2
import numpy as np
import pytest

from app.dashboard import figures
from app.dashboard.figures import TrendPoint
from app.dashboard.palette import METHOD_COLOURS, OKABE_ITO
from tests.dashboard.synthetic import synthetic_report


def _by_role(fig, role):
    return [t for t in fig.data if (t.meta or {}).get("role") == role]


def _axis_titles(fig):
    return fig.layout.xaxis.title.text, fig.layout.yaxis.title.text


def test_psd_overlay_has_three_methods_and_their_peaks():
    report = synthetic_report(freq_hz=5.3)
    fig = figures.psd_figure(report)
    lines = _by_role(fig, "psd")
    peaks = _by_role(fig, "peak")
    assert [t.meta["method"] for t in lines] == ["poff", "kinect", "accelerometer"]
    assert [t.meta["method"] for t in peaks] == ["poff", "kinect", "accelerometer"]
    for peak in peaks:
        method = getattr(report.methods, peak.meta["method"])
        assert peak.x[0] == pytest.approx(method.summary.dominant_frequency_hz)
        assert abs(peak.x[0] - 5.3) < 0.3
        short = {'poff': 'POFF', 'kinect': 'Kinect',
                 'accelerometer': 'Accelerometer'}[peak.meta['method']]
        assert peak.text[0] == f"{short} {peak.x[0]:.2f} Hz"
        line = next(t for t in lines if t.meta["method"] == peak.meta["method"])
        # the marker sits on its own PSD line
        assert peak.y[0] == pytest.approx(np.interp(peak.x[0], line.x, line.y))
    # one label per peak, stacked so that coinciding peaks stay readable
    notes = fig.layout.annotations
    assert [a.text for a in notes] == [p.text[0] for p in peaks]
    assert len({a.ay for a in notes}) == 3 and all(a.ax > a.x for a in notes)
    assert [a.y for a in notes] == pytest.approx([math.log10(p.y[0]) for p in peaks])
    x_title, y_title = _axis_titles(fig)
    assert "(Hz)" in x_title and "mm²/Hz" in y_title
    assert fig.layout.yaxis.type == "log"


def test_psd_uses_mean_of_usable_windows_when_summary_has_none():
    report = synthetic_report()
    poff = report.methods.poff
    poff.summary.psd = None
    psd = figures.method_psd(poff)
    usable = [w.psd.power for w in poff.windows if w.usable]
    assert psd.power == pytest.approx(np.mean(usable, axis=0).tolist())
    # an unusable window's PSD does not enter the mean
    assert len(usable) == len(poff.windows) - 1


def test_psd_of_a_method_without_usable_window_marks_no_peak_and_says_so():
    report = synthetic_report()
    for w in report.methods.kinect.windows:
        w.usable = False
    report.methods.kinect.summary.dominant_frequency_hz = None
    fig = figures.psd_figure(report)
    assert [t.meta["method"] for t in _by_role(fig, "peak")] == ["poff", "accelerometer"]
    kinect = next(t for t in _by_role(fig, "psd") if t.meta["method"] == "kinect")
    assert kinect.name.endswith("(no usable window)")
    assert not any(a.text.startswith("Kinect") for a in fig.layout.annotations)


def test_psd_without_accelerometer_has_two_methods():
    fig = figures.psd_figure(synthetic_report(with_accelerometer=False))
    assert [t.meta["method"] for t in _by_role(fig, "psd")] == ["poff", "kinect"]


def test_method_colours_are_okabe_ito_and_distinct():
    fig = figures.psd_figure(synthetic_report())
    colours = [t.line.color for t in _by_role(fig, "psd")]
    assert len(set(colours)) == 3
    assert set(colours) <= set(OKABE_ITO.values())
    dashes = {t.line.dash for t in _by_role(fig, "psd")}
    assert len(dashes) == 3  # not only colour tells the methods apart


def _cielab(hex_colour: str) -> tuple[float, float, float]:
    """sRGB (D65) to CIELAB by OpenCV (float input: L* 0-100, a*, b*)."""
    rgb = np.array([[[int(hex_colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5)]]], np.float32)
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2Lab)[0, 0]
    return float(lab[0]), float(lab[1]), float(lab[2])


def test_every_method_colour_is_far_from_every_other():
    """No two methods in shades of one hue: POFF's blue beside sky blue (CIE76 distance
    26) was read as one colour; every pair must be further apart than that."""
    colours = dict(METHOD_COLOURS)
    for (a, ca), (b, cb) in itertools.combinations(colours.items(), 2):
        distance = math.dist(_cielab(ca), _cielab(cb))
        assert distance > 30.0, f"{a} and {b}: CIE76 distance {distance:.1f}"
    # a comparison draws the clinical method twice: no other method's colour
    assert figures.COMPARISON_STYLES[1][0] not in colours.values()


def test_displacement_on_one_time_base_with_units_and_decimation():
    report = synthetic_report(duration_s=16.0)
    fig = figures.displacement_figure(report, max_points=1000)
    traces = _by_role(fig, "displacement")
    assert [t.meta["method"] for t in traces] == ["poff", "kinect", "accelerometer"]
    acc = traces[2]
    assert len(acc.x) <= 1000
    assert acc.x[0] == 0.0 and acc.x[-1] == pytest.approx(16.0, abs=0.05)
    assert traces[0].x[-1] == pytest.approx(16.0, abs=0.05)
    # the axis is set by the analysed windows: the largest |displacement| inside them
    spans = [figures.analysed_span_mm(getattr(report.methods, m)) for m in
             ("poff", "kinect", "accelerometer")]
    assert fig.layout.yaxis.range[1] == pytest.approx(
        figures.DISPLACEMENT_RANGE_MARGIN * max(s for s in spans if s is not None))
    x_title, y_title = _axis_titles(fig)
    assert "(s)" in x_title and "(mm)" in y_title


def test_alignment_curve_offset_and_drift_annotation():
    report = synthetic_report()
    fig = figures.alignment_figure(report)
    (ncc,) = _by_role(fig, "ncc")
    (offset,) = _by_role(fig, "offset")
    assert offset.x[0] == pytest.approx(2.37) and offset.y[0] == pytest.approx(0.93)
    assert ncc.x[int(np.argmax(ncc.y))] == pytest.approx(2.37)
    text = fig.layout.annotations[0].text
    assert "2.370 s" in text and "+41 ppm" in text and "0.93" in text
    x_title, y_title = _axis_titles(fig)
    assert "(s)" in x_title and "unitless" in y_title


def test_alignment_without_accelerometer_says_so():
    fig = figures.alignment_figure(synthetic_report(with_accelerometer=False))
    assert not fig.data
    assert "No accelerometer" in fig.layout.annotations[0].text


def _points(n=5, limb="right_forearm"):
    t0 = datetime(2026, 9, 1, 10, tzinfo=UTC)
    out = []
    for i in range(n):
        at = t0 + timedelta(days=14 * i)
        out.append(TrendPoint(session_id=f"s{i}", acquired_at=at, limb=limb, method="poff",
                              frequency_hz=5.0 + 0.1 * i, frequency_q1_hz=4.9 + 0.1 * i,
                              frequency_q3_hz=5.2 + 0.1 * i, peak_to_peak_mm=4.0 + 2 * i,
                              peak_to_peak_q1_mm=3.0 + 2 * i, peak_to_peak_q3_mm=4.8 + 2 * i,
                              n_windows=6, usable_s=14.0, limited=False))
        out.append(TrendPoint(session_id=f"s{i}", acquired_at=at, limb=limb, method="kinect",
                              frequency_hz=5.5, peak_to_peak_mm=12.0, n_windows=3))
        if i % 2 == 0:
            out.append(TrendPoint(session_id=f"s{i}", acquired_at=at, limb=limb,
                                  method="accelerometer",
                                  frequency_hz=5.02 + 0.1 * i, peak_to_peak_mm=4.2 + 2 * i,
                                  n_windows=6))
    return out


def test_frequency_trend_poff_iqr_error_bars_kinect_faint_accel_points():
    points = _points() + _points(2, limb="left_forearm")
    fig = figures.frequency_trend_figure(points, "right_forearm")
    traces = {t.meta["method"]: t for t in _by_role(fig, "trend")}
    assert set(traces) == {"poff", "kinect", "accelerometer"}
    poff = traces["poff"]
    assert len(poff.x) == 5  # the left limb is not drawn
    assert list(poff.error_y.array) == pytest.approx([0.2] * 5)
    assert list(poff.error_y.arrayminus) == pytest.approx([0.1] * 5)
    assert traces["kinect"].opacity < 0.5
    assert traces["accelerometer"].mode == "markers" and len(traces["accelerometer"].x) == 3
    assert list(poff.customdata[0])[:3] == ["s0", "6 usable windows, 14 s usable", False]
    low, high = fig.layout.yaxis.range
    assert low < 4.9 and high > 5.6 and high - low >= 4.0
    x_title, y_title = _axis_titles(fig)
    assert "date" in x_title.lower() and "(Hz)" in y_title


def test_amplitude_trend_is_peak_to_peak_with_clinical_bands():
    fig = figures.amplitude_trend_figure(_points(), "right_forearm")
    poff = next(t for t in _by_role(fig, "trend") if t.meta["method"] == "poff")
    # the report's peak_to_peak_mm is drawn as it is: the scale's bands are peak to peak
    assert list(poff.y) == pytest.approx([4.0 + 2 * i for i in range(5)])
    assert list(poff.error_y.array) == pytest.approx([0.8] * 5)
    assert list(poff.error_y.arrayminus) == pytest.approx([1.0] * 5)
    y_title = fig.layout.yaxis.title.text
    assert "peak to peak" in y_title and "(mm" in y_title
    assert fig.layout.yaxis.type == "log"
    edges = sorted({s.y0 for s in fig.layout.shapes} | {s.y1 for s in fig.layout.shapes})
    assert edges[1:-1] == [10.0, 30.0, 100.0]  # 1 cm, 3 cm, 10 cm
    labels = [a.text for a in fig.layout.annotations]
    assert labels == ["1 slight<br>< 1 cm", "2 mild<br>1-3 cm", "3 moderate<br>3-10 cm",
                      "4 severe<br>> 10 cm"]
    # annotations on a log axis are placed in log10 units, inside their band
    for shape, note in zip(fig.layout.shapes, fig.layout.annotations, strict=True):
        assert math.log10(shape.y0) < note.y < math.log10(shape.y1)


def test_amplitude_axis_grows_to_fit_a_large_tremor():
    big = [TrendPoint(session_id="x", acquired_at=datetime(2026, 1, 1, tzinfo=UTC),
                      limb="left_forearm", method="poff", peak_to_peak_mm=300.0)]
    fig = figures.amplitude_trend_figure(big, "left_forearm")
    assert 10 ** fig.layout.yaxis.range[1] > 300.0


def test_trend_figures_without_data_say_so():
    fig = figures.frequency_trend_figure([], "right_forearm")
    assert not fig.data and "No analysed session" in fig.layout.annotations[0].text


def test_figure_json_is_plotly_json():
    fig = figures.psd_figure(synthetic_report())
    doc = json.loads(figures.figure_json(fig))
    assert set(doc) >= {"data", "layout"}
    assert len(doc["data"]) == 6
    assert doc["data"][0]["line"]["color"] == METHOD_COLOURS["poff"]


def test_a_limited_session_is_hollow_and_says_so_in_the_trend():
    at = datetime(2026, 1, 1, tzinfo=UTC)
    points = [TrendPoint(session_id="full", acquired_at=at, limb="left_forearm", method="poff",
                         frequency_hz=5.0, peak_to_peak_mm=6.0, n_windows=6, usable_s=14.0),
              TrendPoint(session_id="thin", acquired_at=at + timedelta(days=7), limb="left_forearm",
                         method="poff", frequency_hz=5.1, peak_to_peak_mm=6.5, n_windows=1,
                         usable_s=4.0, limited=True)]
    for fig in (figures.frequency_trend_figure(points, "left_forearm"),
                figures.amplitude_trend_figure(points, "left_forearm")):
        poff = next(t for t in _by_role(fig, "trend") if t.meta["method"] == "poff")
        assert list(poff.marker.symbol) == ["circle", "circle-open"]
        assert "limited: less than 8 s of usable signal" in poff.customdata[1][1]
        assert "limited" not in poff.customdata[0][1]


def test_displacement_scale_ignores_a_start_up_transient_outside_the_windows():
    report = synthetic_report(duration_s=16.0)
    acc = report.methods.accelerometer
    before = figures.displacement_figure(report).layout.yaxis.range[1]
    # an 80 mm start-up transient in the first second, before the first window (1 s)
    transient = [80.0 if t < 0.9 else d
                 for t, d in zip(acc.trace.time_s, acc.trace.displacement_mm, strict=True)]
    acc.trace.displacement_mm = transient
    fig = figures.displacement_figure(report)
    assert fig.layout.yaxis.range[1] == pytest.approx(before)
    assert fig.layout.yaxis.range[1] < 40.0
    shown = next(t for t in fig.data if t.meta["method"] == "accelerometer")
    assert max(shown.y) == pytest.approx(80.0)  # drawn, only off the default scale


@pytest.mark.parametrize(("offsets_h", "min_span_h", "hours_ticks"), [
    ((0.0,), 6.0, True),              # one session
    ((0.0, 0.5, 3.0), 6.0, True),     # several on one day
    ((0.0, 24.0 * 400), 24.0 * 400, False),  # years
])
def test_trend_time_axis_for_one_session_one_day_or_years(offsets_h, min_span_h, hours_ticks):
    t0 = datetime(2026, 12, 1, 10, tzinfo=UTC)
    times = [t0 + timedelta(hours=h) for h in offsets_h]
    axis = figures.trend_time_axis(times)
    start, end = (datetime.fromisoformat(v) for v in axis["range"])
    assert (end - start).total_seconds() / 3600 >= min_span_h
    assert start < min(times) and end > max(times)  # no point on the border
    assert ("%H:%M" in axis["tickformat"]) is hours_ticks
    fig = figures.amplitude_trend_figure(
        [TrendPoint(session_id=f"s{i}", acquired_at=t, limb="right_forearm", method="poff",
                    peak_to_peak_mm=5.0) for i, t in enumerate(times)], "right_forearm")
    assert list(fig.layout.xaxis.range) == axis["range"]
