"""The color video, through OpenCV (FFmpeg backend): probing, counting, gray frames.

Frame count
-----------
``frames.csv`` must have one row per decoded frame, so the check needs the number of
frames the decoder will deliver. Measured (``bench/io_video_count.py``) on files
written by ``cv2.VideoWriter`` (mp4v, MJPG, FFV1) and by imageio-ffmpeg's ffmpeg
(H.264, FFV1, MJPEG), constant and variable frame rate:

* MP4/MOV: ``CAP_PROP_FRAME_COUNT`` is the sample table's count and equals the
  decoded count in every case, constant or variable rate. It is trusted (no decoding).
* MKV/WebM: the container stores no count; OpenCV estimates duration x frame rate,
  which is right at constant rate and wrong at variable rate (1080p, 90 frames with
  the rate halved after frame 45, as the Kinect does in low light: 89 reported for 68
  decoded).
* AVI: the header counts index entries, which include the empty "drop" chunks ffmpeg
  writes for variable rate (87-89 reported for 68 decoded).

For the untrusted containers the packets of the video stream are counted with
ffmpeg's stream copy (``-c copy -f null``: reads the file, decodes nothing), which
equalled the decoded count in every case and decodes nothing (timings:
``bench/io_check_bundle.py``, ``docs/benchmarks.md``); when the ffmpeg binary is missing
the frames are counted by ``grab()`` (which decodes).
"""
from __future__ import annotations

import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io.jpeg_band import (
    decode_jpeg_gray_band,
    jpeg_restart_band,
    jpeg_sequential_sof_offset,
    simplejpeg_module,
)
from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = [
    "MJPEG_FOURCCS",
    "ColorFrame",
    "VideoProbe",
    "container_of",
    "count_frames",
    "iter_color_frames",
    "iter_gray_frames",
    "iter_gray_roi_frames",
    "probe_video",
    "roi_fast_path",
]

MJPEG_FOURCCS = frozenset(["MJPG"])


class VideoProbe(NamedTuple):
    """What :func:`probe_video` finds: frame count, size in pixels, codec FourCC."""

    n_frames: int
    width: int
    height: int
    codec: str
    count_method: str  # "container", "ffmpeg-copy" or "grab"


def container_of(path: Path) -> str:
    """``"mp4"`` (ISO BMFF / QuickTime), ``"mkv"`` (EBML), ``"avi"`` (RIFF) or ``"other"``."""
    with Path(path).open("rb") as handle:
        head = handle.read(12)
    if head[4:8] in (b"ftyp", b"moov", b"mdat", b"wide", b"free", b"skip"):
        return "mp4"
    if head[:4] == b"\x1a\x45\xdf\xa3":
        return "mkv"
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return "avi"
    return "other"


def _fourcc(cap: cv2.VideoCapture) -> str:
    code = int(cap.get(cv2.CAP_PROP_FOURCC))
    text = code.to_bytes(4, "little").decode("ascii", errors="replace")
    return text.strip("\x00 ") or "?"


def _open(path: Path, name: str) -> cv2.VideoCapture:
    if not path.is_file():
        raise InvalidRecording(Problem(name, "video file not found"))
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise InvalidRecording(Problem(name, "OpenCV cannot open the video (unknown container "
                                             "or codec)"))
    return cap


