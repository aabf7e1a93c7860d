"""The IMU along one axis on the Kinect clock: what :func:`app.analysis.fusion.fuse_axis`
is predicted with.

* the accelerometer resampled to :data:`~app.analysis.accelerometer.ACCEL_RATE_HZ`
  (:func:`~app.analysis.accelerometer.resample_accel`), its specific force projected
  on the sensor-frame axis (gravity left in: the filter estimates it), its times
  mapped to the Kinect clock by the alignment (:func:`~app.analysis.accelerometer.
  kinect_time_s`);
* the gyroscope, when the recording has one, on the same samples
  (:func:`~app.analysis.accelerometer.gyro_on_grid`) and
  projected on the forearm's turning axis: the principal axis of its tremor-band rate
  (the tremor turns the forearm about the elbow), signed so that its rate of change
  agrees with the acceleration along the axis (``a = L θ''``);
* each sensor's white noise, rms per sample, from its own spectrum above the tremor
  band (:func:`~app.analysis.fusion.white_sigma`), where the wrist has no power, and
  never below a MEMS datasheet's noise density.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.analysis.accelerometer import (
    ACCEL_RATE_HZ,
    gyro_on_grid,
    kinect_time_s,
    resample_accel,
)
from app.analysis.filters import bandpass
from app.analysis.fusion import white_sigma
from app.analysis.recording import AccelRecording

#: Lowest noise densities believed: a good MEMS accelerometer's 25 µg/√Hz and gyroscope's
#: 0.004 °/s/√Hz (datasheet figures); an estimate below these is the signal's own
#: smoothing, not the sensor.
MIN_ACCEL_DENSITY_MS2_RTHZ = 25e-6 * 9.80665
MIN_GYRO_DENSITY_RAD_S_RTHZ = np.radians(0.004)
#: Used when the record's rate leaves no room above the tremor band to measure the noise:
#: a consumer MEMS accelerometer's 150 µg/√Hz and gyroscope's 0.01 °/s/√Hz.
DEFAULT_ACCEL_DENSITY_MS2_RTHZ = 150e-6 * 9.80665
DEFAULT_GYRO_DENSITY_RAD_S_RTHZ = np.radians(0.01)
#: The noise is measured from this multiple of the band's upper edge (clear of the
#: tremor's second harmonic) up to this share of the slowest rate involved.
NOISE_FROM_BAND_EDGES = 2.5
NOISE_TO_NYQUIST_SHARE = 0.9


@dataclass(frozen=True)
class ImuAxisTrack:
    """IMU samples along one axis, Kinect clock, uniform at ``rate_hz``."""

    time_s: np.ndarray
    accel_ms2: np.ndarray
    accel_sigma_ms2: float
    rate_hz: float
    gyro_rad_s: np.ndarray | None = None
    gyro_sigma_rad_s: float | None = None

    def between(self, t0_s: float, t1_s: float, margin_s: float) -> slice:
        """The samples from ``t0_s - margin_s`` to ``t1_s + margin_s``."""
        i0 = np.searchsorted(self.time_s, t0_s - margin_s, side="left")
        i1 = np.searchsorted(self.time_s, t1_s + margin_s, side="right")
        return slice(int(i0), int(i1))


def _sigma(x: np.ndarray, fs_hz: float, native_hz: float, band_hz: tuple[float, float],
           min_density: float, default_density: float) -> float:
    """Per-sample white-noise rms of ``x`` at ``fs_hz`` (module docstring)."""
    lo = NOISE_FROM_BAND_EDGES * band_hz[1]
    hi = NOISE_TO_NYQUIST_SHARE * 0.5 * min(native_hz, fs_hz)
    sigma = white_sigma(x, fs_hz, (lo, hi)) if hi > lo else float("nan")
    floor = min_density * np.sqrt(fs_hz / 2.0)
    if not np.isfinite(sigma):
        return float(default_density * np.sqrt(fs_hz / 2.0))
    return float(max(sigma, floor))


def turning_axis(gyro_rad_s: np.ndarray, accel_along_ms2: np.ndarray, fs_hz: float,
                 band_hz: tuple[float, float]) -> np.ndarray:
    """Unit sensor-frame axis of the forearm's tremor turn (module docstring).

    Raises ``ValueError`` when the gyroscope shows no turn in the band."""
    w = bandpass(np.asarray(gyro_rad_s, dtype=float).T, fs_hz, band_hz).T
    _, vecs = np.linalg.eigh(w.T @ w)
    axis = vecs[:, -1]
    rate = w @ axis
    a = bandpass(np.asarray(accel_along_ms2, dtype=float), fs_hz, band_hz)
    agreement = float(np.dot(np.gradient(rate, 1.0 / fs_hz), a))
    if not np.isfinite(agreement) or agreement == 0.0:
        raise ValueError("the gyroscope shows no turn in the tremor band")
    return axis if agreement > 0 else -axis


def imu_axis_track(acc: AccelRecording, axis_sensor: Sequence[float], offset_s: float,
                   drift_ppm: float | None, band_hz: tuple[float, float],
                   fs_hz: float = ACCEL_RATE_HZ) -> ImuAxisTrack:
    """The recording along ``axis_sensor`` on the Kinect clock (module docstring)."""
    axis = np.asarray(axis_sensor, dtype=float).reshape(3)
    axis = axis / np.linalg.norm(axis)
    t_acc, a = resample_accel(acc, fs_hz)
    along = a @ axis
    native_hz = acc.rate_hz
    accel_sigma = _sigma(along, fs_hz, native_hz, band_hz, MIN_ACCEL_DENSITY_MS2_RTHZ,
                         DEFAULT_ACCEL_DENSITY_MS2_RTHZ)
    gyro = gyro_sigma = None
    if acc.gyro_rad_s is not None and acc.gyro_times_s is not None:
        gt = np.asarray(acc.gyro_times_s, dtype=float)
        inside = (t_acc >= gt[0]) & (t_acc <= gt[-1])
        t_acc, along = t_acc[inside], along[inside]
        rates, _ = gyro_on_grid(acc, t_acc, fs_hz, margin_s=0.0)  # covers t_acc: not None
        assert rates is not None
        gyro = rates @ turning_axis(rates, along, fs_hz, band_hz)
        gyro_native_hz = float(1.0 / np.median(np.diff(gt)))
        gyro_sigma = _sigma(gyro, fs_hz, gyro_native_hz, band_hz, MIN_GYRO_DENSITY_RAD_S_RTHZ,
                            DEFAULT_GYRO_DENSITY_RAD_S_RTHZ)
    return ImuAxisTrack(time_s=kinect_time_s(t_acc, offset_s, drift_ppm), accel_ms2=along,
                        accel_sigma_ms2=accel_sigma, rate_hz=fs_hz, gyro_rad_s=gyro,
                        gyro_sigma_rad_s=gyro_sigma)
