"""POFF's amplitude on degraded video: dense flow against direct registration.

Renders phantom sessions (``app.analysis.phantom``) with each camera degradation alone
and then all together per codec, codes them with the phantom's own encoders, decodes
them and measures the wrist's peak-to-peak per 4 s window two ways from the same
frames: the dense flow's rigid fit (Farneback, POFF's default) and the registration of
:mod:`app.analysis.flow_rigid` started from it. The elbow and wrist come from the
truth (the skeleton's errors are another question), the depth too.

Reported per session: the median over windows of peak-to-peak / truth for each, the
same over the truth times the exposure's sinc response (what the camera can show), the
registration divided by that response at the stated exposure (what POFF reports when the
manifest states ``color_exposure_us``: :func:`app.analysis.amplitude.exposure_response`)
over the truth, the same divided by the response's mean over an exposure uniform within
the frame interval instead (what POFF reports when the manifest does not state it:
:func:`~app.analysis.amplitude.expected_exposure_response`), and whether POFF's 95 %
interval (:func:`app.analysis.amplitude.median_interval` with
:func:`~app.analysis.amplitude.poff_scale_sd` at the registration's gain; the stated
exposure's uncertainty, or the unstated one's range) holds the truth in each case.

Two grids: ``alone`` (each degradation alone at 2 mm, 6 Hz, 3 m, MJPEG) and ``all on``
(1/30 s blur, 3 px defocus, low-light noise; per codec ``--sessions`` sessions drawn
from 2-4 m, 1-15 mm log-uniform and 3-8 Hz by a seeded generator, the same draws for
every codec; ``--exposure-s`` sets the all-on exposure, 1/30 s by default). The draws
are fixed before any run: nothing here is chosen on these sessions' results. Usage::

    OMP_NUM_THREADS=1 .venv/bin/python bench/amplitude_video.py [--seconds 8]
        [--sessions 30] [--codecs mjpg,ffv1,h264,mp4v] [--skip-alone] [--exposure-s 0.004]
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.analysis.amplitude import (  # noqa: E402
    REGISTRATION_GAIN_SD,
    amplitude_metrics,
    expected_exposure_response,
    exposure_response,
    measurement_sd,
    median_interval,
    poff_scale_sd,
)
from app.analysis.detection import detect_tone  # noqa: E402
from app.analysis.filters import bandpass, trim_edges  # noqa: E402
from app.analysis.flow import DenseFlow  # noqa: E402
from app.analysis.flow_rigid import RigidRegistration  # noqa: E402
from app.analysis.io.calibration import camera_to_color_px  # noqa: E402
from app.analysis.phantom import SimulationParams  # noqa: E402
from app.analysis.phantom._geometry import HAND_TIP_M  # noqa: E402
from app.analysis.phantom._render import exposure_offsets_s  # noqa: E402
from app.analysis.phantom._simulate import build_scene, hand_travel_px  # noqa: E402
from app.analysis.phantom._video import VideoSink  # noqa: E402
from app.analysis.tracking import PointTracker, fit_rigid_limb, place_forearm_points  # noqa: E402
from app.research.statistics import wilson_interval  # noqa: E402

WINDOW_S, HOP_S, BAND_HZ, SEARCH_HZ = 4.0, 2.0, (1.0, 10.0), (1.5, 9.5)
SUFFIX = {"mjpg": ".avi", "ffv1": ".mkv", "h264": ".mp4", "mp4v": ".mp4"}
ALL_ON = dict(exposure_s=1 / 30, blur_subframes=None, defocus_px=3.0, shot_noise_gain=0.16,
              read_noise_dn=4.0)


def session(params: SimulationParams, seconds: float, codecs: list[str] | None = None,
            start_s: float = 1.0) -> dict[str, dict]:
    """One phantom session of ``seconds`` from ``start_s``: render once, code with each of
    ``codecs`` (default the session's own), decode and measure each."""
    codecs = codecs or [params.codec]
    sc = build_scene(params)
    fps = params.fps
    n = int(round(seconds * fps))
    t = start_s + np.arange(n) / fps
    travel = hand_travel_px(params, sc.arm, sc.intr, sc.motion, t)
    E, L = sc.arm.elbow_m, sc.arm.forearm_length_m
    e_px = camera_to_color_px(E[None], sc.intr)[0]
    w_px = camera_to_color_px((E + L * sc.arm.direction)[None], sc.intr)[0]
    tip = camera_to_color_px((E + HAND_TIP_M * sc.arm.direction)[None], sc.intr)[0]
    corners = np.array([e_px, w_px, tip])
    margin = 0.5 * float(np.hypot(*(w_px - e_px)))
    # the crop around the forearm, on the codecs' 16 px macroblock grid: MJPEG and FFV1
    # code each block alone, so coding only the crop decodes to the same pixels as
    # coding the whole 1080p frame and cropping (H.264 and MPEG-4 predict across frames
    # and set their rate on the picture: there it is an approximation)
    x0, y0 = (np.maximum(0, np.floor(corners.min(0) - margin)).astype(int) // 16) * 16
    x1 = int(min(params.width, -(-int(np.ceil(corners.max(0)[0] + margin)) // 16) * 16))
    y1 = int(min(params.height, -(-int(np.ceil(corners.max(0)[1] + margin)) // 16) * 16))
    rng = np.random.default_rng(params.seed + 1)
    per_codec = {c: params.model_copy(update={"codec": c}) for c in codecs}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {c: Path(tmp) / (c + SUFFIX[c]) for c in codecs}
        with ExitStack() as stack:
            sinks = [stack.enter_context(VideoSink(
                paths[c], c, x1 - x0, y1 - y0, fps, restart_markers=False, crf=p.h264_crf,
                mp4v_qscale=p.mp4v_qscale, chroma=p.chroma_sampling,
                mjpeg_quality=p.mjpeg_quality)) for c, p in per_codec.items()]
            for i in range(n):
                th = sc.motion.angle_rad(t[i] + exposure_offsets_s(
                    params.exposure_s, travel[i], params.blur_subframes))[0]
                frame = np.ascontiguousarray(sc.renderer.frame(th, rng)[y0:y1, x0:x1])
                for sink in sinks:
                    sink.write(frame)
        out = {}
        for c in codecs:
            cap = cv2.VideoCapture(str(paths[c]))
            grays = []
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                grays.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
            cap.release()
            out[c] = _measure(per_codec[c], sc, grays, t, e_px, w_px, (x0, y0))
    return out


def _measure(params: SimulationParams, sc, grays: list[np.ndarray], t: np.ndarray,
             e_px: np.ndarray, w_px: np.ndarray, origin: tuple[int, int]) -> dict:
    """The flow's and the registration's peak-to-peak per window of the decoded crops."""
    fps = params.fps
    x0, y0 = origin
    E, L = sc.arm.elbow_m, sc.arm.forearm_length_m
    pts = place_forearm_points(e_px, w_px, params.side, 15, 3)
    tracker, flow = PointTracker(pts), DenseFlow("farneback")
    for prev, cur in zip(grays[:-1], grays[1:], strict=True):
        tracker.advance(flow(prev, cur), (x0, y0))
    perp = tracker.perpendicular_px()
    line = np.array([np.polyval(np.polyfit(pts.along, row, 1), 1.0) for row in perp])
    z_mm = float((E + L * sc.arm.direction)[2]) * 1e3
    mm_per_px = z_mm / sc.intr.fx
    truth_mm = sc.motion.displacement_m(t[:len(grays)]) * 1e3
    win, hop = int(round(WINDOW_S * fps)), int(round(HOP_S * fps))
    rows = []
    for i0 in range(0, len(grays) - win + 1, hop):
        sl = slice(i0, i0 + win)
        fit = fit_rigid_limb(perp[sl] - perp[i0], pts.along, fs_hz=fps, band_hz=BAND_HZ)
        reg = RigidRegistration(grays[i0], e_px, w_px, pts.normal, (x0, y0))
        for k in range(i0 + 1, i0 + win):
            reg.measure(grays[k], reg.wrist_px[-1] + line[k] - line[k - 1])
        out = {}
        for name, x_px in (("flow", fit.wrist_px), ("reg", np.asarray(reg.wrist_px)),
                           ("truth", truth_mm[sl] / mm_per_px)):
            x = trim_edges(bandpass(np.asarray(x_px) * mm_per_px, fps, BAND_HZ), fps)
            pp = amplitude_metrics(x, fps, params.freq_hz, BAND_HZ).peak_to_peak_mm
            det = detect_tone(x, fps, SEARCH_HZ, BAND_HZ)
            out[name] = (pp, det.peak_over_floor_db)
        rows.append(out)
    truth_pp = params.peak_to_peak_mm
    response = exposure_response(params.freq_hz, params.exposure_s)
    shown = truth_pp * response
    res = {"n_windows": len(rows)}
    for name in ("flow", "reg"):
        pps = [r[name][0] for r in rows]
        res[name] = float(np.median(pps)) / truth_pp
        res[name + "_shown"] = float(np.median(pps)) / shown
    res["reg_stated"] = res["reg_shown"]
    mean_response = expected_exposure_response(params.freq_hz, 1.0 / fps)
    res["reg_unstated"] = res["reg"] / mean_response
    n_indep = (len(rows) - 1) * HOP_S / WINDOW_S + 1.0
    sds = [measurement_sd(r["reg"][1]) for r in rows]
    scale_sd = poff_scale_sd(z_mm * 1e-3, REGISTRATION_GAIN_SD)
    for key, gain, stated in (("", response, params.exposure_s),
                              ("_unstated", mean_response, None)):
        ci = median_interval([r["reg"][0] / gain for r in rows], sds, n_indep, scale_sd,
                             params.freq_hz, exposure_max_s=1.0 / fps, exposure_s=stated)
        res["ci" + key] = None if ci is None else (ci.low_mm, ci.high_mm)
        res["covered" + key] = ci is not None and ci.low_mm <= truth_pp <= ci.high_mm
    return res


def alone_grid() -> list[tuple[str, list[str], dict]]:
    """Each degradation alone: 2 mm, 6 Hz, 3 m, MJPEG."""
    base = dict(freq_hz=6.0, peak_to_peak_mm=2.0, distance_m=3.0, shake_s=0.0, seed=11)
    alone = [("none", "mjpg", {}), ("exposure 1/30 s", "mjpg", dict(exposure_s=1 / 30,
                                                                   blur_subframes=None)),
             ("defocus 4 px", "mjpg", dict(defocus_px=4.0)),
             ("texture contrast 0.3", "mjpg", dict(texture_contrast=0.3)),
             ("low-light noise", "mjpg", dict(shot_noise_gain=0.16, read_noise_dn=4.0)),
             ("chroma 4:4:4 (none)", "mjpg", dict(chroma="4:4:4"))]
    return [(f"alone: {d}", [c], {**base, **kw, "codec": c}) for d, c, kw in alone]


def all_on_draws(n: int, seed: int = 2020) -> list[tuple[float, float, float]]:
    """``n`` (distance m, peak-to-peak mm, frequency Hz) drawn once: 2-4 m, 1-15 mm
    log-uniform, 3-8 Hz (the goal's range; uniform, seeded, fixed before any run)."""
    rng = np.random.default_rng(seed)
    return [(round(float(rng.uniform(2.0, 4.0)), 2),
             round(float(np.exp(rng.uniform(math.log(1.0), math.log(15.0)))), 2),
             round(float(rng.uniform(3.0, 8.0)), 2)) for _ in range(n)]


def all_on_grid(codecs: list[str], n: int, exposure_s: float = 1 / 30
                ) -> list[tuple[str, list[str], dict]]:
    """Every draw rendered once and coded with each of ``codecs``."""
    return [(f"all on: {dist:g} m {pp:g} mm {f:g} Hz", codecs,
             {**ALL_ON, "exposure_s": exposure_s, "shake_s": 0.0, "distance_m": dist,
              "peak_to_peak_mm": pp,
              "freq_hz": f, "codec": codecs[0], "seed": 100 + i})
            for i, (dist, pp, f) in enumerate(all_on_draws(n))]


def _wilson(k: int, n: int) -> str:
    ci = wilson_interval(k, n)
    return "-" if ci is None else f"{100 * ci.low:.0f}-{100 * ci.high:.0f} %"


def _summary(label: str, rows: list[dict], key: str) -> str:
    """Median and range of the ratio ``key`` ("stated" or "unstated": the exposure POFF
    divides by), its log sd, within 1 +/- 0.15 and the interval's coverage with its
    Wilson interval."""
    r = np.array([x["reg_" + key] for x in rows])
    k = sum(bool(x["covered" + ("" if key == "stated" else "_" + key)]) for x in rows)
    within = int(np.sum(np.abs(r - 1.0) <= 0.15))
    return (f"| {label} | {key} | {len(rows)} | {np.median(r):.3f} ({r.min():.3f}-"
            f"{r.max():.3f}) | "
            f"{np.std(np.log(r), ddof=1) if r.size > 1 else float('nan'):.3f} | "
            f"{within}/{len(rows)} | {k}/{len(rows)} ({_wilson(k, len(rows))}) |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--sessions", type=int, default=30, help="all-on sessions per codec")
    ap.add_argument("--codecs", default="mjpg,ffv1,h264,mp4v")
    ap.add_argument("--skip-alone", action="store_true")
    ap.add_argument("--exposure-s", type=float, default=1 / 30,
                    help="the all-on sessions' exposure, s")
    args = ap.parse_args()
    t0 = time.time()
    print("| case | codec | windows | flow / truth | registration / truth | "
          "registration / shown | stated exposure / truth | 95 % interval (mm) | "
          "holds truth | unstated exposure / truth | 95 % interval (mm) | holds truth |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    cases = [] if args.skip_alone else alone_grid()
    cases += all_on_grid(args.codecs.split(","), args.sessions, args.exposure_s)
    done: dict[str, list[dict]] = {}

    def interval(r: dict, key: str) -> str:
        ci = r["ci" + key]
        return (("-" if ci is None else f"{ci[0]:.2f}-{ci[1]:.2f}") + " | "
                + ("yes" if r["covered" + key] else "no"))

    for label, codecs, kw in cases:
        for codec, r in session(SimulationParams(**kw), args.seconds, codecs).items():
            print(f"| {label} | {codec} | {r['n_windows']} | {r['flow']:.3f} | "
                  f"{r['reg']:.3f} | {r['reg_shown']:.3f} | {r['reg_stated']:.3f} | "
                  f"{interval(r, '')} | {r['reg_unstated']:.3f} | "
                  f"{interval(r, '_unstated')} |", flush=True)
            group = f"{'alone' if label.startswith('alone') else 'all on'}, {codec}"
            done.setdefault(group, []).append(r)
    print(f"\n(all-on exposure {1e3 * args.exposure_s:.1f} ms)\n")
    print("| sessions | exposure | n | registration / truth: median (range) | "
          "sd of log ratio | within 1 ± 0.15 | interval holds truth (Wilson 95 %) |")
    print("|---|---|---|---|---|---|---|")
    pooled = [r for g, rows in done.items() if g in ("all on, mjpg", "all on, ffv1")
              for r in rows]
    for key in ("stated", "unstated"):
        for group, rows in done.items():
            print(_summary(group, rows, key))
        if pooled:
            print(_summary("all on, MJPEG + FFV1", pooled, key))
    print(f"\n{time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
