"""The Kinect baseline: the skeleton's own wrist along the forearm normal
(:func:`~app.analysis.kinect.wrist_perpendicular_mm`), analysed on the body frames' own
timestamps at their own rate, beside POFF so a reader sees how much the flow adds."""
from __future__ import annotations

import time

from app.analysis.kinect import wrist_perpendicular_mm
from app.analysis.methods.chain import analyse_windows
from app.analysis.methods.context import MethodRun, SessionContext, WindowSignal
from app.analysis.methods.registry import MethodSpec
from app.analysis.windows import WindowSpan

NAME = "kinect"


def run(ctx: SessionContext) -> MethodRun:
    """The skeleton's wrist in each stationary window (the body frames between the
    window's first and last color frames)."""
    limb, body = ctx.limb, ctx.limb.body
    t0 = time.perf_counter()

    def signal_of(span: WindowSpan) -> WindowSignal:
        sl = body.between(limb.times_s[span.i0], limb.times_s[span.i1 - 1])
        x_mm = wrist_perpendicular_mm(body.elbow_m[sl], body.wrist_m[sl], limb.side)
        return WindowSignal(x_mm, body.times_s[sl])

    result, windows = analyse_windows(ctx, signal_of, body.rate_hz)
    return MethodRun(result, windows, timings_s={"spectra": time.perf_counter() - t0})


METHOD = MethodSpec(
    name=NAME, label="Kinect skeleton (baseline)", short="Kinect",
    legend="Kinect skeleton (baseline)", order=20, run_order=20,
    colour="orange", dash="dash", symbol="square", faint=True, skeleton=True,
    fhir_text="Kinect skeleton", fhir_device="Kinect v2 body stream", run=run,
)
