"""Every Plotly figure of the dashboard, built here and only here.

The pages receive figure JSON from ``/api/v1/figures/...`` and hand it to
``Plotly.react`` unchanged, so what a figure shows is decided (and tested) in
Python. Each builder is a pure function of a :class:`~app.analysis.report.Report`
(session figures) or of a list of :class:`TrendPoint` (patient trends) and returns a
:class:`plotly.graph_objects.Figure`; :func:`figure_json` serialises one.

Conventions: units on every axis title; the Okabe-Ito palette with a fixed colour,
dash and marker per method (:mod:`app.dashboard.palette`); every trace carries
``meta = {"role": ..., "method": ...}`` so tests and the page can find it.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from app.analysis.lazy_module import lazy_module
from app.analysis.methods import MethodName as Method
from app.analysis.methods import clinical, names, spec
from app.analysis.report import MethodResult, Psd, Report
from app.dashboard.context import context_words
from app.dashboard.palette import (
    BAND_FILLS,
    INK,
    METHOD_COLOURS,
    METHOD_DASHES,
    METHOD_LEGEND,
    METHOD_SHORT,
    METHOD_SYMBOLS,
    OKABE_ITO,
)

if TYPE_CHECKING:
    import plotly.graph_objects as go
else:
    go = lazy_module("plotly.graph_objects")

#: Clinical amplitude scale (MDS-UPDRS items 3.15-3.17): limits of the tremor's
#: PEAK-TO-PEAK excursion, in mm: < 1 cm slight, 1-3 cm mild, 3-10 cm moderate, > 10 cm severe.
AMPLITUDE_BAND_LIMITS_PP_MM: tuple[float, float, float] = (10.0, 30.0, 100.0)
AMPLITUDE_BAND_LABELS: tuple[str, str, str, str] = (
    "1 slight: < 1 cm",
    "2 mild: 1-3 cm",
    "3 moderate: 3-10 cm",
    "4 severe: > 10 cm",
)
#: Default visible range of the amplitude trend (peak to peak, mm, log axis): all four bands.
AMPLITUDE_RANGE_PP_MM: tuple[float, float] = (0.5, 200.0)
#: Tick marks of the amplitude axis (mm, log scale).
AMPLITUDE_TICKS_MM: tuple[float, ...] = (0.2, 0.5, 1, 2, 5, 10, 20, 30, 50, 100, 200, 500, 1000)
#: Smallest span of the frequency trend's axis (Hz).
FREQUENCY_MIN_SPAN_HZ = 4.0
#: The frequency trend's axis without a frequency to show: the analysis band.
FREQUENCY_EMPTY_RANGE_HZ = (1.0, 10.0)
#: Frequency axis of the PSD overlay (Hz): the analysis band 1-10 Hz with a margin.
PSD_RANGE_HZ: tuple[float, float] = (0.0, 12.0)
#: Decades of PSD shown under the strongest in-band power when no peak is reported.
PSD_EMPTY_DECADES = 4.0
#: The displacement axis spans this much more than the largest |displacement| inside the
#: usable windows: the analysed tremor sets the scale, not a start-up shake or transient.
DISPLACEMENT_RANGE_MARGIN = 1.2
#: Largest number of samples drawn per displacement trace (browsers stay responsive).
MAX_TRACE_POINTS = 6000

_FONT = dict(family="system-ui, -apple-system, 'Segoe UI', Roboto, Arial, sans-serif",
             size=13, color=INK)


def figure_json(figure: go.Figure) -> str:
    """The figure as the JSON text ``Plotly.react`` takes (data + layout)."""
    return figure.to_json(validate=False, pretty=False, engine="json")


def _base_layout(title: str, **extra: Any) -> dict[str, Any]:
    layout: dict[str, Any] = dict(
        title=dict(text=title, x=0.01, xanchor="left", y=0.98, yanchor="top", yref="container",
                   font=dict(size=15)),
        font=_FONT,
        paper_bgcolor="#FFFFFF",
        plot_bgcolor="#FFFFFF",
        colorway=list(OKABE_ITO.values())[1:],
        margin=dict(l=70, r=20, t=78, b=50),
        # Between the title and the plot, so it covers neither the axis titles nor the data.
        legend=dict(orientation="h", yanchor="bottom", y=1.01, xanchor="left", x=0.0,
                    font=dict(size=12)),
        hovermode="closest",
        showlegend=True,  # also for a single method: say what the marks are
    )
    layout.update(extra)
    return layout


def _axis(title: str, **extra: Any) -> dict[str, Any]:
    axis: dict[str, Any] = dict(
        title=dict(text=title), showline=True, linecolor="#444", ticks="outside",
        gridcolor="#E5E5E5", zeroline=False, automargin=True,
    )
    axis.update(extra)
    return axis


def _empty(figure: go.Figure, message: str) -> go.Figure:
    figure.add_annotation(text=message, xref="paper", yref="paper", x=0.5, y=0.5,
                          showarrow=False, font=dict(size=14, color="#555"))
    return figure


# --------------------------------------------------------------------------- session figures

def method_psd(result: MethodResult) -> Psd | None:
    """The PSD that stands for a method in the overlay.

    The summary's mean PSD of the usable windows when the analysis gave one, else the
    mean of the usable windows' PSDs that share the first one's frequency grid, else
    the first window PSD at all (an unusable session still shows its evidence).
    """
    if result.summary.psd is not None and result.summary.psd.frequency_hz:
        return result.summary.psd
    with_psd = [w for w in result.windows if w.psd is not None and w.psd.frequency_hz]
    usable = [w for w in with_psd if w.usable] or with_psd
    if not usable:
        return None
    grid = usable[0].psd.frequency_hz  # type: ignore[union-attr]
    same = [w.psd for w in usable if w.psd is not None and w.psd.frequency_hz == grid]
    power = np.mean(np.asarray([p.power for p in same], dtype=float), axis=0)
    return Psd(frequency_hz=list(grid), power=power.tolist(), estimator=same[0].estimator)


def _peak_power(psd: Psd, frequency_hz: float) -> float:
    f = np.asarray(psd.frequency_hz, dtype=float)
    p = np.asarray(psd.power, dtype=float)
    return float(np.interp(frequency_hz, f, p))


def _present_methods(report: Report) -> list[tuple[str, MethodResult]]:
    return report.methods.present()


#: What the marker on a method's PSD stands for (the report's dominant_frequency_hz).
PEAK_WORDS = "median of the usable windows' dominant frequencies"


def psd_figure(report: Report) -> go.Figure:
    """PSD overlay of POFF, Kinect and accelerometer, each method's peak marked.

    One line per method (the summary's mean displacement PSD of the usable windows,
    mm²/Hz, log axis) and one marker per method on it at the summary's reported
    ``dominant_frequency_hz`` (the windows' median), labelled in Hz.
    The 1-10 Hz analysis band is shaded.
    """
    figure = go.Figure()
    low_hz, high_hz = report.parameters.band_hz
    peaks: list[float] = []
    labels: list[dict[str, Any]] = []
    for name, result in _present_methods(report):
        psd = method_psd(result)
        if psd is None:
            continue
        f0 = result.summary.dominant_frequency_hz
        # no usable window: the spectrum is shown as evidence, but no peak is reported
        figure.add_trace(go.Scatter(
            x=psd.frequency_hz, y=psd.power, mode="lines",
            name=METHOD_LEGEND[name] + ("" if f0 is not None else " (no usable window)"),
            legendgroup=name, meta={"role": "psd", "method": name},
            line=dict(color=METHOD_COLOURS[name], dash=METHOD_DASHES[name], width=2),
            hovertemplate=(
                f"{METHOD_SHORT[name]}<br>%{{x:.2f}} Hz<br>%{{y:.3g}} mm²/Hz<extra></extra>"
            ),
        ))
        if f0 is None:
            continue
        p0 = _peak_power(psd, f0)
        if p0 > 0:
            peaks.append(p0)
        label = f"{METHOD_SHORT[name]} {f0:.2f} Hz"
        figure.add_trace(go.Scatter(
            x=[f0], y=[p0], mode="markers", name=f"{METHOD_SHORT[name]} peak",
            legendgroup=name, showlegend=False,
            meta={"role": "peak", "method": name, "frequency_hz": f0},
            text=[label],
            marker=dict(symbol=METHOD_SYMBOLS[name], size=11, color=METHOD_COLOURS[name],
                        line=dict(color=INK, width=1)),
            hovertemplate=(f"{METHOD_SHORT[name]}: reported frequency %{{x:.2f}} Hz<br>"
                           f"{PEAK_WORDS}<extra></extra>"),
        ))
        if p0 > 0:
            labels.append(dict(x=f0, y=math.log10(p0), xref="x", yref="y", text=label,
                               showarrow=True,
                               arrowhead=0, arrowwidth=1, arrowcolor=METHOD_COLOURS[name],
                               axref="x", ayref="y", xanchor="left",
                               font=dict(color=METHOD_COLOURS[name], size=12),
                               bgcolor="rgba(255,255,255,0.85)"))
    # One tick label per decade: the minor log labels crowd a 360 px plot.
    yaxis = _axis("PSD (mm²/Hz, log scale)", type="log", exponentformat="power", dtick=1)
    if not peaks:
        # No reported peak (no tremor, nothing measurable): four decades under the
        # strongest in-band power, not the filter's stop band down to 1e-12.
        in_band = [p for t in figure.data for f, p in zip(t.x, t.y, strict=True)
                   if low_hz <= f <= high_hz and p is not None and p > 0]
        if in_band:
            top = math.log10(max(in_band))
            yaxis["range"] = [top - PSD_EMPTY_DECADES, top + 0.5]
    if peaks:
        top = math.log10(max(peaks))
        yaxis["range"] = [math.log10(min(peaks)) - 3.0, top + 1.0]
        # Labels in a column right of the highest peak, one every 0.55 decade (agreeing
        # methods' peaks coincide, their labels must not); on a log axis annotations
        # take log10 coordinates, for the text (ax, ay) as for the point (x, y).
        for k, note in enumerate(labels):
            note["ax"] = min(note["x"] + 1.2, PSD_RANGE_HZ[1] - 3.0)
            note["ay"] = top + 0.55 - 0.55 * k
    figure.update_layout(**_base_layout(
        "Power spectrum of the wrist displacement",
        xaxis=_axis("Frequency (Hz)", range=list(PSD_RANGE_HZ), dtick=1),
        yaxis=yaxis,
        annotations=labels,
        shapes=[dict(type="rect", xref="x", yref="paper", x0=low_hz, x1=high_hz, y0=0, y1=1,
                     fillcolor=OKABE_ITO["sky_blue"], opacity=0.08, line=dict(width=0),
                     layer="below")],
    ))
    if not figure.data:
        _empty(figure, "No spectrum: no window could be analysed")
    return figure


def _decimate(
    time_s: Sequence[float], values: Sequence[float], max_points: int
) -> tuple[list[float], list[float]]:
    stride = max(1, math.ceil(len(time_s) / max_points))
    return list(time_s[::stride]), list(values[::stride])


def analysed_span_mm(result: MethodResult) -> float | None:
    """Largest |displacement| (mm) of a method's trace inside its usable windows (all its
    windows when none is usable); ``None`` without a trace or a window."""
    trace = result.trace
    windows = [w for w in result.windows if w.usable] or list(result.windows)
    if trace is None or not trace.time_s or not windows:
        return None
    t_s = np.asarray(trace.time_s, dtype=float)
    d_mm = np.abs(np.asarray(trace.displacement_mm, dtype=float))
    inside = np.zeros(t_s.shape, dtype=bool)
    for w in windows:
        inside |= (t_s >= w.start_s) & (t_s <= w.start_s + w.duration_s)
    values = d_mm[inside & np.isfinite(d_mm)]
    return float(values.max()) if values.size else None


def displacement_figure(report: Report, max_points: int = MAX_TRACE_POINTS) -> go.Figure:
    """The band-passed wrist displacement by each method on the Kinect time base.

    Traces are already on one time base (seconds from the first color frame; the
    accelerometer shifted by the alignment offset in the analysis). Long traces are
    drawn with a stride so at most ``max_points`` samples go to the browser.
    """
    figure = go.Figure()
    for name, result in _present_methods(report):
        trace = result.trace
        if trace is None or not trace.time_s:
            continue
        t_s, d_mm = _decimate(trace.time_s, trace.displacement_mm, max_points)
        figure.add_trace(go.Scatter(
            x=t_s, y=d_mm, mode="lines", name=METHOD_LEGEND[name],
            meta={"role": "displacement", "method": name},
            line=dict(color=METHOD_COLOURS[name], dash=METHOD_DASHES[name], width=1.5),
            opacity=0.7 if spec(name).faint else 0.9,
            hovertemplate=f"{METHOD_SHORT[name]}<br>%{{x:.2f}} s<br>%{{y:.2f}} mm<extra></extra>",
        ))
    yaxis = _axis("Displacement (mm)", zeroline=True, zerolinecolor="#999")
    spans = [s for _, result in _present_methods(report)
             if (s := analysed_span_mm(result)) is not None]
    if spans and max(spans) > 0:
        # The analysed windows, not the shake or a transient outside them, set the scale
        # (zoom out to see the rest).
        half = DISPLACEMENT_RANGE_MARGIN * max(spans)
        yaxis["range"] = [-half, half]
    figure.update_layout(**_base_layout(
        "Wrist displacement ⟂ forearm (band-passed 1-10 Hz)",
        xaxis=_axis("Time from the first color frame (s)"),
        yaxis=yaxis,
    ))
    if not figure.data:
        _empty(figure, "No displacement trace in this report")
    return figure


def alignment_figure(report: Report) -> go.Figure:
    """Normalised cross-correlation of Kinect (or POFF) and accelerometer accelerations
    against lag, with the chosen lag marked and the offset and drift written out."""
    figure = go.Figure()
    alignment = report.alignment
    layout = _base_layout(
        "Clock alignment to the accelerometer",
        xaxis=_axis("Lag: accelerometer clock at the first color frame (s)"),
        yaxis=_axis("NCC (unitless, -1 to 1)", range=[-1.05, 1.05]),
    )
    if alignment is None:
        figure.update_layout(**layout)
        return _empty(figure, "No accelerometer in this session: nothing to align")
    if alignment.lag_s and alignment.ncc:
        figure.add_trace(go.Scatter(
            x=alignment.lag_s, y=alignment.ncc, mode="lines", name="NCC", meta={"role": "ncc"},
            line=dict(color=INK, width=1.5),
            hovertemplate="lag %{x:.4f} s<br>NCC %{y:.3f}<extra></extra>",
        ))
    figure.add_trace(go.Scatter(
        x=[alignment.offset_s], y=[alignment.ncc_peak], mode="markers", name="chosen offset",
        meta={"role": "offset"},
        marker=dict(symbol="x", size=12, color=INK, line=dict(width=2, color=INK)),
        hovertemplate="offset %{x:.4f} s<br>NCC %{y:.3f}<extra></extra>",
    ))
    drift = (
        "not estimated" if alignment.drift_ppm is None else f"{alignment.drift_ppm:+.0f} ppm"
    )
    reference = ("the shake in the color frames" if alignment.reference == "color"
                 else METHOD_SHORT.get(alignment.reference, alignment.reference))
    text = (f"offset {alignment.offset_s:.3f} s · NCC peak {alignment.ncc_peak:.2f} · "
            f"clock drift {drift} · reference: {reference}")
    layout["shapes"] = [dict(type="line", xref="x", yref="paper",
                             x0=alignment.offset_s, x1=alignment.offset_s,
                             y0=0, y1=1, line=dict(color=INK, dash="dash", width=1))]
    layout["annotations"] = [dict(text=text, xref="paper", yref="paper", x=0.0, y=1.0,
                                  xanchor="left", yanchor="bottom", showarrow=False,
                                  font=dict(size=12))]
    layout["showlegend"] = False
    figure.update_layout(**layout)
    return figure


#: Line colour and dash of session A and B in a comparison: the clinical method's blue and
#: its lighter sky blue (the same method twice, no other method's colour), told apart by
#: dash in greyscale print.
COMPARISON_STYLES = ((OKABE_ITO["blue"], "solid"), (OKABE_ITO["sky_blue"], "dash"))


def comparison_psd_figure(sessions: Sequence[tuple[str, Report | None]]) -> go.Figure:
    """POFF PSDs (mm²/Hz, log axis) of two sessions overlaid, each labelled with its name
    and its reported dominant frequency; a session without a report draws no line."""
    figure = go.Figure()
    powers: list[float] = []
    main = clinical()
    for (label, report), (colour, dash) in zip(sessions, COMPARISON_STYLES, strict=True):
        result = report.methods.clinical if report is not None else None
        psd = method_psd(result) if result is not None else None
        if result is None or psd is None:
            continue
        f0 = result.summary.dominant_frequency_hz
        name = f"{label} · {main.short}" + (f" {f0:.2f} Hz" if f0 is not None else "")
        figure.add_trace(go.Scatter(
            x=psd.frequency_hz, y=psd.power, mode="lines", name=name,
            meta={"role": "psd", "method": main.name, "session": label[:1]},
            line=dict(color=colour, dash=dash, width=2),
            hovertemplate=f"{label}<br>%{{x:.2f}} Hz<br>%{{y:.3g}} mm²/Hz<extra></extra>"))
        powers.extend(v for v in psd.power if v > 0)
    yaxis = _axis("PSD (mm²/Hz, log scale)", type="log", exponentformat="power", dtick=1)
    if powers:
        top = math.log10(max(powers))
        yaxis["range"] = [top - 4.0, top + 0.5]
    figure.update_layout(**_base_layout(f"{main.short} power spectrum, session A and B",
                                        xaxis=_axis("Frequency (Hz)", range=list(PSD_RANGE_HZ),
                                                    dtick=1),
                                        yaxis=yaxis))
    if not figure.data:
        _empty(figure, "No spectrum: neither session has been analysed")
    return figure


# --------------------------------------------------------------------------- patient trends

class TrendPoint(BaseModel):
    """One session summary of one method, as the trend plots draw it (the report's names).

    ``*_q1``/``*_q3``: the spread of the session's usable windows (first and third
    quartiles). ``limited``: the summary rests on less than 8 s of usable signal; such
    points are drawn hollow and say so on hover.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    session_id: str
    acquired_at: datetime
    limb: str
    method: Method
    frequency_hz: float | None = None
    frequency_q1_hz: float | None = None
    frequency_q3_hz: float | None = None
    peak_to_peak_mm: float | None = Field(None, description="the report's peak_to_peak_mm")
    peak_to_peak_q1_mm: float | None = None
    peak_to_peak_q3_mm: float | None = None
    n_windows: int = 0
    usable_s: float | None = None
    limited: bool = False
    task: str = "postural"
    medication_state: str = "unknown"
    stimulation: str = "unknown"
    verdict: str | None = None
    detection_limit_mm: float | None = Field(
        None, description="the report's detection_limit_mm: drawn as the bar of a no-tremor "
                          "point")


