"""Kinect-like skeleton: body frames off the color clock, correlated joint noise, Inferred runs.

The Kinect v2 body stream comes from the depth camera at ~30 Hz, not locked to color
frames. Its joint error is several millimetres and temporally correlated (the SDK
filters it), larger along z and on the hand; when a joint is Inferred its error grows
to centimetres. Here: AR(1) noise per joint and axis with correlation time
``joint_noise_tau_s``; runs of Inferred frames on the analysed wrist and hand (a few %
of frames) with an extra, slowly varying error of ~1.5 cm; feet and ankles always
Inferred, as in real recordings. On top (``skeleton_noise="depth_pixel"``, the default):
white per-frame jitter of half a depth pixel at each joint's depth
(:func:`add_depth_pixel_jitter`), more on an arm resting on the torso.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.analysis.io.calibration import camera_to_color_px
from app.analysis.phantom._geometry import JOINT_NAMES
from app.analysis.recording import INFERRED, TRACKED, CameraIntrinsics, Extrinsics

STATE_NAMES = {0: "NotTracked", 1: "Inferred", 2: "Tracked"}
# Joint noise scale relative to joint_noise_mm (hands are noisier than the trunk).
_NOISE_SCALE = {"Wrist": 1.0, "Hand": 1.3, "HandTip": 1.6, "Thumb": 1.6, "Elbow": 0.85,
                "Shoulder": 0.7}
_Z_NOISE_FACTOR = 1.5
_INFERRED_ERROR_M = 0.015


def body_frame_times_us(t0_us: int, duration_s: float, rng: np.random.Generator) -> np.ndarray:
    """Body frame timestamps: 30 Hz from a random offset to the color frames, 0.3 ms
    jitter, spanning a little more than the color frames on both sides."""
    offset_us = rng.uniform(-30000.0, -3000.0)
    n = int(np.ceil((duration_s + 0.1) * 30.0)) + 2
    t = t0_us + offset_us + np.arange(n) * (1e6 / 30.0) + rng.normal(0.0, 300.0, n)
    return np.round(np.sort(t)).astype(np.int64)


def _ar1(n: int, dt_s: float, tau_s: float, sigma: float, rng: np.random.Generator,
         dims: int = 3) -> np.ndarray:
    rho = float(np.exp(-dt_s / tau_s))
    innov = rng.standard_normal((n, dims)) * sigma * np.sqrt(1.0 - rho * rho)
    out = np.empty((n, dims))
    out[0] = rng.standard_normal(dims) * sigma
    for k in range(1, n):
        out[k] = rho * out[k - 1] + innov[k]
    return out


def _inferred_runs(n: int, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Boolean mask of Inferred frames in runs of 2-12 frames, about ``fraction`` of all."""
    mask = np.zeros(n, bool)
    if fraction <= 0:
        return mask
    target = int(round(fraction * n))
    guard = 0
    while mask.sum() < target and guard < 10 * n:
        start = int(rng.integers(0, n))
        length = int(rng.integers(2, 13))
        mask[start:start + length] = True
        guard += 1
    return mask


@dataclass(frozen=True)
class SimulatedSkeleton:
    times_us: np.ndarray                 # (N,)
    positions_m: dict[str, np.ndarray]   # joint -> (N, 3) measured (noisy)
    states: dict[str, np.ndarray]        # joint -> (N,) 0/1/2
    body_id: int

    @property
    def inferred_fraction(self) -> dict[str, float]:
        return {k: float(np.mean(v == INFERRED)) for k, v in self.states.items()}


def simulate_skeleton(times_us: np.ndarray, truth_m: dict[str, np.ndarray], side: str,
                      noise_mm: float, tau_s: float, inferred_fraction: float,
                      rng: np.random.Generator) -> SimulatedSkeleton:
    """Measured joints = truth + correlated noise (+ Inferred error on the analysed hand)."""
    n = times_us.size
    dt = float(np.median(np.diff(times_us))) * 1e-6 if n > 1 else 1 / 30
    me = "Right" if side == "right" else "Left"
    inferred = _inferred_runs(n, inferred_fraction, rng)
    positions, states = {}, {}
    for name in JOINT_NAMES:
        kind = next((k for k in _NOISE_SCALE if name.startswith(k)), None)
        scale = 0.6 if kind is None else _NOISE_SCALE.get(kind, 0.6)
        sigma = noise_mm * 1e-3 * scale
        noise = _ar1(n, dt, tau_s, sigma, rng)
        noise[:, 2] *= _Z_NOISE_FACTOR
        state = np.full(n, TRACKED, np.int8)
        if name.startswith(("Ankle", "Foot")):
            state[:] = INFERRED
            noise += _ar1(n, dt, 1.0, 0.03, rng)
        if name in (f"Wrist{me}", f"Hand{me}", f"HandTip{me}", f"Thumb{me}"):
            state[inferred] = INFERRED
            extra = _ar1(n, dt, 0.5, _INFERRED_ERROR_M, rng)
            noise[inferred] += extra[inferred]
        positions[name] = truth_m[name] + noise
        states[name] = state
    body_id = int(72057594037927936 + rng.integers(1, 100000))
    return SimulatedSkeleton(times_us=np.asarray(times_us, np.int64), positions_m=positions,
                             states=states, body_id=body_id)


