"""The measurement methods a report can hold, by the name every layer uses.

``poff`` is the clinical method; ``kinect`` is the camera's own skeleton (baseline);
``accelerometer`` is the wrist IMU ground truth of validation sessions; ``marker`` is
the green-marker baseline of research sessions with a marker taped to the wrist;
``fusion`` is the camera + IMU Kalman filter of sessions that have both. The order is
the drawing and listing order everywhere (report, store, history, exports, figures).
"""
from __future__ import annotations

from typing import Final, Literal

MethodName = Literal["poff", "kinect", "accelerometer", "marker", "fusion"]

METHODS: Final[tuple[MethodName, ...]] = ("poff", "kinect", "accelerometer", "marker", "fusion")
#: The method the clinical summary, trends and verdicts are read from.
CLINICAL_METHOD: Final[MethodName] = "poff"
#: The ground truth other methods are compared against.
REFERENCE_METHOD: Final[MethodName] = "accelerometer"
#: Shown on a session's report and in research exports, kept out of the clinicians'
#: trends: the camera + IMU fusion needs a wrist IMU, which a contactless clinic session
#: does not have, and on the phantom it does not beat the accelerometer alone
#: (docs/benchmarks.md, "Camera + IMU fusion").
RESEARCH_ONLY_METHODS: Final[tuple[MethodName, ...]] = ("fusion",)
