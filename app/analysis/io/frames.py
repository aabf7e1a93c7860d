"""``kinect/frames.csv``: the device time of every color frame.

Header ``frame,timestamp_us``; one row per color frame in decode order, ``frame``
running 0, 1, ..., n-1 and ``timestamp_us`` (device RelativeTime in microseconds)
strictly increasing. Intervals are not assumed constant: the Kinect v2 drops to
15 fps in low light.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io._csvtext import ProblemList, header_problem, open_rows

__all__ = ["FRAMES_HEADER", "read_frames", "frame_times_s"]

FRAMES_HEADER = ["frame", "timestamp_us"]


def read_frames(path: Path | str, *, name: str | None = None) -> np.ndarray:
    """Read frames.csv and return the color frame timestamps in µs (float64, shape (n,)).

    Raises :class:`InvalidRecording` naming the header, each bad row (a few of each
    kind), a gap or repeat in the frame index, and a timestamp that does not increase.
    """
    path = Path(path)
    name = name or path.name
    rows = open_rows(path, name)
    header = next(rows, None)
    if header is None:
        raise InvalidRecording(Problem(name, "file is empty "
                                             "(expected header 'frame,timestamp_us')"))
    if [h.lower() for h in header] != FRAMES_HEADER:
        raise header_problem(name, header, FRAMES_HEADER)
    found = ProblemList(name)
    stamps: list[float] = []
    prev = -math.inf
    for line_no, row in enumerate(rows, start=2):
        if not row or row == [""]:
            continue
        if len(row) != 2:
            found.add("columns", f"line {line_no}: expected 2 columns, got {len(row)}")
            continue
        try:
            frame = int(row[0])
            stamp = float(row[1])
        except ValueError:
            found.add("number", f"line {line_no}: frame must be an integer and timestamp_us a "
                                f"number, got {row[0]!r}, {row[1]!r}")
            continue
        if not math.isfinite(stamp):
            found.add("finite", f"line {line_no}: timestamp_us is {row[1]!r}, must be finite")
            continue
        expected = len(stamps)
        if frame != expected:
            found.add("index", f"line {line_no}: frame index {frame}, expected {expected} "
                               "(indices must run 0..n-1 without gaps)")
        if stamp <= prev:
            found.add("order", f"line {line_no}: timestamp_us {row[1]} is not greater than the "
                               f"previous {prev:.0f} (timestamps must strictly increase)")
        prev = stamp
        stamps.append(stamp)
    if not stamps and not found.problems:
        found.add("empty", "no frame rows after the header")
    found.raise_if_any()
    return np.asarray(stamps, dtype=np.float64)


def frame_times_s(timestamps_us: np.ndarray) -> np.ndarray:
    """Seconds from the first color frame (the Kinect time base of :mod:`recording`)."""
    ts = np.asarray(timestamps_us, dtype=np.float64)
    return (ts - ts[0]) / 1e6
