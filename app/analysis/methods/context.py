"""What a method is given (:class:`SessionContext`) and what it returns (:class:`MethodRun`,
one :class:`WindowOutcome` per window)."""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from app.analysis.detection import Detection
from app.analysis.limb import LimbAtFrames
from app.analysis.methods.registry import MethodSpec
from app.analysis.recording import Recording
from app.analysis.report import Alignment, AnalysisParameters, MethodResult, WindowResult
from app.analysis.window_metrics import WindowMetrics
from app.analysis.windows import WindowSpan, wrist_travel_mm

#: ``progress(stage, fraction)``: the stage running and how far it is, 0..1.
Progress = Callable[[str, float], None]


def no_progress(stage: str, fraction: float) -> None:
    """A progress callback that reports nothing."""
    return None


@dataclass(frozen=True)
class WindowFacts:
    """One window of the session and whether the limb was still in it (``travel_mm``:
    the wrist's largest excursion; ``None`` for a record without a skeleton)."""

    span: WindowSpan
    travel_mm: float | None
    stationary: bool


def window_facts(limb: LimbAtFrames, spans: list[WindowSpan], max_travel_mm: float
                 ) -> tuple[WindowFacts, ...]:
    """Each window's wrist travel, and whether it is stationary: the wrist travels less
    than ``max_travel_mm`` and the skeleton gives the elbow and wrist in its first
    frames (where POFF places its points)."""
    facts = []
    for s in spans:
        travel = wrist_travel_mm(limb.wrist_m[s.i0:s.i1])
        ok = (np.isfinite(travel) and travel < max_travel_mm
              and np.isfinite(limb.wrist_px[s.i0:s.i0 + 5]).all()
              and np.isfinite(limb.elbow_px[s.i0:s.i0 + 5]).all())
        facts.append(WindowFacts(s, travel, bool(ok)))
    return tuple(facts)


@dataclass(frozen=True)
class WindowSignal:
    """A window's displacement along the forearm normal as a method measured it (mm, at
    ``times_s`` on the Kinect time base, not yet uniform), with POFF's rigid-fit evidence
    (``flow_r2``, ``n_points``) and what its displacement is (``displacement``:
    ``"registration"`` or why the flow's track is used) where the method has it."""

    displacement_mm: np.ndarray
    times_s: np.ndarray
    flow_r2: float | None = None
    n_points: int | None = None
    displacement: str | None = None


@dataclass(frozen=True)
class WindowOutcome:
    """One window of one method: the report's :class:`WindowResult`, and what produced
    it for the methods that read it (``signal``, ``metrics``, the peak test
    ``detection`` with its noise floor), or why there is none (``error``, as raised)."""

    span: WindowSpan
    result: WindowResult
    signal: WindowSignal | None = None
    metrics: WindowMetrics | None = None
    detection: Detection | None = None
    error: str | None = None

    @property
    def floor_mm2_per_hz(self) -> float | None:
        """The window's noise floor at its peak (from the peak test), mm²/Hz."""
        return None if self.detection is None else self.detection.floor_mm2_per_hz


@dataclass(frozen=True)
class MethodRun:
    """A method's result on one session (``result`` ``None``: it gave none after all, the
    ``warnings`` say why), its windows, its warnings and timings, and what it adds to
    the report: the accelerometer's clock ``alignment``, POFF's ``flow_used``, fields of
    :class:`~app.analysis.report.SessionFacts` it measured (``session``)."""

    result: MethodResult | None
    windows: tuple[WindowOutcome, ...] = ()
    warnings: tuple[str, ...] = ()
    timings_s: Mapping[str, float] = field(default_factory=dict)
    alignment: Alignment | None = None
    flow_used: Literal["farneback", "dis"] | None = None
    session: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SessionContext:
    """What a method is given: the recording, its limb and windows, the parameters, the
    progress callback, and the runs of the methods that ran before it (``run_of``)."""

    rec: Recording
    limb: LimbAtFrames
    windows: tuple[WindowFacts, ...]
    params: AnalysisParameters
    progress: Progress = no_progress
    runs: Mapping[str, MethodRun] = field(default_factory=dict)

    @property
    def still(self) -> list[WindowSpan]:
        """The stationary windows."""
        return [f.span for f in self.windows if f.stationary]

    @property
    def fs_hz(self) -> float:
        """The video's frame rate, Hz."""
        return float(self.rec.video.fps)

    def run_of(self, name: str) -> MethodRun | None:
        """The run of method ``name`` on this session, if it ran before this one."""
        return self.runs.get(name)


#: A measurement method as the analysis runs it: given the session's context, returning
#: its run (the registry holds every method with its own types; this is theirs).
Method = MethodSpec[SessionContext, MethodRun]
