"""POFF speed on one core: frames per second of ``roi`` and ``full`` mode, decoding included,
beside the decode-only rate measured in the same run.

    nice .venv/bin/python bench/speed.py                # 60 s 1080p30 MJPEG phantom
    nice .venv/bin/python bench/speed.py --seconds 10   # quicker look

For MJPEG the ``roi`` rows come twice, from two renders of the same phantom that decode to
the same pixels: the phantom's default (one JPEG restart interval per MCU row, so the ROI
decode skips the rows above the ROI) and one without restart markers (rows 0 to the ROI's
bottom are decoded, as for an encoder that writes none). ``--restart on|off`` keeps one.

One core means: the process is pinned to CPU 0 (``sched_setaffinity``), OpenCV runs one
thread (``cv2.setNumThreads(1)``), the FFmpeg decoder inside OpenCV one thread
(``OPENCV_FFMPEG_CAPTURE_OPTIONS=threads;1``), and BLAS/OpenMP one thread. The phantom is
rendered once into ``--cache`` and reused (one directory per size, length, codec and, for
MJPEG, restart markers or not). Goal: ``roi`` >= 120 fps.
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
from app.analysis.io.jpeg_band import jpeg_restart_interval  # noqa: E402
from app.analysis.io.video import (  # noqa: E402
    iter_gray_frames,
    iter_gray_roi_frames,
    roi_fast_path,
)


def _pin_one_core() -> str:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        return f"pinned to CPU {min(os.sched_getaffinity(0))}"
    except (AttributeError, OSError) as exc:  # not Linux
        return f"not pinned ({exc})"


def _phantom(cache: Path, seconds: float, width: int, height: int, codec: str,
             restart: bool = True) -> Path:
    """The phantom bundle, rendered into ``cache`` once and reused.

    ``restart`` (MJPEG only) chooses JPEGs with one restart interval per MCU row (the
    phantom's default) or none; the two are cached under different names (``_rst``,
    ``_norst``) and decode to the same pixels. A cached MJPEG bundle whose first frame
    does not match ``restart`` (a cache from before the phantom wrote markers) is refused.
    """
    from app.analysis.phantom import SimulationParams, simulate_bundle

    short = seconds < 12  # a short clip has no room for the voluntary shake
    tag = ("_rst" if restart else "_norst") if codec == "mjpg" else ""
    out = cache / f"speed_{width}x{height}_{seconds:g}s_{codec}{tag}"
    if not (out / "bundle" / "manifest.json").is_file():
        print(f"rendering the phantom into {out} ...", file=sys.stderr, flush=True)
        simulate_bundle(out, SimulationParams(seconds=seconds, width=width, height=height,
                                              codec=codec, peak_to_peak_mm=4.0, distance_m=3.0,
                                              accelerometer=False, seed=7,
                                              shake_s=0.0 if short else 3.0,
                                              mjpeg_restart_markers=restart))
    bundle = out / "bundle"
    if codec == "mjpg":
        has = _first_jpeg_restart_interval(bundle / _video_name(bundle)) is not None
        if has != restart:
            raise SystemExit(f"{out}: cached frames {'have' if has else 'have no'} restart "
                             "markers, expected the opposite; delete it to re-render")
    return bundle


def _first_jpeg_restart_interval(path: Path) -> int | None:
    """Restart interval (MCUs) of the video's first JPEG packet, None without markers."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        cap.set(cv2.CAP_PROP_FORMAT, -1)
        ok, packet = cap.read()
        return jpeg_restart_interval(packet) if ok and packet is not None else None
    finally:
        cap.release()


def _video_name(bundle: Path) -> str:
    return json.loads((bundle / "manifest.json").read_text())["kinect"]["video"]


def decode_only_fps(bundle: Path) -> tuple[float, int]:
    """Frames per second of decoding every frame to gray (what POFF reads)."""
    with open_bundle(bundle) as rec:
        path, name = rec.video.path, rec.manifest.kinect.video
        t0 = time.perf_counter()
        n = sum(1 for _ in iter_gray_frames(path, name=name))
        return n / (time.perf_counter() - t0), n


def roi_region(bundle: Path) -> tuple[int, int, int, int]:
    """The rectangle ``roi`` mode decodes: the union of the analysis windows' forearm ROIs."""
    from app.analysis.limb import limb_at_frames
    from app.analysis.methods.poff import window_roi
    from app.analysis.windows import plan_windows

    params = AnalysisParameters()
    with open_bundle(bundle) as rec:
        limb = limb_at_frames(rec)
        spans = plan_windows(limb.times_s, params.window_s, params.hop_s)
        region = window_roi(limb, spans[0], rec.video.width, rec.video.height)
        for span in spans[1:]:
            region = region.union(window_roi(limb, span, rec.video.width, rec.video.height))
    return region.x0, region.y0, region.x1, region.y1


def roi_decode_fps(bundle: Path, region: tuple[int, int, int, int], fast: bool
                   ) -> tuple[float, float, int]:
    """Wall and CPU frames per second of decoding only ``region`` of every frame."""
    with open_bundle(bundle) as rec:
        path, name = rec.video.path, rec.manifest.kinect.video
        t0, c0 = time.perf_counter(), time.process_time()
        n = sum(1 for _ in iter_gray_roi_frames(path, region, name=name, fast=fast))
        return n / (time.perf_counter() - t0), n / (time.process_time() - c0), n


