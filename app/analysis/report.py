"""The report document: the contract the API serves and the dashboard draws.

One Pydantic schema, produced by :func:`app.analysis.analyze_bundle`, stored by the
pipeline as JSON, served unchanged by ``GET /api/v1/sessions/{id}/report``.
Units are in the field names; every quantity has one name and one definition, given in
its field's description, and the API, CSV, dashboard and CLI use the same names.
"""
from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.analysis.methods.registry import (
    MethodName,
    by_method,
    clinical,
    registered,
    skeleton,
)

#: The version of these definitions. A stored report of another version means other
#: things by its numbers and is not served (:func:`app.pipeline.repository.served_report`).
REPORT_SCHEMA_VERSION = 3

#: A method summary resting on fewer usable seconds than this is ``limited``.
LIMITED_BELOW_S = 8.0

Verdict = Literal["tremor", "no_tremor", "not_measurable"]

PEAK_TO_PEAK_DESCRIPTION = (
    "the clinical amplitude (what MDS-UPDRS 3.15-3.18 and TETRAS raters estimate): the "
    "peak-to-peak excursion of the tremor oscillation, mm = 2 x the amplitude sqrt(b² + c²) "
    "of the least-squares fit offset + b cos(2πft) + c sin(2πft) at the dominant frequency f "
    "to the band-passed, trimmed window, divided by the zero-phase band-pass gain at f (a pure "
    "tone of peak amplitude A reads 2A; broadband noise barely adds to it)")
RMS_DESCRIPTION = (
    "root mean square of the tremor band: the square root of the band-passed, trimmed "
    "window's power between the band edges (parameters.band_hz; the Burg model's band "
    "power scaled to the window's power), mm, divided by the band-pass gain at the "
    "dominant frequency (a pure tone of peak amplitude A reads A/√2; in-band noise adds to "
    "it, slow motion below the band does not)")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Psd(_Model):
    """One-sided power spectral density of the displacement, mm²/Hz, as it was before
    the band-pass.

    A multitaper estimate (two Slepian tapers, NW 1.5) of the band-passed, trimmed
    window, divided frequency by frequency by the band-pass's power gain as the tapers
    smooth it (:func:`app.analysis.window_metrics.displacement_psd`), on the resolvable
    band only (one resolution cell inside the band's edges). A tone of peak amplitude A
    integrates over its lobe (± 0.75 Hz on a 2 s window) to A²/2; noise reads its true
    density (within 30 % over 1.5-9.5 Hz on white and f⁻² noise, bench/psd_scale.py).
    ``estimator`` is ``periodogram`` (averaged tapered periodograms) and ``ar_order``
    None.
    """

    frequency_hz: list[float] = Field(description="bin centres, Hz, uniformly spaced")
    power: list[float] = Field(description="mm²/Hz at each bin centre")
    estimator: Literal["burg", "periodogram"] = "burg"
    ar_order: int | None = None


class Trace(_Model):
    """Band-passed wrist displacement over time, perpendicular to the forearm, mm,
    on the Kinect time base (seconds from the first color frame)."""

    time_s: list[float]
    displacement_mm: list[float]


class NoiseFloor(_Model):
    """A window's noise floor over the search band, as its peak test estimated it: what
    a session needs to say how small a tremor its windows together would have shown
    (:mod:`app.analysis.verdict`)."""

    frequency_hz: list[float] = Field(description="grid over the search band, Hz")
    floor_mm2_per_hz: list[float] = Field(
        description="the floor there: one-sided displacement PSD of the noise, mm²/Hz")
    log_sigma: list[float] = Field(
        description="standard deviation of the floor's natural-log error there, for a tone "
                    "at that frequency")
    duration_s: float = Field(description="analysed seconds of the window")
    log_threshold: float = Field(
        description="the window's test level as a log local p-value (5 % per window)")
    log_threshold_strict: float = Field(
        description="the same at 1 %: a single measured window's session level")
    tone_factor: float = Field(description="the taper's coherent power factor (Σw)²/(NΣw²)")


