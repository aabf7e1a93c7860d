"""The arm's motion in the color frames over the voluntary shake: the clock alignment's
lag-free signal.

A body tracker shows the wrist late (30-250 ms on real trackers, see
``app/analysis/phantom/_params.py``), so a clock offset found on the skeleton is early by
a latency nobody knows in advance. The color frames carry their own timestamps and no
such latency: the arm's motion in them is what the accelerometer's shake is matched
against (:mod:`app.analysis.shake_alignment`).

The signal (:func:`color_motion`): dense optical flow (DIS, :class:`~app.analysis.flow.
DenseFlow`) between consecutive frames over one rectangle that holds the forearm and
hand throughout the shake (:func:`shake_roi`), its mean over the rectangle summed frame
by frame. For a rigid arm moving inside a fixed rectangle the mean flow is the arm's
pixel velocity times the share of the rectangle it covers, a constant: its running sum
is the arm's image-plane displacement up to a scale, which the normalised correlations
that use it do not see. It is known at the color frames' own times (the sum up to frame
``k`` is the displacement from frame 0 to frame ``k``), in pixels ``(u, v)``.

The rectangle is shrunk to :data:`FLOW_MAX_SIDE_PX` on its longer side before the flow
(area averaging): the shake moves the wrist by tens of pixels per frame at 1080p, which
a coarser image keeps within DIS's pyramid, and the timing, not sub-pixel accuracy, is
what the alignment needs.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.errors import InvalidSignal
from app.analysis.flow import DenseFlow
from app.analysis.lazy_module import lazy_module
from app.analysis.windows import Roi, forearm_roi

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["FLOW_MAX_SIDE_PX", "SHAKE_MARGIN_M", "ColorMotion", "color_motion", "shake_roi"]

#: Longer side of the rectangle the flow runs on, px. A 1080p rectangle of a forearm at
#: 3 m with the hand and the shake's sweep is about 260 px, at 2 m about 400: shrunk to
#: 160 px the shake's 20-40 px per frame become 10-20, inside DIS's pyramid, the
#: forearm still spans tens of pixels, and a frame pair costs a few ms. On a 1080p
#: phantom (3 m, 250 ms skeleton latency) 320, 160 and 96 px put the offset within
#: 1.5, 1.1 and 0.7 ms of the truth, at 14.6, 7.1 and 3.3 s for 300 frame pairs
#: (loaded machine): the size is chosen for cost, not accuracy.
FLOW_MAX_SIDE_PX = 160
#: Margin around the joints' pixels over the shake, m at the wrist's depth: a hand's
#: length (0.18 m), so that the hand, which the wrist joint does not bound, and the
#: skeleton's lag, which misplaces the joints by the shake's travel over the latency,
#: stay inside.
SHAKE_MARGIN_M = 0.18


@dataclass(frozen=True)
class ColorMotion:
    """The arm's image-plane displacement (up to scale) at the color frames' times.

    ``times_s``: the frames' own timestamps (s from the first color frame);
    ``position_px``: ``(N, 2)``, the running sum of the rectangle's mean flow ``(u, v)``
    in full-resolution pixels, 0 at the first frame; ``roi``: the rectangle.
    """

    times_s: np.ndarray
    position_px: np.ndarray
    roi: Roi


def shake_roi(points_px: np.ndarray, depth_m: float, fx_px: float, frame_width: int,
              frame_height: int) -> Roi:
    """The rectangle holding every finite joint pixel of ``points_px`` (any shape
    ``(..., 2)``: elbow, wrist and hand over the shake's frames) plus
    :data:`SHAKE_MARGIN_M` at ``depth_m`` (the wrist's median depth), clipped to the frame.
    """
    if not (np.isfinite(depth_m) and depth_m > 0 and fx_px > 0):
        raise InvalidSignal(f"the wrist's depth ({depth_m!r} m) is unknown: no rectangle for "
                            "the shake's motion")
    try:
        return forearm_roi(points_px, frame_width, frame_height,
                           SHAKE_MARGIN_M * fx_px / depth_m, min_size_px=32)
    except ValueError as exc:
        raise InvalidSignal(f"no rectangle for the shake's motion: {exc}") from exc


def color_motion(frames: Iterable[np.ndarray], times_s: np.ndarray, roi: Roi,
                 flow: DenseFlow | None = None) -> ColorMotion:
    """The running sum of the mean DIS flow over ``frames`` (module docstring).

    Parameters
    ----------
    frames : uint8 gray images, each the rectangle ``roi`` of consecutive color frames
        (``iter_gray_roi_frames`` of the video), as many as ``times_s``.
    times_s : (N,) the frames' timestamps, s, increasing.
    roi : the rectangle the frames were cut to (carried into the result).
    flow : the flow to use; default DIS with the accuracy settings of
        :class:`~app.analysis.flow.DisSettings`.

    Raises :class:`InvalidSignal` for fewer than 2 frames or a frame count that does not
    match ``times_s``.
    """
    t = np.asarray(times_s, dtype=float)
    flow = flow or DenseFlow("dis")
    steps: list[np.ndarray] = []
    prev: np.ndarray | None = None
    scale = 1.0
    for gray in frames:
        if prev is None:
            scale = min(1.0, FLOW_MAX_SIDE_PX / max(gray.shape))
        small = gray if scale == 1.0 else cv2.resize(
            gray, (max(16, round(gray.shape[1] * scale)), max(16, round(gray.shape[0] * scale))),
            interpolation=cv2.INTER_AREA)
        if prev is not None:
            field = flow(prev, small)
            steps.append(field.reshape(-1, 2).mean(axis=0, dtype=np.float64)
                         * np.array([gray.shape[1] / small.shape[1],
                                     gray.shape[0] / small.shape[0]]))
        prev = small
    n = len(steps) + (prev is not None)
    if n != t.size:
        raise InvalidSignal(f"{n} frames for {t.size} timestamps")
    if n < 2:
        raise InvalidSignal("the shake's motion needs at least 2 color frames")
    if np.any(np.diff(t) <= 0):
        raise InvalidSignal("color frame times must increase")
    position = np.vstack([np.zeros(2), np.cumsum(np.asarray(steps), axis=0)])
    return ColorMotion(times_s=t, position_px=position, roi=roi)
