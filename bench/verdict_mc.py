"""Monte Carlo of the verdict itself: per-window false alarm, detection at the reported
limit, and P(no_tremor | no tremor) against the record's length.

    OMP_NUM_THREADS=1 nice .venv/bin/python bench/verdict_mc.py            # docs/benchmarks.md
    OMP_NUM_THREADS=1 nice .venv/bin/python bench/verdict_mc.py --quick    # a smaller run

Two kinds of record, each through the chain that reads it:

* **Synthetic** stationary Gaussian noise of density ∝ f^-alpha (white, f^-2, f^-4:
  optical flow, a skeleton's random walk, twice-integrated acceleration) at 30 Hz (the
  Kinect) and at 200 Hz (the accelerometer chain's rate), cut into POFF's windows (4 s
  every 2 s, each band-passed 1-10 Hz, 1 s trimmed at each end: 2 s analysed,
  consecutive stretches independent).
* **Recorded sensor noise at rest** (``bench/sensor_rest.py``): the at-rest stretches of
  the Slam Stick files SSX66115 (Slam Stick X) and SSX70065 (Slam Stick C), resampled to
  200 Hz and bootstrapped in 0.5 s blocks into records of any length, read by the
  accelerometer chain (gravity, tremor axis, double integration, one band-pass over the
  record: :func:`app.analysis.accelerometer.accelerometer_displacement_mm`), cut into its
  windows. A sensor on a bench, not a still arm: no physiological micro-motion or sway.

Every window is tested by :func:`app.analysis.detection.detect_tone`, the test every
method runs (the per-window and no-tremor parts run the same scan batched, checked equal
to it on every run); the session verdict is :func:`app.analysis.verdict.method_verdict`
over the windows (as :func:`app.analysis.quality.window_quality` reports them).

1. **Per-window false alarm**, goal 4-6 %. The threshold is the 5 % point of the test
   simulated on band-passed white noise, so the white rows are close to an identity
   (they check the batching and the null's draw); the f^-2, f^-4 and recorded rows are
   the test of the calibration.
2. **P(tremor) at the reported limit**: a noise record's session limit for the part of
   the band holding the tone (``detection_limit_by_band``, designed at P = 0.95:
   :data:`app.analysis.verdict.LIMIT_PROBABILITY`), then the same noise plus a sinusoid
   of that peak-to-peak at 3, 5 or 8 Hz (random phase); white noise at 30 Hz, and at
   200 Hz the recorded noise with the tone added to the acceleration along the axis the
   chain measures. Goal: Wilson's 95 % lower bound >= 90 %.
3. **P(no_tremor | no tremor)** for records of 30, 120 and 600 s, goal >= 95 %.

Each rate with its Wilson 95 % interval and n. Nothing here was tuned: the threshold is
the simulated null's 5 % point (white band-passed noise), the limit's 0.95 is set by the
arithmetic in verdict.py, the 1 % session level is the rule's; the recorded noise's
constants are set in sensor_rest.py before any run.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.analysis.accelerometer import (  # noqa: E402
    ACCEL_RATE_HZ,
    accelerometer_displacement_mm,
)
from app.analysis.detection import _grid, _scan, detect_tone, null_distribution  # noqa: E402
from app.analysis.filters import bandpass, trim_edges  # noqa: E402
from app.analysis.quality import window_quality  # noqa: E402
from app.analysis.recording import TRACKED, AccelRecording  # noqa: E402
from app.analysis.report import WindowResult  # noqa: E402
from app.analysis.spectra import resolvable_band_hz  # noqa: E402
from app.analysis.verdict import (  # noqa: E402
    LIMIT_BANDS_HZ,
    SESSION_FALSE_ALARM,
    method_verdict,
    min_detections,
)
from app.research.statistics import wilson_interval  # noqa: E402
from bench.sensor_rest import RestNoise, rest_recording, rest_sources  # noqa: E402

BAND = (1.0, 10.0)
WINDOW_S, HOP_S, TRIM_S = 4.0, 2.0, 1.0
IMU_HZ = ACCEL_RATE_HZ
#: Windows scanned at once (memory: windows x the scan's FFT length).
SCAN_CHUNK = 2000


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson's 95 % interval of ``k / n`` (:func:`app.research.statistics.wilson_interval`);
    NaN without trials."""
    ci = wilson_interval(k, n)
    return (math.nan, math.nan) if ci is None else (ci.low, ci.high)


