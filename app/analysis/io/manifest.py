"""Pydantic model of ``manifest.json`` (bundle format version 1).

The one definition of the upload contract in ``shared/RECORDING_FORMAT.md``:
the ingest API validates uploads with it and the analysis readers read with it.

Every free-text field has a length limit (the database column's, where it is stored)
and refuses control characters; ``acquired_at`` lies between 1990 and tomorrow;
``files`` lists at most :data:`MAX_MANIFEST_FILES` entries (see
:mod:`app.analysis.io.limits`).
"""
from __future__ import annotations

import re
from datetime import datetime
from typing import Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from app.analysis.io.limits import (
    identifier,
    in_date_range,
    multiline_text,
    no_control_chars,
    text,
)

#: Most files a manifest may list: the service's default archive entry limit.
MAX_MANIFEST_FILES = 100_000
#: Longest bundle path (the stored file's ``role`` column).
MAX_PATH_CHARS = 512

SHA256_RE = re.compile(r"^[0-9a-f]{64}$")

Limb = Literal["right_forearm", "left_forearm"]
Pose = Literal["outstretched", "vertical", "limb_touching", "rest"]
#: What the patient was asked to do (rest, postural or kinetic tremor).
Task = Literal["rest", "postural", "kinetic", "other"]
#: Levodopa state: ``off`` e.g. 12 h without a dose.
MedicationState = Literal["on", "off", "unknown"]
#: Deep brain stimulation at recording time; ``none``: no stimulator.
Stimulation = Literal["on", "off", "none", "unknown"]
#: Longest operator note a manifest may carry, characters.
MAX_NOTES_CHARS = 2000


def check_bundle_path(path: str) -> str:
    """Reject absolute paths, ``..`` components and backslashes in a bundle path."""
    if len(path) > MAX_PATH_CHARS:
        raise ValueError(f"path of {len(path)} characters: at most {MAX_PATH_CHARS}")
    no_control_chars(path)
    if not path or path.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", path):
        raise ValueError(f"path {path!r} must be relative to the bundle root")
    parts = path.replace("\\", "/").split("/")
    if any(p == ".." for p in parts):
        raise ValueError(f"path {path!r} must not contain '..'")
    if "\\" in path:
        raise ValueError(f"path {path!r} must use '/' separators")
    return path


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Patient(_Strict):
    external_id: identifier(128, min_length=1)  # type: ignore[valid-type]


class KinectPart(_Strict):
    video: str
    frames: str
    body: str
    body_format: Literal["long", "labanotation_wide"] = "long"
    body_id: int | text(64) | None = Field(None, ge=0, le=2**63 - 1)  # type: ignore[valid-type]
    calibration: str
    depth: str | None = None

    @field_validator("video", "frames", "body", "calibration", "depth")
    @classmethod
    def _relative(cls, v: str | None) -> str | None:
        return None if v is None else check_bundle_path(v)


class AzureKinectPart(_Strict):
    """An Azure Kinect / Orbbec Femto capture (``docs/recording-azure-kinect.md``)."""

    #: The k4arecorder Matroska file (color, depth, IR, IMU, calibration attachment).
    recording: str
    #: The Body Tracking SDK's JSON for that recording.
    body: str
    body_id: int | None = Field(None, ge=0, le=2**31 - 1)

    @field_validator("recording", "body")
    @classmethod
    def _relative(cls, v: str) -> str:
        return check_bundle_path(v)


class AccelerometerPart(_Strict):
    file: str
    format: Literal["ide", "csv"]
    channel: int | None = Field(None, ge=0, le=255)
    units: Literal["g", "mg", "m/s2"] | None = None
    time_unit: Literal["s", "us"] | None = None
    #: This service's extension (``docs/pipeline.md``): the IDE channel holding the
    #: angular rate; default the file's only rotation channel.
    gyroscope_channel: int | None = Field(None, ge=0, le=255)
    #: This service's extension: the unit of a csv's gyroscope columns when their header
    #: does not name it.
    gyroscope_units: Literal["deg/s", "rad/s"] | None = None
    device: text(128) | None = None  # type: ignore[valid-type]
    placement: text(128) | None = None  # type: ignore[valid-type]

    @field_validator("file")
    @classmethod
    def _relative(cls, v: str) -> str:
        return check_bundle_path(v)

    @model_validator(mode="after")
    def _gyroscope_fields_match_format(self) -> AccelerometerPart:
        if self.format == "csv" and self.gyroscope_channel is not None:
            raise ValueError("gyroscope_channel is for an ide file (a csv has gyroscope columns)")
        if self.format == "ide" and self.gyroscope_units is not None:
            raise ValueError("gyroscope_units is for a csv file (an ide channel names its unit)")
        return self

    # A csv accelerometer's units come from here or from its header (``Time (s)``,
    # ``X (g)``); the reader reports a unit named nowhere, or named twice differently.


