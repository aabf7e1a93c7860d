"""Body tracking of an Azure Kinect / Orbbec Femto recording: the Body Tracking SDK's JSON.

The SDK's offline processor (``k4abt_offline_processor recording.mkv body.json``)
writes one JSON document::

    {"k4abt_sdk_version": "1.1.2", "joint_names": ["PELVIS", ..., "EAR_RIGHT"],
     "frames": [{"timestamp_usec": 800222, "frame_id": 0, "num_bodies": 1,
                 "bodies": [{"body_id": 1,
                             "joint_positions": [[x, y, z] x 32],      # mm
                             "joint_orientations": [[w, x, y, z] x 32],
                             "confidence_level": [c x 32]}]}]}          # optional

``timestamp_usec`` is the depth capture's device time (µs, the recording's clock);
positions are millimetres in the depth camera's frame (x right, y down, z forward).
``confidence_level`` is the SDK's ``k4abt_joint_confidence_level_t`` per joint; the
offline processor omits it and exporters that call ``k4abt_frame_get_body_skeleton``
can add it. It maps to the tracking states POFF uses:

=============  ====  ==============================
confidence     code  state
=============  ====  ==============================
NONE           0     not tracked (out of range)
LOW            1     inferred (predicted, not seen)
MEDIUM, HIGH   2, 3  tracked
=============  ====  ==============================

Without ``confidence_level`` every joint is *inferred*: positions are used, but the
quality report does not count them as tracked (a guess of "tracked" would hide a
lost wrist). The 32 SDK joints get the Kinect v2 names the analysis uses (PELVIS is
SpineBase, SPINE_CHEST SpineShoulder, HANDTIP HandTip ...; the SDK's extra joints
keep their own names: ClavicleLeft, Nose, EyeLeft, EarLeft ...). Positions become
Kinect camera space (metres, x to the sensor's left, y up, z forward: ``(-x, -y, z) /
1000``) and color pixels are the SDK point projected through the depth-to-color
extrinsics and the color camera's Brown-Conrady model (``cv2.projectPoints``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io.calibration import pydantic_problems
from app.analysis.io.k4a_calibration import K4aCalibration
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import INFERRED, NOT_TRACKED, TRACKED, JointTrack, Skeleton

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["K4ABT_JOINTS", "KINECT_NAME", "CONFIDENCE_TO_STATE", "read_k4abt_json"]

#: ``k4abt_joint_id_t`` order.
K4ABT_JOINTS: tuple[str, ...] = (
    "PELVIS", "SPINE_NAVEL", "SPINE_CHEST", "NECK", "CLAVICLE_LEFT", "SHOULDER_LEFT",
    "ELBOW_LEFT", "WRIST_LEFT", "HAND_LEFT", "HANDTIP_LEFT", "THUMB_LEFT", "CLAVICLE_RIGHT",
    "SHOULDER_RIGHT", "ELBOW_RIGHT", "WRIST_RIGHT", "HAND_RIGHT", "HANDTIP_RIGHT",
    "THUMB_RIGHT", "HIP_LEFT", "KNEE_LEFT", "ANKLE_LEFT", "FOOT_LEFT", "HIP_RIGHT",
    "KNEE_RIGHT", "ANKLE_RIGHT", "FOOT_RIGHT", "HEAD", "NOSE", "EYE_LEFT", "EAR_LEFT",
    "EYE_RIGHT", "EAR_RIGHT")

_SPECIAL = {"PELVIS": "SpineBase", "SPINE_NAVEL": "SpineMid", "SPINE_CHEST": "SpineShoulder",
            "HANDTIP_LEFT": "HandTipLeft", "HANDTIP_RIGHT": "HandTipRight"}


def _kinect_name(sdk: str) -> str:
    if sdk in _SPECIAL:
        return _SPECIAL[sdk]
    return "".join(part.capitalize() for part in sdk.split("_"))


#: SDK joint name -> the Kinect v2 JointType name (or the SDK joint in CamelCase).
KINECT_NAME: dict[str, str] = {j: _kinect_name(j) for j in K4ABT_JOINTS}
#: ``k4abt_joint_confidence_level_t`` -> tracking state.
CONFIDENCE_TO_STATE = {0: NOT_TRACKED, 1: INFERRED, 2: TRACKED, 3: TRACKED}

_N = len(K4ABT_JOINTS)


class _Body(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    body_id: int
    joint_positions: list[list[float]] = Field(min_length=_N, max_length=_N)
    confidence_level: list[int] | None = Field(default=None, min_length=_N, max_length=_N)


class _Frame(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    timestamp_usec: float
    bodies: list[_Body] = []


class _Document(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    joint_names: list[str] | None = None
    frames: list[_Frame] = Field(min_length=1)


def _parse(path: Path, name: str) -> _Document:
    try:
        raw = json.loads(path.read_bytes())
    except OSError as exc:
        raise InvalidRecording(Problem(name, f"cannot open: {exc}")) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InvalidRecording(Problem(name, f"not valid JSON: {exc}")) from None
    try:
        doc = _Document.model_validate(raw)
    except ValidationError as exc:
        raise InvalidRecording(pydantic_problems(exc, name)) from None
    if doc.joint_names is not None and [j.upper() for j in doc.joint_names] != list(K4ABT_JOINTS):
        raise InvalidRecording(Problem(name, "joint_names are not the Body Tracking SDK's 32 "
                                             "joints in k4abt_joint_id_t order"))
    stamps = np.array([f.timestamp_usec for f in doc.frames])
    if (np.diff(stamps) <= 0).any():
        first = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 1
        raise InvalidRecording(Problem(name, f"timestamp_usec does not increase at frame {first}"))
    return doc


def _choose_body(doc: _Document, body_id: int | str | None, name: str) -> int:
    counts: dict[int, int] = {}
    for frame in doc.frames:
        for body in frame.bodies:
            counts[body.body_id] = counts.get(body.body_id, 0) + 1
    if not counts:
        raise InvalidRecording(Problem(name, "no body in any frame"))
    if body_id is None:
        return max(counts, key=lambda b: counts[b])  # ties: the body seen first
    try:
        wanted = int(body_id)
    except (TypeError, ValueError):
        raise InvalidRecording(Problem(name, f"body_id {body_id!r} is not a number")) from None
    if wanted not in counts:
        raise InvalidRecording(Problem(name, f"no body {wanted} (bodies: "
                                             f"{', '.join(map(str, sorted(counts)))})"))
    return wanted


def _color_px(points_mm: np.ndarray, calibration: K4aCalibration) -> np.ndarray:
    """SDK depth-frame points (mm, N x 3) to color pixels (N x 2; NaN behind the camera)."""
    c = calibration.color
    rvec, _ = cv2.Rodrigues(calibration.depth_to_color_rotation)
    matrix = np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])
    px, _ = cv2.projectPoints(points_mm.reshape(-1, 1, 3), rvec,
                              calibration.depth_to_color_translation_mm, matrix,
                              np.asarray(c.distortion, dtype=np.float64))
    px = px.reshape(-1, 2)
    in_color = points_mm @ calibration.depth_to_color_rotation.T \
        + calibration.depth_to_color_translation_mm
    px[in_color[:, 2] <= 0] = np.nan
    return px


def read_k4abt_json(path: Path | str, *, t0_us: float, calibration: K4aCalibration,
                    body_id: int | str | None = None, name: str | None = None) -> Skeleton:
    """Read the chosen body of a Body Tracking SDK JSON as a :class:`Skeleton`.

    Parameters
    ----------
    path : the JSON file.
    t0_us : device time of the first color frame (µs, the recording's clock).
    calibration : the recording's calibration (color pixels of each joint).
    body_id : the body to return; default the body present in the most frames.
    name : how problems name the file (its path in the bundle).
    """
    path = Path(path)
    name = name or path.name
    doc = _parse(path, name)
    chosen = _choose_body(doc, body_id, name)
    times, positions, confidence = [], [], []
    for frame in doc.frames:
        body = next((b for b in frame.bodies if b.body_id == chosen), None)
        if body is None:
            continue
        times.append(frame.timestamp_usec)
        positions.append(body.joint_positions)
        confidence.append(body.confidence_level or [1] * _N)
    try:
        sdk_mm = np.asarray(positions, dtype=np.float64)  # frames x 32 x 3
    except ValueError:
        sdk_mm = np.empty(0)
    if sdk_mm.shape[1:] != (_N, 3) or not np.isfinite(sdk_mm).all():
        raise InvalidRecording(Problem(name, f"body {chosen}: joint_positions must be 32 finite "
                                             "[x, y, z] triples per frame"))
    levels = np.asarray(confidence)
    if not np.isin(levels, list(CONFIDENCE_TO_STATE)).all():
        raise InvalidRecording(Problem(name, "confidence_level values must be 0 to 3 "
                                             "(k4abt_joint_confidence_level_t)"))
    states = np.vectorize(CONFIDENCE_TO_STATE.get)(levels).astype(np.int8)
    t_s = (np.asarray(times, dtype=np.float64) - t0_us) / 1e6
    px = _color_px(sdk_mm.reshape(-1, 3), calibration).reshape(len(times), _N, 2)
    kinect_m = sdk_mm * np.array([-1.0, -1.0, 1.0]) / 1000.0
    joints = {KINECT_NAME[j]: JointTrack(name=KINECT_NAME[j], times_s=t_s,
                                         position_m=np.ascontiguousarray(kinect_m[:, i]),
                                         color_px=np.ascontiguousarray(px[:, i]),
                                         state=states[:, i])
              for i, j in enumerate(K4ABT_JOINTS)}
    return Skeleton(body_id=str(chosen), joints=joints)
