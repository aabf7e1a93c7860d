"""The camera + IMU Kalman fusion (:mod:`~app.analysis.fusion`), research only: on each
of POFF's windows an extended Kalman filter and smoother predicted with the IMU along
the accelerometer's aligned axis and corrected with POFF's displacement, its noise from
the noise floor POFF measured in that window and the clock alignment's own error; a
window whose camera samples disagree with the IMU beyond their noise, or lag it by the
tremor's phase beyond the alignment's error, is refused with that reason
(:func:`~app.analysis.fusion.nis_check`); the smoothed displacement at the frame times
then goes through the same windows, spectra and quality as POFF. Runs when the
accelerometer's clock locked."""
from __future__ import annotations

import time

import numpy as np

from app.analysis.errors import AnalysisError
from app.analysis.methods import accelerometer, poff
from app.analysis.methods.chain import analyse_windows
from app.analysis.methods.context import MethodRun, SessionContext, WindowOutcome, WindowSignal
from app.analysis.methods.registry import MethodSpec, Stage
from app.analysis.report import Alignment
from app.analysis.windows import WindowSpan

NAME = "fusion"
#: The vertical in camera space (y up) and how far off it may be: a station's Kinect
#: stands level on its mount to within a few degrees; 10° leaves room.
CAMERA_UP, CAMERA_UP_ERROR_DEG = np.array([0.0, 1.0, 0.0]), 10.0


def _locked(ctx: SessionContext) -> Alignment | None:
    """The accelerometer's alignment when its clock locked (it has results), else None."""
    imu = ctx.run_of(accelerometer.NAME)
    if imu is None or imu.result is None or imu.alignment is None:
        return None
    return imu.alignment


def applies(ctx: SessionContext) -> bool:
    """The session has an IMU whose clock locked, along a known axis."""
    alignment = _locked(ctx)
    return alignment is not None and alignment.axis_sensor is not None


def run(ctx: SessionContext) -> MethodRun:
    """The fusion on POFF's windows; no result (with a warning) when the IMU's track
    along the axis cannot be built."""
    from app.analysis.fusion import (
        CLOCK_SIGMA_S,
        FusionNoise,
        camera_sigma_m,
        fuse_axis,
        leak_prior,
        nis_check,
    )
    from app.analysis.imu_track import imu_axis_track

    acc, alignment, camera = ctx.rec.accelerometer, _locked(ctx), ctx.run_of(poff.NAME)
    assert acc is not None and alignment is not None and alignment.axis_sensor is not None
    assert camera is not None
    params, limb, progress, fs_hz = ctx.params, ctx.limb, ctx.progress, ctx.fs_hz
    t0 = time.perf_counter()
    progress(NAME, 0.0)
    try:
        imu = imu_axis_track(acc, alignment.axis_sensor, alignment.offset_s,
                             alignment.drift_ppm, params.band_hz)
    except (ValueError, AnalysisError) as exc:
        return MethodRun(None, warnings=(
            f"the camera and the IMU could not be fused ({exc}): fusion omitted",))
    by_index: dict[int, WindowOutcome] = {o.span.index: o for o in camera.windows}
    n_done, n_todo = 0, max(1, len(ctx.still))

    def signal_of(span: WindowSpan) -> WindowSignal:
        nonlocal n_done
        seen = by_index[span.index]
        if seen.signal is None or seen.floor_mm2_per_hz is None:
            raise ValueError(seen.error or "POFF's noise floor is unknown in this window")
        x_mm, t_s = seen.signal.displacement_mm, seen.signal.times_s
        sl = imu.between(float(t_s[0]), float(t_s[-1]), 1.0 / imu.rate_hz)
        forearm = np.nanmedian(limb.wrist_m[span.i0:span.i1] - limb.elbow_m[span.i0:span.i1],
                               axis=0)
        noise = FusionNoise(accel_sigma_ms2=imu.accel_sigma_ms2,
                            camera_sigma_m=camera_sigma_m(seen.floor_mm2_per_hz, fs_hz),
                            gyro_sigma_rad_s=imu.gyro_sigma_rad_s, clock_sigma_s=CLOCK_SIGMA_S)
        track = fuse_axis(imu.time_s[sl], imu.accel_ms2[sl], t_s, x_mm * 1e-3, noise,
                          float(np.linalg.norm(forearm)),
                          None if imu.gyro_rad_s is None else imu.gyro_rad_s[sl],
                          leak_prior(forearm, CAMERA_UP, CAMERA_UP_ERROR_DEG))
        n_done += 1
        progress(NAME, n_done / n_todo)
        refused = nis_check(track)
        if refused is not None:  # never a fused track on an unsound clock
            raise ValueError(f"not fused: {refused}")
        return WindowSignal(track.displacement_m * 1e3, t_s)

    result, windows = analyse_windows(ctx, signal_of, fs_hz)
    progress(NAME, 1.0)
    return MethodRun(result, windows, timings_s={NAME: time.perf_counter() - t0})


METHOD = MethodSpec(
    name=NAME, label="Camera + IMU fusion (research)", short="Fusion", order=50, run_order=50,
    colour="vermillion", dash="longdash", symbol="x",
    fhir_text="Camera and IMU Kalman fusion", fhir_device="Kinect v2 color stream and wrist IMU",
    stages=(Stage(NAME, "fusing the camera and the IMU", 7.0),),
    research_only=True, applies=applies, run=run,
)
