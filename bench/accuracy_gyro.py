"""Gravity leakage with and without the gyroscope, on the phantom's simulated wrist IMU.

The phantom's IMU (``app/analysis/phantom/_accel.py``: accelerometer and gyroscope on
the dorsal forearm near the wrist, the forearm turning about the elbow, a constant bias
and white noise on both, 200 Hz) records a 6 mm peak-to-peak tremor for 30 s (no
voluntary shake), with a slow roll of the forearm about its long axis (a posture drift
that turns the sensor, and gravity in its frame, without moving the wrist) of 0 to 30°.
The accelerometer chain (:func:`app.analysis.accelerometer.accelerometer_displacement_mm`)
runs twice on each record: gravity as one constant vector, and gravity followed by the
gyroscope. Both are measured along the forearm normal in the sensor axes (what the
report measures along in a session) and along the principal axis (a record analysed
alone). The figure is the amplitude error of the tremor's fundamental (a least-squares
sine at the true frequency over the trimmed record) against the truth: the wrist's own
displacement through the same 1-10 Hz band-pass.

Both runs share the chain's other errors, e.g. the trapezoid double integration's gain
at 200 Hz, ``((pi f / fs) / tan(pi f / fs))^2``: -0.15 % at 3 Hz, -1.1 % at 8 Hz; and
the principal axis takes the sensor's whole motion, 1.0067 times the wrist's (the
sensor sits 3 cm off the forearm axis).

Nothing here is tuned: the gravity low-pass is the constant estimate's 0.5 Hz (chosen
for the 1 Hz band edge), and the gyroscope's bias removal is the record's mean rate
(``app/analysis/accelerometer.py``); the phantom's gyroscope bias (0.01 rad/s std per
axis) and noise (0.002 rad/s) are typical MEMS figures, not fitted.

Run: ``OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/accuracy_gyro.py``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.analysis.accelerometer import accelerometer_displacement_mm  # noqa: E402
from app.analysis.filters import bandpass  # noqa: E402
from app.analysis.phantom import SimulationParams  # noqa: E402
from app.analysis.phantom._accel import simulate_accel  # noqa: E402
from app.analysis.phantom._simulate import _gyro, build_scene  # noqa: E402
from app.analysis.recording import AccelRecording  # noqa: E402

G = 9.80665
FREQS_HZ = (3.0, 4.0, 5.0, 6.0, 8.0)
ROLLS_DEG = (0.0, 10.0, 20.0, 30.0)
SEEDS = (1, 2, 3)
PEAK_TO_PEAK_MM = 6.0


def _fundamental_pp(t: np.ndarray, x: np.ndarray, f: float) -> float:
    a = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    c = np.linalg.lstsq(a, x, rcond=None)[0]
    return float(2 * np.hypot(c[0], c[1]))


def errors(freq_hz: float, roll_deg: float, seed: int) -> dict[str, float]:
    """Relative amplitude errors of the four runs on one simulated record."""
    params = SimulationParams(freq_hz=freq_hz, peak_to_peak_mm=PEAK_TO_PEAK_MM, seconds=30.0,
                              shake_s=0.0, posture_roll_deg=roll_deg, seed=seed)
    scene = build_scene(params)
    sim = simulate_accel(scene.motion, scene.arm, duration_s=params.seconds, rate_hz=200.0,
                         offset_s=params.accel_offset_s, drift_ppm=0.0,
                         bias_g=params.accel_bias_g, noise_g=params.accel_noise_g,
                         rng=scene.rng["accel"], gyro=_gyro(params), gyro_rng=scene.rng["gyro"])
    rec = AccelRecording(sim.times_s, sim.accel_g * G, "phantom", gyro_times_s=sim.times_s,
                         gyro_rad_s=sim.gyro_rad_s)
    truth = bandpass(scene.motion.displacement_m(sim.kinect_times_s) * 1e3, 200.0, (1.0, 10.0), 4)
    out = {}
    for axis_name, axis in (("normal", sim.orientation[1]), ("principal", None)):
        for gyro in (False, True):
            d = accelerometer_displacement_mm(rec, axis=axis, use_gyroscope=gyro)
            ref = np.interp(d.time_s, sim.times_s, truth)
            out[f"{axis_name}_{'gyro' if gyro else 'const'}"] = (
                _fundamental_pp(d.time_s, d.displacement_mm, freq_hz)
                / _fundamental_pp(d.time_s, ref, freq_hz) - 1.0)
    return out


def main() -> None:
    t0 = time.perf_counter()
    keys = ("normal_const", "normal_gyro", "principal_const", "principal_gyro")
    print("| roll ° | f Hz | normal, constant g | normal, gyroscope | principal, constant g "
          "| principal, gyroscope |")
    print("|---:|---:|---:|---:|---:|---:|")
    worst = {k: 0.0 for k in keys}
    for roll in ROLLS_DEG:
        for f in FREQS_HZ:
            runs = [errors(f, roll, s) for s in SEEDS]
            cells = []
            for k in keys:
                vals = np.array([r[k] for r in runs]) * 100
                worst[k] = max(worst[k], float(np.abs(vals).max()))
                cells.append(f"{vals.mean():+.2f} ({np.abs(vals).max():.2f})")
            print(f"| {roll:.0f} | {f:.0f} | " + " | ".join(cells) + " |")
    print("\ncells: mean error % over seeds " + ", ".join(map(str, SEEDS))
          + " (largest |error| %)")
    print("largest |error| %: " + ", ".join(f"{k} {v:.2f}" for k, v in worst.items()))
    print(f"{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