#: POFF trend markers by levodopa state (other methods keep their method's symbol).
MEDICATION_SYMBOLS = {"on": "triangle-up", "off": "triangle-down", "unknown": "circle"}
MEDICATION_LEGEND = {"on": "▲ medication ON", "off": "▼ medication OFF",
                     "unknown": "● medication unknown"}


def trend_symbol(p: TrendPoint, method: str, *, hollow: bool | None = None) -> str:
    """Marker of a trend point: POFF's shape says the medication state; hollow: limited
    evidence (or ``hollow``); a centre dot: deep brain stimulation on."""
    base = MEDICATION_SYMBOLS.get(p.medication_state, "circle") \
        if method == clinical().name else METHOD_SYMBOLS[method]
    open_ = p.limited if hollow is None else hollow
    return base + ("-open" if open_ else "") + ("-dot" if p.stimulation == "on" else "")


def _context_words(p: TrendPoint) -> str:
    return context_words(p.task, p.medication_state, p.stimulation, None)


#: The trend quantities: (value, first quartile, third quartile) fields and the hover unit.
TREND_FIELDS = {"frequency": ("frequency_hz", "frequency_q1_hz", "frequency_q3_hz", "Hz"),
                "peak_to_peak": ("peak_to_peak_mm", "peak_to_peak_q1_mm", "peak_to_peak_q3_mm",
                                 "mm peak to peak")}


