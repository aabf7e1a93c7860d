"""Fusion on a wrong clock: the camera + IMU filter (:func:`app.analysis.fusion.fuse_axis`)
with the camera's samples placed 0-70 ms off on the IMU's clock, and its innovation test
(:func:`app.analysis.fusion.nis_check`).

    OMP_NUM_THREADS=1 nice .venv/bin/python bench/fusion_clock.py [--seeds 4]

Windows as the analysis fuses them: 4 s of a forearm (0.3 m) whose wrist moves by a
tremor; the accelerometer along the axis at 200 Hz reads the wrist's acceleration, a
bias of 0.2 m/s² drifting by 0.01 g/min, and white noise (0.005 g, the phantom's
default sensor, or 0.03 g, a poorly coupled one); the camera at 30 Hz reads the
displacement with white noise (0.1 mm, POFF's floor on a well-lit forearm at 3 m, or
0.3 mm), and its sample stamped ``t`` shows the wrist at ``t - clock error``. The filter
is told the noise figures and the alignment's own error :data:`~app.analysis.fusion.
CLOCK_SIGMA_S`, as the analysis tells it.

Per clock error: windows fused, windows refused by the innovation test, and among the
fused ones the worst change of the fused tremor amplitude (the band-passed RMS over the
window's middle 2 s) against the same window fused on the true clock, and the worst
error against the truth. Goal (issue 20): every window within 5 % or refused with a
reason.

``--video N`` adds the row the filter's own model cannot flatter: N rendered phantom
sessions (:data:`VIDEO_CONDITIONS`, 640x360 MJPEG, 14 s, the default shake; no
gyroscope, as the Slam Stick recordings have none) analysed as a session is (POFF's
windows and their noise floors, the accelerometer aligned on the shake), the fusion of
the session analysis (``methods/fusion.py``) run with the aligned offset moved by each
clock error. The accelerometer is the phantom's noise-free one plus a real sensor's
noise: the at-rest recordings of ``../shared/samples/slamstick`` (:data:`SLAMSTICK`,
read by the project's reader, resampled to 200 Hz, each axis's mean removed) on their
quiet axes (:func:`rest_noise_g`); axis ``i`` of the phantom takes the quiet axes'
concatenation from ``i`` x 8 s on, circularly. Per clock error: the sessions' windows,
those refused (by the innovation test or otherwise, with the reason's first words) and,
among the fused, the worst change of the window's amplitude (as above) against the same
window fused at the aligned offset.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.analysis.filters import bandpass  # noqa: E402
from app.analysis.fusion import CLOCK_SIGMA_S, FusionNoise, fuse_axis, nis_check  # noqa: E402

G = 9.80665
BAND = (1.0, 10.0)
CLOCK_ERRORS_MS = (0.0, 2.0, 5.0, 10.0, 20.0, 33.0, 50.0, 70.0)
#: (tremor Hz, peak-to-peak mm, IMU noise g, camera noise mm)
CONDITIONS = [(f, pp, g, c) for f in (3.0, 5.0, 8.0) for pp in (1.0, 4.0)
              for g, c in ((0.005, 0.1), (0.03, 0.3))]


def window(seed: int, clock_s: float, f_hz: float, pp_mm: float, imu_g: float, cam_mm: float):
    rng = np.random.default_rng(seed)
    ti = np.arange(0.0, 4.0, 1 / 200.0)
    tc = np.arange(0.0, 3.99, 1 / 30.0) + 0.004
    w, phase, amp = 2 * np.pi * f_hz, rng.uniform(0, 2 * np.pi), 0.5e-3 * pp_mm

    def x(t):
        return amp * np.sin(w * t + phase)

    accel = (-w * w * x(ti) + 0.2 + 0.01 * G / 60.0 * ti
             + rng.normal(0.0, imu_g * G, ti.size))
    camera = x(tc - clock_s) + rng.normal(0.0, cam_mm * 1e-3, tc.size)
    return ti, accel, tc, camera, x


SHARED = Path(__file__).resolve().parents[2] / "shared"
SLAMSTICK = ("SSX70065.IDE", "SSX66115.IDE")
#: An axis is at rest when its whole record's rms (200 Hz, mean removed) stays below this,
#: g: the recordings' bench vibration (about 100 Hz) puts 0.03-3 g on the others, while
#: the quiet axes read 0.004-0.01 g (first principles: a sensor's own noise is mg-level).
REST_MAX_RMS_G = 0.01
#: (tremor Hz, peak-to-peak mm, elbow distance m, seed) of the rendered sessions.
VIDEO_CONDITIONS = ((5.0, 2.0, 2.5, 11), (4.0, 4.0, 2.0, 12), (8.0, 1.0, 3.0, 13),
                    (6.0, 6.0, 3.5, 14), (5.5, 1.0, 2.0, 15), (7.0, 3.0, 3.0, 16))


def rest_noise_g(rate_hz: float = 200.0) -> np.ndarray:
    """The quiet axes of the at-rest Slam Stick recordings, g at ``rate_hz``, mean
    removed, concatenated (1-D)."""
    from app.analysis.accelerometer import resample_accel
    from app.analysis.io.accel import read_ide

    parts = []
    for name in SLAMSTICK:
        _, a = resample_accel(read_ide(SHARED / "samples" / "slamstick" / name), rate_hz)
        a = (a - a.mean(axis=0)) / G
        parts += [a[:, i] for i in range(3) if float(np.std(a[:, i])) < REST_MAX_RMS_G]
    return np.concatenate(parts)


def video_session(tmp: Path, cond: tuple, noise_g: np.ndarray) -> dict[float, list]:
    """One rendered session's windows per clock error: ``(amplitude or None, reason)``."""
    import dataclasses

    from app.analysis.io.bundle import open_bundle
    from app.analysis.limb import limb_at_frames
    from app.analysis.methods import fusion, in_run_order
    from app.analysis.methods.context import SessionContext, window_facts
    from app.analysis.phantom import SimulationParams, simulate_bundle
    from app.analysis.report import AnalysisParameters
    from app.analysis.windows import plan_windows

    f_hz, pp, dist, seed = cond
    sim = simulate_bundle(tmp / f"s{seed}", SimulationParams(
        seconds=14.0, width=640, height=360, freq_hz=f_hz, peak_to_peak_mm=pp,
        distance_m=dist, seed=seed, accel_noise_g=0.0, gyroscope=False))
    out: dict[float, list] = {e: [] for e in CLOCK_ERRORS_MS}
    with open_bundle(sim.bundle_dir) as rec:
        acc = rec.accelerometer
        assert acc is not None
        n = acc.times_s.size
        noisy = acc.accel_ms2 + G * np.stack(
            [np.take(noise_g, np.arange(n) + int(8.0 * 200.0) * i, mode="wrap")
             for i in range(3)], axis=1)
        rec = dataclasses.replace(rec, accelerometer=dataclasses.replace(acc, accel_ms2=noisy))
        params = AnalysisParameters()
        limb = limb_at_frames(rec)
        windows = tuple(window_facts(limb, plan_windows(limb.times_s, params.window_s,
                                                        params.hop_s), params.max_travel_mm))
        runs: dict = {}
        for method in in_run_order():
            if method.name == fusion.NAME:
                break
            ctx = SessionContext(rec, limb, windows, params, runs=dict(runs))
            if method.applies is None or method.applies(ctx):
                runs[method.name] = method.run(ctx)
        aligned = runs["accelerometer"].alignment if "accelerometer" in runs else None
        if aligned is None:
            return {e: [(None, "no alignment")] for e in CLOCK_ERRORS_MS}
        for err_ms in CLOCK_ERRORS_MS:
            moved = dataclasses.replace(runs["accelerometer"], alignment=aligned.model_copy(
                update={"offset_s": aligned.offset_s + 1e-3 * err_ms}))
            ctx = SessionContext(rec, limb, windows, params,
                                 runs={**runs, "accelerometer": moved})
            for o in fusion.run(ctx).windows:
                if o.signal is not None:
                    t = o.signal.times_s - o.signal.times_s[0]
                    out[err_ms].append((_rms(t, o.signal.displacement_mm), None))
                elif o.error is not None:  # a window not stationary has neither
                    out[err_ms].append((None, o.error))
    return out