class WindowQuality(_Model):
    """Per-window evidence behind ``usable``; ``reasons`` says in words why not."""

    wrist_tracked_fraction: float | None = None
    wrist_inferred_fraction: float | None = None
    elbow_inferred_fraction: float | None = None
    wrist_travel_mm: float | None = Field(
        None, description="largest wrist excursion in the window (stationarity)"
    )
    snr_db: float | None = Field(
        None, description="spectral SNR of the peak against the 1-10 Hz floor"
    )
    flow_consistency: float | None = Field(
        None, description="R² of the rigid-limb fit, 0..1 (POFF only)"
    )
    n_points: int | None = Field(None, description="points tracked along the forearm (POFF only)")
    displacement: str | None = Field(
        None, description="what the window's displacement is (POFF only): 'registration' "
                          "(the forearm's rotation registered on its own pixels), or "
                          "'flow: <why the registration is not used>' (the flow's rigid fit)")
    tremor_detected: bool | None = Field(
        None, description="the window's most significant peak (its ratio to the noise floor) "
                          "passes the 5 % test (None: not tested)")
    peak_over_floor_db: float | None = Field(
        None, description="power of the most significant peak over the noise floor at its "
                          "frequency")
    detection_threshold_db: float | None = Field(
        None, description="peak over floor that noise alone exceeds with probability 0.05")
    detection_limit_mm: float | None = Field(
        None, description="the peak-to-peak tremor this window detects with probability 0.9 "
                          "or more at the search band's least sensitive frequency, mm")
    peak_p_value: float | None = Field(
        None, description="probability that noise alone shows a peak this strong in the band")
    noise_floor: NoiseFloor | None = Field(
        None, description="the floor the peak was tested against (None: not tested)")
    reasons: list[str] = Field(default_factory=list)


class WindowResult(_Model):
    """One analysis window (``parameters.window_s`` long, every ``hop_s``)."""

    start_s: float = Field(description="window start on the Kinect time base, s")
    duration_s: float = Field(description="window length, s (the first and last trim_s are "
                                          "the filter's transients and are not analysed)")
    dominant_frequency_hz: float | None = Field(
        description="the frequency reported: the default estimator's "
                    "(parameters.default_estimator), Hz")
    burg_frequency_hz: float | None = Field(
        description="peak of the Burg AR PSD, refined by a parabola on log power, Hz")
    lsq_frequency_hz: float | None = Field(
        None, description="least-squares sinusoid fit (second estimator), Hz")
    peak_to_peak_mm: float | None = Field(description=PEAK_TO_PEAK_DESCRIPTION)
    rms_mm: float | None = Field(description=RMS_DESCRIPTION)
    usable: bool = Field(description="the window passed every quality gate (quality.reasons empty)")
    quality: WindowQuality
    psd: Psd | None = None


class BandLimit(_Model):
    """The detection limit over one part of the search band."""

    low_hz: float = Field(description="lower edge of the part of the band, Hz")
    high_hz: float = Field(description="upper edge, Hz")
    detection_limit_mm: float | None = Field(
        description="the peak-to-peak tremor this recording detects with probability 0.95 or "
                    "more anywhere in this part of the band (at its least sensitive "
                    "frequency), mm; None where the part lies outside the measured band")


