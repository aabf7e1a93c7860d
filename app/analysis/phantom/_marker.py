"""The phantom's green marker: a matte patch taped on the dorsal forearm near the wrist.

It is painted into the arm's texture (:func:`paint_marker`), so it moves rigidly with
the forearm and goes through the same sub-pixel warp, motion blur, sensor noise and
codec as the skin around it (MJPEG and H.264 store colour at 4:2:0, so its chroma
bleeds into its neighbours over about two pixels). What the marker method does not
model, and the phantom does:

* a rounded, slightly rotated square (not a disk), with a soft edge where the tape
  lifts and a darker border;
* the forearm's cylinder shading across it and a lighting gradient along a random
  direction (its value varies by about ±15 % over the patch);
* a fibrous matte surface (low-pass gain noise) and a hue that varies a little;
* at the ``limb_touching`` pose, the other hand's thumb resting on the forearm
  covers part of the marker (:func:`thumb_occluder`): static in the scene, so the
  visible part changes as the wrist moves.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.lazy_module import lazy_module
from app.analysis.phantom._params import FOREARM_LENGTH_M

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

#: Marker centre: this far proximal of the wrist joint along the forearm, and this
#: share of the forearm's half-thickness above its axis (m, fraction).
MARKER_PROXIMAL_M = 0.022
MARKER_OFF_AXIS_FRACTION = 0.15
#: Corner radius of the tape square (m), and the width of its darker border (m).
MARKER_CORNER_M = 0.005
MARKER_BORDER_M = 0.0012
#: Matte green paper tape, BGR 0-255 under the scene's light.
MARKER_BGR = (60.0, 165.0, 55.0)
#: The thumb over the marker at the limb_touching pose: its radius (m) and how much of
#: the marker's side it covers (fraction, from the marker's lower edge).
THUMB_RADIUS_M = 0.010
THUMB_COVER_FRACTION = 0.3


@dataclass(frozen=True)
class MarkerPlacement:
    """Where the marker sits on the forearm: ``along_m`` from the elbow, ``off_m`` off
    the axis (towards the forearm normal), its side ``size_m`` and rotation."""

    along_m: float
    off_m: float
    size_m: float
    angle_rad: float


def place_marker(size_mm: float, half_width_m: float, rng: np.random.Generator
                 ) -> MarkerPlacement:
    """The marker's placement (small random rotation, ±12°)."""
    return MarkerPlacement(along_m=FOREARM_LENGTH_M - MARKER_PROXIMAL_M,
                           off_m=MARKER_OFF_AXIS_FRACTION * half_width_m,
                           size_m=size_mm * 1e-3,
                           angle_rad=float(np.deg2rad(rng.uniform(-12.0, 12.0))))


def _rounded_square_distance(x: np.ndarray, y: np.ndarray, half_m: float, corner_m: float
                             ) -> np.ndarray:
    """Signed distance (m) to a rounded square centred at the origin (< 0 inside)."""
    qx = np.abs(x) - (half_m - corner_m)
    qy = np.abs(y) - (half_m - corner_m)
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    return outside + inside - corner_m


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float
                  ) -> np.ndarray:
    white = rng.standard_normal(shape).astype(np.float32)
    base: np.ndarray = cv2.GaussianBlur(white, (0, 0), max(sigma_px, 0.5))
    base = base - base.mean()
    return base / max(float(base.std()), 1e-6)


