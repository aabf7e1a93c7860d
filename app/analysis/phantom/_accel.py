"""Simulated Slam Stick-like accelerometer on the dorsal forearm near the wrist.

Measures specific force (true acceleration minus gravity) in its own frame, which is
rigid with the forearm at a random fixed orientation; adds a constant per-axis bias
and white noise, and optionally a bias drifting linearly in time (``bias_drift_g_per_min``
in a random direction); samples at ``accel_rate_hz`` on its own clock::

    t_acc = accel_offset_s + t_kinect * (1 + accel_drift_ppm * 1e-6)

The acceleration comes from the analytic derivatives of the forearm angle:
``r = E + R(theta) p0`` gives ``r'' = theta'' R(theta + pi/2) p0 - theta'^2 R(theta) p0``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from app.analysis.phantom._geometry import ArmGeometry
from app.analysis.phantom._motion import WristMotion
from app.analysis.phantom._params import FOREARM_LENGTH_M

G_MS2 = 9.80665
# At the wrist, on its dorsal surface 3 cm off the forearm axis: rotating about the
# elbow, the sensor then moves perpendicular to the forearm exactly as the wrist does
# (its total displacement is sqrt(L^2 + 0.03^2) / L = 1.0067 times the wrist's, tilted
# 6.6 degrees towards the forearm axis), so its amplitude is the wrist's ground truth.
SENSOR_ALONG_M = FOREARM_LENGTH_M
SENSOR_OFF_M = 0.03


@dataclass(frozen=True)
class SimulatedAccel:
    times_s: np.ndarray        # accelerometer clock
    accel_g: np.ndarray        # (N, 3) sensor frame, g
    kinect_times_s: np.ndarray  # the same instants on the Kinect time base
    orientation: np.ndarray    # 3x3: sensor axes in the forearm frame (u, n, w) (columns)
    bias_g: np.ndarray


def simulate_accel(motion: WristMotion, arm: ArmGeometry, *, duration_s: float, rate_hz: float,
                   offset_s: float, drift_ppm: float, bias_g: float, noise_g: float,
                   rng: np.random.Generator, bias_drift_g_per_min: float = 0.0
                   ) -> SimulatedAccel:
    """Accelerometer samples covering the whole video and 1 s more on each side (when
    the offset allows: the file's own clock starts at 0)."""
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
    orient = Rotation.from_quat(quat / np.linalg.norm(quat)).as_matrix()  # uniform random
    f_sensor = f_arm @ orient                     # = orient.T @ f_arm per row
    bias = rng.normal(0.0, bias_g, 3)
    accel_g = f_sensor / G_MS2 + bias + rng.normal(0.0, noise_g, f_sensor.shape)
    if bias_drift_g_per_min > 0:  # drawn after the noise: the other draws stay as they were
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        accel_g += (bias_drift_g_per_min / 60.0) * (t_acc - t_acc[0])[:, None] * direction
    return SimulatedAccel(times_s=t_acc, accel_g=accel_g, kinect_times_s=t_k,
                          orientation=orient, bias_g=bias)


def write_accel_csv(path: Path, acc: SimulatedAccel) -> None:
    """``time,x,y,z``: time in s on the accelerometer clock, axes in g."""
    data = np.column_stack([acc.times_s, acc.accel_g])
    np.savetxt(path, data, delimiter=",", header="time,x,y,z", comments="",
               fmt=["%.6f", "%.6f", "%.6f", "%.6f"])