def _sorted(points: Sequence[TrendPoint], method: str) -> list[TrendPoint]:
    return sorted((p for p in points if p.method == method), key=lambda p: p.acquired_at)


def _error_bars(
    values: list[float], q1: list[float | None], q3: list[float | None]
) -> dict[str, Any] | None:
    if not any(a is not None and b is not None for a, b in zip(q1, q3, strict=True)):
        return None
    plus = [max(0.0, b - v) if b is not None else 0.0 for v, b in zip(values, q3, strict=True)]
    minus = [max(0.0, v - a) if a is not None else 0.0 for v, a in zip(values, q1, strict=True)]
    return dict(type="data", symmetric=False, array=plus, arrayminus=minus, thickness=1.5, width=5,
                color=METHOD_COLOURS[clinical().name])


def _evidence_words(p: TrendPoint) -> str:
    seconds = "" if p.usable_s is None else f", {p.usable_s:.0f} s usable"
    limited = "<br>limited: less than 8 s of usable signal" if p.limited else ""
    return f"{p.n_windows} usable windows{seconds}{limited}"


def _trend_traces(points: Sequence[TrendPoint], quantity: Literal["frequency", "peak_to_peak"]
                  ) -> list[go.Scatter]:
    field, q1_field, q3_field, unit = TREND_FIELDS[quantity]
    traces = []
    main = clinical().name
    for name in names():
        rows = [p for p in _sorted(points, name) if getattr(p, field) is not None]
        if not rows:
            continue
        values = [getattr(p, field) for p in rows]
        q1 = [getattr(p, q1_field) for p in rows]
        q3 = [getattr(p, q3_field) for p in rows]
        symbols = [trend_symbol(p, name) for p in rows]
        common = dict(
            x=[p.acquired_at.isoformat() for p in rows], y=values, name=METHOD_LEGEND[name],
            meta={"role": "trend", "method": name, "quantity": quantity},
            customdata=[[p.session_id, _evidence_words(p), p.limited, _context_words(p),
                         p.medication_state, p.stimulation] for p in rows],
            hovertemplate=(f"{METHOD_SHORT[name]}<br>%{{x|%Y-%m-%d %H:%M}}<br>%{{y:.2f}} {unit}"
                           "<br>%{customdata[3]}<br>%{customdata[1]}<extra></extra>"),
        )
        if name == main:
            traces.append(go.Scatter(
                mode="lines+markers", line=dict(color=METHOD_COLOURS[name], width=2),
                marker=dict(symbol=symbols, size=9, color=METHOD_COLOURS[name]),
                error_y=_error_bars(values, q1, q3), **common))
            traces.extend(_medication_keys(rows))
        elif spec(name).faint:
            traces.append(go.Scatter(
                mode="lines+markers", opacity=0.4,
                line=dict(color=METHOD_COLOURS[name], dash="dash", width=1),
                marker=dict(symbol=symbols, size=6, color=METHOD_COLOURS[name]), **common))
        else:
            traces.append(go.Scatter(
                mode="markers", marker=dict(symbol=symbols, size=11, color=METHOD_COLOURS[name],
                                            line=dict(color=INK, width=1)), **common))
    return traces