def paint_marker(tex: np.ndarray, s0_m: float, r0_m: float, texel_m: float,
                 placement: MarkerPlacement, shade: np.ndarray, rng: np.random.Generator
                 ) -> None:
    """Paint the marker into a premultiplied BGRA arm texture, in place.

    ``tex`` rows run along ``r`` from ``r0_m``, columns along ``s`` from ``s0_m``, on a
    ``texel_m`` grid; ``shade`` is the texture's cylinder shading (same shape).
    """
    nr, ns = tex.shape[:2]
    s = s0_m + texel_m * np.arange(ns, dtype=np.float64)
    r = r0_m + texel_m * np.arange(nr, dtype=np.float64)
    S, R = np.meshgrid(s, r)
    c, sn = np.cos(placement.angle_rad), np.sin(placement.angle_rad)
    dx, dy = S - placement.along_m, R - placement.off_m
    x, y = c * dx + sn * dy, -sn * dx + c * dy
    half = 0.5 * placement.size_m
    dist = _rounded_square_distance(x, y, half, MARKER_CORNER_M)
    # a soft edge (tape lifting, about one texel and a half)
    coverage = np.clip(0.5 - dist / (1.5 * texel_m), 0.0, 1.0).astype(np.float32)
    if not coverage.any():
        raise ValueError("the marker falls outside the arm texture")
    gdir = rng.uniform(0.0, 2 * np.pi)
    gradient = 1.0 + 0.15 * (np.cos(gdir) * x + np.sin(gdir) * y) / half
    fibre = 1.0 + 0.04 * _smooth_noise(rng, S.shape, 0.0008 / texel_m)
    border = 1.0 - 0.18 * ((dist > -MARKER_BORDER_M) & (dist < 0))
    gain = (gradient * fibre * border * shade).astype(np.float32)
    base = np.asarray(MARKER_BGR, np.float32) + rng.uniform(-8, 8, 3).astype(np.float32)
    hue_wander = 0.06 * _smooth_noise(rng, S.shape, 0.004 / texel_m)[..., None]
    colour = base[None, None, :] * gain[..., None] * (1.0 + hue_wander * np.array(
        [1.0, 0.0, -1.0], np.float32))
    colour = np.clip(colour, 0, 255)
    alpha = tex[..., 3:4]
    cov = coverage[..., None] * (alpha > 0)
    tex[..., :3] = tex[..., :3] * (1.0 - cov) + colour * alpha * cov


def thumb_occluder(centre_px: np.ndarray, across_px_per_m: np.ndarray,
                   along_px_per_m: np.ndarray, size_m: float, skin_bgr: np.ndarray,
                   width: int, height: int, supersample: int = 4
                   ) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
    """The other hand's thumb over the marker's lower part: a static premultiplied BGRA
    patch ``(box, bgra)`` in image pixels (``None`` when it falls outside the frame).

    ``centre_px`` is the marker's centre at rest; ``across_px_per_m`` and
    ``along_px_per_m`` map metres across (towards the normal) and along the forearm to
    image pixels. The thumb comes from below the forearm and distally, its tip covering
    :data:`THUMB_COVER_FRACTION` of the marker's side.
    """
    tip = centre_px + across_px_per_m * size_m * (THUMB_COVER_FRACTION - 0.5)
    tip = tip - across_px_per_m * THUMB_RADIUS_M
    base = tip - across_px_per_m * 0.06 + along_px_per_m * 0.03
    radius_px = THUMB_RADIUS_M * float(np.hypot(*across_px_per_m))
    pts = np.array([tip, base])
    x0 = int(np.floor(pts[:, 0].min() - radius_px)) - 2
    y0 = int(np.floor(pts[:, 1].min() - radius_px)) - 2
    x1 = int(np.ceil(pts[:, 0].max() + radius_px)) + 2
    y1 = int(np.ceil(pts[:, 1].max() + radius_px)) + 2
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(width, x1), min(height, y1)
    if x1 <= x0 or y1 <= y0:
        return None
    ss = supersample
    canvas = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.float32)
    shift = 4
    a = tuple(int(round(((v - o) * ss) * 16)) for v, o in zip(tip, (x0, y0), strict=True))
    b = tuple(int(round(((v - o) * ss) * 16)) for v, o in zip(base, (x0, y0), strict=True))
    cv2.line(canvas, a, b, 1.0, max(1, int(round(2 * radius_px * ss))), cv2.LINE_AA, shift)
    alpha = cv2.resize(canvas, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    alpha = np.clip(alpha, 0.0, 1.0)
    colour = np.asarray(skin_bgr, np.float32) * 0.92
    bgra = np.concatenate([alpha[..., None] * colour[None, None, :], alpha[..., None]], axis=2)
    return (x0, y0, x1, y1), bgra.astype(np.float32)
