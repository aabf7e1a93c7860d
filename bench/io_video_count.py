"""Which frame count can the bundle check trust? Prints one row per codec/container.

For videos written by cv2.VideoWriter (mp4v, MJPG, FFV1) and by imageio-ffmpeg's ffmpeg
(H.264, FFV1, MJPEG; constant rate, and variable rate where the rate halves half-way
as the Kinect v2 does in low light) it compares OpenCV's CAP_PROP_FRAME_COUNT, the
count of ffmpeg's stream copy (no decoding) and the decoded count by grab(), with the
time each takes, and the time of ``probe_video`` (what the bundle check runs).

    .venv/bin/python bench/io_video_count.py [--width 1920 --height 1080 --frames 90]
"""
from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import cv2
import imageio_ffmpeg
import numpy as np

from app.analysis.io.video import _ffmpeg_packet_count, container_of, probe_video


def _frames(width: int, height: int, n: int):
    rng = np.random.default_rng(0)
    base = cv2.resize((rng.random((height // 8, width // 8, 3)) * 255).astype(np.uint8),
                      (width, height), interpolation=cv2.INTER_CUBIC)
    for i in range(n):
        yield np.roll(base, i, axis=1)


def _write_cv2(path: Path, fourcc: str, width: int, height: int, n: int) -> bool:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (width, height))
    if not vw.isOpened():
        return False
    for f in _frames(width, height, n):
        vw.write(f)
    vw.release()
    return True


def _write_ffmpeg(path: Path, codec_args: list[str], width: int, height: int, n: int,
                  vfr: bool) -> None:
    exe = imageio_ffmpeg.get_ffmpeg_exe()
    vf = ["-vf", f"select='lte(n\\,{n // 2})+gt(n\\,{n // 2})*not(mod(n\\,2))'",
          "-fps_mode", "vfr"] if vfr else []
    proc = subprocess.Popen([exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "bgr24",
                             "-s", f"{width}x{height}", "-r", "30", "-i", "-", *vf, *codec_args,
                             str(path)], stdin=subprocess.PIPE)
    for f in _frames(width, height, n):
        proc.stdin.write(f.tobytes())
    proc.stdin.close()
    proc.wait()


def _measure(path: Path) -> dict:
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    t = time.perf_counter()
    reported = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    t_rep = time.perf_counter() - t
    t = time.perf_counter()
    grabbed = 0
    while cap.grab():
        grabbed += 1
    t_grab = time.perf_counter() - t
    cap.release()
    t = time.perf_counter()
    copied = _ffmpeg_packet_count(path)
    t_copy = time.perf_counter() - t
    t = time.perf_counter()
    probe = probe_video(path)
    t_probe = time.perf_counter() - t
    return dict(reported=reported, copied=copied, grabbed=grabbed, t_rep=t_rep, t_copy=t_copy,
                t_grab=t_grab, probe=probe, t_probe=t_probe)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--frames", type=int, default=90)
    a = ap.parse_args()
    w, h, n = a.width, a.height, a.frames
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for fourcc, ext in [("mp4v", "mp4"), ("MJPG", "avi"), ("MJPG", "mkv"), ("FFV1", "avi"),
                            ("FFV1", "mkv")]:
            p = d / f"cv2_{fourcc}.{ext}"
            if _write_cv2(p, fourcc, w, h, n):
                cases.append((f"cv2.VideoWriter {fourcc}", p))
        for label, args in [("h264", ["-c:v", "libx264", "-preset", "veryfast", "-crf", "18",
                                       "-pix_fmt", "yuv420p"]),
                            ("ffv1", ["-c:v", "ffv1"]), ("mjpeg", ["-c:v", "mjpeg", "-q:v", "2"])]:
            for ext in ("mp4", "mkv", "avi"):
                for vfr in (False, True):
                    p = d / f"ff_{label}_{'vfr' if vfr else 'cfr'}.{ext}"
                    _write_ffmpeg(p, args, w, h, n, vfr)
                    cases.append((f"ffmpeg {label} {'VFR' if vfr else 'CFR'}", p))
        print(f"{w}x{h}, {n} frames written (VFR: every other frame dropped after frame {n // 2})")
        print(f"{'writer':<26} {'cont':<4} {'grab':>5} {'report':>6} {'copy':>5} {'probe':>5} "
              f"{'probe how':<11} {'t_grab s':>8} {'t_copy s':>8} {'t_probe s':>9}")
        for label, p in cases:
            m = _measure(p)
            print(f"{label:<26} {container_of(p):<4} {m['grabbed']:>5} {m['reported']:>6} "
                  f"{m['copied']!s:>5} {m['probe'].n_frames:>5} {m['probe'].count_method:<11} "
                  f"{m['t_grab']:>8.3f} {m['t_copy']:>8.3f} {m['t_probe']:>9.3f}"
                  + ("" if m["probe"].n_frames == m["grabbed"] else "   <-- probe wrong"))


if __name__ == "__main__":
    main()