#: Shortest time axis of a trend, s: one session, or several within minutes, still read
#: as a date and hours, never as milliseconds.
TREND_MIN_SPAN_S = 6 * 3600.0
#: Room left and right of the first and last session, as a fraction of the data's span.
TREND_PAD_FRACTION = 0.05


def trend_time_axis(times: Sequence[datetime]) -> dict[str, Any]:
    """The ``xaxis`` settings of a trend over sessions at ``times``.

    The range spans at least :data:`TREND_MIN_SPAN_S`, centred on the data, with
    :data:`TREND_PAD_FRACTION` room each side, so no point sits on the border. Within
    two days ticks read as hours and the date; beyond, as dates.
    """
    axis: dict[str, Any] = dict(type="date")
    if not times:
        return axis
    first, last = min(times), max(times)
    span_s = (last - first).total_seconds()
    pad_s = max(TREND_PAD_FRACTION * span_s, (TREND_MIN_SPAN_S - span_s) / 2.0)
    start, end = first - timedelta(seconds=pad_s), last + timedelta(seconds=pad_s)
    axis["range"] = [start.isoformat(), end.isoformat()]
    axis["tickformat"] = "%H:%M\n%b %d, %Y" if (end - start).total_seconds() <= 2 * 86400 \
        else "%b %d\n%Y"
    return axis