class MethodSummary(_Model):
    """One method over its usable windows only, with the evidence it rests on.

    ``verdict`` (:mod:`app.analysis.verdict`): ``tremor`` when enough windows show a peak
    above their noise floor; ``no_tremor`` when windows were measured and none does
    (``detection_limit_mm`` says how small a tremor could still have been missed);
    ``not_measurable`` when no window could be measured or too few peaks to tell a tremor
    from noise. ``verdict_reasons`` says why in words.

    ``no_tremor`` and ``not_measurable`` carry no frequency and no peak-to-peak.
    """

    verdict: Verdict = Field(description="tremor, no_tremor, or not_measurable (the "
                                         "recording could not show one either way)")
    verdict_reasons: list[str] = Field(default_factory=list,
                                       description="why the verdict, in sentences")
    dominant_frequency_hz: float | None = Field(
        description="median of the usable windows' dominant frequencies, Hz")
    peak_to_peak_mm: float | None = Field(
        description="median of the usable windows' peak_to_peak_mm (the clinical amplitude), mm")
    rms_mm: float | None = Field(
        None, description="RMS of the tremor (tremor only): square root of the mean of the "
                          "tremor windows' rms_mm squared (the usable windows, without those "
                          "that overlap a window the wrist was not still in: the shake and its "
                          "settling), mm")
    n_windows: int = Field(description="usable windows")
    n_windows_total: int = Field(0, description="windows analysed or rejected")
    usable_s: float = Field(0.0, description="seconds covered by the usable windows (the "
                                             "union of their spans)")
    limited: bool = Field(True, description=f"usable_s below {LIMITED_BELOW_S:g} s: the "
                                            "numbers rest on little signal")
    detection_limit_mm: float | None = Field(
        None, description="the peak-to-peak tremor this recording's verdict rule calls a "
                          "tremor with probability 0.95 or more at the least sensitive frequency "
                          "of 1.5-9.5 Hz, from its measured windows' noise floors, mm")
    detection_limit_by_band: list[BandLimit] = Field(
        default_factory=list, description="detection_limit_mm over parts of the search band "
                                          "(tremors of different kinds lie in different parts)")
    peak_to_peak_ci_mm: list[float] | None = Field(
        None, min_length=2, max_length=2,
        description="95 % interval of peak_to_peak_mm, [low, high], mm: the spread of the "
                    "windows together with the depth scale's and the flow gain's "
                    "uncertainty (tremor only)")
    peak_to_peak_max_mm: float | None = Field(
        None, description="the largest usable window's peak_to_peak_mm, mm (raters score the "
                          "largest tremor seen; tremor only)")
    peak_to_peak_max_ci_mm: list[float] | None = Field(
        None, min_length=2, max_length=2,
        description="95 % interval of peak_to_peak_max_mm, [low, high], mm: that window's "
                    "own measurement error with the depth scale's and the flow gain's "
                    "uncertainty (tremor only)")
    tremor_time_fraction: float | None = Field(
        None, ge=0.0, le=1.0,
        description="share of the measured time in windows with a tremor peak, 0..1 (what "
                    "MDS-UPDRS 3.18 constancy estimates); None when nothing was measured")
    advice: str | None = Field(
        None, description="what to do, in one sentence, when the verdict is not_measurable "
                          "(e.g. record again with the forearm in view)")
    frequency_iqr_hz: float | None = Field(
        None, description="interquartile range of the usable windows' dominant frequencies, Hz")
    peak_to_peak_iqr_mm: float | None = Field(
        None, description="interquartile range of the usable windows' peak_to_peak_mm, mm")
    psd: Psd | None = Field(None, description="mean of the tremor windows' PSDs (the usable "
                                              "windows' when there are none), mm²/Hz; "
                                              "dominant_frequency_hz is marked on it")


class MethodResult(_Model):
    windows: list[WindowResult]
    summary: MethodSummary
    trace: Trace | None = None


class Methods(_Model):
    """One result per registered method (:mod:`app.analysis.methods`), in the registry's
    listing order: ``{"poff": {...}, "kinect": {...}, "accelerometer": null, ...}``. A
    method the session cannot support (no IMU, no marker) is ``None``; the methods that
    apply to every session are required; a name the registry does not know is refused."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, MethodResult | None] = Field(init=False)

    @model_validator(mode="before")
    @classmethod
    def _by_registry(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        missing = [m.name for m in registered() if m.required and data.get(m.name) is None]
        if missing:
            raise ValueError(f"no result for {', '.join(missing)}, which every report holds")
        return by_method(data, lambda _: None)

    def get(self, name: str) -> MethodResult | None:
        """The result of method ``name`` (``None``: the session did not support it)."""
        return (self.__pydantic_extra__ or {}).get(name)

    def present(self) -> list[tuple[str, MethodResult]]:
        """``(name, result)`` of every method with a result, in listing order."""
        return [(name, r) for name, r in (self.__pydantic_extra__ or {}).items()
                if r is not None]

    @property
    def clinical(self) -> MethodResult:
        """The clinical method's result (every report holds it)."""
        result = self.get(clinical().name)
        assert result is not None
        return result


