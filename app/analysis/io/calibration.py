"""``kinect/calibration.json``: camera intrinsics, and the camera-space to color-pixel map.

Conventions
-----------
Kinect camera space (``CameraSpacePoint``): metres, origin at the depth sensor, x to
the sensor's left, y up, z forward. Kinect v2 color frames are delivered mirrored
(the subject's right hand appears on the image's right side, as in a mirror), so a
point with larger x (further to the sensor's left) lands at a larger column ``u``::

    u = cx + fx * x / z
    v = cy - fy * y / z

:func:`camera_to_color_px` is the single definition of this map: the readers use it
for skeletons without color coordinates and the phantom generator uses it to draw
its joints, so both agree by construction.

Approximation: the calibration format has no depth-to-color extrinsics, so the color
camera is taken as co-located with the depth sensor (the real offset is about 5 cm
along x on the Kinect v2; at 2-4 m this shifts pixels by a near-constant amount and
does not change motion, which is what the analysis measures). Distortion, when
non-zero, is OpenCV's ``[k1, k2, p1, p2, k3]`` applied in the delivered (mirrored)
image coordinates.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.recording import Calibration, CameraIntrinsics

__all__ = ["IntrinsicsModel", "CalibrationModel", "parse_calibration", "read_calibration",
           "camera_to_color_px", "pydantic_problems"]

# Lengths of distortion vectors OpenCV accepts.
_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)


class IntrinsicsModel(BaseModel):
    """One camera's pinhole intrinsics as written in calibration.json."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    fx: float = Field(gt=0, allow_inf_nan=False)
    fy: float = Field(gt=0, allow_inf_nan=False)
    cx: float = Field(allow_inf_nan=False)
    cy: float = Field(allow_inf_nan=False)
    distortion: list[float] = Field(default_factory=lambda: [0.0] * 5)

    @field_validator("distortion")
    @classmethod
    def _distortion(cls, v: list[float]) -> list[float]:
        if len(v) not in _DISTORTION_LENGTHS:
            raise ValueError(f"distortion must have {', '.join(map(str, _DISTORTION_LENGTHS))}"
                             f" coefficients (OpenCV [k1, k2, p1, p2, k3, ...]), got {len(v)}")
        if not all(np.isfinite(v)):
            raise ValueError("distortion coefficients must be finite")
        return v

    def to_intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(width=self.width, height=self.height, fx=self.fx, fy=self.fy,
                                cx=self.cx, cy=self.cy, distortion=tuple(self.distortion))


class CalibrationModel(BaseModel):
    """calibration.json: the color camera (required) and the depth camera (optional)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    color: IntrinsicsModel
    depth: IntrinsicsModel | None = None


def pydantic_problems(error: ValidationError, path: str, prefix: str = "") -> list[Problem]:
    """One :class:`Problem` per pydantic error, the message led by the field path."""
    problems = []
    for err in error.errors():
        loc = ".".join(str(part) for part in err["loc"])
        field = f"{prefix}{loc}" if loc else (prefix.rstrip(".") or "document")
        problems.append(Problem(path, f"{field}: {err['msg']}"))
    return problems


def parse_calibration(data: object, *, name: str = "calibration.json") -> Calibration:
    """Validate an already-decoded calibration document.

    Raises :class:`InvalidRecording` with one problem per invalid field.
    """
    try:
        model = CalibrationModel.model_validate(data)
    except ValidationError as exc:
        raise InvalidRecording(pydantic_problems(exc, name)) from None
    return Calibration(color=model.color.to_intrinsics(),
                       depth=None if model.depth is None else model.depth.to_intrinsics())


def read_calibration(path: Path | str, *, name: str | None = None) -> Calibration:
    """Read ``calibration.json`` into a :class:`Calibration`.

    Parameters
    ----------
    path : file to read.
    name : how problems name the file (its path in the bundle); default the file name.
    """
    path = Path(path)
    name = name or path.name
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidRecording(Problem(name, f"cannot read calibration: {exc}")) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidRecording(Problem(name, f"not valid JSON: {exc}")) from None
    return parse_calibration(data, name=name)


def camera_to_color_px(points_m: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Project Kinect camera-space points (metres) into the mirrored color image.

    Parameters
    ----------
    points_m : (N, 3) camera space, x to the sensor's left, y up, z forward.
    intr : the color camera's intrinsics.

    Returns
    -------
    (N, 2) float64 ``(u, v)`` pixels, ``u = cx + fx x/z``, ``v = cy - fy y/z`` (then
    OpenCV distortion when the coefficients are not all zero). Rows with a non-finite
    coordinate or ``z <= 0`` (behind the camera) are NaN.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_m must have shape (N, 3), got {pts.shape}")
    out = np.full((pts.shape[0], 2), np.nan)
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    if not ok.any():
        return out
    good = pts[ok]
    dist = np.asarray(intr.distortion, dtype=np.float64)
    if not dist.any():
        z = good[:, 2]
        out[ok, 0] = intr.cx + intr.fx * good[:, 0] / z
        out[ok, 1] = intr.cy - intr.fy * good[:, 1] / z
        return out
    # In OpenCV's frame (x right, y down in the image) the mirrored Kinect point is
    # (x, -y, z): then u = cx + fx x/z and v = cy - fy y/z before distortion.
    obj = np.column_stack([good[:, 0], -good[:, 1], good[:, 2]]).reshape(-1, 1, 3)
    k = np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])
    img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), k, dist)
    out[ok] = img.reshape(-1, 2)
    return out