def video_table(n_sessions: int) -> None:
    import tempfile
    from collections import Counter

    noise = rest_noise_g()
    print(f"rendered sessions: {n_sessions}; rest noise {noise.size / 200.0:.1f} s, "
          f"rms {np.std(noise):.4f} g")
    per = {e: [] for e in CLOCK_ERRORS_MS}
    with tempfile.TemporaryDirectory(prefix="bench_fusion_clock_") as tmp:
        for cond in VIDEO_CONDITIONS[:n_sessions]:
            rows = video_session(Path(tmp), cond, noise)
            base = rows[0.0]
            for e in CLOCK_ERRORS_MS:
                per[e] += [(r, b[0]) for r, b in zip(rows[e], base, strict=True)]
            print(cond, {e: sum(r[0] is not None for r in rows[e]) for e in CLOCK_ERRORS_MS},
                  flush=True)
    print("| clock error ms | windows | refused | fused | fused > 5 % off the aligned-clock "
          "fusion | worst change % | reasons (first words) |")
    print("|---:|---:|---:|---:|---:|---:|---|")
    for e, items in per.items():
        fused = [(r[0], b) for r, b in items if r[0] is not None]
        changes = [abs(a / b - 1.0) for a, b in fused if b is not None and b > 0]
        why = Counter(" ".join(str(r[1]).split()[:9]) for r, _ in items if r[0] is None)
        print(f"| {e:g} | {len(items)} | {len(items) - len(fused)} | {len(fused)} | "
              f"{sum(c > 0.05 for c in changes)} | "
              f"{100 * max(changes, default=0.0):.1f} | "
              f"{'; '.join(f'{k} ({v})' for k, v in why.most_common(3))} |")