def _ffmpeg_packet_count(path: Path) -> int | None:
    """Video packets counted by ffmpeg's stream copy (no decoding); None if unavailable."""
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:  # the binary is optional at run time
        return None
    try:
        done = subprocess.run([exe, "-nostdin", "-hide_banner", "-i", str(path), "-map", "0:v:0",
                               "-c", "copy", "-f", "null", "-"],
                              capture_output=True, text=True, timeout=3600, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    counts = re.findall(r"frame=\s*(\d+)", done.stderr)
    if done.returncode != 0 or not counts:
        return None
    return int(counts[-1])


def count_frames(path: Path | str, *, exact: bool = False, name: str | None = None
                 ) -> tuple[int, str]:
    """Number of frames the decoder will deliver, and how it was found.

    ``exact=True`` counts by ``grab()`` whatever the container (slow: decodes).
    """
    path = Path(path)
    name = name or path.name
    cap = _open(path, name)
    try:
        reported = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if not exact and container_of(path) == "mp4" and reported > 0:
            return reported, "container"
        if not exact:
            counted = _ffmpeg_packet_count(path)
            if counted is not None:
                return counted, "ffmpeg-copy"
        n = 0
        while cap.grab():
            n += 1
        return n, "grab"
    finally:
        cap.release()


def probe_video(path: Path | str, *, name: str | None = None) -> VideoProbe:
    """Open the video, decode its first frame and find its frame count, size and codec.

    Decodes one frame only (to prove the codec works) unless the container's count is
    untrusted and ffmpeg is missing; see the module docstring for the measurements.
    Raises :class:`InvalidRecording` when the video cannot be opened or decoded.
    """
    path = Path(path)
    name = name or path.name
    cap = _open(path, name)
    try:
        ok, frame = cap.read()
        if not ok or frame is None:
            raise InvalidRecording(Problem(name, "OpenCV opens the video but cannot decode its "
                                                 "first frame"))
        height, width = frame.shape[:2]
        codec = _fourcc(cap)
    finally:
        cap.release()
    n_frames, method = count_frames(path, name=name)
    return VideoProbe(n_frames=n_frames, width=int(width), height=int(height), codec=codec,
                      count_method=method)


def _luma_is_gray(path: Path) -> bool:
    """Whether the decoder's raw first plane (``CONVERT_RGB`` off) is the frame's luma.

    For planar YUV streams (H.264, mp4v, MJPEG, most FFV1) OpenCV then hands back the Y
    plane as an (H, W) uint8 image without the YUV->BGR->gray round trip. Packed RGB
    streams (FFV1 from cv2.VideoWriter is bgr0) give other shapes and fall back to
    BGR->gray. The test compares frame 0 both ways.
    """
    raw_cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    bgr_cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        raw_cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        ok_raw, raw = raw_cap.read()
        ok_bgr, bgr = bgr_cap.read()
    finally:
        raw_cap.release()
        bgr_cap.release()
    if not (ok_raw and ok_bgr) or raw is None or bgr is None or raw.ndim != 2:
        return False
    if raw.dtype != np.uint8 or raw.shape != bgr.shape[:2]:
        return False
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float64).ravel()
    luma = raw.astype(np.float64).ravel()
    if gray.std() < 1.0 or luma.std() < 1.0:  # a flat frame proves nothing either way
        return bool(np.abs(luma.mean() - gray.mean()) < 20.0)
    return bool(np.corrcoef(luma, gray)[0, 1] > 0.99)


def _skip_frames(cap: cv2.VideoCapture, start: int, name: str) -> None:
    """Advance ``cap`` past its first ``start`` frames without decoding them."""
    for index in range(start):
        if not cap.grab():
            raise InvalidRecording(Problem(name, f"video ends at frame {index}, before the "
                                                 f"requested start frame {start}"))


def _read_from(cap: cv2.VideoCapture, start: int, stop: int | None, name: str
               ) -> Iterator[tuple[int, np.ndarray]]:
    """``(index, data)`` of frames ``start .. stop-1`` read from ``cap`` (to the end with
    ``stop=None``); raises :class:`InvalidRecording` if the video ends before ``stop``."""
    _skip_frames(cap, start, name)
    index = start
    while stop is None or index < stop:
        ok, data = cap.read()
        if not ok or data is None:
            if stop is not None:
                raise InvalidRecording(Problem(name, f"video ends at frame {index}, before "
                                                     f"the requested stop frame {stop}"))
            return
        yield index, data
        index += 1


