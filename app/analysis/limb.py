"""The analysed limb: its elbow, wrist and hand at the color frame times, and the elbow
and wrist on the body frames' own timestamps (what every method measures along)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io.body import interpolate_joint, limb_joints
from app.analysis.io.calibration import joints_to_color_px, nominal_extrinsics_notes
from app.analysis.recording import Recording

#: Where a hand joint is missing the hand is taken to reach this far past the wrist
#: (share of the forearm length).
HAND_EXTENT_FRACTION = 0.6


@dataclass(frozen=True)
class BodyTrack:
    """The analysed limb's elbow and wrist on the body frames' own timestamps."""

    times_s: np.ndarray
    wrist_m: np.ndarray
    elbow_m: np.ndarray

    @property
    def rate_hz(self) -> float:
        """Median body frame rate (about 30 Hz on the Kinect v2)."""
        return float(1.0 / np.median(np.diff(self.times_s)))

    def between(self, t0_s: float, t1_s: float) -> slice:
        """The body frames with ``t0_s <= t <= t1_s``."""
        i0 = np.searchsorted(self.times_s, t0_s, side="left")
        i1 = np.searchsorted(self.times_s, t1_s, side="right")
        return slice(int(i0), int(i1))


@dataclass(frozen=True)
class LimbAtFrames:
    """The analysed limb's joints resampled at the color frame times (``body``: the
    elbow and wrist at their own body frames, which the Kinect baseline analyses)."""

    times_s: np.ndarray
    wrist_m: np.ndarray
    wrist_px: np.ndarray
    wrist_state: np.ndarray
    elbow_m: np.ndarray
    elbow_px: np.ndarray
    elbow_state: np.ndarray
    hand_px: np.ndarray
    body: BodyTrack
    side: str


def _joint_at_frames(rec: Recording, name: str, times_s: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    track = rec.skeleton.joint(name)
    bad = ~np.isfinite(track.position_m).all(axis=1)
    if bad.any():
        raise InvalidRecording(Problem(
            rec.manifest.body_file,
            f"{name} has NaN positions in {int(bad.sum())} of "
            f"{bad.size} body frames (first at {track.times_s[bad][0]:.3f} s)"))
    pos, px, state = interpolate_joint(track, times_s)
    missing = ~np.isfinite(px).all(axis=1) & np.isfinite(pos).all(axis=1)
    if missing.any():  # unmappable or no color coordinates: project with the calibration
        px[missing] = joints_to_color_px(pos[missing], rec.calibration)
    return pos, px, state


def projection_notes(rec: Recording) -> list[str]:
    """The nominal-extrinsics warning when a long-layout limb joint had to be projected
    (the wide layout always is, and its reader says so; an Azure Kinect capture carries
    its extrinsics)."""
    kinect = rec.manifest.kinect
    if kinect is None or kinect.body_format != "long":
        return []
    _, elbow_name, wrist_name = limb_joints(rec.side)
    for name in (elbow_name, wrist_name, f"Hand{rec.side}"):
        track = rec.skeleton.joints.get(name)
        if track is not None and (~np.isfinite(track.color_px).all(axis=1)
                                  & np.isfinite(track.position_m).all(axis=1)).any():
            return nominal_extrinsics_notes(rec.calibration, kinect.calibration)
    return []


def limb_at_frames(rec: Recording) -> LimbAtFrames:
    """Elbow, wrist (and hand) of the manifest's limb at the color frame times.

    Raises :class:`InvalidRecording` when a joint is missing or holds NaN positions, and
    when the skeleton and the video do not overlap in time.
    """
    side = rec.side
    _, elbow_name, wrist_name = limb_joints(side)
    times = rec.video.frame_times_s
    wrist_track = rec.skeleton.joint(wrist_name)
    rec.skeleton.joint(elbow_name)
    if times.size < 2:
        raise InvalidRecording(Problem(
            rec.manifest.video_file,
            f"the video has {times.size} frame(s); at least 2 are needed"))
    overlap_s = min(times[-1], wrist_track.times_s[-1]) - max(times[0], wrist_track.times_s[0])
    if overlap_s <= 0:
        raise InvalidRecording(Problem(
            rec.manifest.body_file,
            f"skeleton ({wrist_track.times_s[0]:.2f} to "
            f"{wrist_track.times_s[-1]:.2f} s) and video ({times[0]:.2f} "
            f"to {times[-1]:.2f} s) do not overlap in time"))
    wrist_m, wrist_px, wrist_state = _joint_at_frames(rec, wrist_name, times)
    elbow_m, elbow_px, elbow_state = _joint_at_frames(rec, elbow_name, times)
    hand_name = f"Hand{side}"
    if hand_name in rec.skeleton.joints:
        _, hand_px, _ = _joint_at_frames(rec, hand_name, times)
    else:
        hand_px = wrist_px + HAND_EXTENT_FRACTION * (wrist_px - elbow_px)
    return LimbAtFrames(times, wrist_m, wrist_px, wrist_state, elbow_m, elbow_px, elbow_state,
                        hand_px, _body_track(rec, elbow_name, wrist_name), side)


def _body_track(rec: Recording, elbow_name: str, wrist_name: str) -> BodyTrack:
    """Elbow and wrist at the wrist's body frames (the elbow interpolated only where a
    layout gives it other frames)."""
    wrist = rec.skeleton.joint(wrist_name)
    elbow = rec.skeleton.joint(elbow_name)
    if elbow.times_s.shape == wrist.times_s.shape and np.array_equal(elbow.times_s,
                                                                     wrist.times_s):
        elbow_m = elbow.position_m
    else:
        elbow_m = interpolate_joint(elbow, wrist.times_s)[0]
    return BodyTrack(wrist.times_s, wrist.position_m, elbow_m)
