"""Typed recording objects: what the readers produce and the methods consume.

Time bases
----------
* Kinect times (``*_s`` on :class:`JointTrack` and :class:`ColorVideo`) are seconds
  from the **first color frame** (``frames.csv`` row 0), on the Kinect clock.
* Accelerometer times are seconds on the accelerometer file's **own** clock, as the
  file gives them (the alignment finds the offset between the two clocks).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.analysis.io.manifest import Manifest

# Kinect v2 tracking states.
NOT_TRACKED, INFERRED, TRACKED = 0, 1, 2


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels; distortion is OpenCV's ``[k1, k2, p1, p2, k3]``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Extrinsics:
    """A rigid map between camera frames: ``p' = rotation @ p + translation_m`` (metres,
    Kinect camera-space axes: x to the sensor's left, y up, z forward)."""

    rotation: tuple[tuple[float, float, float], ...]
    translation_m: tuple[float, float, float]

    def apply(self, points_m: np.ndarray) -> np.ndarray:
        """``(N, 3)`` points in the target frame."""
        return (np.asarray(points_m, dtype=np.float64) @ np.asarray(self.rotation).T
                + np.asarray(self.translation_m))


@dataclass(frozen=True)
class Calibration:
    """``depth_to_color``: camera space (the depth sensor's) to the color camera's frame,
    as ``calibration.json`` gives it; ``None`` when it does not."""

    color: CameraIntrinsics
    depth: CameraIntrinsics | None = None
    depth_to_color: Extrinsics | None = None


@dataclass(frozen=True)
class ColorVideo:
    """The color video and its per-frame times.

    ``frame_times_s[i]`` is the time of decoded frame ``i``; ``timestamps_us`` are the
    raw ``frames.csv`` values (device RelativeTime).
    """

    path: Path
    frame_times_s: np.ndarray
    timestamps_us: np.ndarray
    width: int
    height: int
    codec: str

    @property
    def n_frames(self) -> int:
        return int(self.frame_times_s.size)

    @property
    def fps(self) -> float:
        """Median frame rate (the Kinect drops to 15 fps in low light)."""
        if self.n_frames < 2:
            return float("nan")
        return float(1.0 / np.median(np.diff(self.frame_times_s)))


@dataclass(frozen=True)
class JointTrack:
    """One joint of one body over time, on the Kinect time base.

    ``position_m``: (N, 3) camera space (x left, y up, z forward); ``color_px``: (N, 2)
    color-image pixels (NaN where unmappable); ``state``: (N,) 0/1/2.
    """

    name: str
    times_s: np.ndarray
    position_m: np.ndarray
    color_px: np.ndarray
    state: np.ndarray


@dataclass(frozen=True)
class Skeleton:
    """The analysed body: its joints by Kinect JointType name."""

    body_id: str
    joints: dict[str, JointTrack]

    def joint(self, name: str) -> JointTrack:
        from app.analysis.errors import InvalidRecording

        try:
            return self.joints[name]
        except KeyError:
            raise InvalidRecording(f"body {self.body_id} has no {name} joint") from None


@dataclass(frozen=True)
class AccelRecording:
    """Tri-axial acceleration in m/s², gravity included, on the file's own clock;
    with the same device's angular rate when the file has a gyroscope.

    ``gyro_rad_s`` (N × 3, rad/s, sensor axes) is sampled at ``gyro_times_s`` on the
    same clock (a device's gyroscope may run at its own rate); both ``None`` without one.
    ``notes``: what the reader chose or noticed (the gyroscope channel it picked, a
    saturated axis), in words for the report's warnings.
    """

    times_s: np.ndarray
    accel_ms2: np.ndarray
    source: str
    channel: int | None = None
    gyro_times_s: np.ndarray | None = None
    gyro_rad_s: np.ndarray | None = None
    notes: tuple[str, ...] = ()

    @property
    def rate_hz(self) -> float:
        """Median sample rate (sample steps may be uneven)."""
        return float(1.0 / np.median(np.diff(self.times_s)))


@dataclass(frozen=True)
class Recording:
    """Everything in one bundle, read and typed."""

    root: Path
    manifest: Manifest
    video: ColorVideo
    calibration: Calibration
    skeleton: Skeleton
    accelerometer: AccelRecording | None = None
    depth_dir: Path | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def side(self) -> str:
        return self.manifest.side