def write_body_long(path: Path, sk: SimulatedSkeleton, intr: CameraIntrinsics,
                    others: tuple[SimulatedSkeleton, ...] = (),
                    depth_to_color: Extrinsics | None = None) -> None:
    """``body.csv`` in the long layout; color pixels from the noisy joint's projection
    (through ``depth_to_color`` when the positions are in a depth camera's frame apart
    from the color camera's).
    ``others``: more bodies (their frames must be a subset of ``sk``'s), written in the
    same body frames, as the Kinect lists every tracked body per frame."""
    bodies = (sk, *others)
    px = [{name: camera_to_color_px(b.positions_m[name], intr, depth_to_color)
           for name in JOINT_NAMES} for b in bodies]
    index = [{int(t): k for k, t in enumerate(b.times_us)} for b in bodies]
    lines = ["timestamp_us,body_id,joint,state,x_m,y_m,z_m,color_u,color_v"]
    for t in sk.times_us:
        for b, b_px, b_index in zip(bodies, px, index, strict=True):
            k = b_index.get(int(t))
            if k is None:
                continue
            for name in JOINT_NAMES:
                x, y, z = b.positions_m[name][k]
                u, v = b_px[name][k]
                uv = (("", "") if not (np.isfinite(u) and np.isfinite(v))
                      else (f"{u:.2f}", f"{v:.2f}"))
                lines.append(f"{t},{b.body_id},{name},{STATE_NAMES[int(b.states[name][k])]},"
                             f"{x:.5f},{y:.5f},{z:.5f},{uv[0]},{uv[1]}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def passer_by(times_us: np.ndarray, sk: SimulatedSkeleton, arm_elbow_m: np.ndarray,
              duration_s: float, rng: np.random.Generator) -> SimulatedSkeleton:
    """A second person tracked briefly (``duration_s``) behind and beside the patient,
    standing with arms down: the reader must pick the body tracked longest."""
    n_keep = max(2, min(times_us.size - 1, int(round(duration_s * 30.0))))
    start = int(rng.integers(0, times_us.size - n_keep + 1))
    sel = slice(start, start + n_keep)
    # shoulders' middle: 0.9 m to the side away from the arm, 1.2 m further back
    centre = arm_elbow_m + np.array([-0.9 if arm_elbow_m[0] > 0 else 0.9, -0.05, 1.2])
    positions = {name: centre + _standing_pose(name) + rng.normal(0.0, 0.004, (n_keep, 3))
                 for name in JOINT_NAMES}
    states = {name: np.full(n_keep, TRACKED, np.int8) for name in JOINT_NAMES}
    return SimulatedSkeleton(times_us=np.asarray(times_us[sel], np.int64), positions_m=positions,
                             states=states, body_id=sk.body_id + 7)


def _standing_pose(name: str) -> np.ndarray:
    """Joint offset (m) of a person standing with arms down, from the shoulders' middle."""
    side = 1.0 if name.endswith("Right") else -1.0 if name.endswith("Left") else 0.0
    heights = {"Head": 0.24, "Neck": 0.07, "SpineShoulder": 0.0, "SpineMid": -0.27,
               "SpineBase": -0.52, "Shoulder": 0.0, "Elbow": -0.28, "Wrist": -0.53,
               "Hand": -0.61, "HandTip": -0.71, "Thumb": -0.60, "Hip": -0.55, "Knee": -0.99,
               "Ankle": -1.41, "Foot": -1.45}
    base = name.removesuffix("Right").removesuffix("Left")
    width = {"Shoulder": 0.18, "Elbow": 0.2, "Wrist": 0.21, "Hand": 0.21, "HandTip": 0.21,
             "Thumb": 0.19, "Hip": 0.09, "Knee": 0.09, "Ankle": 0.09, "Foot": 0.09}.get(base, 0.0)
    return np.array([side * width, heights[base], 0.0])