def iter_gray_frames(path: Path | str, start: int = 0, stop: int | None = None, *,
                     name: str | None = None) -> Iterator[np.ndarray]:
    """Yield frames ``start, start+1, ..., stop-1`` as uint8 grayscale (H, W) arrays.

    Decodes sequentially from the first frame; frames before ``start`` are skipped with
    ``grab()`` (no conversion). With ``stop=None`` it runs to the end of the video.
    For planar YUV video the gray image is the decoded luma plane as coded (video-range
    8-bit luma for H.264, i.e. an affine map of BGR2GRAY: levels 16-235 instead of
    0-255); otherwise it is ``cv2.cvtColor(frame, COLOR_BGR2GRAY)``. Raises
    :class:`InvalidRecording` if the video ends before ``stop``.
    """
    if start < 0 or (stop is not None and stop < start):
        raise ValueError(f"need 0 <= start <= stop, got start={start}, stop={stop}")
    path = Path(path)
    name = name or path.name
    use_luma = _luma_is_gray(path) if path.is_file() else False
    cap = _open(path, name)
    try:
        if use_luma:
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        for _, frame in _read_from(cap, start, stop, name):
            yield frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    finally:
        cap.release()


def roi_fast_path(path: Path | str) -> bool:
    """Whether :func:`iter_gray_roi_frames` decodes ``path`` by partial JPEG decoding.

    True for MJPEG video (any container OpenCV's FFmpeg opens) whose first raw packet is
    a sequential JPEG, when simplejpeg is installed; False otherwise (other codecs go
    through :func:`iter_gray_frames`).
    """
    path = Path(path)
    if simplejpeg_module() is None or not path.is_file():
        return False
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened() or _fourcc(cap) not in MJPEG_FOURCCS:
            return False
        if not cap.set(cv2.CAP_PROP_FORMAT, -1):
            return False
        ok, packet = cap.read()
        return bool(ok and packet is not None and packet.dtype == np.uint8
                    and jpeg_sequential_sof_offset(packet.reshape(-1)) is not None)
    finally:
        cap.release()


def iter_gray_roi_frames(path: Path | str, roi_px: tuple[int, int, int, int], start: int = 0,
                         stop: int | None = None, *, name: str | None = None,
                         fast: bool | None = None) -> Iterator[np.ndarray]:
    """Yield the rectangle ``roi_px = (x0, y0, x1, y1)`` (pixels, ``[x0, x1) x [y0, y1)``)
    of frames ``start .. stop-1`` as uint8 gray ``(y1 - y0, x1 - x0)`` arrays.

    For MJPEG (:func:`roi_fast_path`) each frame's packet is read undecoded and only luma
    rows are decoded (:func:`decode_jpeg_gray_band`): with restart markers the MCU rows of
    the ROI (from the last restart at a row start above it), else rows 0 to ``y1``
    (:mod:`app.analysis.io.jpeg_band`; speed in ``docs/benchmarks.md``). The pixels are
    those of ``cv2.imdecode(..., IMREAD_GRAYSCALE)``
    (within 1 grey level of :func:`iter_gray_frames`'s FFmpeg luma). Other codecs:
    :func:`iter_gray_frames` cropped. ``fast=False`` forces the latter, ``fast=True``
    raises ValueError where the fast path cannot run. Raises :class:`InvalidRecording`
    if the video ends before ``stop``, ValueError for a rectangle outside the frame.
    """
    x0, y0, x1, y1 = (int(v) for v in roi_px)
    if x0 < 0 or y0 < 0 or x1 <= x0 or y1 <= y0:
        raise ValueError(f"need 0 <= x0 < x1 and 0 <= y0 < y1, got roi_px={roi_px}")
    if start < 0 or (stop is not None and stop < start):
        raise ValueError(f"need 0 <= start <= stop, got start={start}, stop={stop}")
    path = Path(path)
    name = name or path.name
    usable = roi_fast_path(path)
    if fast and not usable:
        raise ValueError(f"{name}: the partial-decode path needs MJPEG video and simplejpeg")
    if not (usable if fast is None else fast):
        for gray in iter_gray_frames(path, start, stop, name=name):
            if x1 > gray.shape[1] or y1 > gray.shape[0]:
                raise ValueError(f"roi_px={roi_px} exceeds the {gray.shape[1]}x{gray.shape[0]} "
                                 "frame")
            yield gray[y0:y1, x0:x1]
        return
    cap = _open(path, name)
    try:
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if x1 > width or y1 > height:
            raise ValueError(f"roi_px={roi_px} exceeds the {width}x{height} frame")
        cap.set(cv2.CAP_PROP_FORMAT, -1)
        for index, packet in _read_from(cap, start, stop, name):
            try:
                gray = decode_jpeg_gray_band(packet, y0, y1)
            except ValueError as exc:
                raise InvalidRecording(Problem(name, f"frame {index}: {exc}")) from exc
            yield gray[:, x0:x1]
    finally:
        cap.release()


