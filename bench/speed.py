"""POFF speed on one core: frames per second of ``roi`` and ``full`` mode, decoding included,
beside the decode-only rate measured in the same run.

    nice .venv/bin/python bench/speed.py                # 60 s 1080p30 MJPEG phantom
    nice .venv/bin/python bench/speed.py --seconds 10   # quicker look

One core means: the process is pinned to CPU 0 (``sched_setaffinity``), OpenCV runs one
thread (``cv2.setNumThreads(1)``), the FFmpeg decoder inside OpenCV one thread
(``OPENCV_FFMPEG_CAPTURE_OPTIONS=threads;1``), and BLAS/OpenMP one thread. The phantom is
rendered once into ``--cache`` and reused. Goal (issue 3): ``roi`` >= 120 fps.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = "threads;1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.analysis import AnalysisParameters, analyze_bundle, open_bundle  # noqa: E402
from app.analysis.io.video import iter_gray_frames  # noqa: E402


def _pin_one_core() -> str:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        return f"pinned to CPU {min(os.sched_getaffinity(0))}"
    except (AttributeError, OSError) as exc:  # not Linux
        return f"not pinned ({exc})"


def _phantom(cache: Path, seconds: float, width: int, height: int, codec: str) -> Path:
    from app.analysis.phantom import SimulationParams, simulate_bundle

    short = seconds < 12  # a short clip has no room for the voluntary shake
    out = cache / f"speed_{width}x{height}_{seconds:g}s_{codec}"
    if not (out / "bundle" / "manifest.json").is_file():
        print(f"rendering the phantom into {out} ...", file=sys.stderr, flush=True)
        simulate_bundle(out, SimulationParams(seconds=seconds, width=width, height=height,
                                              codec=codec, amplitude_mm=2.0, distance_m=3.0,
                                              accelerometer=False, seed=7,
                                              shake_s=0.0 if short else 3.0))
    return out / "bundle"


def decode_only_fps(bundle: Path) -> tuple[float, int]:
    """Frames per second of decoding every frame to gray (what POFF reads)."""
    with open_bundle(bundle) as rec:
        path, name = rec.video.path, rec.manifest.kinect.video
        t0 = time.perf_counter()
        n = sum(1 for _ in iter_gray_frames(path, name=name))
        return n / (time.perf_counter() - t0), n


def poff_fps(bundle: Path, mode: str, flow: str) -> tuple[float, int, dict]:
    """Frames per second of the whole analysis (read, decode, flow, spectra)."""
    t0 = time.perf_counter()
    report = analyze_bundle(bundle, AnalysisParameters(mode=mode, flow=flow))
    elapsed = time.perf_counter() - t0
    return report.session.n_frames / elapsed, report.session.n_frames, {
        "poff_hz": report.methods.poff.summary.dominant_frequency_hz,
        "poff_windows": report.methods.poff.summary.n_windows,
        "timings_s": report.timings_s,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--codec", default="mjpg", choices=["mjpg", "h264", "ffv1", "mp4v"],
                    help="phantom codec (default: the phantom's own default, mjpg)")
    ap.add_argument("--modes", nargs="+", default=["roi", "full"], choices=["roi", "full"])
    ap.add_argument("--full-seconds", type=float, default=None,
                    help="measure full mode on a separate phantom this long (whole-frame flow "
                         "at 1080p runs near 1 fps on one core; default: the same recording)")
    ap.add_argument("--flow", nargs="+", default=["farneback"], choices=["dis", "farneback"])
    ap.add_argument("--cache", type=Path, default=Path("var/bench"))
    ap.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = ap.parse_args(argv)

    pinned = _pin_one_core()
    cv2.setNumThreads(1)
    bundle = _phantom(args.cache, args.seconds, args.width, args.height, args.codec)
    rows = []
    dec_fps, n = decode_only_fps(bundle)
    rows.append(("decode only (gray)", "-", dec_fps, n, ""))
    full_bundle = bundle
    if "full" in args.modes and args.full_seconds:
        full_bundle = _phantom(args.cache, args.full_seconds, args.width, args.height, args.codec)
        fps_full_dec, n_full = decode_only_fps(full_bundle)
        rows.append((f"decode only (gray), {args.full_seconds:g} s clip", "-", fps_full_dec, n_full, ""))
    for flow in args.flow:
        for mode in args.modes:
            fps, n, extra = poff_fps(full_bundle if mode == "full" else bundle, mode, flow)
            note = (f"POFF {extra['poff_hz']:.3f} Hz over {extra['poff_windows']} windows"
                    if extra["poff_hz"] is not None else "no usable window")
            rows.append((f"POFF {mode}", flow, fps, n, note))
    print(f"# POFF speed, one core ({pinned}; cv2 threads {cv2.getNumThreads()}), "
          f"{platform.processor() or platform.machine()}, OpenCV {cv2.__version__}")
    print(f"# phantom {args.width}x{args.height}, {args.seconds:g} s at 30 fps, {args.codec}")
    print("| pipeline | flow | fps | frames | x real time | note |")
    print("|---|---|---:|---:|---:|---|")
    for name, flow, fps, n, note in rows:
        print(f"| {name} | {flow} | {fps:.1f} | {n} | {fps / 30.0:.2f} | {note} |")
    if args.json:
        print(json.dumps([dict(zip(["pipeline", "flow", "fps", "frames", "note"], r)) for r in rows]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