def write_body_wide(path: Path, sk: SimulatedSkeleton) -> None:
    """``labanotation_wide``: no header, ``Timestamp`` in 100 ns ticks, then 25 x
    ``X,Y,Z,TrackingState`` in JointType order, each line ending with a comma (as the
    KinectReader tool writes it)."""
    lines = []
    for k, t in enumerate(sk.times_us):
        fields = [str(int(t) * 10)]
        for name in JOINT_NAMES:
            x, y, z = sk.positions_m[name][k]
            fields += [f"{x:.6f}", f"{y:.6f}", f"{z:.6f}", str(int(sk.states[name][k]))]
        lines.append(",".join(fields) + ",")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# ------------------------------------------------------------ per-frame depth-pixel jitter
#: Focal length of the Kinect v2 depth camera (px; RECORDING_FORMAT.md's depth intrinsics):
#: one depth pixel spans ``z / DEPTH_FX_PX`` metres at depth ``z`` (8.2 mm at 3 m).
DEPTH_FX_PX = 365.46
#: Per-frame joint jitter, std per image axis in depth pixels at the joint's depth. The
#: body tracker labels every depth pixel anew in each frame (Shotton et al. 2011) and
#: places a joint from the pixels of its body part, so the joint jitters by a fraction of
#: the depth pixel's footprint, independently frame to frame. Half a pixel, the
#: quantisation scale of the tracker's input, is an order-of-magnitude choice from that
#: argument, not fitted to any result (2.7, 4.1, 5.5 mm at 2, 3, 4 m for the wrist).
JITTER_DEPTH_PX = 0.5
#: limb_touching: the forearm lies on the torso, so no depth edge separates them and the
#: arm's body parts are labelled from fewer, more ambiguous pixels: the arm joints'
#: jitter is doubled and at least this fraction of their frames is Inferred (stated
#: assumptions in the direction the thesis reports, not measured figures).
TOUCHING_JITTER_FACTOR = 2.0
TOUCHING_INFERRED_FRACTION = 0.10
_ARM_JOINTS = ("Elbow", "Wrist", "Hand", "HandTip", "Thumb")


def jitter_std_m(depth_m: np.ndarray, joint: str, touching: bool = False) -> np.ndarray:
    """Std (m) of a joint's per-frame jitter across the image at ``depth_m``.

    Parameters
    ----------
    depth_m : array
        The joint's depth per body frame, m.
    joint : str
        Kinect joint name (the hand joints are noisier than the trunk, as in
        :func:`simulate_skeleton`).
    touching : bool
        The analysed arm rests on the torso (its joints' jitter is multiplied by
        :data:`TOUCHING_JITTER_FACTOR`).
    """
    kind = next((k for k in _NOISE_SCALE if joint.startswith(k)), "")
    scale = _NOISE_SCALE.get(kind, 0.6)
    if touching and kind in _ARM_JOINTS:
        scale *= TOUCHING_JITTER_FACTOR
    return JITTER_DEPTH_PX * np.asarray(depth_m, float) / DEPTH_FX_PX * scale


def add_depth_pixel_jitter(sk: SimulatedSkeleton, side: str, rng: np.random.Generator,
                           touching: bool = False) -> SimulatedSkeleton:
    """``sk`` with white per-frame jitter of :data:`JITTER_DEPTH_PX` depth pixels added to
    every joint (x, y; z :data:`_Z_NOISE_FACTOR` times more); with ``touching`` the
    analysed arm's joints jitter more (see :data:`TOUCHING_JITTER_FACTOR`)."""
    me = "Right" if side == "right" else "Left"
    positions = {}
    for name, p in sk.positions_m.items():
        mine = name.endswith(me)
        sigma = jitter_std_m(p[:, 2], name, touching and mine)
        noise = rng.standard_normal(p.shape) * sigma[:, None]
        noise[:, 2] *= _Z_NOISE_FACTOR
        positions[name] = p + noise
    return SimulatedSkeleton(times_us=sk.times_us, positions_m=positions, states=sk.states,
                             body_id=sk.body_id)


def in_depth_frame(sk: SimulatedSkeleton, depth_to_color: Extrinsics) -> SimulatedSkeleton:
    """``sk`` (positions in the color camera's frame) in the depth camera's frame, where
    the Kinect gives joints: ``p_depth = R^T (p_color - t)``."""
    rot = np.asarray(depth_to_color.rotation, np.float64)
    t = np.asarray(depth_to_color.translation_m, np.float64)
    return SimulatedSkeleton(times_us=sk.times_us, states=sk.states, body_id=sk.body_id,
                             positions_m={k: (v - t) @ rot for k, v in sk.positions_m.items()})
