"""Camera + IMU fusion against camera-only (POFF) and IMU-only (accelerometer) on the
phantom: frequency error and peak-to-peak relative error against the phantom's truth.

Each condition is one phantom session (``tremor simulate``'s
:func:`~app.analysis.phantom.simulate_bundle` with its defaults: 1920x1080 MJPEG, 20 s,
the 3 s shake at the start for the clock alignment) analysed by
:func:`app.analysis.analyze.analyze_bundle` with default parameters; every method's
summary (the median over its usable windows) is compared with the truth
(``frequency_hz``, ``peak_to_peak_mm``).

The phantom's IMU differs from the filter's model where the phantom allows it: a
per-axis constant bias (0.02 g rms) plus a linear bias drift (``--bias-drift-g-per-min``,
a warming sensor; the filter models a random walk), white noise
(``--imu-noise-g`` rms per axis), a random orientation on the forearm (the axis comes
from the alignment's rotation, not from the truth), a 40 ppm clock drift and a 2.37 s
clock offset (both found by the alignment). The phantom cannot make the noise coloured,
the sensor non-rigid on the skin, or give a gyroscope (``AccelRecording.gyro_rad_s`` is
``None`` for its CSV), so the gyroscope path is not measured here.

Default grid: peak-to-peak 0.5, 1, 2, 4, 8, 15 mm at 3 m and 0.5, 2, 8 mm at 2 and 4 m,
5 Hz (12 sessions); ``--full``: every amplitude at 2, 3 and 4 m, at 5 Hz and 3 Hz
(36 sessions).

Run: ``nice -n 10 .venv/bin/python bench/fusion.py [--full] [--imu-noise-g 0.005]``.
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from app.analysis.analyze import analyze_bundle
from app.analysis.phantom import SimulationParams, simulate_bundle
from app.analysis.report import Report

AMPLITUDES_MM = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0)
DISTANCES_M = (2.0, 3.0, 4.0)
COMPARED = ("poff", "accelerometer", "fusion")


def default_grid() -> list[tuple[float, float, float]]:
    """(frequency Hz, distance m, peak-to-peak mm) of the default run."""
    grid = [(5.0, 3.0, a) for a in AMPLITUDES_MM]
    grid += [(5.0, d, a) for d in (2.0, 4.0) for a in (0.5, 2.0, 8.0)]
    return sorted(grid, key=lambda c: (c[0], c[1], c[2]))


def full_grid() -> list[tuple[float, float, float]]:
    return [(f, d, a) for f in (5.0, 3.0) for d in DISTANCES_M for a in AMPLITUDES_MM]


def _errors(report: Report, method: str, f_true: float, pp_true: float) -> dict:
    result = getattr(report.methods, method)
    if result is None:
        return {"verdict": "absent", "f_err": math.nan, "pp_rel": math.nan}
    s = result.summary
    f_err = math.nan if s.dominant_frequency_hz is None else s.dominant_frequency_hz - f_true
    pp_rel = math.nan if s.peak_to_peak_mm is None else s.peak_to_peak_mm / pp_true - 1.0
    return {"verdict": s.verdict, "f_err": f_err, "pp_rel": pp_rel,
            "n": f"{s.n_windows}/{s.n_windows_total}"}


def run(grid, imu_noise_g: float, bias_drift_g_per_min: float, seed: int) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-fusion-") as tmp:
        for k, (f_hz, d_m, pp_mm) in enumerate(grid):
            out = Path(tmp) / f"s{k}"
            params = SimulationParams(freq_hz=f_hz, peak_to_peak_mm=pp_mm, distance_m=d_m,
                                      seed=seed + k, accel_noise_g=imu_noise_g,
                                      accel_bias_drift_g_per_min=bias_drift_g_per_min)
            sim = simulate_bundle(out, params)
            t0 = time.perf_counter()
            report = analyze_bundle(sim.bundle_dir)
            elapsed = time.perf_counter() - t0
            row = {"freq_hz": f_hz, "distance_m": d_m, "pp_mm": pp_mm, "analyse_s": elapsed,
                   "fusion_s": report.timings_s.get("fusion", math.nan)}
            for m in COMPARED:
                row[m] = _errors(report, m, f_hz, pp_mm)
            rows.append(row)
            print(_row_line(row), flush=True)
    return rows


def _f(x: float, fmt: str) -> str:
    return "-" if not math.isfinite(x) else format(x, fmt)


def _row_line(r: dict) -> str:
    cells = [f"{r['freq_hz']:g}", f"{r['distance_m']:g}", f"{r['pp_mm']:g}"]
    for m in COMPARED:
        e = r[m]
        cells += [e["verdict"], _f(e["f_err"], "+.2f"), _f(100 * e["pp_rel"], "+.1f")]
    cells.append(_f(r["fusion_s"], ".2f"))
    return "| " + " | ".join(cells) + " |"


def _mae(values: list[float]) -> tuple[float, int]:
    v = [abs(x) for x in values if math.isfinite(x)]
    return (float(np.mean(v)) if v else math.nan), len(v)


def summary_lines(rows: list[dict]) -> list[str]:
    lines = ["| subset | method | frequency MAE Hz | peak-to-peak MAE % | tremor verdicts |",
             "|---|---|---:|---:|---:|"]
    subsets = [("all", rows)]
    subsets += [(f"{d:g} m", [r for r in rows if r["distance_m"] == d])
                for d in sorted({r["distance_m"] for r in rows})]
    subsets += [("≤ 1 mm", [r for r in rows if r["pp_mm"] <= 1.0]),
                ("≥ 4 mm", [r for r in rows if r["pp_mm"] >= 4.0])]
    for name, sub in subsets:
        if not sub:
            continue
        for m in COMPARED:
            f_mae, n_f = _mae([r[m]["f_err"] for r in sub])
            pp_mae, _ = _mae([r[m]["pp_rel"] for r in sub])
            n_tremor = sum(r[m]["verdict"] == "tremor" for r in sub)
            lines.append(f"| {name} | {m} | {_f(f_mae, '.3f')} | {_f(100 * pp_mae, '.1f')} "
                         f"| {n_tremor}/{len(sub)} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="every amplitude, distance, 3 and 5 Hz")
    ap.add_argument("--imu-noise-g", type=float, default=0.005,
                    help="phantom accelerometer white noise, g rms per axis (default 0.005)")
    ap.add_argument("--bias-drift-g-per-min", type=float, default=0.01,
                    help="phantom accelerometer linear bias drift, g/min (default 0.01)")
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args()
    grid = full_grid() if args.full else default_grid()
    print(f"IMU noise {args.imu_noise_g:g} g rms, bias drift {args.bias_drift_g_per_min:g} g/min, "
          f"{len(grid)} sessions")
    head = ["f Hz", "distance m", "p-p mm"]
    for m in COMPARED:
        head += [f"{m} verdict", f"{m} Δf Hz", f"{m} p-p err %"]
    head.append("fusion s")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    t0 = time.perf_counter()
    rows = run(grid, args.imu_noise_g, args.bias_drift_g_per_min, args.seed)
    print()
    print("\n".join(summary_lines(rows)))
    print(f"\n{len(rows)} sessions in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
