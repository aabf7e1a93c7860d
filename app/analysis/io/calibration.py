"""``kinect/calibration.json``: camera intrinsics, extrinsics, and the camera-space to
color-pixel map.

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

Camera space has its origin at the depth sensor; the color camera sits beside it.
``calibration.json`` may give the rigid map between them (optional)::

    "depth_to_color": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                       "translation_m": [0.052, 0.0, 0.0]}

``p_color = rotation @ p + translation_m``, both in camera-space axes (metres).
Skeletons without color coordinates (the ``labanotation_wide`` layout, unmappable
rows) are projected through it (:func:`joints_to_color_px`). Without it the Kinect
v2's nominal offset is assumed, :data:`NOMINAL_DEPTH_TO_COLOR`, and the report says
so: the color camera 52 mm from the depth sensor towards the sensor's right (−x), no
rotation; 52 mm is libfreenect2's ``ColorCameraParams.shift_m``, its Kinect v2
registration (``Registration::apply``) moves a depth point's color column by
``fx · 52 mm / z`` (28 px at 2 m in 1080p) in the mirrored image. A given calibration
always wins over the nominal offset. Distortion, when non-zero, is OpenCV's
``[k1, k2, p1, p2, k3]`` applied in the delivered (mirrored) image coordinates.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import Calibration, CameraIntrinsics, Extrinsics

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["IntrinsicsModel", "ExtrinsicsModel", "CalibrationModel", "NOMINAL_DEPTH_TO_COLOR",
           "parse_calibration", "read_calibration", "camera_to_color_px", "joints_to_color_px",
           "nominal_extrinsics_notes", "pydantic_problems"]

# Lengths of distortion vectors OpenCV accepts.
_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)
#: The Kinect v2's color camera relative to its depth sensor when calibration.json does
#: not say (see the module docstring for the source).
NOMINAL_DEPTH_TO_COLOR = Extrinsics(rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                                    translation_m=(0.052, 0.0, 0.0))
# How far from a rotation a depth_to_color matrix may be (rounding in the file).
_ROTATION_TOLERANCE = 1e-3
# Largest plausible distance between the two cameras of one device, m.
_MAX_BASELINE_M = 0.5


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


class ExtrinsicsModel(BaseModel):
    """``depth_to_color``: a proper rotation (3 x 3, rows) and a translation in metres."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rotation: list[list[float]]
    translation_m: list[float]

    @field_validator("rotation")
    @classmethod
    def _rotation(cls, v: list[list[float]]) -> list[list[float]]:
        r = np.asarray(v, dtype=np.float64) if all(len(row) == 3 for row in v) else None
        if r is None or r.shape != (3, 3) or not np.isfinite(r).all():
            raise ValueError("rotation must be 3 rows of 3 finite numbers")
        if (np.abs(r @ r.T - np.eye(3)).max() > _ROTATION_TOLERANCE
                or np.linalg.det(r) < 0):
            raise ValueError("rotation must be a proper rotation matrix (orthonormal, "
                             "determinant +1)")
        return v

    @field_validator("translation_m")
    @classmethod
    def _translation(cls, v: list[float]) -> list[float]:
        if len(v) != 3 or not np.isfinite(v).all():
            raise ValueError("translation_m must be 3 finite numbers (metres)")
        if float(np.linalg.norm(v)) > _MAX_BASELINE_M:
            raise ValueError(f"translation_m is {np.linalg.norm(v):.2f} m long; the cameras of "
                             f"one device are within {_MAX_BASELINE_M:g} m (metres, not mm?)")
        return v

    def to_extrinsics(self) -> Extrinsics:
        rows = tuple((float(a), float(b), float(c)) for a, b, c in self.rotation)
        x, y, z = (float(t) for t in self.translation_m)
        return Extrinsics(rotation=rows, translation_m=(x, y, z))


class CalibrationModel(BaseModel):
    """calibration.json: the color camera (required), the depth camera and the
    depth-to-color extrinsics (optional)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    color: IntrinsicsModel
    depth: IntrinsicsModel | None = None
    depth_to_color: ExtrinsicsModel | None = None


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
                       depth=None if model.depth is None else model.depth.to_intrinsics(),
                       depth_to_color=(None if model.depth_to_color is None
                                       else model.depth_to_color.to_extrinsics()))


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


def nominal_extrinsics_notes(calibration: Calibration, name: str = "calibration.json"
                             ) -> list[str]:
    """The warning to give when joints are projected without the file's extrinsics (none
    when the file gives them)."""
    if calibration.depth_to_color is not None:
        return []
    return [(f"{name} has no depth_to_color: joints without color coordinates were projected "
             "with the Kinect v2's nominal 52 mm between the depth sensor and the color camera "
             "(about 28 px at 2 m); a calibrated device gives it exactly")]


def joints_to_color_px(points_m: np.ndarray, calibration: Calibration) -> np.ndarray:
    """Project camera-space joints into the color image through the depth-to-color
    extrinsics (the file's, else :data:`NOMINAL_DEPTH_TO_COLOR`)."""
    extrinsics = calibration.depth_to_color or NOMINAL_DEPTH_TO_COLOR
    return camera_to_color_px(points_m, calibration.color, extrinsics)


def camera_to_color_px(points_m: np.ndarray, intr: CameraIntrinsics,
                       extrinsics: Extrinsics | None = None) -> np.ndarray:
    """Project Kinect camera-space points (metres) into the mirrored color image.

    Parameters
    ----------
    points_m : (N, 3) camera space, x to the sensor's left, y up, z forward.
    intr : the color camera's intrinsics.
    extrinsics : camera space to the color camera's frame; ``None``: the same frame
        (the color camera at the origin, as the phantom renders).

    Returns
    -------
    (N, 2) float64 ``(u, v)`` pixels, ``u = cx + fx x/z``, ``v = cy - fy y/z`` (then
    OpenCV distortion when the coefficients are not all zero). Rows with a non-finite
    coordinate or ``z <= 0`` (behind the camera) are NaN.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_m must have shape (N, 3), got {pts.shape}")
    if extrinsics is not None:
        pts = extrinsics.apply(pts)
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
