"""Video writers for the phantom's codecs.

* ``h264``: libx264, CRF 18 (``crf``), ``yuv420p`` (``chroma``: ``yuv422p``, ``yuv444p``),
  preset ``veryfast``, through the FFmpeg binary of the ``imageio-ffmpeg`` package; raw BGR
  frames are piped to its stdin, so encoding runs in a second process beside the renderer.
* ``ffv1``: lossless FFV1 in Matroska, same pipe: RGB (``bgr0``) by default, YUV 4:2:2 or
  4:2:0 with ``chroma`` (then only the chroma subsampling loses anything).
* ``mjpg``: JPEG quality 95 (``mjpeg_quality``), 4:2:0 (``chroma``: 4:2:2, 4:4:4)
  (``cv2.imencode``, libjpeg-turbo) muxed into AVI by
  FFmpeg, with one restart interval per MCU row (a DRI segment and RSTn markers every
  ``ceil(width / 16)`` MCUs, as the Azure Kinect's encoder writes them, every 450 MCUs
  there): the ROI decode (``app.analysis.io.video``) then entropy-decodes only the MCU
  rows it needs. The markers cost 2 bytes per MCU row plus the bits padding each row to
  a byte: +0.044 % on the 60 s 1080p phantom of ``bench/speed.py`` (238 bytes on a 536 KB
  frame), and change no decoded pixel (the DCT coefficients are the same); OpenCV and
  FFmpeg open and count the frames as before. ``restart_markers=False`` writes none.
* ``mp4v``: MPEG-4 part 2: OpenCV's writer at its default quality (a deliberately lossy
  case), or, with ``mp4v_qscale``, FFmpeg's ``mpeg4`` encoder at that fixed quantiser
  (``-q:v``, 2 best), piped like H.264.

OpenCV encoding runs in a background thread (OpenCV releases the GIL while encoding),
FFmpeg in its own process: with every codec the encoder works beside the renderer.

Fidelity, measured on a 0.5 mm, 5 Hz tremor of a sleeved forearm at 4 m in 1080p
(one-parameter Lucas-Kanade of the forearm rotation against a noise-free reference,
slope of measured against true wrist displacement): MJPEG q95 1.00 (r = 0.9996,
18 MB/s); H.264 CRF 18 (default tune) 0.51 (r = 0.87, 0.22 MB/s): its dead-zone
quantisation erases sub-pixel motion of weak texture, which is what the recording
contract warns about. Hence the phantom's default codec is ``mjpg``.
"""
from __future__ import annotations

import queue
import subprocess
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

MJPEG_QUALITY = 95
#: Luma pixels across one MCU at each chroma subsampling (the MCU is 16 px wide when
#: chroma is halved horizontally, 8 px at 4:4:4).
MJPEG_MCU_PX = {"4:2:0": 16, "4:2:2": 16, "4:4:4": 8}
H264_CRF = 18
H264_PRESET = "veryfast"
_JPEG_SAMPLING = {"4:2:0": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
                  "4:2:2": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
                  "4:4:4": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444}
#: FFmpeg pixel formats of the YUV codecs per chroma subsampling (FFV1 at 4:4:4 codes RGB).
_YUV_PIX_FMT = {"4:2:0": "yuv420p", "4:2:2": "yuv422p", "4:4:4": "yuv444p"}