def coloured(rng: np.random.Generator, n: int, fs: float, alpha: float) -> np.ndarray:
    """``n`` samples of Gaussian noise of density ∝ f^-alpha (white noise shaped on a
    circle at least 4 times longer, one stretch kept)."""
    length = 1 << int(math.ceil(math.log2(4 * n)))
    w = rng.standard_normal(length)
    f = np.fft.rfftfreq(length, 1.0 / fs)
    f[0] = f[1]
    return np.fft.irfft(np.fft.rfft(w) * f ** (-alpha / 2.0), n=length)[:n]


# --------------------------------------------------------------------------- windows
def _starts(n_samples: int, fs: float) -> range:
    n_win, n_hop = int(round(WINDOW_S * fs)), int(round(HOP_S * fs))
    return range(0, n_samples - n_win + 1, n_hop)


def poff_windows(x: np.ndarray, fs: float) -> np.ndarray:
    """POFF's windows of records ``x`` (..., samples): each 4 s window band-passed and
    trimmed, shape (..., windows, analysed samples)."""
    n_win = int(round(WINDOW_S * fs))
    return np.stack([trim_edges(bandpass(x[..., i:i + n_win], fs, BAND), fs, TRIM_S)
                     for i in _starts(x.shape[-1], fs)], axis=-2)


def accel_displacement_mm(acc: AccelRecording) -> tuple[np.ndarray, np.ndarray]:
    """The accelerometer chain's band-passed, trimmed displacement of a record (constant
    gravity, the principal axis) and that axis in the sensor frame."""
    d = accelerometer_displacement_mm(acc, IMU_HZ, band_hz=BAND, trim_s=TRIM_S,
                                      use_gyroscope=False)
    return d.displacement_mm, d.tremor_axis


def accel_windows(displacement_mm: np.ndarray) -> np.ndarray:
    """The accelerometer chain's windows of one band-passed displacement record: 4 s every
    2 s, 1 s trimmed (no second band-pass: ``analyse_window(prefiltered=True)``)."""
    n_win = int(round(WINDOW_S * IMU_HZ))
    return np.stack([trim_edges(displacement_mm[i:i + n_win], IMU_HZ, TRIM_S)
                     for i in _starts(displacement_mm.size, IMU_HZ)])