def _medication_keys(rows: Sequence[TrendPoint]) -> list[go.Scatter]:
    """Legend entries (no data) for the POFF marker shapes the plot uses."""
    states = [s for s in MEDICATION_SYMBOLS if any(p.medication_state == s for p in rows)]
    keys = [go.Scatter(x=[None], y=[None], mode="markers", name=MEDICATION_LEGEND[s],
                       meta={"role": "key", "medication_state": s}, hoverinfo="skip",
                       marker=dict(symbol=MEDICATION_SYMBOLS[s], size=9,
                                   color=METHOD_COLOURS[clinical().name]))
            for s in states if states != ["unknown"]]
    if any(p.stimulation == "on" for p in rows):
        keys.append(go.Scatter(x=[None], y=[None], mode="markers", name="◉ DBS on",
                               meta={"role": "key", "stimulation": "on"}, hoverinfo="skip",
                               marker=dict(symbol="circle-open-dot", size=9,
                                           color=METHOD_COLOURS[clinical().name])))
    return keys


def frequency_trend_figure(points: Sequence[TrendPoint], limb: str) -> go.Figure:
    """Dominant tremor frequency per session over time for one limb.

    POFF: session median with the interquartile range of its usable windows as error
    bars; Kinect baseline faint; accelerometer ground truth as points.
    """
    limb_points = [p for p in points if p.limb == limb]
    figure = go.Figure(data=_trend_traces(limb_points, "frequency"))
    values = [v for p in limb_points for v in (p.frequency_hz, p.frequency_q1_hz, p.frequency_q3_hz)
              if v is not None]
    yaxis = _axis("Dominant frequency (Hz)")
    if values:
        # At least FREQUENCY_MIN_SPAN_HZ around the data: a 0.3 Hz drift must not fill the plot.
        middle = (min(values) + max(values)) / 2.0
        half = max(FREQUENCY_MIN_SPAN_HZ, max(values) - min(values) + 1.0) / 2.0
        yaxis["range"] = [max(0.0, middle - half), middle + half]
    else:
        yaxis["range"] = list(FREQUENCY_EMPTY_RANGE_HZ)
    figure.update_layout(**_base_layout(
        f"Dominant frequency · {limb_label(limb)}",
        xaxis=_axis("Session date", **trend_time_axis([p.acquired_at for p in limb_points])),
        yaxis=yaxis,
    ))
    if not figure.data:
        if any(p.method == clinical().name and p.verdict == "no_tremor" for p in limb_points):
            _empty(figure, "No tremor detected: no frequency to show")
        else:
            _empty(figure, _nothing_measured(limb_points))
    return figure