#: Rows decoded beyond a color band on each side (chroma upsampling context).
CHROMA_CONTEXT_PX = 16


class ColorFrame:
    """One color frame whose BGR rows are decoded on demand, band by band.

    From an MJPEG packet (``packet``) with restart markers only the MCU rows of the band
    asked for are entropy-decoded (:func:`~app.analysis.io.jpeg_band.jpeg_restart_band`,
    simplejpeg); any other packet, or a band that cannot be cut, is decoded whole once
    (``cv2.imdecode``). A frame from another codec is given decoded (``image``).
    """

    def __init__(self, *, packet: np.ndarray | None = None, image: np.ndarray | None = None,
                 name: str = "video", index: int = 0):
        if (packet is None) == (image is None):
            raise ValueError("give exactly one of packet and image")
        self._packet, self._image, self._name, self.index = packet, image, name, index

    def _whole(self) -> np.ndarray:
        if self._image is None:
            assert self._packet is not None
            image = cv2.imdecode(self._packet.reshape(-1), cv2.IMREAD_COLOR)
            if image is None:
                raise InvalidRecording(Problem(self._name,
                                               f"frame {self.index}: not a decodable JPEG"))
            self._image = image
        return self._image

    def rows(self, y0_px: int, y1_px: int) -> np.ndarray:
        """BGR uint8 rows ``[y0_px, y1_px)``, shape ``(y1 - y0, W, 3)``."""
        if not 0 <= y0_px < y1_px:
            raise ValueError(f"need 0 <= y0_px < y1_px, got {y0_px}, {y1_px}")
        if self._image is None and self._packet is not None:
            band = self._band(y0_px, y1_px)
            if band is not None:
                return band
        return self._whole()[y0_px:y1_px]

    def _band(self, y0_px: int, y1_px: int) -> np.ndarray | None:
        """The rows from a cut JPEG, or None where the packet does not allow it. The cut
        reaches :data:`CHROMA_CONTEXT_PX` rows past the band on both sides: 4:2:0 chroma
        is upsampled from its neighbouring rows, which a cut at the band's edge lacks."""
        sj = simplejpeg_module()
        if sj is None:
            return None
        assert self._packet is not None
        lo = max(0, y0_px - CHROMA_CONTEXT_PX)
        band = None
        for hi in (y1_px + CHROMA_CONTEXT_PX, y1_px):  # the second at the image's bottom
            try:
                band = jpeg_restart_band(self._packet, lo, hi)
                break
            except ValueError:
                continue
        if band is None:
            return None
        data, offset, exact = band
        try:
            bgr = sj.decode_jpeg(data, colorspace="BGR", strict=exact)
        except ValueError:
            return None
        first = offset + (y0_px - lo)
        if bgr.shape[0] < first + y1_px - y0_px:
            return None
        return bgr[first:first + y1_px - y0_px]


def iter_color_frames(path: Path | str, start: int = 0, stop: int | None = None, *,
                      name: str | None = None) -> Iterator[ColorFrame]:
    """Yield frames ``start .. stop-1`` as :class:`ColorFrame` (decoded on demand).

    MJPEG video with simplejpeg (:func:`roi_fast_path`) is read packet by packet,
    undecoded; other codecs are decoded by FFmpeg to BGR. Raises
    :class:`InvalidRecording` if the video ends before ``stop``.
    """
    if start < 0 or (stop is not None and stop < start):
        raise ValueError(f"need 0 <= start <= stop, got start={start}, stop={stop}")
    path = Path(path)
    name = name or path.name
    packets = roi_fast_path(path)
    cap = _open(path, name)
    try:
        if packets:
            cap.set(cv2.CAP_PROP_FORMAT, -1)
        for index, data in _read_from(cap, start, stop, name):
            yield (ColorFrame(packet=data, name=name, index=index) if packets
                   else ColorFrame(image=data, name=name, index=index))
    finally:
        cap.release()
