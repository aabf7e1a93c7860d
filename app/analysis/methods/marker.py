"""The green-marker baseline of research sessions (:mod:`~app.analysis.marker`): the
marker segmented by LDA in the color frames of the stationary windows, its centroid
along the forearm normal at its own depth, on the color frames' times. Runs when the
manifest declares a marker."""
from __future__ import annotations

import time

import numpy as np

from app.analysis.methods.chain import analyse_windows
from app.analysis.methods.context import MethodRun, SessionContext, WindowSignal
from app.analysis.methods.registry import MethodSpec, Stage
from app.analysis.recording import Recording
from app.analysis.windows import WindowSpan

NAME = "marker"


def applies(ctx: SessionContext) -> bool:
    """The manifest declares a marker."""
    return ctx.rec.manifest.marker is not None


def run(ctx: SessionContext) -> MethodRun:
    """The marker on the stationary windows' frames. A frame where the marker is not
    found makes its window not usable, with the reason."""
    from app.analysis.io.video import iter_color_frames
    from app.analysis.marker import (
        MarkerNotFound,
        marker_displacement_mm,
        track_marker,
        train_on_frame,
        window_marker_depth_m,
    )

    rec, limb, progress = ctx.rec, ctx.limb, ctx.progress
    assert rec.manifest.marker is not None
    colour = rec.manifest.marker.color
    t_start = time.perf_counter()
    warnings: list[str] = []
    video = rec.video
    still = ctx.still
    lo, hi = min(s.i0 for s in still), max(s.i1 for s in still)
    z_m = limb.wrist_m[:, 2].astype(np.float64)
    z_m = np.where(np.isfinite(z_m) & (z_m > 0), z_m, np.nanmedian(z_m))
    px_per_mm = rec.calibration.color.fx / (z_m * 1000.0)
    n = max(hi - lo, 1)
    progress(NAME, 0.0)
    # trained where the wrist is stillest (see app.analysis.marker, step 1)
    train_at = min((f for f in ctx.windows if f.stationary),
                   key=lambda f: f.travel_mm or 0.0).span.i0
    name = rec.manifest.video_file
    try:
        frame = next(iter(iter_color_frames(video.path, train_at, train_at + 1, name=name)))
        model, _ = train_on_frame(frame, train_at, limb.wrist_px, px_per_mm, video.width,
                                  video.height)
        track = track_marker(iter_color_frames(video.path, lo, hi, name=name), lo,
                             limb.wrist_px, px_per_mm, limb.times_s, video.width, video.height,
                             progress=lambda k: progress(NAME, k / n), model=model)
        lost_reason = None
    except MarkerNotFound as exc:
        track, lost_reason = None, f"no {colour} marker: {exc}"
        warnings.append(f"the manifest declares a {colour} marker but the "
                        f"training frame shows none ({exc}): no marker results")
    progress(NAME, 1.0)
    if track is not None and not track.found.all():
        n_lost = int((~track.found).sum())
        warnings.append(f"the marker was not found in {n_lost} of {track.found.size} tracked "
                        "frames: windows holding them are not usable for the marker")
    marker_z = _marker_depth(rec, track, z_m)
    sources: dict[int, str | None] = {}

    def signal_of(span: WindowSpan) -> WindowSignal:
        if track is None:
            raise ValueError(lost_reason)
        sl = slice(span.i0, span.i1)
        centroid, found = track.at(span.i0, span.i1)
        if not found.all():
            first = float(limb.times_s[span.i0 + int(np.argmin(found))])
            raise ValueError(f"the marker was not found in {int((~found).sum())} of "
                             f"{found.size} frames (first at {first:.2f} s)")
        depth_m, why_not = (float("nan"), "the bundle has no depth frames") if marker_z is None \
            else window_marker_depth_m(marker_z, span.i0, span.i1)
        sources[span.i0] = why_not
        if why_not is not None:
            depth_m = float(np.nanmedian(limb.wrist_m[sl, 2]))
        x_mm = marker_displacement_mm(centroid, depth_m, rec.calibration.color,
                                      limb.elbow_m[sl], limb.wrist_m[sl], limb.elbow_px[sl],
                                      limb.wrist_px[sl], limb.side,
                                      rec.calibration.depth_to_color)
        return WindowSignal(x_mm, limb.times_s[sl])

    result, windows = analyse_windows(ctx, signal_of, ctx.fs_hz)
    if marker_z is not None:
        warnings.extend(_marker_depth_notes(sources))
    return MethodRun(result, windows, warnings=tuple(warnings),
                     timings_s={NAME: time.perf_counter() - t_start})


def _marker_depth(rec: Recording, track, wrist_z_m: np.ndarray):
    """The marker's depth per tracked frame from the bundle's depth frames (a
    :class:`~app.analysis.marker.MarkerDepth`), or None without depth frames."""
    if track is None or rec.depth_dir is None or rec.calibration.depth is None:
        return None
    from app.analysis.io.depth import DepthFrames
    from app.analysis.marker import marker_depths_m

    kinect = rec.manifest.kinect
    frames = DepthFrames(rec.depth_dir, rec.calibration.depth,
                         name=kinect.depth if kinect is not None and kinect.depth else "depth")
    return marker_depths_m(track, frames.read_mm, wrist_z_m, rec.calibration)


def _marker_depth_notes(sources: dict[int, str | None]) -> list[str]:
    """What the marker's windows took their depth from, in words."""
    fallback = {i0: why for i0, why in sources.items() if why is not None}
    if not sources:
        return []
    head = (f"the marker's depth: the median depth of its pixels in the depth frames in "
            f"{len(sources) - len(fallback)} of {len(sources)} windows")
    if not fallback:
        return [head]
    first = next(iter(fallback.values()))
    return [f"{head}; the skeleton's wrist depth in {len(fallback)} ({first}"
            + (", and others" if len(fallback) > 1 else "") + ")"]


METHOD = MethodSpec(
    name=NAME, label="Green marker (baseline)", short="Marker", order=40, run_order=30,
    colour="reddish_purple", dash="dashdot", symbol="cross",
    fhir_text="Green wrist marker", fhir_device="Kinect v2 color stream",
    stages=(Stage(NAME, "tracking the marker", 3.0),),
    applies=applies, run=run,
)