def scan_windows(y: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Detections at 5 % and at the strict 1 % of analysed windows ``y`` (records,
    windows, samples) by the batched scan :func:`detect_tone` runs one window at a time:
    the same grid, floor fit, peak choice and null threshold, at a fraction of the cost."""
    m, w, n = y.shape
    search = resolvable_band_hz(BAND, n / fs)
    null = null_distribution(n, fs, BAND, 4, search)
    grid = _grid(n, fs, BAND, 4, search)
    flat = y.reshape(m * w, n)
    stat = np.empty(m * w)
    peak = np.empty(m * w, dtype=int)
    for i in range(0, flat.shape[0], SCAN_CHUNK):
        r = _scan(grid, flat[i:i + SCAN_CHUNK])
        stat[i:i + SCAN_CHUNK], peak[i:i + SCAN_CHUNK] = r.statistic, r.peak
    detected = (peak >= 0) & (stat <= null.log_threshold())
    strict = (peak >= 0) & (stat <= null.log_threshold(SESSION_FALSE_ALARM))
    return detected.reshape(m, w), strict.reshape(m, w)


def check_batch(y: np.ndarray, fs: float) -> None:
    """The batched scan decides as :func:`detect_tone` does, on windows ``y`` (records,
    windows, samples)."""
    batched, _ = scan_windows(y, fs)
    search = resolvable_band_hz(BAND, y.shape[-1] / fs)
    single = np.array([[detect_tone(v, fs, search).detected for v in row] for row in y])
    assert np.array_equal(batched, single), (batched, single)


def session(y: np.ndarray, fs: float) -> list[WindowResult]:
    """One record's analysed windows ``y`` (windows, samples) as the chain reports them
    (every gate but the peak passes)."""
    out = []
    search = resolvable_band_hz(BAND, y.shape[-1] / fs)
    for i, v in enumerate(y):
        d = detect_tone(v, fs, search)
        q = window_quality(np.full(4, TRACKED), np.full(4, TRACKED), 0.0, 100.0, detection=d,
                           no_peak=None if d.has_peak else "no peak in the search band")
        out.append(WindowResult(
            start_s=HOP_S * i, duration_s=WINDOW_S,
            dominant_frequency_hz=d.frequency_hz if not q.reasons else None,
            burg_frequency_hz=None, lsq_frequency_hz=None, peak_to_peak_mm=None, rms_mm=None,
            usable=not q.reasons, quality=q))
    return out


# --------------------------------------------------------------------------- sources
#: A noise source: (rng, records, seconds of analysed record) -> windows (records,
#: windows, samples) at its rate. ``seconds`` is the POFF record's length; the
#: accelerometer chain's record is 2 s longer (its own trims), so both hold as many windows.
WindowSource = Callable[[np.random.Generator, int, float], np.ndarray]


def synthetic(fs: float, alpha: float) -> WindowSource:
    def draw(rng: np.random.Generator, records: int, seconds: float) -> np.ndarray:
        x = np.stack([coloured(rng, int(round(seconds * fs)), fs, alpha)
                      for _ in range(records)])
        return poff_windows(x, fs)
    return draw


def rest_record(rng: np.random.Generator, noise: RestNoise, seconds: float) -> AccelRecording:
    """A bootstrapped at-rest record for ``seconds`` of POFF record: the accelerometer
    chain trims 1 s at each end of its record, so it is 2 s longer."""
    return rest_recording(rng, noise, seconds + 2 * TRIM_S)


def recorded(noises: list[RestNoise]) -> WindowSource:
    """Records alternating over ``noises`` (the devices), through the accelerometer chain."""
    def draw(rng: np.random.Generator, records: int, seconds: float) -> np.ndarray:
        return np.stack([accel_windows(accel_displacement_mm(
            rest_record(rng, noises[i % len(noises)], seconds))[0]) for i in range(records)])
    return draw


# --------------------------------------------------------------------------- the runs
def false_alarm_rows(n: int, seed: int, noises: list[RestNoise]) -> list[dict]:
    rows = []
    cases: list[tuple[float, str, WindowSource]] = [
        (fs, f"f^-{alpha:g}", synthetic(fs, alpha))
        for fs in (30.0, IMU_HZ) for alpha in (0.0, 2.0, 4.0)]
    cases += [(IMU_HZ, f"recorded {r.source}", recorded([r])) for r in noises]
    for k, (fs, name, source) in enumerate(cases):
        rng = np.random.default_rng(seed + 100 * k)
        check_batch(source(rng, 1, HOP_S * 9 + WINDOW_S), fs)
        # long records give many independent windows (40 each)
        y = source(rng, -(-n // 40), HOP_S * 39 + WINDOW_S)
        detected, _ = scan_windows(y, fs)
        hits, total = int(detected.sum()), int(detected.size)
        lo, hi = wilson(hits, total)
        rows.append(dict(fs=fs, noise=name, n=total, rate=hits / total, lo=lo, hi=hi))
        print(f"false alarm {fs:g} Hz {name}: {hits}/{total} = {hits / total:.3f} "
              f"[{lo:.3f}, {hi:.3f}]", flush=True)
    return rows


def _band_limit(windows: list[WindowResult], f_hz: float) -> float:
    band = next(b for b in LIMIT_BANDS_HZ if b[0] <= f_hz < b[1])
    limit = next(b.detection_limit_mm for b in method_verdict(windows).detection_limit_by_band
                 if (b.low_hz, b.high_hz) == band)
    assert limit is not None
    return limit


def detection_white(f_hz: float, n: int, seconds: float, rng: np.random.Generator
                    ) -> tuple[int, list[float]]:
    """White noise at 30 Hz, POFF's windows: sessions called tremor at the limit."""
    fs = 30.0
    tremor, limits = 0, []
    for _ in range(n):
        x = rng.standard_normal(int(seconds * fs))
        limit = _band_limit(session(poff_windows(x, fs), fs), f_hz)
        limits.append(limit)
        t = np.arange(x.size) / fs
        tone = 0.5 * limit * np.sin(2 * np.pi * f_hz * t + rng.uniform(0, 2 * np.pi))
        tremor += method_verdict(session(poff_windows(x + tone, fs), fs)).verdict == "tremor"
    return tremor, limits


def detection_recorded(f_hz: float, n: int, seconds: float, rng: np.random.Generator,
                       noises: list[RestNoise]) -> tuple[int, list[float]]:
    """Recorded noise at 200 Hz, the accelerometer chain: the tone of the limit's
    peak-to-peak added to the acceleration along the axis the chain measured."""
    tremor, limits = 0, []
    for i in range(n):
        acc = rest_record(rng, noises[i % len(noises)], seconds)
        disp, axis = accel_displacement_mm(acc)
        limit = _band_limit(session(accel_windows(disp), IMU_HZ), f_hz)
        limits.append(limit)
        w = 2 * np.pi * f_hz
        tone_m = 0.5e-3 * limit * np.sin(w * acc.times_s + rng.uniform(0, 2 * np.pi))
        with_tone = AccelRecording(acc.times_s, acc.accel_ms2 - (w**2 * tone_m)[:, None]
                                   * axis[None, :], acc.source)
        y = accel_windows(accel_displacement_mm(with_tone)[0])
        tremor += method_verdict(session(y, IMU_HZ)).verdict == "tremor"
    return tremor, limits


def detection_rows(n: int, seconds: float, seed: int, noises: list[RestNoise],
                   tones_hz: tuple[float, ...] = (3.0, 5.0, 8.0)) -> list[dict]:
    rows = []
    for noise in ("white 30 Hz", "recorded 200 Hz"):
        for f_hz in tones_hz:
            band = next(b for b in LIMIT_BANDS_HZ if b[0] <= f_hz < b[1])
            rng = np.random.default_rng(seed + int(10 * f_hz) + (0 if noise[0] == "w" else 7))
            tremor, limits = (detection_white(f_hz, n, seconds, rng) if noise[0] == "w"
                              else detection_recorded(f_hz, n, seconds, rng, noises))
            lo, hi = wilson(tremor, n)
            rows.append(dict(noise=noise, f_hz=f_hz, band=band, n=n, rate=tremor / n, lo=lo,
                             hi=hi, limit=float(np.median(limits))))
            print(f"P(tremor) at the limit, {noise}, {f_hz:g} Hz: {tremor}/{n} = "
                  f"{tremor / n:.3f} [{lo:.3f}, {hi:.3f}], median limit "
                  f"{np.median(limits):.4f}", flush=True)
    return rows


def no_tremor_rows(cases: list[tuple[str, float, WindowSource, dict[float, int]]],
                   seed: int) -> list[dict]:
    """The session rule (:func:`app.analysis.verdict.method_verdict`: at least
    :func:`min_detections` of the measured windows, or one window at 1 %) on the batched
    detections; the 30 s rows are also run end to end through ``method_verdict`` (20)."""
    rows = []
    for k, (name, fs, source, n_by_length) in enumerate(cases):
        for seconds, n in n_by_length.items():
            rng = np.random.default_rng(seed + 1000 * k + int(seconds))
            tremor_list = []
            w = 0
            for start in range(0, n, 50):  # records in batches: bounded memory
                y = source(rng, min(50, n - start), seconds)
                detected, strict = scan_windows(y, fs)
                w = detected.shape[1]
                tremor = (detected.sum(axis=1) >= min_detections(w)) | ((w == 1) & strict[:, 0])
                if seconds <= 30.0 and start == 0:
                    full = np.array([method_verdict(session(v, fs)).verdict == "tremor"
                                     for v in y[:20]])
                    assert np.array_equal(full, tremor[:20]), (full, tremor[:20])
                tremor_list.append(tremor)
            called = int(np.concatenate(tremor_list).sum())
            no = n - called
            lo, hi = wilson(no, n)
            flo, fhi = wilson(called, n)
            rows.append(dict(noise=name, seconds=seconds, n=n, rate=no / n, lo=lo, hi=hi,
                             fp=called / n, fp_lo=flo, fp_hi=fhi, windows=w))
            print(f"P(no_tremor), {name}, {seconds:g} s ({w} windows): {no}/{n} = "
                  f"{no / n:.3f} [{lo:.3f}, {hi:.3f}]", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", choices=("fa", "det", "nt"), default=None)
    args = ap.parse_args()
    t0 = time.time()
    noises = rest_sources(IMU_HZ)
    for r in noises:
        print(f"{r.source}: {r.seconds:.2f} s at rest, std "
              f"{np.round(np.concatenate(r.stretches).std(axis=0), 4).tolist()} m/s2", flush=True)
    n_fa = 400 if args.quick else 4000
    n_det = 20 if args.quick else 200
    big = {30.0: 100, 120.0: 50, 600.0: 20} if args.quick else {30.0: 2000, 120.0: 1000,
                                                                  600.0: 300}
    small = {30.0: 100, 120.0: 50, 600.0: 20} if args.quick else {30.0: 1000, 120.0: 300,
                                                                    600.0: 300}
    nt_cases: list[tuple[str, float, WindowSource, dict[float, int]]] = [
        ("white 30 Hz", 30.0, synthetic(30.0, 0.0), big),
        ("f^-2 30 Hz", 30.0, synthetic(30.0, 2.0), small),
        ("recorded 200 Hz", IMU_HZ, recorded(noises), small)]
    fa = false_alarm_rows(n_fa, args.seed, noises) if args.only in (None, "fa") else []
    det = detection_rows(n_det, 30.0, args.seed, noises) if args.only in (None, "det") else []
    nt = no_tremor_rows(nt_cases, args.seed) if args.only in (None, "nt") else []
    print(f"\n{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {time.time() - t0:.0f} s\n")
    print("| rate Hz | noise | windows | false alarm | Wilson 95 % |")
    print("|---|---|---|---|---|")
    for r in fa:
        print(f"| {r['fs']:g} | {r['noise']} | {r['n']} | {100 * r['rate']:.1f} % | "
              f"{100 * r['lo']:.1f}-{100 * r['hi']:.1f} % |")
    print("\n| noise | tone Hz | band Hz | sessions (30 s) | median limit mm p-p | "
          "P(tremor) at the limit | Wilson 95 % |")
    print("|---|---|---|---|---|---|---|")
    for r in det:
        print(f"| {r['noise']} | {r['f_hz']:g} | {r['band'][0]:g}-{r['band'][1]:g} | {r['n']} | "
              f"{r['limit']:.4f} | {100 * r['rate']:.1f} % | "
              f"{100 * r['lo']:.1f}-{100 * r['hi']:.1f} % |")
    print("\n| noise | record s | windows | sessions | P(no_tremor) | Wilson 95 % | "
          "P(tremor) | Wilson 95 % |")
    print("|---|---|---|---|---|---|---|---|")
    for r in nt:
        print(f"| {r['noise']} | {r['seconds']:g} | {r['windows']} | {r['n']} | "
              f"{100 * r['rate']:.1f} % | {100 * r['lo']:.1f}-{100 * r['hi']:.1f} % | "
              f"{100 * r['fp']:.1f} % | {100 * r['fp_lo']:.1f}-{100 * r['fp_hi']:.1f} % |")


if __name__ == "__main__":
    main()
