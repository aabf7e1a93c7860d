"""Simulated wrist IMU on the dorsal forearm near the wrist: an accelerometer (Slam
Stick-like) and, optionally, a gyroscope.

The accelerometer measures specific force (true acceleration minus gravity) in its own
frame, which is rigid with the forearm at a random fixed orientation; adds a constant
per-axis bias and white noise, and optionally a bias drifting linearly in time
(``bias_drift_g_per_min`` in a random direction); samples at ``accel_rate_hz`` on its
own clock::

    t_acc = accel_offset_s + t_kinect * (1 + accel_drift_ppm * 1e-6)

The acceleration comes from the analytic derivatives of the forearm angle:
``r = E + R(theta) p0`` gives ``r'' = theta'' R(theta + pi/2) p0 - theta'^2 R(theta) p0``.

The gyroscope, on the same samples, measures the sensor's angular velocity in its own
frame: ``theta'`` about the elbow axis (the wrist's velocity over the forearm length,
tremor and the wrist's slow drift included) plus ``phi'`` about the forearm's long axis,
where ``phi`` is an optional slow roll of the forearm (pronation / supination) of peak
``roll_deg``; then a constant per-axis bias and white noise. The roll turns the sensor's
axes (so gravity turns in them) but its 3 cm off-axis position is kept: the
acceleration that neglects, ``0.03 m * phi''`` and ``0.03 m * phi'^2``, peaks at 4 and
1.5 mm/s² for a 20° roll at 0.1 Hz, below the accelerometer's noise (0.005 g =
49 mm/s²) and a decade below the 1 Hz band edge.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.lazy_module import lazy_module
from app.analysis.phantom._geometry import ArmGeometry
from app.analysis.phantom._motion import WristMotion
from app.analysis.phantom._params import FOREARM_LENGTH_M

if TYPE_CHECKING:
    from scipy.spatial import transform as spatial_transform
else:
    spatial_transform = lazy_module("scipy.spatial.transform")

G_MS2 = 9.80665
# At the wrist, on its dorsal surface 3 cm off the forearm axis: rotating about the
# elbow, the sensor then moves perpendicular to the forearm exactly as the wrist does
# (its total displacement is sqrt(L^2 + 0.03^2) / L = 1.0067 times the wrist's, tilted
# 6.6 degrees towards the forearm axis), so its amplitude is the wrist's ground truth.
SENSOR_ALONG_M = FOREARM_LENGTH_M
SENSOR_OFF_M = 0.03
#: Frequency of the simulated forearm roll: a posture drift, a decade below the 1 Hz band edge.
ROLL_FREQ_HZ = 0.1


@dataclass(frozen=True)
class SimulatedGyro:
    """Parameters of the simulated gyroscope (rad/s; the roll in degrees)."""

    bias_rad_s: float = 0.01
    noise_rad_s: float = 0.002
    roll_deg: float = 0.0
    roll_freq_hz: float = ROLL_FREQ_HZ


@dataclass(frozen=True)
class SimulatedAccel:
    times_s: np.ndarray        # accelerometer clock
    accel_g: np.ndarray        # (N, 3) sensor frame, g
    kinect_times_s: np.ndarray  # the same instants on the Kinect time base
    orientation: np.ndarray    # 3x3: sensor axes in the forearm frame (u, n, w) (columns), roll 0
    bias_g: np.ndarray
    gyro_rad_s: np.ndarray | None = None  # (N, 3) sensor frame, rad/s, the same samples
    gyro_bias_rad_s: np.ndarray | None = None


def _roll(t_k: np.ndarray, gyro: SimulatedGyro | None) -> tuple[np.ndarray, np.ndarray]:
    """Forearm roll angle and rate (rad, rad/s): a slow sine from 0 at the first sample."""
    if gyro is None or gyro.roll_deg == 0.0:
        return np.zeros_like(t_k), np.zeros_like(t_k)
    amp, w = np.radians(gyro.roll_deg), 2 * np.pi * gyro.roll_freq_hz
    x = w * (t_k - t_k[0])
    return amp * np.sin(x), amp * w * np.cos(x)


def simulate_accel(motion: WristMotion, arm: ArmGeometry, *, duration_s: float, rate_hz: float,
                   offset_s: float, drift_ppm: float, bias_g: float, noise_g: float,
                   rng: np.random.Generator, gyro: SimulatedGyro | None = None,
                   gyro_rng: np.random.Generator | None = None,
                   bias_drift_g_per_min: float = 0.0) -> SimulatedAccel:
    """Accelerometer (and, with ``gyro``, gyroscope) samples covering the whole video and
    1 s more on each side (when the offset allows: the file's own clock starts at 0).
    The gyroscope's bias and noise are drawn from ``gyro_rng``, so the accelerometer's
    samples are the same with or without it (for a roll of 0)."""
    k = 1.0 + drift_ppm * 1e-6
    t_acc_start = max(0.0, offset_s - 1.0 * k)
    t_acc_end = offset_s + (duration_s + 1.0) * k
    n = int(np.floor((t_acc_end - t_acc_start) * rate_hz)) + 1
    t_acc = t_acc_start + np.arange(n) / rate_hz
    t_k = (t_acc - offset_s) / k

    theta, dtheta, ddtheta = motion.angle_rad(t_k)
    u_t, n_t = arm.frame(theta)                  # rotated forearm axes (N, 3)
    p_along, p_off = SENSOR_ALONG_M, SENSOR_OFF_M
    pos_dir = p_along * u_t + p_off * n_t         # R(theta) p0
    # R(theta + pi/2) p0 = p_along * n_t - p_off * u_t
    tan_dir = p_along * n_t - p_off * u_t
    acc_world = ddtheta[:, None] * tan_dir - (dtheta ** 2)[:, None] * pos_dir
    specific = acc_world + np.array([0.0, G_MS2, 0.0])  # a - g, g = (0, -9.81, 0)

    w = np.cross(arm.direction, arm.perpendicular)  # fixed: the rotation is about it
    w_t = np.repeat(w[None, :], theta.size, axis=0)
    # components in the forearm frame (u_t, n_t, w)
    f_arm = np.stack([np.sum(specific * u_t, axis=1), np.sum(specific * n_t, axis=1),
                      np.sum(specific * w_t, axis=1)], axis=1)
    quat = rng.normal(size=4)
    # uniform random
    orient = spatial_transform.Rotation.from_quat(quat / np.linalg.norm(quat)).as_matrix()
    phi, dphi = _roll(t_k, gyro)
    # sensor axes in the forearm frame: the fixed mounting turned by the roll about u
    c, s = np.cos(phi), np.sin(phi)
    roll = np.zeros((phi.size, 3, 3))
    roll[:, 0, 0] = 1.0
    roll[:, 1, 1], roll[:, 1, 2], roll[:, 2, 1], roll[:, 2, 2] = c, -s, s, c
    mount = roll @ orient                         # (N, 3, 3)
    f_sensor = np.einsum("ni,nij->nj", f_arm, mount)  # = mount.T @ f_arm per row
    bias = rng.normal(0.0, bias_g, 3)
    accel_g = f_sensor / G_MS2 + bias + rng.normal(0.0, noise_g, f_sensor.shape)
    gyro_rad_s = gyro_bias = None
    if gyro is not None:
        g_rng = gyro_rng if gyro_rng is not None else np.random.default_rng(0)
        # angular velocity in the forearm frame (u, n, w): roll about u, the elbow about w
        w_arm = np.column_stack([dphi, np.zeros_like(dtheta), dtheta])
        gyro_bias = g_rng.normal(0.0, gyro.bias_rad_s, 3)
        gyro_rad_s = (np.einsum("ni,nij->nj", w_arm, mount) + gyro_bias
                      + g_rng.normal(0.0, gyro.noise_rad_s, w_arm.shape))
    if bias_drift_g_per_min > 0:  # drawn after the noise: the other draws stay as they were
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        accel_g += (bias_drift_g_per_min / 60.0) * (t_acc - t_acc[0])[:, None] * direction
    return SimulatedAccel(times_s=t_acc, accel_g=accel_g, kinect_times_s=t_k,
                          orientation=orient, bias_g=bias, gyro_rad_s=gyro_rad_s,
                          gyro_bias_rad_s=gyro_bias)


def write_accel_csv(path: Path, acc: SimulatedAccel) -> None:
    """``time,x,y,z``: time in s on the accelerometer clock, axes in g; with a gyroscope
    also ``gx,gy,gz`` in rad/s (the manifest's ``gyroscope_units``)."""
    columns = [acc.times_s[:, None], acc.accel_g]
    header = "time,x,y,z"
    if acc.gyro_rad_s is not None:
        columns.append(acc.gyro_rad_s)
        header += ",gx,gy,gz"
    data = np.hstack(columns)
    np.savetxt(path, data, delimiter=",", header=header, comments="",
               fmt=["%.6f"] * data.shape[1])
