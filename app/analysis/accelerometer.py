"""Accelerometer ground truth: wrist displacement (mm) from a tri-axial accelerometer.

The chain (each step a function below):

1. :func:`resample_accel` — the file's samples (own clock, possibly uneven steps,
   50 Hz to ~5 kHz) are linearly interpolated onto a uniform grid at about the
   native median rate, then resampled to 200 Hz by a polyphase anti-aliasing FIR
   (:func:`scipy.signal.resample_poly`).
2. :func:`estimate_gravity` — thesis Eq. 3.5-3.6: the gravity vector in the sensor
   frame is the mean acceleration over the stillest stretch of the recording (the
   low-frequency content when the limb is held); the rotation that turns it onto
   +z levels the sensor frame.
3. :func:`dynamic_acceleration` — rotate to the level frame, subtract gravity
   ``(0, 0, |g|)`` and then the remaining mean (sensor bias and residual
   misalignment). Integrating without this step is what makes the thesis's five
   naive steps drift into metres: a 0.01 m/s² bias alone becomes 18 m in 60 s.
   With a gyroscope (:func:`gyro_on_grid`), gravity is not one constant vector but
   follows the sensor's orientation over time
   (:func:`app.analysis.orientation.gravity_in_sensor_frame`), so the forearm's
   turning at the tremor frequency and a slow drift of the posture do not leak
   gravity into the dynamic acceleration (:func:`dynamic_acceleration_gyro`).
4. the axis: in a session, the forearm normal of :mod:`app.analysis.geometry` rotated
   into the sensor frame by the clock alignment's rotation
   (:func:`app.analysis.alignment.sensor_axis`), so the accelerometer measures what
   POFF and the Kinect baseline measure, with the same sign; for a record analysed
   alone, :func:`tremor_axis`, the principal component of the band-passed dynamic
   acceleration (its sign is arbitrary) — with a gyroscope in the de-rotated frame
   (the sensor's orientation at its first sample), where a fixed direction in space
   stays fixed while the forearm turns.
5. :func:`integrate_displacement_m` — trapezoid integration twice
   (:func:`scipy.integrate.cumulative_trapezoid`), removing a linear trend from the
   velocity and from the position.
6. Band-pass (1-10 Hz, zero phase) over the whole record and trim 1 s at each end
   (:func:`accelerometer_displacement_mm`); windows then go through
   :func:`app.analysis.window_metrics.analyse_window` (:func:`accelerometer_windows`).

Clock mapping: ``t_acc = offset_s + t_kinect * (1 + drift_ppm * 1e-6)``
(:func:`accel_time_s`), with ``offset_s`` and ``drift_ppm`` from
:func:`app.analysis.alignment.align_clocks`.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from app.analysis.errors import InvalidRecording, InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ, DEFAULT_ORDER, bandpass, validate_band
from app.analysis.lazy_module import lazy_module
from app.analysis.orientation import GRAVITY_CUTOFF_HZ, gravity_in_sensor_frame
from app.analysis.recording import AccelRecording
from app.analysis.spectra import DEFAULT_NFFT
from app.analysis.window_metrics import DEFAULT_ESTIMATOR, Estimator, WindowMetrics, analyse_window

if TYPE_CHECKING:
    from scipy import integrate, signal
    from scipy.spatial import transform as spatial_transform
    from scipy.spatial.transform import Rotation
else:
    signal = lazy_module("scipy.signal")
    integrate = lazy_module("scipy.integrate")
    spatial_transform = lazy_module("scipy.spatial.transform")

__all__ = [
    "ACCEL_BURG_ORDER",
    "ACCEL_RATE_HZ",
    "MIN_ACCEL_RATE_HZ",
    "AccelDisplacement",
    "GravityEstimate",
    "accel_time_s",
    "accelerometer_displacement_mm",
    "accelerometer_windows",
    "dynamic_acceleration",
    "dynamic_acceleration_gyro",
    "estimate_gravity",
    "gyro_on_grid",
    "integrate_displacement_m",
    "kinect_time_s",
    "resample_accel",
    "tremor_axis",
]

ACCEL_RATE_HZ = 200.0
MIN_ACCEL_RATE_HZ = 50.0
#: Burg order for 200 Hz windows (2 s analysed = 400 samples).
ACCEL_BURG_ORDER = 20
STANDARD_GRAVITY_MS2 = 9.80665


def _check_recording(times_s: np.ndarray, accel_ms2: np.ndarray, what: str = "accelerometer"
                     ) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times_s, dtype=float)
    a = np.asarray(accel_ms2, dtype=float)
    if t.ndim != 1 or a.ndim != 2 or a.shape != (t.size, 3):
        raise InvalidRecording(
            f"{what} needs times (N,) and values (N, 3); got {t.shape} and {a.shape}"
        )
    if t.size < 16:
        raise InvalidRecording(
            f"{what} recording has {t.size} samples; at least 16 are needed"
        )
    keep = np.isfinite(t) & np.all(np.isfinite(a), axis=1)
    if keep.sum() < 16:
        raise InvalidRecording(f"{what} recording has fewer than 16 finite samples")
    t, a = t[keep], a[keep]
    steps = np.diff(t)
    if np.any(steps < 0):
        i = int(np.flatnonzero(steps < 0)[0])
        raise InvalidRecording(
            f"{what} times must increase; sample {i + 1} ({t[i + 1]:.6f} s) "
            f"is before sample {i} ({t[i]:.6f} s)"
        )
    if np.any(steps == 0):  # duplicated timestamps: keep the first
        first = np.r_[True, steps > 0]
        t, a = t[first], a[first]
    return t, a


def resample_accel(
    acc: AccelRecording, fs_out_hz: float = ACCEL_RATE_HZ
) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration on a uniform ``fs_out_hz`` grid, anti-aliased.

    The samples are linearly interpolated onto a uniform grid at ``fs_grid``, within
    a few per cent of the native median rate and chosen so that
    ``fs_out / fs_grid = up / down`` is a small fraction; then
    ``resample_poly(x, up, down, padtype="line")`` low-passes below the new Nyquist
    and resamples. Output sample ``k`` is at ``t[0] + k / fs_out_hz`` on the file's
    own clock.

    Raises :class:`InvalidRecording` for a native rate below 50 Hz, non-monotonic
    times or too few samples.
    """
    t, a = _check_recording(acc.times_s, acc.accel_ms2)
    return _resample(t, a, fs_out_hz, "accelerometer")


