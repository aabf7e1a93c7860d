"""Depth frames of the phantom: the color frames' scene seen from the depth camera.

The scene is the color renderer's (:mod:`._geometry`, :mod:`._render`), in the color
camera's frame: the forearm and hand as a tapered cylinder about the forearm's axis (its
radius the silhouette's half-width, :func:`._render._half_width_m`) in the plane
``z = elbow depth``, turning about the elbow; the torso as a plane rectangle through the
shoulders and hips; a wall :data:`WALL_BEHIND_M` behind the elbow. The depth camera sits
where ``depth_to_color`` puts it (``p_color = R p_depth + t``) with the depth intrinsics
(distortion included); a pixel reads the depth camera's ``z`` of the first surface on
its ray, in mm.

Kinect-like noise: white Gaussian with std :data:`NOISE_MM_AT_2M` x ``(z / 2 m)^2``
(time-of-flight noise grows with the square of the distance: ~1.5 mm at 2 m, 6 mm at
4 m), and at depth edges (a jump of more than :data:`EDGE_JUMP_MM` to a neighbour) each
pixel reads 0 with probability :data:`EDGE_DROPOUT`: the sensor rejects mixed pixels
there. Each frame is rendered at its color frame's time (the format names depth frames
by color frame index).

Speed: the rays, the static torso and wall depths and the rays' crossing with the arm's
plane are computed once; per frame only the pixels within the arm's reach are redone.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.lazy_module import lazy_module
from app.analysis.phantom._geometry import HAND_TIP_M, ArmGeometry, body_joints_m
from app.analysis.phantom._render import _arm_mask, _half_width_m
from app.analysis.recording import CameraIntrinsics, Extrinsics
from app.analysis.registration import pixel_rays

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["DepthRenderer", "noise_std_mm", "write_depth_png"]

#: The wall behind the subject, m behind the elbow.
WALL_BEHIND_M = 1.5
#: Depth noise std at 2 m, mm; it grows with the square of the depth.
NOISE_MM_AT_2M = 1.5
#: A depth edge: a jump larger than this to a 4-neighbour, mm.
EDGE_JUMP_MM = 50.0
#: Probability that a pixel at a depth edge reads 0 (no reading).
EDGE_DROPOUT = 0.5
# Margin around the forearm's reach redone per frame, m.
_REACH_MARGIN_M = 0.1


def noise_std_mm(depth_mm: np.ndarray) -> np.ndarray:
    """The phantom's depth noise std at a depth, mm."""
    return NOISE_MM_AT_2M * (np.asarray(depth_mm, np.float64) / 2000.0) ** 2


@dataclass
class DepthRenderer:
    """Render depth frames (uint16 mm) for forearm angles."""

    arm: ArmGeometry
    side: str
    clothing: str
    intr: CameraIntrinsics
    depth_to_color: Extrinsics

    def __post_init__(self) -> None:
        h, w = self.intr.height, self.intr.width
        vv, uu = np.mgrid[0:h, 0:w]
        rays_d = pixel_rays(np.column_stack([uu.ravel(), vv.ravel()]), self.intr)
        rot = np.asarray(self.depth_to_color.rotation, np.float64)
        self._rot = rot
        self._origin = np.asarray(self.depth_to_color.translation_m, np.float64)
        self._dir = rays_d @ rot.T  # in the color frame
        self._static = self._static_depth_mm().reshape(h, w)
        # crossing with the arm's plane z = elbow depth
        z_arm = float(self.arm.elbow_m[2])
        lam = (z_arm - self._origin[2]) / self._dir[:, 2]
        plane = self._origin + lam[:, None] * self._dir
        rel = plane[:, :2] - self.arm.elbow_m[:2]
        reach = np.hypot(rel[:, 0], rel[:, 1]) <= HAND_TIP_M + _REACH_MARGIN_M
        self._near = np.flatnonzero(reach)
        self._rel_xy = rel[reach]

    def _reading_mm(self, idx: np.ndarray, z_color_m: np.ndarray) -> np.ndarray:
        """The depth camera's z (mm) of the points on rays ``idx`` at color-frame depth
        ``z_color_m``."""
        d = self._dir[idx]
        lam = (z_color_m - self._origin[2]) / d[:, 2]
        p_color = self._origin + lam[:, None] * d
        p_depth = (p_color - self._origin) @ self._rot  # R^T (p - t)
        return p_depth[:, 2] * 1000.0

    def _static_depth_mm(self) -> np.ndarray:
        """Wall and torso depths of every pixel (the arm left out)."""
        n = self._dir.shape[0]
        idx = np.arange(n)
        z_wall = float(self.arm.elbow_m[2]) + WALL_BEHIND_M
        out = self._reading_mm(idx, np.full(n, z_wall))
        joints = body_joints_m(self.arm, self.side, np.zeros(1))
        me, other = ("Right", "Left") if self.side == "right" else ("Left", "Right")
        corners = np.array([joints[f"Shoulder{me}"][0], joints[f"Shoulder{other}"][0],
                            joints[f"Hip{other}"][0], joints[f"Hip{me}"][0]])
        z_torso = float(corners[:2, 2].mean())
        centre = corners[:, :2].mean(axis=0)
        half = np.abs(corners[:, :2] - centre).max(axis=0) * np.array([1.15, 1.05])
        lam = (z_torso - self._origin[2]) / self._dir[:, 2]
        xy = self._origin[:2] + lam[:, None] * self._dir[:, :2]
        on_torso = (np.abs(xy - centre) <= half).all(axis=1)
        out[on_torso] = self._reading_mm(idx[on_torso], np.full(int(on_torso.sum()), z_torso))
        return out

    def clean_frame_mm(self, theta_rad: float) -> np.ndarray:
        """Noise-free depth (float64 mm, ``(height, width)``) at forearm angle ``theta``."""
        u_t, n_t = self.arm.frame(np.array([theta_rad]))
        s = self._rel_xy @ u_t[0, :2]
        r = self._rel_xy @ n_t[0, :2]
        on_arm = _arm_mask(s, r, self.clothing)
        hw = _half_width_m(np.clip(s[on_arm], 0.0, HAND_TIP_M), self.clothing)
        front = np.sqrt(np.maximum(hw ** 2 - r[on_arm] ** 2, 0.0))
        out = self._static.copy().ravel()
        idx = self._near[on_arm]
        out[idx] = self._reading_mm(idx, float(self.arm.elbow_m[2]) - front)
        return out.reshape(self._static.shape)

    def frame_mm(self, theta_rad: float, rng: np.random.Generator) -> np.ndarray:
        """A depth frame (uint16 mm, 0 = no reading) with the sensor's noise and edge
        dropouts."""
        clean = self.clean_frame_mm(theta_rad)
        noisy = clean + rng.standard_normal(clean.shape) * noise_std_mm(clean)
        jump = np.zeros(clean.shape, bool)
        dv = np.abs(np.diff(clean, axis=0)) > EDGE_JUMP_MM
        du = np.abs(np.diff(clean, axis=1)) > EDGE_JUMP_MM
        jump[1:] |= dv
        jump[:-1] |= dv
        jump[:, 1:] |= du
        jump[:, :-1] |= du
        noisy[jump & (rng.random(clean.shape) < EDGE_DROPOUT)] = 0.0
        return np.clip(np.rint(noisy), 0, 65535).astype(np.uint16)


def write_depth_png(path, depth_mm: np.ndarray) -> None:
    """One depth frame as a 16-bit greyscale PNG."""
    if not cv2.imwrite(str(path), depth_mm, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"cannot write {path}")