def ffmpeg_exe() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def mjpeg_mcus_per_row(width_px: int, chroma: str = "4:2:0") -> int:
    """MCUs in one row of the phantom's JPEGs: the restart interval of one MCU row."""
    return -(-int(width_px) // MJPEG_MCU_PX[chroma])


class VideoSink:
    """Write uint8 BGR frames of a fixed size with one of the phantom's codecs."""

    def __init__(self, path: Path, codec: str, width: int, height: int, fps: float, *,
                 restart_markers: bool = True, crf: int = H264_CRF,
                 mp4v_qscale: int | None = None, chroma: str | None = None,
                 mjpeg_quality: int = MJPEG_QUALITY):
        chroma = chroma or ("4:4:4" if codec == "ffv1" else "4:2:0")
        if chroma not in _YUV_PIX_FMT:
            raise ValueError(f"chroma must be 4:4:4, 4:2:2 or 4:2:0, got {chroma!r}")
        if codec == "mp4v" and chroma != "4:2:0":
            raise ValueError("mp4v (MPEG-4 part 2) codes 4:2:0 only")
        self.path, self.codec, self.size = Path(path), codec, (width, height)
        self._proc: subprocess.Popen | None = None
        self._writer: cv2.VideoWriter | None = None
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.n_frames = 0
        self._jpeg_params = [cv2.IMWRITE_JPEG_QUALITY, int(mjpeg_quality),
                             cv2.IMWRITE_JPEG_SAMPLING_FACTOR, _JPEG_SAMPLING[chroma]]
        if restart_markers:  # one restart interval per MCU row (see the module docstring)
            self._jpeg_params += [cv2.IMWRITE_JPEG_RST_INTERVAL,
                                  mjpeg_mcus_per_row(width, chroma)]
        ff = [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y"]
        tail = ["-an", "-fflags", "+bitexact", "-map_metadata", "-1", str(self.path)]
        ffv1_fmt = "bgr0" if chroma == "4:4:4" else _YUV_PIX_FMT[chroma]
        piped = {"h264": ["-c:v", "libx264", "-preset", H264_PRESET, "-crf", str(int(crf)),
                          "-pix_fmt", _YUV_PIX_FMT[chroma]],
                 "ffv1": ["-c:v", "ffv1", "-level", "3", "-pix_fmt", ffv1_fmt]}
        if mp4v_qscale is not None:
            piped["mp4v"] = ["-c:v", "mpeg4", "-q:v", str(int(mp4v_qscale)),
                             "-pix_fmt", "yuv420p", "-tag:v", "mp4v"]
        if codec in piped:
            out_args = piped[codec]
            cmd = ff + ["-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{width}x{height}",
                        "-framerate", f"{fps:.6f}", "-i", "-", *out_args] + tail
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        elif codec == "mjpg":
            # JPEG-encode here (libjpeg-turbo, quality 95) and let FFmpeg only mux the
            # JPEGs into AVI: OpenCV's built-in MJPEG writer takes 60-75 ms per 1080p
            # frame, cv2.imencode about 15 ms.
            cmd = ff + ["-f", "mjpeg", "-framerate", f"{fps:.6f}", "-i", "-", "-c:v", "copy"] + tail
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            self._start_thread()
        elif codec == "mp4v":
            self._writer = cv2.VideoWriter(str(self.path), cv2.CAP_FFMPEG,
                                           cv2.VideoWriter.fourcc(*"mp4v"), fps, (width, height))
            if not self._writer.isOpened():
                raise RuntimeError(f"OpenCV cannot open a {codec} writer for {self.path}")
            self._start_thread()
        else:
            raise ValueError(f"codec must be mjpg, mp4v, ffv1 or h264, got {codec!r}")

    def write(self, frame: np.ndarray) -> None:
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise ValueError(f"frame must be uint8 {self.size[1]}x{self.size[0]}x3, got "
                             f"{frame.dtype} {frame.shape}")
        if self._thread is not None:
            if self._error is not None:
                raise RuntimeError(f"video writer failed: {self._error}")
            assert self._queue is not None
            self._queue.put(frame)
        else:
            self._pipe(np.ascontiguousarray(frame).data)
        self.n_frames += 1

    def _pipe(self, data) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        try:
            self._proc.stdin.write(data)
        except BrokenPipeError:
            raise RuntimeError(f"ffmpeg stopped: {self._stderr()}") from None

    def _start_thread(self) -> None:
        self._queue = queue.Queue(maxsize=4)
        self._thread = threading.Thread(target=self._drain, name="phantom-video", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        assert self._queue is not None
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            try:
                if self._error is not None:
                    continue
                if self._writer is not None:
                    self._writer.write(frame)
                else:
                    ok, jpeg = cv2.imencode(".jpg", frame, self._jpeg_params)
                    if not ok:
                        raise RuntimeError("JPEG encoding failed")
                    self._pipe(jpeg.data)
            except BaseException as exc:  # pragma: no cover - reported by write/close
                self._error = exc

    def _stop_thread(self) -> None:
        if self._thread is not None:
            assert self._queue is not None
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def _stderr(self) -> str:
        if self._proc is None or self._proc.stderr is None:
            return ""
        return self._proc.stderr.read().decode(errors="replace").strip()

    def close(self) -> None:
        self._stop_thread()
        if self._proc is not None:
            assert self._proc.stdin is not None and self._proc.stderr is not None
            self._proc.stdin.close()
            rc = self._proc.wait()
            err = self._stderr()
            self._proc.stderr.close()
            self._proc = None
            if rc != 0:
                raise RuntimeError(f"ffmpeg failed ({rc}) writing {self.path}: {err}")
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._error is not None:
            raise RuntimeError(f"video writer failed writing {self.path}: {self._error}")

    def abort(self) -> None:
        if self._thread is not None:
            self._error = self._error or RuntimeError("aborted")
            self._stop_thread()
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait()
            self._proc = None
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> VideoSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
