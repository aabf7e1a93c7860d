"""The sensor's orientation from its gyroscope, and gravity followed through it.

An accelerometer measures specific force ``f = a - g`` in its own frame. Held still
it reads the gravity reaction; when the forearm turns (by the tremor itself, by a
slow drift of the posture), that vector turns in the sensor frame, and a constant
gravity estimate leaves the difference in the "dynamic" acceleration. With a
gyroscope the turning is measured:

1. :func:`integrate_rotation` — the angular rate (sensor axes, rad/s) integrated to
   the sensor's orientation relative to its first sample, ``R(t)``, by composing the
   per-step rotations ``exp(ω Δt)`` (trapezoid rate over each step), which is exact
   for a rotation at constant rate about a fixed axis.
2. :func:`gravity_in_sensor_frame` — the acceleration rotated into that reference
   frame, ``R(t) f(t)``, is low-passed (zero-phase Butterworth at
   :data:`GRAVITY_CUTOFF_HZ`, the cut-off of the constant-gravity estimate, chosen
   the same way: nothing of the 1-10 Hz tremor band may enter gravity). In that frame
   gravity is fixed, so the low-pass keeps it and only the slow errors of the
   integration (a gyroscope bias of ``b`` rad/s turns it by ``b t``) while the
   tremor's linear acceleration is rejected; turned back by ``R(t)ᵀ`` it is gravity
   in the sensor frame at every sample. This is a complementary filter in its
   zero-phase, offline form: orientation above the cut-off from the gyroscope, below
   it from the accelerometer, with no gain to choose beyond that cut-off.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from app.analysis.errors import InvalidSignal
from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    from scipy import signal
    from scipy.spatial import transform as spatial_transform
    from scipy.spatial.transform import Rotation
else:
    signal = lazy_module("scipy.signal")
    spatial_transform = lazy_module("scipy.spatial.transform")

__all__ = ["GRAVITY_CUTOFF_HZ", "gravity_in_sensor_frame", "integrate_rotation"]

#: Low-pass cut-off of the gravity estimate, Hz: a 4th-order Butterworth run forwards
#: and backwards attenuates 1 Hz (the tremor band's lower edge) by 48 dB.
GRAVITY_CUTOFF_HZ = 0.5


def _check(rate_rad_s: np.ndarray, fs_hz: float) -> np.ndarray:
    w = np.asarray(rate_rad_s, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 2:
        raise InvalidSignal(f"angular rate must be N x 3 with N >= 2, got {w.shape}")
    if not np.isfinite(w).all():
        raise InvalidSignal("angular rate holds NaN or inf")
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise InvalidSignal(f"sample rate must be positive, got {fs_hz!r}")
    return w


def integrate_rotation(rate_rad_s: np.ndarray, fs_hz: float) -> Rotation:
    """Orientation of the sensor relative to its first sample, one rotation per sample.

    Parameters
    ----------
    rate_rad_s : (N, 3) angular rate in the sensor's own axes, rad/s, uniform at ``fs_hz``.
    fs_hz : sample rate, Hz.

    Returns
    -------
    Rotation of length N: ``R[k].apply(v)`` takes a vector from the sensor frame at
    sample ``k`` to the frame of sample 0 (``R[0]`` is the identity).

    Step ``k`` turns by ``exp((ω[k-1] + ω[k]) / 2 · Δt)`` about the sensor's current
    axes (a right product). The running product is taken as a prefix scan, log2(N)
    vectorised compositions.
    """
    w = _check(rate_rad_s, fs_hz)
    steps = np.vstack([np.zeros((1, 3)), 0.5 * (w[1:] + w[:-1]) / float(fs_hz)])
    quat = spatial_transform.Rotation.from_rotvec(steps).as_quat()
    shift = 1
    while shift < quat.shape[0]:  # Hillis-Steele scan: q[i] = q[i - shift] * q[i]
        quat = np.vstack([quat[:shift], _quat_product(quat[:-shift], quat[shift:])])
        shift *= 2
    return spatial_transform.Rotation.from_quat(quat)  # (normalises the rounding of the products)


def _quat_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p q`` of (N, 4) scalar-last quaternions (scipy's order): the
    rotation ``q`` first, then ``p``."""
    px, py, pz, pw = p.T
    qx, qy, qz, qw = q.T
    return np.column_stack([pw * qx + px * qw + py * qz - pz * qy,
                            pw * qy - px * qz + py * qw + pz * qx,
                            pw * qz + px * qy - py * qx + pz * qw,
                            pw * qw - px * qx - py * qy - pz * qz])


def gravity_in_sensor_frame(accel_ms2: np.ndarray, rate_rad_s: np.ndarray, fs_hz: float,
                            cutoff_hz: float = GRAVITY_CUTOFF_HZ
                            ) -> tuple[np.ndarray, Rotation]:
    """The gravity reaction in the sensor frame at every sample, followed by the gyroscope.

    Parameters
    ----------
    accel_ms2 : (N, 3) specific force (gravity included), m/s², uniform at ``fs_hz``.
    rate_rad_s : (N, 3) angular rate at the same instants, rad/s, same axes.
    fs_hz : sample rate, Hz.
    cutoff_hz : the low-pass applied in the de-rotated frame (module docstring).

    Returns
    -------
    (gravity_ms2, orientation)
        ``gravity_ms2`` (N, 3): what the accelerometer reads of gravity at each sample;
        ``orientation``: :func:`integrate_rotation`'s result, sensor to reference frame.
    """
    a = np.asarray(accel_ms2, dtype=float)
    w = _check(rate_rad_s, fs_hz)
    if a.shape != w.shape:
        raise InvalidSignal(f"acceleration {a.shape} and angular rate {w.shape} differ in shape")
    if not 0 < cutoff_hz < fs_hz / 2:
        raise InvalidSignal(f"cut-off must be 0 < cutoff_hz < fs/2 = {fs_hz / 2:g}, "
                            f"got {cutoff_hz!r}")
    orientation = integrate_rotation(w, fs_hz)
    ref = orientation.apply(a)
    sos = signal.butter(4, cutoff_hz, btype="lowpass", output="sos", fs=fs_hz)
    gravity_ref = signal.sosfiltfilt(sos, ref, axis=0)
    return orientation.inv().apply(gravity_ref), orientation