#: Marker colours the marker baseline can segment (``app.analysis.marker``).
MarkerColor = Literal["green"]


class MarkerPart(_Strict):
    """A coloured marker taped on the dorsal forearm near the wrist (this service's
    extension of the bundle format; ``app.analysis.marker`` tracks it)."""

    color: MarkerColor = Field(description="the marker's colour (only green is segmented)")


class Manifest(_Strict):
    """``manifest.json`` of a session bundle."""

    format: Literal["tremor-session"]
    format_version: Literal[1]
    patient: Patient
    acquired_at: datetime
    station_id: identifier(128, min_length=1)  # type: ignore[valid-type]
    limb: Limb
    pose: Pose = "outstretched"
    clothing: text(64) | None = None  # type: ignore[valid-type]
    task: Task = "postural"
    medication_state: MedicationState = "unknown"
    last_dose_at: datetime | None = None
    stimulation: Stimulation = "unknown"
    notes: multiline_text(MAX_NOTES_CHARS) | None = None  # type: ignore[valid-type]
    #: The camera that recorded the session: a Kinect v2 (``kinect``) or an Azure
    #: Kinect / Orbbec Femto (``azure_kinect``).
    capture: Literal["kinect_v2", "azure_kinect"] = "kinect_v2"
    kinect: KinectPart | None = None
    azure_kinect: AzureKinectPart | None = None
    accelerometer: AccelerometerPart | None = None
    #: A marker on the wrist that the color video shows (``None``: no marker).
    marker: MarkerPart | None = None
    #: How long each color frame was exposed, µs (this service's extension; ``None``:
    #: not stated). The Kinect v2 SDK gives it per frame
    #: (``ColorFrame.ColorCameraSettings.ExposureTime``): the session's median; on an
    #: Azure Kinect the manual exposure set for the recording (``k4arecorder
    #: --exposure-control``; its Matroska tags carry none). At most 1/15 s, the longest
    #: frame interval (the Kinect v2's low-light rate).
    color_exposure_us: float | None = Field(None, gt=0, le=1e6 / 15)
    files: dict[str, str] = Field(max_length=MAX_MANIFEST_FILES)

    @model_validator(mode="after")
    def _capture_part(self) -> Manifest:
        part, other = (("kinect", "azure_kinect") if self.capture == "kinect_v2"
                       else ("azure_kinect", "kinect"))
        if getattr(self, part) is None:
            raise ValueError(f"capture {self.capture!r} needs the {part!r} part")
        if getattr(self, other) is not None:
            raise ValueError(f"capture {self.capture!r} takes no {other!r} part")
        return self

    @field_validator("acquired_at", "last_dose_at")
    @classmethod
    def _aware(cls, v: datetime | None, info: ValidationInfo) -> datetime | None:
        if v is None:
            return None
        if v.tzinfo is None or v.utcoffset() is None:
            raise ValueError(
                f"{info.field_name} must carry a time zone (e.g. 2026-12-01T10:00:00Z)")
        return in_date_range(v)

    @model_validator(mode="after")
    def _dose_before_recording(self) -> Manifest:
        if self.last_dose_at is not None and self.last_dose_at > self.acquired_at:
            raise ValueError(
                "last_dose_at must not be after acquired_at (the dose before the recording)")
        return self

    @field_validator("files")
    @classmethod
    def _hashes(cls, v: dict[str, str]) -> dict[str, str]:
        for path, digest in v.items():
            check_bundle_path(path)
            if not SHA256_RE.match(digest):
                raise ValueError(f"files[{path!r}] is not a lowercase SHA-256 hex digest")
        return v

    @property
    def side(self) -> Literal["Right", "Left"]:
        """Kinect joint-name suffix of the analysed limb."""
        return "Right" if self.limb == "right_forearm" else "Left"

    @property
    def video_file(self) -> str:
        """The bundle path of the color video (the MKV for an Azure Kinect capture)."""
        return self.kinect.video if self.kinect is not None else self._azure.recording

    @property
    def body_file(self) -> str:
        """The bundle path of the skeleton file."""
        return self.kinect.body if self.kinect is not None else self._azure.body

    @property
    def _azure(self) -> AzureKinectPart:
        assert self.azure_kinect is not None  # the validator requires one part or the other
        return self.azure_kinect

    def referenced_files(self) -> list[str]:
        """Every file the manifest points at (the depth folder excluded)."""
        if self.kinect is None:
            refs = [self._azure.recording, self._azure.body]
        else:
            refs = [self.kinect.video, self.kinect.frames, self.kinect.body,
                    self.kinect.calibration]
        if self.accelerometer is not None:
            refs.append(self.accelerometer.file)
        return refs