def _resample(t: np.ndarray, a: np.ndarray, fs_out_hz: float, what: str
              ) -> tuple[np.ndarray, np.ndarray]:
    fs_native = 1.0 / float(np.median(np.diff(t)))
    if fs_native < MIN_ACCEL_RATE_HZ:
        raise InvalidRecording(
            f"{what} sample rate {fs_native:.3g} Hz is below the "
            f"{MIN_ACCEL_RATE_HZ:g} Hz minimum"
        )
    if not (math.isfinite(fs_out_hz) and fs_out_hz >= MIN_ACCEL_RATE_HZ):
        raise InvalidSignal(f"output rate must be >= {MIN_ACCEL_RATE_HZ:g} Hz, got {fs_out_hz!r}")
    ratio = Fraction(fs_out_hz / fs_native).limit_denominator(64)
    if ratio == 0:
        ratio = Fraction(1, 64)
    up, down = ratio.numerator, ratio.denominator
    fs_grid = fs_out_hz * down / up
    n_grid = int(math.floor((t[-1] - t[0]) * fs_grid)) + 1
    t_grid = t[0] + np.arange(n_grid) / fs_grid
    grid = np.column_stack([np.interp(t_grid, t, a[:, k]) for k in range(3)])
    out = grid if up == down == 1 else signal.resample_poly(grid, up, down, axis=0, padtype="line")
    n_out = min(out.shape[0], int(math.floor((t[-1] - t[0]) * fs_out_hz)) + 1)
    out = out[:n_out]
    return t[0] + np.arange(n_out) / fs_out_hz, out