def poff_fps(bundle: Path, mode: str, flow: str) -> tuple[float, int, dict]:
    """Frames per second of the whole analysis (read, decode, flow, spectra)."""
    t0, c0 = time.perf_counter(), time.process_time()
    report = analyze_bundle(bundle, AnalysisParameters(mode=mode, flow=flow))
    elapsed = time.perf_counter() - t0
    return report.session.n_frames / elapsed, report.session.n_frames, {
        "cpu_fps": report.session.n_frames / (time.process_time() - c0),
        "poff_hz": report.methods.clinical.summary.dominant_frequency_hz,
        "poff_windows": report.methods.clinical.summary.n_windows,
        "timings_s": report.timings_s,
    }


def main(argv: list[str] | None = None) -> int:  # noqa: C901 - one branch per option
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
    ap.add_argument("--restart", default="both", choices=["both", "on", "off"],
                    help="MJPEG: measure roi mode on the phantom with restart markers (on), "
                         "without (off) or both (default)")
    ap.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = ap.parse_args(argv)

    pinned = _pin_one_core()
    cv2.setNumThreads(1)
    if args.codec != "mjpg":
        variants = [(True, "")]
    else:
        variants = [(r, "restart markers" if r else "no restart markers")
                    for r in {"both": (True, False), "on": (True,), "off": (False,)}[args.restart]]
    bundles = {r: _phantom(args.cache, args.seconds, args.width, args.height, args.codec, r)
               for r, _ in variants}
    bundle = bundles[variants[0][0]]
    rows = []
    load_before = os.getloadavg()
    dec_fps, n = decode_only_fps(bundle)
    rows.append(("decode only (gray, whole frame)", "-", dec_fps, n, ""))
    if "roi" in args.modes:
        for restart, label in variants:
            b = bundles[restart]
            region = roi_region(b)
            x0, y0, x1, y1 = region
            for fast in ([True, False] if roi_fast_path(b / _video_name(b)) else [False]):
                if not fast and restart != variants[0][0]:
                    continue  # the FFmpeg path decodes whole frames either way
                wall, cpu, n_roi = roi_decode_fps(b, region, fast)
                if not fast:
                    how = "FFmpeg whole frame, cropped"
                elif restart and label:
                    how = "restart markers: the ROI rows' segments only, luma, simplejpeg"
                else:
                    how = f"{label + ': ' if label else ''}rows 0-y1, luma, simplejpeg"
                rows.append((f"decode only (ROI x {x0}-{x1}, y {y0}-{y1}; {how})", "-",
                             wall, n_roi, f"CPU {cpu:.1f} fps"))
    full_bundle = bundle
    if "full" in args.modes and args.full_seconds:
        full_bundle = _phantom(args.cache, args.full_seconds, args.width, args.height, args.codec,
                               variants[0][0])
        fps_full_dec, n_full = decode_only_fps(full_bundle)
        rows.append((f"decode only (gray), {args.full_seconds:g} s clip", "-", fps_full_dec,
                     n_full, ""))
    for flow in args.flow:
        for mode in args.modes:
            runs = ([(full_bundle, variants[0][1])] if mode == "full"
                    else [(bundles[r], label) for r, label in variants])
            for b, label in runs:
                fps, n, extra = poff_fps(b, mode, flow)
                note = (f"POFF {extra['poff_hz']:.3f} Hz over {extra['poff_windows']} windows"
                        if extra["poff_hz"] is not None else "no usable window")
                note += f"; CPU {extra['cpu_fps']:.1f} fps; ms/frame " + ", ".join(
                    f"{k} {1e3 * v / n:.2f}" for k, v in extra["timings_s"].items())
                rows.append((f"POFF {mode}" + (f" ({label})" if label else ""), flow, fps, n,
                             note))
    print(f"# POFF speed, one core ({pinned}; cv2 threads {cv2.getNumThreads()}), "
          f"{platform.processor() or platform.machine()}, OpenCV {cv2.__version__}")
    print(f"# phantom {args.width}x{args.height}, {args.seconds:g} s at 30 fps, {args.codec}; "
          f"timings: read = bundle checks, flow = decode + flow + tracking")
    load_after = os.getloadavg()
    print(f"# load average (1, 5, 15 min) before {load_before[0]:.1f} {load_before[1]:.1f} "
          f"{load_before[2]:.1f}, after {load_after[0]:.1f} {load_after[1]:.1f} "
          f"{load_after[2]:.1f}")
    print("| pipeline | flow | fps | frames | x real time | note |")
    print("|---|---|---:|---:|---:|---|")
    for name, flow, fps, n, note in rows:
        print(f"| {name} | {flow} | {fps:.1f} | {n} | {fps / 30.0:.2f} | {note} |")
    if args.json:
        print(json.dumps([dict(zip(["pipeline", "flow", "fps", "frames", "note"], r, strict=True))
                          for r in rows]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
