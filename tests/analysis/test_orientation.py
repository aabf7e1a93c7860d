"""The gyroscope's orientation and the gravity it follows, against closed-form rotations."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.analysis.errors import InvalidSignal
from app.analysis.orientation import gravity_in_sensor_frame, integrate_rotation

FS_HZ = 200.0
G = 9.80665


def _angle_between(a: Rotation, b: Rotation) -> np.ndarray:
    return (a.inv() * b).magnitude()


def test_constant_rate_is_exact():
    t = np.arange(6000) / FS_HZ
    rate = np.array([0.3, -0.2, 0.5])
    got = integrate_rotation(np.tile(rate, (t.size, 1)), FS_HZ)
    expected = Rotation.from_rotvec(np.outer(t, rate))
    assert _angle_between(got, expected).max() < 1e-10


def test_oscillation_about_a_fixed_axis():
    """theta(t) = A sin(2 pi f t) about a fixed axis: R(t) = exp(theta(t) k)."""
    t = np.arange(4000) / FS_HZ
    k = np.array([1.0, 2.0, -2.0]) / 3.0
    amp, f = 0.3, 5.0
    theta = amp * np.sin(2 * np.pi * f * t)
    dtheta = amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    got = integrate_rotation(np.outer(dtheta, k), FS_HZ)
    expected = Rotation.from_rotvec(np.outer(theta, k))
    # trapezoid rate over 5 ms steps: error ~ A (2 pi f dt)^2 / 12 per period, not growing
    assert _angle_between(got, expected).max() < 2e-3


def test_two_non_commuting_turns():
    """R(t) = Rz(a t) Rx(c t): body rate (c, a sin(c t), a cos(c t)), which changes axis."""
    t = np.arange(2000) / FS_HZ
    a, c = 0.8, 1.7
    rate = np.column_stack([np.full_like(t, c), a * np.sin(c * t), a * np.cos(c * t)])
    got = integrate_rotation(rate, FS_HZ)
    expected = (Rotation.from_euler("z", a * t[:, None])
                * Rotation.from_euler("x", c * t[:, None]))
    assert _angle_between(got, expected).max() < 1e-4
    # the naive sum of the rates (a fixed axis) is wrong by far more
    naive = Rotation.from_rotvec(np.cumsum(rate, axis=0) / FS_HZ)
    assert _angle_between(naive, expected).max() > 0.5


def _pose(t: np.ndarray) -> Rotation:
    """World from sensor: a slow posture drift (0.4 rad at 0.1 Hz about z, 0.2 rad at
    0.07 Hz about x) and a 5 Hz rocking of 0.05 rad about y."""
    slow = Rotation.from_euler("zx", np.column_stack([0.4 * np.sin(2 * np.pi * 0.1 * t),
                                                      0.2 * np.sin(2 * np.pi * 0.07 * t)]))
    return slow * Rotation.from_euler("y", 0.05 * np.sin(2 * np.pi * 5.0 * t)[:, None])


def _turning_sensor(n: int = 6000):
    """The sensor of :func:`_pose` with a 5 Hz linear acceleration of 2 m/s² in the world;
    gravity reaction up (+z) in the world frame, which is the sensor's at t = 0."""
    t = np.arange(n) / FS_HZ
    world_from_sensor = _pose(t)
    dt = 1e-5  # the body rate by a central difference of the closed-form orientation
    rate = (_pose(t - dt).inv() * _pose(t + dt)).as_rotvec() / (2 * dt)
    up_world = np.tile([0.0, 0.0, G], (n, 1))
    linear_world = np.column_stack([2.0 * np.sin(2 * np.pi * 5.0 * t), 0 * t, 0 * t])
    accel = world_from_sensor.inv().apply(up_world + linear_world)
    gravity_sensor = world_from_sensor.inv().apply(up_world)
    return t, accel, rate, gravity_sensor, world_from_sensor


def test_gravity_follows_the_turning_sensor():
    t, accel, rate, gravity_true, world_from_sensor = _turning_sensor()
    gravity, orientation = gravity_in_sensor_frame(accel, rate, FS_HZ)
    inner = slice(400, -400)  # the low-pass's edges
    err = np.linalg.norm(gravity - gravity_true, axis=1)[inner]
    assert err.max() < 0.05  # m/s²
    assert _angle_between(orientation, world_from_sensor).max() < 5e-4
    # one constant vector (the mean reading) is wrong by the turning: 2 m/s² and more
    constant = np.linalg.norm(accel.mean(axis=0) - gravity_true, axis=1)[inner]
    assert constant.max() > 40 * err.max()
    # the dynamic acceleration left is the 5 Hz linear one, rotated into the sensor
    dynamic_world = world_from_sensor.apply(accel - gravity)[inner]
    assert np.abs(dynamic_world[:, 0] - 2.0 * np.sin(2 * np.pi * 5.0 * t[inner])).max() < 0.05


def test_gravity_survives_a_gyroscope_bias():
    """A 0.5 deg/s bias turns the integrated frame by 15 degrees in 30 s; the low-pass in the
    de-rotated frame follows that slow turn, so gravity stays right."""
    t, accel, rate, gravity_true, _ = _turning_sensor()
    biased = rate + np.radians([0.5, -0.5, 0.3])
    gravity, _ = gravity_in_sensor_frame(accel, biased, FS_HZ)
    err = np.linalg.norm(gravity - gravity_true, axis=1)[400:-400]
    assert err.max() < 0.1


@pytest.mark.parametrize("rate, fs, match", [
    (np.zeros((10, 2)), FS_HZ, "N x 3"),
    (np.full((10, 3), np.nan), FS_HZ, "NaN"),
    (np.zeros((10, 3)), 0.0, "sample rate must be positive"),
])
def test_integrate_rotation_refuses(rate, fs, match):
    with pytest.raises(InvalidSignal, match=match):
        integrate_rotation(rate, fs)


def test_gravity_refuses_mismatched_shapes_and_cutoff():
    with pytest.raises(InvalidSignal, match="differ in shape"):
        gravity_in_sensor_frame(np.zeros((20, 3)), np.zeros((21, 3)), FS_HZ)
    with pytest.raises(InvalidSignal, match="cut-off must be"):
        gravity_in_sensor_frame(np.zeros((20, 3)), np.zeros((20, 3)), FS_HZ, cutoff_hz=150.0)