@dataclass(frozen=True)
class GravityEstimate:
    """Gravity in the sensor frame and the rotation that levels the sensor.

    ``rotation @ gravity_ms2 = (0, 0, |g|)``: ``rotation`` maps sensor-frame vectors to
    a level frame whose +z is the measured gravity reaction ("up"). ``still_*_s``
    bound the stretch it was measured on (file clock).
    """

    gravity_ms2: np.ndarray
    rotation: np.ndarray
    still_start_s: float
    still_end_s: float

    @property
    def magnitude_ms2(self) -> float:
        return float(np.linalg.norm(self.gravity_ms2))

    @property
    def tilt_deg(self) -> float:
        """Angle between the sensor's z axis and the vertical."""
        g = self.gravity_ms2 / self.magnitude_ms2
        return float(np.degrees(np.arccos(np.clip(g[2], -1.0, 1.0))))


def _rotation_onto_z(v: np.ndarray) -> np.ndarray:
    """Smallest rotation taking the direction of ``v`` onto +z (Rodrigues)."""
    u = v / np.linalg.norm(v)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, z)
    s, c = float(np.linalg.norm(axis)), float(np.dot(u, z))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def estimate_gravity(
    time_s: np.ndarray, accel_ms2: np.ndarray, still_s: float = 2.0
) -> GravityEstimate:
    """Gravity (Eq. 3.5) and the levelling rotation (Eq. 3.6) from the stillest stretch.

    The recording is cut into ``still_s`` blocks; the block with the least total
    variance of the three axes is the stillest, and the mean over it of the
    acceleration low-passed at ``GRAVITY_CUTOFF_HZ`` (zero-phase Butterworth, which
    removes the tremor oscillation a plain block mean would leave a part of) is the
    gravity vector in the sensor frame. Raises :class:`InvalidRecording` when the magnitude is implausible
    for gravity (outside 0.5-2 g: wrong units).
    """  # noqa: E501 (the docstring's text stays as it is)
    t = np.asarray(time_s, dtype=float)
    a = np.asarray(accel_ms2, dtype=float)
    fs = 1.0 / float(np.median(np.diff(t)))
    n_block = max(4, int(round(still_s * fs)))
    if a.shape[0] <= n_block:
        start, stop = 0, a.shape[0]
    else:
        n_blocks = a.shape[0] // n_block
        blocks = a[: n_blocks * n_block].reshape(n_blocks, n_block, 3)
        best = int(np.argmin(blocks.var(axis=1).sum(axis=1)))
        start, stop = best * n_block, (best + 1) * n_block
    low = a
    if a.shape[0] > 64:
        sos = signal.butter(4, GRAVITY_CUTOFF_HZ, btype="lowpass", output="sos", fs=fs)
        low = signal.sosfiltfilt(sos, a, axis=0)
    g = low[start:stop].mean(axis=0)
    mag = float(np.linalg.norm(g))
    if not (0.5 * STANDARD_GRAVITY_MS2 <= mag <= 2.0 * STANDARD_GRAVITY_MS2):
        raise InvalidRecording(
            f"accelerometer reads {mag:.3g} m/s² when still, not about 9.81: "
            "check the declared units (g or m/s2)"
        )
    return GravityEstimate(g, _rotation_onto_z(g), float(t[start]), float(t[stop - 1]))


def dynamic_acceleration(accel_ms2: np.ndarray, gravity: GravityEstimate) -> np.ndarray:
    """Level-frame acceleration with gravity and then the mean removed, m/s², (N, 3)."""
    level = np.asarray(accel_ms2, dtype=float) @ gravity.rotation.T
    level[:, 2] -= gravity.magnitude_ms2
    return level - level.mean(axis=0)


class GyroDynamic(NamedTuple):
    """Dynamic acceleration with gravity followed by the gyroscope, m/s², (N, 3).

    ``sensor``: in the sensor's own (turning) frame; ``derotated``: the same vectors in
    the frame of the sensor at the first sample; ``orientation``: sensor to that frame
    at each sample.
    """

    sensor: np.ndarray
    derotated: np.ndarray
    orientation: Rotation