#: The no-tremor row sits this factor under the amplitude axis' lowest value, and the
#: axis ends this factor under the row (log axis: no zero to draw at).
NO_TREMOR_ROW_FACTOR = 1.8
NO_TREMOR_MARGIN_FACTOR = 1.35
NO_TREMOR_WORDS = "no tremor"


def _no_tremor_trace(rows: Sequence[TrendPoint], row_mm: float) -> go.Scatter:
    """The clinical method's sessions without a tremor: a marker on the no-tremor row and a
    bar from it up to the session's detection limit (a tremor that large or larger would
    have been seen)."""
    method = clinical().name
    limits = [p.detection_limit_mm for p in rows]
    words = [(f"a tremor of {v:.1f} mm peak-to-peak or more would have been seen"
              if v is not None else "no detection limit") for v in limits]
    return go.Scatter(
        x=[p.acquired_at.isoformat() for p in rows], y=[row_mm] * len(rows),
        mode="markers", name=f"{METHOD_LEGEND[method]}: no tremor detected (bar: detection limit)",
        meta={"role": "no_tremor", "method": method, "quantity": "peak_to_peak"},
        customdata=[[p.session_id, w, p.detection_limit_mm, _context_words(p)]
                    for p, w in zip(rows, words, strict=True)],
        marker=dict(symbol=[trend_symbol(p, method, hollow=True) for p in rows], size=10,
                    color=METHOD_COLOURS[method], line=dict(width=2, color=METHOD_COLOURS[method])),
        error_y=dict(type="data", symmetric=False, thickness=3, width=0,
                     color=METHOD_COLOURS[method],
                     array=[max(0.0, v - row_mm) if v is not None else 0.0 for v in limits],
                     arrayminus=[0.0] * len(rows)),
        hovertemplate=("POFF<br>%{x|%Y-%m-%d %H:%M}<br>No tremor detected<br>%{customdata[1]}"
                       "<br>%{customdata[3]}<extra></extra>"))


