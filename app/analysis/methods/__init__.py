"""The measurement methods, one module each, and the window chain they share.

``poff`` (the clinical method: pose and optical flow), ``kinect`` (the skeleton's own
wrist, baseline), ``accelerometer`` (the wrist IMU, ground truth of validation sessions),
``marker`` (the green marker of research sessions) and ``fusion`` (camera + IMU Kalman
filter, research only). :mod:`.registry` finds them; :mod:`.context` holds what a method
is given (:class:`~.context.SessionContext`) and what it returns
(:class:`~.context.MethodRun`, with one typed :class:`~.context.WindowOutcome` per
window); :mod:`.chain` is the shared window chain (a window's displacement through the
spectra, its quality, the method's summary and stitched trace).
:func:`app.analysis.analyze.analyze_session` runs every method that applies, in run order.

How to add a method (e.g. the wrist in RGB-only video): one new module here, say
``rgb.py``, defining ``METHOD = MethodSpec(...)``:

- ``name`` (what the report's ``methods.<name>``, the store and the exports call it),
  ``label`` and ``short`` (the dashboard's words; ``legend`` if the figures' legend
  should read otherwise), ``fhir_text`` and ``fhir_device`` (the FHIR Observation's
  method and device);
- ``colour``, ``dash`` and ``symbol``, none of them another method's (the registry
  refuses a repeat), and ``faint`` for a baseline drawn behind the others;
- ``order`` (listing order) and ``run_order`` (after the methods it reads from);
- ``stages``: its progress stages, each with the dashboard's words and its share of the
  progress bar (the pipeline's percentages are derived from them);
- ``research_only`` (kept out of the clinicians' trends), ``applies(ctx)`` (whether a
  session supports it: ``None`` for every session);
- ``run(ctx)``: build a ``signal_of(span) -> WindowSignal`` (the window's displacement
  along the forearm normal) and return ``MethodRun(*analyse_windows(ctx, signal_of,
  fs_hz))``; read other methods' results with ``ctx.run_of(name)``, return warnings in
  the run (never append to a shared list).

Nothing else changes: the report, history, palette, figures, words, research table,
FHIR and the research page list methods from the registry.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from app.analysis.methods.registry import (
    ByMethod,
    MethodName,
    MethodSpec,
    Stage,
    analysis_stages,
    by_method,
    clinical,
    in_run_order,
    names,
    reference,
    register,
    registered,
    research_only,
    skeleton,
    spec,
    unregister,
)

__all__ = [
    "CLINICAL_METHOD",
    "METHODS",
    "REFERENCE_METHOD",
    "RESEARCH_ONLY_METHODS",
    "ByMethod",
    "MethodName",
    "MethodSpec",
    "Stage",
    "analysis_stages",
    "by_method",
    "clinical",
    "in_run_order",
    "names",
    "reference",
    "register",
    "registered",
    "research_only",
    "skeleton",
    "spec",
    "unregister",
]

if TYPE_CHECKING:  # pragma: no cover
    #: Every method's name, in listing order.
    METHODS: tuple[str, ...]
    #: The method the clinical summary, trends and verdicts are read from.
    CLINICAL_METHOD: str
    #: The ground truth other methods are compared against.
    REFERENCE_METHOD: str
    #: Shown on a session's report and in research exports, kept out of the clinicians'
    #: trends.
    RESEARCH_ONLY_METHODS: tuple[str, ...]

_CONSTANTS = {
    "METHODS": names,
    "CLINICAL_METHOD": lambda: clinical().name,
    "REFERENCE_METHOD": lambda: reference().name,
    "RESEARCH_ONLY_METHODS": research_only,
}


def __getattr__(name: str) -> Any:
    """The registry's lists as constants, read when asked (PEP 562): the methods are found
    on first use, after the modules they import are loaded."""
    if name in _CONSTANTS:
        return _CONSTANTS[name]()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