def dynamic_acceleration_gyro(accel_ms2: np.ndarray, rate_rad_s: np.ndarray, fs_hz: float
                              ) -> GyroDynamic:
    """Acceleration minus gravity as the gyroscope turns it
    (:func:`~app.analysis.orientation.gravity_in_sensor_frame`), then minus the mean.

    The record's mean angular rate is taken as the gyroscope's bias and removed first.
    A MEMS gyroscope's zero-rate offset (about 0.5 deg/s) would turn the de-rotated
    frame by 15° in 30 s and the tremor axis with it; a held posture, on the other
    hand, ends about where it began, and what it does turn on the whole is followed
    by the gravity low-pass as without a gyroscope.
    """
    a = np.asarray(accel_ms2, dtype=float)
    w = np.asarray(rate_rad_s, dtype=float)
    gravity_ms2, orientation = gravity_in_sensor_frame(a, w - w.mean(axis=0), fs_hz)
    sensor = a - gravity_ms2
    sensor -= sensor.mean(axis=0)
    derotated = orientation.apply(sensor)
    return GyroDynamic(sensor, derotated - derotated.mean(axis=0), orientation)


def gyro_on_grid(acc: AccelRecording, time_s: np.ndarray, fs_hz: float, margin_s: float
                 ) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """The recording's angular rate on the accelerometer's uniform grid ``time_s``, rad/s.

    Resampled like the acceleration (:func:`resample_accel`), then linearly interpolated
    onto ``time_s`` (a device's gyroscope runs on its own sample times). ``None`` without
    a gyroscope, and, with a note, when the gyroscope does not cover the grid to within
    ``margin_s`` (the trim) at each end; inside that margin its end values are held.
    """
    if acc.gyro_rad_s is None or acc.gyro_times_s is None:
        return None, ()
    tg, w = _check_recording(acc.gyro_times_s, acc.gyro_rad_s, "gyroscope")
    t0, t1 = float(time_s[0]), float(time_s[-1])
    if tg[0] > t0 + margin_s or tg[-1] < t1 - margin_s:
        return None, (f"the gyroscope covers {tg[0]:.2f}-{tg[-1]:.2f} s of the accelerometer's "
                      f"{t0:.2f}-{t1:.2f} s: gravity removed as one constant vector",)
    tu, wu = _resample(tg, w, fs_hz, "gyroscope")
    return np.column_stack([np.interp(time_s, tu, wu[:, k]) for k in range(3)]), ()


def tremor_axis(
    dynamic_ms2: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
    block_s: float = 2.0,
) -> np.ndarray:
    """Unit principal axis of the band-passed acceleration (same frame as the input).

    Bursts are left out so that the shake at the start of a validation session (tens
    of m/s², in its own direction) does not choose the axis: the record is cut into
    ``block_s`` blocks and only blocks whose band-passed energy is at most twice the
    median block's enter the covariance. The sign is fixed so that the largest
    component is positive.
    """
    banded = bandpass(np.asarray(dynamic_ms2, dtype=float).T, fs_hz, band_hz, order).T
    n_block = max(1, int(round(block_s * fs_hz)))
    n_blocks = banded.shape[0] // n_block
    if n_blocks >= 3:
        blocks = banded[: n_blocks * n_block].reshape(n_blocks, n_block, 3)
        energy = np.sum(blocks**2, axis=(1, 2))
        keep = energy <= 2.0 * np.median(energy)
        banded = blocks[keep].reshape(-1, 3)
    _, vecs = np.linalg.eigh(banded.T @ banded)
    axis = vecs[:, -1]
    return axis * np.sign(axis[np.argmax(np.abs(axis))])