def amplitude_trend_figure(points: Sequence[TrendPoint], limb: str) -> go.Figure:
    """Tremor amplitude (the report's ``peak_to_peak_mm``) per session over time for one
    limb, on the clinical scale.

    The clinical scale grades the peak-to-peak excursion (< 1 cm, 1-3 cm, 3-10 cm,
    > 10 cm), exactly the report's ``peak_to_peak_mm``: drawn in mm on a log axis, with
    the four bands shaded behind. A POFF session without a tremor is a result too: a
    hollow marker on a "no tremor" row under the axis' values, with a bar up to its
    detection limit.
    """
    limb_points = [p for p in points if p.limb == limb]
    traces = _trend_traces(limb_points, "peak_to_peak")
    values_pp = [v for p in limb_points
                 for v in (p.peak_to_peak_mm, p.peak_to_peak_q1_mm, p.peak_to_peak_q3_mm,
                           p.detection_limit_mm if p.verdict == "no_tremor" else None)
                 if v is not None and v > 0]
    low, high = AMPLITUDE_RANGE_PP_MM
    if values_pp:
        low, high = min(low, min(values_pp) / 1.5), max(high, max(values_pp) * 1.5)
    band_low = low
    none_rows = [p for p in _sorted(limb_points, clinical().name) if p.verdict == "no_tremor"]
    extra_ticks: list[tuple[float, str]] = []
    if none_rows:
        row_mm = low / NO_TREMOR_ROW_FACTOR
        band_low = math.sqrt(row_mm * low)
        low = row_mm / NO_TREMOR_MARGIN_FACTOR
        traces.append(_no_tremor_trace(none_rows, row_mm))
        extra_ticks.append((row_mm, NO_TREMOR_WORDS))
    figure = go.Figure(data=traces)
    edges = [band_low, *AMPLITUDE_BAND_LIMITS_PP_MM, high]
    shapes, annotations = [], []
    for i, label in enumerate(AMPLITUDE_BAND_LABELS):
        y0, y1 = edges[i], edges[i + 1]
        # On a log axis plotly.js places shapes by data value but annotations by log10.
        shapes.append(dict(type="rect", xref="paper", yref="y", x0=0, x1=1,
                           y0=y0, y1=y1, fillcolor=BAND_FILLS[i],
                           line=dict(width=0), layer="below"))
        annotations.append(dict(text=label.replace(": ", "<br>"), xref="paper", yref="y",
                                x=1.01, xanchor="left",
                                align="left",
                                y=math.log10(math.sqrt(y0 * y1)), showarrow=False,
                                font=dict(size=11, color="#444")))
    ticks = [(v, f"{v:g}") for v in AMPLITUDE_TICKS_MM if band_low <= v <= high]
    ticks = extra_ticks + ticks
    layout = _base_layout(
        f"Amplitude (peak to peak, clinical bands) · {limb_label(limb)}",
        xaxis=_axis("Session date", **trend_time_axis([p.acquired_at for p in limb_points])),
        yaxis=_axis("Amplitude, peak to peak (mm)", type="log",
                    range=[math.log10(low), math.log10(high)],
                    tickvals=[v for v, _ in ticks], ticktext=[t for _, t in ticks]),
        shapes=shapes, annotations=annotations,
    )
    layout["margin"] = dict(l=70, r=95, t=78, b=50)  # the band labels sit right of the plot
    figure.update_layout(**layout)
    if not figure.data:
        _empty(figure, _nothing_measured(limb_points))
    return figure


def _nothing_measured(points: Sequence[TrendPoint]) -> str:
    if any(p.method == clinical().name and p.verdict == "not_measurable" for p in points):
        return "No session of this limb could be measured yet"
    return "No analysed session for this limb yet"


def limb_label(limb: str) -> str:
    """``right_forearm`` → ``Right forearm``."""
    return limb.replace("_", " ").capitalize()
