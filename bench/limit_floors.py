"""Where a session's detection limit comes from: the windows' floors, with and without
the tested peak's lobe, on the real wrist IMU recordings and on a phantom of known noise.

Three measurements (docs/benchmarks.md, "Detection limits against the tremor found"):

1. ``--subject`` (default 001): per window of the accelerometer chain, the floor fitted
   to every bin of 1-10 Hz over the floor fitted without the tested peak's main lobe, at
   2, 4, 6 and 8 Hz, and the floor the window carries for the session's limit.
2. Per subject 001-010: the session's limit per part of the band beside the tremor found
   (frequency, peak-to-peak), and the mean log of the periodogram's Fourier bins over
   the carried floor at 1.5-3 Hz, plus Euler's constant: 0 where the floor reads the
   spectrum there without bias (each window's four bins there, 13 windows: one standard
   deviation of the mean is about 1.28 / sqrt(52) = 0.18).
3. Phantom: 60 s of white (30 Hz) and f^-4 (100 Hz) Gaussian noise, the same noise with
   a 5 Hz / 6 Hz tone of 10, 100 and 1000 times the noise-only 3-6 Hz limit added, and
   the per-band limit with the tone over the limit without it. Twice: each 4 s window
   band-passed on its own (POFF's windows) and the record band-passed once, then cut
   (the accelerometer chain's windows).

Nothing here is chosen: it prints what the product computes. Run:
``nice -n 10 .venv/bin/python bench/limit_floors.py`` (about 2 min of one core).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import app.analysis.detection as detection  # noqa: E402
import app.analysis.window_metrics as window_metrics  # noqa: E402
from app.analysis.analyze import analyze_accelerometer  # noqa: E402
from app.analysis.filters import bandpass, trim_edges  # noqa: E402
from app.analysis.phantom._motion import ModulatedTone, Wander  # noqa: E402
from app.analysis.phantom._params import (  # noqa: E402
    TREMOR_AM_PERIOD_S,
    TREMOR_AM_RATIO,
    TREMOR_FM_DEPTH_HZ,
    TREMOR_FM_PERIOD_S,
)
from app.analysis.verdict import LIMIT_BANDS_HZ, session_limits  # noqa: E402
from bench.accuracy_imu import load_imu_subject  # noqa: E402
from bench.verdict_mc import BAND, HOP_S, TRIM_S, WINDOW_S, coloured, poff_windows, session  # noqa: E402

SUBJECTS = tuple(f"{i:03d}" for i in range(1, 11))
PROBE_HZ = np.array([2.0, 4.0, 6.0, 8.0])
LOW_HZ = (1.5, 3.0)
#: The phantom's default 2nd harmonic (app/analysis/phantom/_params.py).
HARMONIC_RATIO = 0.1


def _recorded_windows(subject: str) -> tuple[object, list[tuple[np.ndarray, float, tuple, object]]]:
    """The subject's analysis and every window the chain's peak test saw (its input and
    its :class:`~app.analysis.detection.Detection`)."""
    seen: list[tuple[np.ndarray, float, tuple, object]] = []
    original = window_metrics.detect_tone

    def recording(filtered, fs, search, band, order, *args, **kwargs):
        d = original(filtered, fs, search, band, order, *args, **kwargs)
        seen.append((np.array(filtered), float(fs), (search, band, order), d))
        return d

    window_metrics.detect_tone = recording
    try:
        result = analyze_accelerometer(load_imu_subject(subject))
    finally:
        window_metrics.detect_tone = original
    return result, seen


def _log_bins(grid, x: np.ndarray) -> np.ndarray:
    spec = np.fft.rfft((x - x.mean()) * grid.window, n=grid.nfft)
    return np.log(grid.density * np.abs(spec[grid.bin_index]) ** 2 / grid.bin_gain2)


def floors_of_subject(subject: str) -> None:
    _, seen = _recorded_windows(subject)
    print(f"subject {subject}: floor fitted to every bin / without the peak's lobe, and the "
          f"carried floor (mm^2/Hz), at {', '.join(f'{f:g}' for f in PROBE_HZ)} Hz")
    for x, fs, (search, band, order), d in seen:
        grid = detection._grid(x.size, fs, band, order, search)
        scan = detection._scan(grid, x[None, :])
        design = np.vander(np.log(PROBE_HZ) - d.floor_centre, detection.FLOOR_DEGREE + 1)
        ratio = np.exp(design @ (scan.coef_all[0] - scan.coef[0]))
        print(f"  detected {d.detected!s:5} at {d.frequency_hz:5.2f} Hz (p {d.p_value:.1g}): "
              f"all / without lobe {np.round(ratio, 2)}, carried "
              f"{np.array2string(d.floor_at(PROBE_HZ), precision=2)}")


def subject_rows() -> None:
    print("| subject | verdict | Hz | peak-to-peak mm | limit 1.5-3 / 3-6 / 6-9.5 Hz mm | "
          "windows detected | bins over floor at 1.5-3 Hz, mean log + γ |")
    print("|---|---|---:|---:|---|---:|---:|")
    for subject in SUBJECTS:
        result, seen = _recorded_windows(subject)
        s = result.summary
        resid = []
        for x, fs, (search, band, order), d in seen:
            grid = detection._grid(x.size, fs, band, order, search)
            low = (grid.bin_hz >= LOW_HZ[0]) & (grid.bin_hz <= LOW_HZ[1])
            r = _log_bins(grid, x) - np.log(d.floor_at(grid.bin_hz)) + detection._EULER_GAMMA
            resid.append(r[low].mean())
        limits = " / ".join("-" if b.detection_limit_mm is None else f"{b.detection_limit_mm:.2f}"
                            for b in s.detection_limit_by_band)
        hz = "-" if s.dominant_frequency_hz is None else f"{s.dominant_frequency_hz:.2f}"
        pp = "-" if s.peak_to_peak_mm is None else f"{s.peak_to_peak_mm:.2f}"
        print(f"| {subject} | {s.verdict} | {hz} | {pp} | {limits} | "
              f"{sum(d.detected for *_, d in seen)}/{len(seen)} | {np.mean(resid):+.2f} |")


def record_windows(x: np.ndarray, fs: float) -> np.ndarray:
    """The record band-passed once, then 4 s windows every 2 s, 1 s trimmed."""
    y = bandpass(x, fs, BAND)
    n, hop = int(round(WINDOW_S * fs)), int(round(HOP_S * fs))
    return np.stack([trim_edges(y[i:i + n], fs, TRIM_S) for i in range(0, y.size - n + 1, hop)])


def phantom_tremor(tone_hz: float, peak_to_peak: float, modulated: bool) -> ModulatedTone:
    """A steady sinusoid, or the phantom's tremor with its modulation on (the values the
    phantom's benchmarks use, from the literature: 2nd harmonic 0.1, frequency ± 0.5 Hz
    over 20 s, amplitude ratio 2 over 15 s; app/analysis/phantom/_params.py)."""
    return ModulatedTone(
        amplitude_m=0.5 * peak_to_peak, harmonic_ratio=HARMONIC_RATIO if modulated else 0.0,
        freq_hz=tone_hz, phase_rad=np.array([1.0, 2.0]),
        fm_depth_hz=TREMOR_FM_DEPTH_HZ if modulated else 0.0,
        fm=Wander(TREMOR_FM_PERIOD_S, np.array([0.3, 1.7])),
        am_log_half=0.5 * float(np.log(TREMOR_AM_RATIO if modulated else 1.0)),
        am=Wander(TREMOR_AM_PERIOD_S, np.array([2.1, 0.4])))


def tone_limit_ratios(x: np.ndarray, fs: float, cut, tone_hz: float, times: float,
                      modulated: bool) -> list[float]:
    """Per part of the band, the session's limit with the tremor added to ``x`` over the
    limit of ``x`` alone; the tremor's peak-to-peak is ``times`` the noise-only limit of
    the part of the band it lies in."""
    base = [b.detection_limit_mm for b in session_limits(session(cut(x, fs), fs))[1]]
    part = next(i for i, (lo, hi) in enumerate(LIMIT_BANDS_HZ) if lo <= tone_hz < hi)
    t = np.arange(x.size) / fs
    tremor = phantom_tremor(tone_hz, times * base[part], modulated).eval(t)
    bands = session_limits(session(cut(x + tremor, fs), fs))[1]
    return [b.detection_limit_mm / a for b, a in zip(bands, base, strict=True)]


def phantom_rows(seed: int = 1) -> None:
    print("| noise | windows | tremor | tremor Hz | tremor / noise-only limit of its part | "
          "limit with tremor / without, 1.5-3 / 3-6 / 6-9.5 Hz |")
    print("|---|---|---|---:|---:|---|")
    for name, fs, alpha, tone_hz in (("white 30 Hz", 30.0, 0.0, 5.0),
                                     ("f^-4 100 Hz", 100.0, 4.0, 6.0)):
        x = coloured(np.random.default_rng(seed), int(60 * fs), fs, alpha)
        for label, cut in (("each window filtered", poff_windows),
                           ("record filtered once", record_windows)):
            for modulated in (False, True):
                for times in (10, 100, 1000):
                    r = tone_limit_ratios(x, fs, cut, tone_hz, times, modulated)
                    print(f"| {name} | {label} | {'modulated' if modulated else 'sinusoid'} | "
                          f"{tone_hz:g} | {times} | {' / '.join(f'{v:.2f}' for v in r)} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subject", default="001")
    args = parser.parse_args()
    floors_of_subject(args.subject)
    print()
    subject_rows()
    print()
    phantom_rows()


if __name__ == "__main__":
    main()