class Alignment(_Model):
    """Accelerometer clock against the Kinect clock.

    ``offset_s``: time on the accelerometer file's own clock that coincides with the
    first color frame. ``drift_ppm``: accelerometer clock rate error (positive: it runs
    fast). The curve is the normalised cross-correlation around the chosen lag, against
    the ``reference`` track: ``color`` (the voluntary shake as the color frames show it,
    on their own timestamps: no skeleton latency, and no tremor period it could slip by;
    :mod:`app.analysis.session_alignment`), ``poff`` (the offset refined on POFF's
    displacement, reports of earlier versions) or ``kinect`` (the skeleton's wrist,
    reports of earlier versions). An alignment whose match of the shake is not clear is
    never reported, fused or exported: the report's warnings say why.
    """

    offset_s: float
    ncc_peak: float
    drift_ppm: float | None
    reference: MethodName | Literal["color"] = Field(
        default_factory=lambda: skeleton().name,
        description="the track the offset was found on: 'color' (the shake in the color "
                    "frames, no skeleton latency), or the method whose track it was (reports "
                    "of earlier versions)")
    lag_s: list[float] = Field(default_factory=list)
    ncc: list[float] = Field(default_factory=list)
    coarse_margin: float | None = Field(
        None, description="how far the shake's envelope match stands above the next best match, "
                          "in Fisher's z (atanh of the NCC); None when no other match exists")
    skeleton_lag_s: float | None = Field(
        None, description="how long the skeleton lags the color frames, s: measured on the "
                          "shake (reference color) or by the refinement on POFF (reference "
                          "poff); reported only, never part of the offset; None when unknown")
    skeleton_lag_note: str | None = Field(
        None, description="why the skeleton's latency is unknown (its match of the shake is "
                          "not clear), None when it is measured")
    offset_sd_s: float | None = Field(
        None, description="the offset's standard error, s (delete-one-block jackknife of the "
                          "shake's fine match, reference color); an offset whose 95 % bound "
                          "exceeds 5 ms is refused, not reported; None in reports of earlier "
                          "versions")
    shake_s: list[float] | None = Field(
        None, description="the color-frame times (first, last, s) of the shake's samples that "
                          "set the offset (reference color)")
    axis_camera: list[float] | None = Field(
        None, description="the forearm normal the accelerometer is measured along, camera "
                          "space (x to the sensor's left, y up, z forward)")
    axis_sensor: list[float] | None = Field(
        None, description="the same direction in the accelerometer's frame (by the alignment's "
                          "rotation)")


class SessionFacts(_Model):
    """Manifest facts and what the readers measured (no patient identifiers)."""

    acquired_at: datetime
    station_id: str
    limb: str
    pose: str
    clothing: str | None = None
    duration_s: float
    n_frames: int
    fps: float
    video_width: int
    video_height: int
    video_codec: str
    body_id: str
    wrist_depth_m: float | None = None
    accelerometer_device: str | None = None
    accelerometer_rate_hz: float | None = None
    #: Whether the accelerometer's gravity removal followed its gyroscope (true), or was
    #: one constant vector (false: no gyroscope, or one that does not cover the record);
    #: ``None`` without accelerometer results.
    accelerometer_gyroscope: bool | None = None


class AnalysisParameters(_Model):
    """Bounds from first principles: a window holds at least one period of the 1 Hz band
    edge and at most a whole recording (60 s); the band lies below the 15 Hz Nyquist
    frequency of the Kinect's 30 fps; a Burg order or FFT length outside the ranges
    below cannot resolve a peak in a 4 s window at 30 Hz, or costs memory for nothing."""

    window_s: float = Field(default=4.0, ge=1.0, le=60.0)
    hop_s: float = Field(default=2.0, ge=0.1, le=60.0)
    mode: Literal["roi", "full"] = "roi"
    band_hz: tuple[Annotated[float, Field(gt=0.0, le=15.0)],
                   Annotated[float, Field(gt=0.0, le=15.0)]] = (1.0, 10.0)
    trim_s: float = Field(default=1.0, ge=0.0, le=30.0)
    max_travel_mm: float = Field(default=100.0, gt=0.0, le=1000.0)
    flow: Literal["farneback", "dis"] = "farneback"  # chosen in docs/benchmarks.md
    default_estimator: Literal["burg", "lsq"] = "lsq"
    burg_order: int = Field(default=12, ge=2, le=64)
    nfft: int = Field(default=1024, ge=64, le=65536,
                      description="FFT length of the Burg grid the Burg frequency is read on "
                                  "(the served PSDs have bins of 1/32 Hz)")

    @model_validator(mode="after")
    def _consistent(self) -> AnalysisParameters:
        if self.band_hz[0] >= self.band_hz[1]:
            raise ValueError("band_hz must be (low, high) with low < high")
        if self.hop_s > self.window_s:
            raise ValueError("hop_s must not exceed window_s")
        return self


class Report(_Model):
    schema_version: int = REPORT_SCHEMA_VERSION
    algorithm_version: str
    session: SessionFacts
    parameters: AnalysisParameters
    methods: Methods
    alignment: Alignment | None = None
    warnings: list[str] = Field(default_factory=list)
    flow_used: Literal["farneback", "dis"] | None = Field(
        None, description="the dense flow POFF ran: the requested one, or DIS when Farneback "
                          "was requested and DIS read a probe window's wrist higher by more "
                          "than the amplitude goal's tolerance (10 % + 0.1 mm)")
    timings_s: dict[str, float] = Field(default_factory=dict)