def _rms(t, x):
    keep = (t > 1.0) & (t < 3.0)
    return float(np.std(bandpass(x, 30.0, BAND)[keep]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--video", type=int, default=0,
                    help="also this many rendered phantom sessions with real sensor noise")
    ap.add_argument("--video-only", action="store_true")
    args = ap.parse_args(argv)
    if args.video:
        video_table(args.video)
    if args.video_only:
        return 0
    stats = {e: {"n": 0, "refused": 0, "worst_clock": 0.0, "worst_truth": 0.0, "over": 0}
             for e in CLOCK_ERRORS_MS}
    for c, (f_hz, pp, imu_g, cam_mm) in enumerate(CONDITIONS):
        for seed in range(args.seeds):
            base = math.nan
            for err_ms in CLOCK_ERRORS_MS:
                ti, accel, tc, camera, x = window(100 * c + seed, err_ms * 1e-3, f_hz, pp,
                                                  imu_g, cam_mm)
                noise = FusionNoise(imu_g * G, cam_mm * 1e-3, clock_sigma_s=CLOCK_SIGMA_S)
                track = fuse_axis(ti, accel, tc, camera, noise, 0.3,
                                  leak_prior_ms2_per_rad=(0.0, 1.7))
                amp = _rms(tc, track.displacement_m)
                if err_ms == 0.0:
                    base = amp
                s = stats[err_ms]
                s["n"] += 1
                if nis_check(track) is not None:
                    s["refused"] += 1
                    continue
                d_clock = abs(amp / base - 1.0)
                s["worst_clock"] = max(s["worst_clock"], d_clock)
                s["worst_truth"] = max(s["worst_truth"], abs(amp / _rms(tc, x(tc)) - 1.0))
                s["over"] += d_clock > 0.05
    print(f"{len(CONDITIONS)} conditions x {args.seeds} seeds per clock error")
    print("| clock error ms | windows | refused | fused | fused > 5 % off the true-clock "
          "fusion | worst change % | worst vs truth % |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for err_ms, s in stats.items():
        fused = s["n"] - s["refused"]
        print(f"| {err_ms:g} | {s['n']} | {s['refused']} | {fused} | {s['over']} | "
              f"{100 * s['worst_clock']:.1f} | {100 * s['worst_truth']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
