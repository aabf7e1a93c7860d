"""One session's accelerometer clock, as the report serves it: the shake in the color
frames sets the offset (:mod:`app.analysis.shake_alignment`), the skeleton's latency is
measured on the same shake and reported beside it, never used for the offset.

:func:`align_session` runs, on a read session:

1. the rectangle that holds the elbow, wrist and hand over the shake window (the first
   :data:`~app.analysis.alignment.DEFAULT_SHAKE_WINDOW_S` of the video, as the
   skeleton-referenced alignment used) plus :data:`~app.analysis.color_motion.
   SHAKE_MARGIN_M`; the skeleton's pixels only place the rectangle, which is wide
   enough that its latency does not matter;
2. the arm's motion in those color frames (:func:`~app.analysis.color_motion.
   color_motion`) and the coarse and fine match of the shake
   (:func:`~app.analysis.shake_alignment.align_on_shake`): a match that is not clear
   raises :class:`~app.analysis.alignment.AlignmentNotLocked` with its reason, and no
   offset exists to serve, fuse or export;
3. the skeleton's latency (:func:`~app.analysis.shake_alignment.skeleton_lag`), whose
   rotation carries the forearm normal into the sensor frame; when the skeleton's match
   is not clear the latency is reported as unknown (its reason in ``skeleton_lag_note``)
   and the normal is carried by the image map of the fine match instead (its component
   along the line of sight is not in the image: a note says so);
4. the drift on POFF's windows (:func:`~app.analysis.shake_alignment.drift_on_track`),
   for sessions long enough to measure one.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.alignment import DEFAULT_SHAKE_WINDOW_S, sensor_axis
from app.analysis.color_motion import color_motion, shake_roi
from app.analysis.errors import InvalidSignal
from app.analysis.filters import DEFAULT_BAND_HZ
from app.analysis.flow import DenseFlow
from app.analysis.io.video import iter_gray_roi_frames
from app.analysis.report import Alignment
from app.analysis.shake_alignment import (
    MAX_OFFSET_ERROR_S,
    align_on_shake,
    drift_on_track,
    image_axis,
    skeleton_lag,
)

if TYPE_CHECKING:
    from app.analysis.limb import LimbAtFrames
    from app.analysis.recording import Recording

__all__ = ["align_session", "image_direction"]


def image_direction(axis_camera: Sequence[float] | np.ndarray) -> np.ndarray:
    """A camera-space direction (the report's ``axis_camera``) as the image-plane
    direction ``(u, v)`` it moves a point near the optical axis along, by the projection
    ``u = cx + fx x / z``, ``v = cy - fy y / z``
    (:func:`~app.analysis.io.calibration.joints_to_color_px`); its depth part is dropped."""
    a = np.asarray(axis_camera, dtype=float).reshape(3)
    return np.array([a[0], -a[1]])


def align_session(rec: Recording, limb: LimbAtFrames, axis_camera: np.ndarray,
                  poff_segments: list[tuple[np.ndarray, np.ndarray]], *,
                  band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                  shake_window_s: float = DEFAULT_SHAKE_WINDOW_S,
                  flow: DenseFlow | None = None,
                  max_offset_error_s: float = MAX_OFFSET_ERROR_S) -> tuple[Alignment, list[str]]:
    """The session's clock alignment (module docstring) and the notes it leaves for the
    report's warnings.

    ``axis_camera``: the forearm normal the accelerometer is to be measured along (camera
    space); ``poff_segments``: POFF's stationary windows ``(times_s, displacement_mm)``
    along it, for the drift; ``max_offset_error_s``: as for
    :func:`~app.analysis.shake_alignment.align_on_shake`.

    Raises :class:`~app.analysis.alignment.AlignmentNotLocked` (the shake's match is not
    clear: its message says why), :class:`~app.analysis.errors.InvalidRecording` (the
    accelerometer or the video do not cover the shake) or
    :class:`~app.analysis.errors.InvalidSignal` (no rectangle, no motion): no offset is
    given in any of these cases.
    """
    acc = rec.accelerometer
    if acc is None:
        raise InvalidSignal("the session has no accelerometer to align")
    notes: list[str] = []
    times = limb.times_s
    n = int(np.searchsorted(times, times[0] + shake_window_s, side="right"))
    joints = np.stack([limb.elbow_px[:n], limb.wrist_px[:n], limb.hand_px[:n]])
    depth_m = float(np.nanmedian(limb.wrist_m[:n, 2]))
    roi = shake_roi(joints, depth_m, rec.calibration.color.fx, rec.video.width,
                    rec.video.height)
    frames = iter_gray_roi_frames(rec.video.path, (roi.x0, roi.y0, roi.x1, roi.y1), 0, n)
    color = color_motion(frames, times[:n], roi, flow)
    shake = align_on_shake(color, acc, band_hz=band_hz, max_offset_error_s=max_offset_error_s)

    body = limb.body
    skeleton = skeleton_lag(body.times_s, body.wrist_m, acc, shake, band_hz=band_hz)
    normal = np.asarray(axis_camera, dtype=float).reshape(3)
    if skeleton.rotation is not None:
        axis = sensor_axis(skeleton.rotation, normal)
    else:
        axis = image_axis(shake, image_direction(normal))
        notes.append(f"the skeleton's latency is unknown ({skeleton.reason}): the "
                     "accelerometer's axis comes from the shake's image-plane map, which "
                     "does not see the forearm normal's part along the line of sight")
    shake, reason = drift_on_track(poff_segments, acc, shake, axis, band_hz=band_hz)
    if reason is not None and times[-1] - times[0] >= 30.0:
        notes.append(f"the accelerometer's clock drift is not measured ({reason}): taken as 0")
    alignment = Alignment(
        offset_s=float(shake.offset_s), ncc_peak=float(shake.ncc_peak),
        drift_ppm=shake.drift_ppm, reference="color",
        lag_s=np.round(shake.lag_s, 6).tolist(), ncc=np.round(shake.ncc, 6).tolist(),
        coarse_margin=shake.coarse.margin,
        skeleton_lag_s=None if skeleton.lag_s is None else round(skeleton.lag_s, 6),
        skeleton_lag_note=skeleton.reason,
        offset_sd_s=round(shake.offset_sd_s, 6),
        shake_s=[round(shake.shake_s[0], 4), round(shake.shake_s[1], 4)],
        axis_camera=np.round(normal, 6).tolist(), axis_sensor=np.round(axis, 6).tolist())
    return alignment, notes