def integrate_displacement_m(accel_ms2: np.ndarray, fs_hz: float) -> np.ndarray:
    """Displacement (m) from acceleration (m/s²) by the trapezoid rule, twice, removing a
    linear trend (least squares, :func:`scipy.signal.detrend`) from velocity and position.

    The linear trends absorb the unknown initial velocity and position and what is
    left of a constant bias; the band-pass that follows removes the remaining slow
    wander of integrated noise.
    """
    a = np.asarray(accel_ms2, dtype=float)
    dt = 1.0 / float(fs_hz)
    velocity = signal.detrend(
        integrate.cumulative_trapezoid(a, dx=dt, initial=0.0, axis=0), axis=0, type="linear"
    )
    return signal.detrend(
        integrate.cumulative_trapezoid(velocity, dx=dt, initial=0.0, axis=0), axis=0, type="linear"
    )


class AccelDisplacement(NamedTuple):
    """Band-passed, trimmed displacement along the tremor axis.

    ``time_s``: the accelerometer file's own clock, uniform at the output rate;
    ``displacement_mm``: band-passed (not gain-corrected); ``tremor_axis``: unit
    vector in the sensor frame (with a gyroscope and no given axis: the sensor frame
    at the first sample); ``gyroscope``: whether gravity followed the gyroscope;
    ``notes``: why a recording's gyroscope was not used, in words.
    """

    time_s: np.ndarray
    displacement_mm: np.ndarray
    tremor_axis: np.ndarray
    gyroscope: bool = False
    notes: tuple[str, ...] = ()


def accelerometer_displacement_mm(
    acc: AccelRecording,
    fs_out_hz: float = ACCEL_RATE_HZ,
    *,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
    trim_s: float = 1.0,
    axis: Sequence[float] | None = None,
    use_gyroscope: bool = True,
) -> AccelDisplacement:
    """Wrist displacement along the tremor axis, mm, on the accelerometer's own clock.

    Steps 1-6 of the module docstring. ``axis`` (sensor frame, any length) replaces
    the principal component when given, e.g. the axis perpendicular to the forearm as
    the clock alignment rotates it into the sensor frame (a fit over the whole record:
    the sensor's mean orientation). With a gyroscope that axis is carried into the
    de-rotated frame by the sensor's mean orientation there, so that a slow roll of
    the forearm, which turns the sensor but not the tremor's direction in space, does
    not turn it. ``use_gyroscope=False`` ignores a recording's gyroscope (gravity as
    one constant vector).
    The result is band-passed with :func:`~app.analysis.filters.bandpass` (``band_hz``,
    ``order``) and trimmed by ``trim_s`` at each end; feed windows of it to
    :func:`~app.analysis.window_metrics.analyse_window` with ``prefiltered=True``
    (as :func:`accelerometer_windows` does).
    """
    t, a = resample_accel(acc, fs_out_hz)
    validate_band(band_hz, fs_out_hz)
    n_trim = int(round(trim_s * fs_out_hz))
    if t.size - 2 * n_trim < int(4 * fs_out_hz):
        raise InvalidRecording(
            f"accelerometer recording of {t[-1] - t[0]:.3g} s is too short: at least "
            f"{4 + 2 * trim_s:g} s are needed"
        )
    gravity = estimate_gravity(t, a)  # also refuses wrong units
    rate, notes = gyro_on_grid(acc, t, fs_out_hz, trim_s) if use_gyroscope else (None, ())
    given = None
    if axis is not None:
        given = np.asarray(axis, dtype=float).reshape(3)
        norm = float(np.linalg.norm(given))
        if not norm > 0:
            raise InvalidSignal(f"tremor axis must be a non-zero 3-vector, got {axis!r}")
        given = given / norm
    if rate is not None:
        dyn = dynamic_acceleration_gyro(a, rate, fs_out_hz)
        if given is None:
            axis_sensor = tremor_axis(dyn.derotated, fs_out_hz, band_hz, order)
            along = dyn.derotated @ axis_sensor
        else:
            axis_ref = dyn.orientation.apply(given).mean(axis=0)
            axis_ref /= np.linalg.norm(axis_ref)
            axis_sensor, along = given, dyn.derotated @ axis_ref
    else:
        dyn_level = dynamic_acceleration(a, gravity)
        if given is None:
            axis_level = tremor_axis(dyn_level, fs_out_hz, band_hz, order)
            axis_sensor = gravity.rotation.T @ axis_level
        else:
            axis_sensor = given
            axis_level = gravity.rotation @ axis_sensor
        along = dyn_level @ axis_level
    displacement_mm = 1000.0 * bandpass(
        integrate_displacement_m(along, fs_out_hz), fs_out_hz, band_hz, order
    )
    keep = slice(n_trim, t.size - n_trim)
    return AccelDisplacement(t[keep], displacement_mm[keep], axis_sensor,
                             gyroscope=rate is not None, notes=notes)


