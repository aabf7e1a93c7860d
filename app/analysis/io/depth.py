"""``kinect/depth/``: the Kinect's depth frames, 16-bit PNG in millimetres.

One file per color frame, named ``<frame>.png`` by the color frame's index in
``frames.csv``; a pixel is the depth (the camera-space ``z``) in mm, 0 where the sensor
gave no reading. The image has the size of the depth intrinsics in
``calibration.json`` (512 x 424 on a Kinect v2). A session holds hundreds of frames, so
:class:`DepthFrames` reads one frame at a time when asked, and bundle validation
(:func:`check_depth_files`) reads every listed file's PNG header (33 bytes) but decodes
only one frame.
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import CameraIntrinsics

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["DepthFrames", "check_depth_files", "depth_frame_index", "read_depth_png"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_NAME = re.compile(r"^(0|[1-9][0-9]*)\.png$")
#: PNG colour type 0 (greyscale) at 16 bits per sample: the only depth layout accepted.
_GREY, _BITS = 0, 16


def depth_frame_index(file_name: str) -> int | None:
    """The color frame index of a depth file name ``<frame>.png``; None otherwise."""
    m = _NAME.match(file_name)
    return int(m.group(1)) if m else None


def _png_header(path: Path) -> tuple[int, int, int, int]:
    """``(width, height, bit_depth, colour_type)`` from a PNG's IHDR; raises ValueError."""
    with path.open("rb") as fh:
        head = fh.read(33)
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError("not a PNG file")
    width, height, bits, colour = struct.unpack(">IIBB", head[16:26])
    return width, height, bits, colour


def _size_problem(width: int, height: int, bits: int, colour: int,
                  intr: CameraIntrinsics) -> str | None:
    if (bits, colour) != (_BITS, _GREY):
        return (f"is a PNG of {bits}-bit samples, colour type {colour}; a depth frame is "
                "16-bit greyscale (millimetres)")
    if (width, height) != (intr.width, intr.height):
        return (f"is {width}x{height}; calibration.json's depth camera is "
                f"{intr.width}x{intr.height}")
    return None


def read_depth_png(path: Path | str, intr: CameraIntrinsics, *, name: str | None = None
                   ) -> np.ndarray:
    """One depth frame as ``(height, width)`` uint16 millimetres (0: no reading).

    Raises :class:`InvalidRecording` when the file is not a 16-bit single-channel PNG of
    the depth intrinsics' size."""
    path = Path(path)
    name = name or path.name
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InvalidRecording(Problem(name, "cannot be decoded as a PNG depth frame"))
    if img.dtype != np.uint16 or img.ndim != 2:
        chans = 1 if img.ndim == 2 else img.shape[2]
        raise InvalidRecording(Problem(name, f"is {img.dtype} with {chans} channel(s); a depth "
                                             "frame is 16-bit greyscale (millimetres)"))
    h, w = img.shape
    problem = _size_problem(w, h, _BITS, _GREY, intr)
    if problem:
        raise InvalidRecording(Problem(name, problem))
    return img


@dataclass(frozen=True)
class DepthFrames:
    """The bundle's depth folder: frames read one at a time, by color frame index."""

    folder: Path
    intrinsics: CameraIntrinsics
    name: str = "kinect/depth"

    def path(self, frame: int) -> Path:
        return self.folder / f"{int(frame)}.png"

    def read_mm(self, frame: int) -> np.ndarray | None:
        """Depth frame ``frame`` (uint16 mm), or None when the bundle has none for it.
        Raises :class:`InvalidRecording` for a file that is not a depth frame."""
        p = self.path(frame)
        if not p.is_file():
            return None
        return read_depth_png(p, self.intrinsics, name=f"{self.name}/{p.name}")


def check_depth_files(root: Path, folder: str, files: list[str],
                      intr: CameraIntrinsics | None, n_color_frames: int | None
                      ) -> list[Problem]:
    """Problems of the depth frames a manifest lists (bundle paths under ``folder``).

    Every file's name must be ``<frame>.png`` with ``frame`` a color frame index and its
    PNG header must say 16-bit greyscale of the depth intrinsics' size; the first frame is
    decoded as well. Only a few problems of each kind are listed."""
    prefix = folder.rstrip("/") + "/"
    listed = sorted(f for f in files if f.startswith(prefix))
    if intr is None:
        return [Problem(folder, "kinect.depth is declared but calibration.json has no 'depth' "
                                "intrinsics (its size and focal length are needed to read it)")]
    if not listed:
        return [Problem(folder, "kinect.depth is declared but the manifest lists no depth "
                                "frame under it")]
    problems: list[Problem] = []
    bad_names = [f for f in listed if "/" in f[len(prefix):]
                 or (k := depth_frame_index(f[len(prefix):])) is None
                 or (n_color_frames is not None and k >= n_color_frames)]
    for f in bad_names[:3]:
        problems.append(Problem(f, "a depth frame is named <frame>.png by a color frame index "
                                   f"of frames.csv (0 to {(n_color_frames or 1) - 1})"))
    if len(bad_names) > 3:
        problems.append(Problem(folder, f"{len(bad_names) - 3} more misnamed depth frames"))
    bad_format = 0
    for f in listed:
        try:
            problem = _size_problem(*_png_header(root / f), intr)
        except (OSError, ValueError) as exc:
            problem = f"cannot be read as a PNG: {exc}"
        if problem:
            bad_format += 1
            if bad_format <= 3:
                problems.append(Problem(f, problem))
    if bad_format > 3:
        problems.append(Problem(folder, f"{bad_format - 3} more depth frames of the wrong format"))
    if not problems:
        try:
            read_depth_png(root / listed[0], intr, name=listed[0])
        except InvalidRecording as exc:
            problems.extend(exc.problems)
    return problems