def accel_time_s(kinect_t_s, offset_s: float, drift_ppm: float | None = None):
    """Kinect time (s from the first color frame) to the accelerometer's own clock."""
    return offset_s + np.asarray(kinect_t_s, dtype=float) * (1.0 + (drift_ppm or 0.0) * 1e-6)


def kinect_time_s(accel_t_s, offset_s: float, drift_ppm: float | None = None):
    """Accelerometer clock time to Kinect time (inverse of :func:`accel_time_s`)."""
    return (np.asarray(accel_t_s, dtype=float) - offset_s) / (1.0 + (drift_ppm or 0.0) * 1e-6)


def accelerometer_windows(
    acc: AccelRecording | AccelDisplacement,
    window_starts_s: Sequence[float],
    window_s: float = 4.0,
    *,
    offset_s: float = 0.0,
    drift_ppm: float | None = None,
    fs_out_hz: float = ACCEL_RATE_HZ,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    order: int = DEFAULT_ORDER,
    trim_s: float = 1.0,
    burg_order: int = ACCEL_BURG_ORDER,
    nfft: int = DEFAULT_NFFT,
    default_estimator: Estimator = DEFAULT_ESTIMATOR,
    axis: Sequence[float] | None = None,
) -> list[WindowMetrics | None]:
    """Ground-truth metrics for windows given on the Kinect time base.

    Window ``i`` covers Kinect times ``[start_i, start_i + window_s)``; those times are
    mapped onto the accelerometer clock by :func:`accel_time_s` (``offset_s``,
    ``drift_ppm``) and the record's band-passed displacement is interpolated there on
    a uniform ``fs_out_hz`` grid of Kinect time, then analysed by
    :func:`~app.analysis.window_metrics.analyse_window` (``prefiltered=True``, the same
    ``trim_s`` as the other methods, so the analysed stretch is the same). Entry ``i``
    is ``None`` when the accelerometer record (after its own 1 s trim) does not cover
    the window. ``acc`` may be a recording, or the result of
    :func:`accelerometer_displacement_mm` to avoid recomputing it.
    """
    disp = acc if isinstance(acc, AccelDisplacement) else accelerometer_displacement_mm(
        acc, fs_out_hz, band_hz=band_hz, order=order, trim_s=trim_s, axis=axis
    )
    fs = 1.0 / float(np.median(np.diff(disp.time_s)))
    n = int(round(window_s * fs))
    if n < 2:
        raise InvalidSignal(
            f"window_s must cover at least 2 samples at {fs:g} Hz, got {window_s!r}"
        )
    results: list[WindowMetrics | None] = []
    lo, hi = float(disp.time_s[0]), float(disp.time_s[-1])
    for start in window_starts_s:
        t_acc = accel_time_s(float(start) + np.arange(n) / fs, offset_s, drift_ppm)
        if t_acc[0] < lo - 1e-9 or t_acc[-1] > hi + 1e-9:
            results.append(None)
            continue
        x = np.interp(t_acc, disp.time_s, disp.displacement_mm)
        results.append(
            analyse_window(
                x, fs, band_hz=band_hz, trim_s=trim_s, order=order, burg_order=burg_order,
                nfft=nfft, default_estimator=default_estimator, prefiltered=True,
            )
        )
    return results
