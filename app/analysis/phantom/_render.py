"""Rendering of the color frames: textured arm sprite warped over a cached background.

Why this way
------------
Tremor of 1 mm moves the wrist by ~0.36 px at 3 m in 1080p, so positions are never
rounded: the forearm and hand are a premultiplied BGRA sprite, built once at
``supersample`` times the image resolution from a texture defined in millimetres on
the arm and blurred by one sprite pixel (optics), and every sub-frame is
``cv2.warpAffine`` of that sprite by the exact rotation about the elbow (bilinear:
see ``_WARP_INTERP``), averaged over the exposure (motion blur) and area-down-sampled
to the image grid (pixel integration). The image centroid of the arm then moves by
the true amount to 1e-4 relative, down to hundredths of a pixel.

Speed: only the arm's bounding box is rendered per frame. Sensor noise (Gaussian
read noise + shot noise, variance ``read^2 + gain * I``) is drawn fresh each frame
in that box plus a margin (which covers any forearm ROI); the rest of the frame is
one of a small bank of pre-noised copies of the static background, never the same
copy twice in a row, so frame differences there are noise as well.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.io.calibration import camera_to_color_px
from app.analysis.lazy_module import lazy_module
from app.analysis.phantom._geometry import HAND_TIP_M, ArmGeometry, body_joints_m
from app.analysis.phantom._marker import (
    MARKER_PROXIMAL_M,
    MarkerPlacement,
    paint_marker,
    place_marker,
    thumb_occluder,
)
from app.analysis.phantom._params import FOREARM_LENGTH_M, SimulationParams
from app.analysis.recording import CameraIntrinsics

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

TEXEL_M = 0.0005  # 0.5 mm texels on the arm
_S_MIN_M, _S_MAX_M = -0.05, HAND_TIP_M + 0.01
_R_MAX_M = 0.06
_R_MAX_JACKET_M = 0.07  # the jacket's padding reaches 0.06 m off the axis


def _r_max_m(clothing: str) -> float:
    """Half-height of the arm texture across the axis (m)."""
    return _R_MAX_JACKET_M if clothing == "jacket" else _R_MAX_M
_NOISE_BANK = 6
# Optical blur of the sprite, in sprite pixels: band-limits it so cubic warping is
# shift-equivariant to a few % even for motions of a hundredth of a pixel.
SPRITE_BLUR_PX = 1.0
# Bilinear, not OpenCV's bicubic: OpenCV's cubic kernel (a = -0.75) does not reproduce
# linear functions, so a shift of 0.05 sprite pixel renders as 0.071 (the image
# centroid moves 43 % too far) and small tremors would be exaggerated. Bilinear moves
# the centroid exactly; the supersampling and the sprite blur keep its phase-dependent
# smoothing small.
_WARP_INTERP = cv2.INTER_LINEAR


# ----------------------------------------------------------------------------- texture
def _lowpass_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Zero-mean, unit-std smooth noise with correlation length ``sigma_px``."""
    small = max(1.0, sigma_px / 2.0)
    h, w = max(2, int(shape[0] / small) + 2), max(2, int(shape[1] / small) + 2)
    base: np.ndarray = rng.standard_normal((h, w)).astype(np.float32)
    base = cv2.GaussianBlur(base, (0, 0), 2.0)
    up = cv2.resize(base, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    up -= up.mean()
    return up / max(float(up.std()), 1e-6)


#: A jacket's sleeve: it ends this far beyond the wrist (a cuff over the wrist bone), and
#: adds this much to the forearm's half-thickness (padding and loose fabric).
JACKET_CUFF_M = 0.01
JACKET_EXTRA_HALF_WIDTH_M = 0.015


def _half_width_m(s_m: np.ndarray, clothing: str = "t-shirt") -> np.ndarray:
    """Half-thickness of the forearm and hand (side view) along the axis, clothes included."""
    L = FOREARM_LENGTH_M
    hw = np.interp(s_m, [0.0, 0.06, L - 0.02, L, L + 0.04, L + 0.09, L + 0.15, HAND_TIP_M],
                   [0.044, 0.045, 0.030, 0.028, 0.032, 0.030, 0.020, 0.012])
    if clothing == "jacket":
        hw = hw + JACKET_EXTRA_HALF_WIDTH_M * (np.asarray(s_m) <= L + JACKET_CUFF_M)
    return hw


def _arm_mask(s: np.ndarray, r: np.ndarray, clothing: str = "t-shirt") -> np.ndarray:
    """Inside the forearm/hand silhouette: a tapered body with round ends."""
    hw = _half_width_m(np.clip(s, 0.0, HAND_TIP_M), clothing)
    inside = (s >= 0) & (s <= HAND_TIP_M) & (np.abs(r) <= hw)
    cap_r = _half_width_m(np.array([0.0]), clothing)[0]
    inside |= (s < 0) & (s * s + r * r <= cap_r ** 2)
    tip_r = _half_width_m(np.array([HAND_TIP_M]))[0]
    inside |= (s > HAND_TIP_M) & ((s - HAND_TIP_M) ** 2 + r * r <= tip_r ** 2)
    return inside


@dataclass(frozen=True)
class Palette:
    """Colours shared by the arm sprite and the body in the background (BGR, 0-255)."""

    skin_bgr: np.ndarray
    shirt_bgr: np.ndarray
    jacket_bgr: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator) -> Palette:
        skin = np.array([125, 155, 205], np.float32) + rng.uniform(-20, 20, 3).astype(np.float32)
        shirt = rng.uniform(40, 200, 3).astype(np.float32)
        # jackets are mostly dark and plain: navy, black, grey, brown
        jacket = rng.uniform(25, 90, 3).astype(np.float32)
        return cls(skin_bgr=skin, shirt_bgr=shirt, jacket_bgr=jacket)

    def torso_bgr(self, clothing: str) -> np.ndarray:
        """Colour of the upper body's clothes (and of the sleeves, when covered)."""
        return self.jacket_bgr if clothing == "jacket" else self.shirt_bgr


def arm_texture(clothing: str, palette: Palette, rng: np.random.Generator,
                contrast: float = 1.0) -> tuple[np.ndarray, float, float]:
    """Premultiplied BGRA texture of the forearm and hand on a 0.5 mm grid.

    Rows run along ``r`` (perpendicular to the axis, towards n), columns
    along ``s`` (elbow to hand tip). Skin: tone blotches, freckles, hairs, pores.
    Sleeve (forearm only, up to the wrist): a fabric weave, folds and a seam, with
    weaker contrast than freckled skin. ``contrast`` scales the texture's modulation
    about its mean (the reflectance ``g`` becomes ``1 + contrast (g - 1)``; the
    cylinder's shading is light, not texture, and stays). Returns the texture and its
    (s, r) origin.
    """
    ns = int(round((_S_MAX_M - _S_MIN_M) / TEXEL_M)) + 1
    r_max = _r_max_m(clothing)
    nr = int(round(2 * r_max / TEXEL_M)) + 1
    s = _S_MIN_M + TEXEL_M * np.arange(ns, dtype=np.float32)
    r = -r_max + TEXEL_M * np.arange(nr, dtype=np.float32)
    S, R = np.meshgrid(s, r)
    mask = _arm_mask(S, R, clothing)

    skin_bgr = palette.skin_bgr
    gain = 1.0 + 0.08 * _lowpass_noise(rng, S.shape, 0.012 / TEXEL_M)          # tone blotches
    gain += 0.03 * _lowpass_noise(rng, S.shape, 0.0006 / TEXEL_M)             # pores
    dark = np.zeros(S.shape, np.float32)
    area_m2 = (HAND_TIP_M + 0.05) * 0.09
    for _ in range(int(2500 * area_m2)):                                      # freckles
        c = (int(rng.integers(0, ns)), int(rng.integers(0, nr)))
        cv2.circle(dark, c, int(rng.uniform(1.5, 4.0)), float(rng.uniform(0.15, 0.35)), -1,
                   cv2.LINE_AA)
    for _ in range(int(9000 * area_m2)):                                      # hairs
        x0, y0 = rng.uniform(0, ns), rng.uniform(0, nr)
        ang = rng.normal(0.0, 0.4)
        ln = rng.uniform(6, 18)
        p0 = (int(x0 * 16), int(y0 * 16))
        p1 = (int((x0 + ln * np.cos(ang)) * 16), int((y0 + ln * np.sin(ang)) * 16))
        cv2.line(dark, p0, p1, float(rng.uniform(0.2, 0.4)), 1, cv2.LINE_AA, 4)
    dark = np.minimum(dark, 0.6)
    skin = skin_bgr[None, None, :] * _scaled(gain * (1.0 - dark), contrast)[..., None]

    colour = skin
    if clothing in ("sleeve", "jacket"):
        cloth_gain = _sleeve_gain if clothing == "sleeve" else _jacket_gain
        cloth = (palette.torso_bgr(clothing)[None, None, :]
                 * _scaled(cloth_gain(S, R, rng), contrast)[..., None])
        end_m = FOREARM_LENGTH_M + (JACKET_CUFF_M if clothing == "jacket" else -0.01)
        colour = np.where(np.less(S, end_m)[..., None], cloth, skin)

    shade = cylinder_shade(S, R, clothing)
    colour = np.clip(colour * shade[..., None], 0, 255)
    alpha = mask.astype(np.float32)
    tex = np.concatenate([colour * alpha[..., None], alpha[..., None]], axis=2).astype(np.float32)
    return tex, float(_S_MIN_M), float(-r_max)


def _scaled(reflectance: np.ndarray, contrast: float) -> np.ndarray:
    """The reflectance modulation ``g - 1`` scaled by ``contrast`` (1: unchanged)."""
    if contrast == 1.0:
        return reflectance
    return (1.0 + contrast * (reflectance - 1.0)).astype(reflectance.dtype)


def cylinder_shade(S: np.ndarray, R: np.ndarray, clothing: str) -> np.ndarray:
    """Cylinder shading of the forearm and hand, lit from above (+r is up on the arm)."""
    hw = _half_width_m(np.clip(S, 0.0, HAND_TIP_M), clothing)
    q = np.clip(R / hw, -1.0, 1.0)
    return 0.62 + 0.38 * np.sqrt(np.clip(1.0 - q * q, 0.0, 1.0)) + 0.08 * q


def texture_grid(clothing: str) -> tuple[np.ndarray, np.ndarray]:
    """The texture's ``(S, R)`` coordinates (m), as :func:`arm_texture` lays them."""
    ns = int(round((_S_MAX_M - _S_MIN_M) / TEXEL_M)) + 1
    r_max = _r_max_m(clothing)
    nr = int(round(2 * r_max / TEXEL_M)) + 1
    s = _S_MIN_M + TEXEL_M * np.arange(ns, dtype=np.float32)
    r = -r_max + TEXEL_M * np.arange(nr, dtype=np.float32)
    return np.meshgrid(s, r)


def _folds(S: np.ndarray, R: np.ndarray, rng: np.random.Generator, n: int,
           wavelength_m: tuple[float, float]) -> np.ndarray:
    """Mean of ``n`` oblique sinusoidal folds (amplitude about 1 / sqrt(2 n))."""
    folds = np.zeros(S.shape, np.float32)
    for _ in range(n):
        wl = rng.uniform(*wavelength_m)
        ang = rng.uniform(-0.5, 0.5)
        folds += np.sin(2 * np.pi * (S * np.cos(ang) + R * np.sin(ang)) / wl
                        + rng.uniform(0, 6.3))
    return folds / n


def _sleeve_gain(S: np.ndarray, R: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A shirt sleeve: a fine weave, folds and a seam, weaker contrast than freckled skin."""
    period = 0.0018 / TEXEL_M
    weave = 0.5 * (np.sin(2 * np.pi * S / TEXEL_M / period)
                   * np.sin(2 * np.pi * R / TEXEL_M / period))
    folds = _folds(S, R, rng, 5, (0.02, 0.05))
    cgain = (1.0 + 0.03 * weave + 0.06 * folds
             + 0.02 * _lowpass_noise(rng, S.shape, 0.008 / TEXEL_M))
    seam_r = -0.5 * _half_width_m(S)
    return cgain - 0.12 * (np.abs(R - seam_r) < 0.0006)


def _jacket_gain(S: np.ndarray, R: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A plain jacket sleeve: no visible weave, a few broad soft folds (4-10 cm), faint
    mottling and a seam; on a dark fabric, so its contrast in grey levels is lowest of all."""
    folds = _folds(S, R, rng, 3, (0.04, 0.10))
    cgain = 1.0 + 0.04 * folds + 0.01 * _lowpass_noise(rng, S.shape, 0.005 / TEXEL_M)
    seam_r = -0.5 * _half_width_m(S, "jacket")
    cgain -= 0.08 * (np.abs(R - seam_r) < 0.0006)
    cuff = (S > FOREARM_LENGTH_M - 0.03) & (S < FOREARM_LENGTH_M + JACKET_CUFF_M)
    return cgain - 0.05 * cuff


# -------------------------------------------------------------------------- background
def _capsule(img: np.ndarray, p0: np.ndarray, p1: np.ndarray, radius_px: float, bgr) -> None:
    shift = 4
    a = tuple(int(round(v * 16)) for v in p0)
    b = tuple(int(round(v * 16)) for v in p1)
    cv2.line(img, a, b, bgr, max(1, int(round(2 * radius_px))), cv2.LINE_AA, shift)


def background(params: SimulationParams, intr: CameraIntrinsics, arm: ArmGeometry,
               palette: Palette, rng: np.random.Generator) -> np.ndarray:
    """Static scene (float32 BGR): a textured wall with objects, and the subject's body
    except the analysed forearm and hand."""
    h, w = intr.height, intr.width
    scale = w / 1920.0
    wall = np.array([175, 185, 190], np.float32) + rng.uniform(-25, 25, 3).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = 1.0 - 0.25 * (((xx - w * 0.4) / w) ** 2 + ((yy - h * 0.3) / h) ** 2)
    tex = (0.06 * _lowpass_noise(rng, (h, w), 60 * scale)
           + 0.04 * _lowpass_noise(rng, (h, w), 8 * scale)
           + 0.02 * _lowpass_noise(rng, (h, w), max(1.0, 1.5 * scale)))
    img = wall[None, None, :] * (light * (1.0 + tex))[..., None]
    for _ in range(6):  # posters, a door frame, a cupboard
        x0, y0 = rng.uniform(0, w), rng.uniform(0, h)
        bw, bh = rng.uniform(0.05, 0.25) * w, rng.uniform(0.05, 0.3) * h
        col = tuple(float(c) for c in rng.uniform(40, 230, 3))
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + bw), int(y0 + bh)), col, -1, cv2.LINE_AA)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + bw), int(y0 + bh)),
                      tuple(c * 0.5 for c in col), max(1, int(3 * scale)), cv2.LINE_AA)
    img *= (1.0 + 0.03 * _lowpass_noise(rng, (h, w), 3 * scale))[..., None]

    joints = body_joints_m(arm, params.side, np.zeros(1))
    px = {k: camera_to_color_px(v, intr)[0] for k, v in joints.items()}
    z = float(arm.elbow_m[2])
    m_to_px = intr.fx / z
    me, other = ("Right", "Left") if params.side == "right" else ("Left", "Right")
    shirt = tuple(float(c) for c in palette.torso_bgr(params.clothing))
    skin = tuple(float(c) * 0.95 for c in palette.skin_bgr)
    trousers = (70.0, 60.0, 50.0)
    for s_name in ("Left", "Right"):
        _capsule(img, px[f"Hip{s_name}"], px[f"Knee{s_name}"], 0.075 * m_to_px, trousers)
        _capsule(img, px[f"Knee{s_name}"], px[f"Ankle{s_name}"], 0.06 * m_to_px, trousers)
    torso = np.array([px[f"Shoulder{me}"], px[f"Shoulder{other}"],
                      px[f"Hip{other}"], px[f"Hip{me}"]])
    centre = torso.mean(axis=0)
    torso = centre + (torso - centre) * np.array([1.15, 1.05])
    cv2.fillConvexPoly(img, np.round(torso * 16).astype(np.int32), shirt, cv2.LINE_AA, 4)
    _capsule(img, px["Neck"], px["SpineShoulder"], 0.06 * m_to_px, skin)
    cv2.ellipse(img, (int(px["Head"][0] * 16), int(px["Head"][1] * 16)),
                (int(0.085 * m_to_px * 16), int(0.11 * m_to_px * 16)), 0, 0, 360, skin, -1,
                cv2.LINE_AA, 4)
    sleeve_all = params.clothing in ("sleeve", "jacket")
    # hanging arm
    mid = 0.5 * (px[f"Shoulder{other}"] + px[f"Elbow{other}"])
    _capsule(img, px[f"Shoulder{other}"], mid, 0.05 * m_to_px, shirt)
    _capsule(img, mid, px[f"Elbow{other}"], 0.045 * m_to_px, shirt if sleeve_all else skin)
    _capsule(img, px[f"Elbow{other}"], px[f"Wrist{other}"], 0.04 * m_to_px,
             shirt if sleeve_all else skin)
    _capsule(img, px[f"Wrist{other}"], px[f"HandTip{other}"], 0.035 * m_to_px, skin)
    # the analysed side's upper arm, held out
    mid = 0.5 * (px[f"Shoulder{me}"] + px[f"Elbow{me}"])
    _capsule(img, px[f"Shoulder{me}"], mid, 0.055 * m_to_px, shirt)
    _capsule(img, mid, px[f"Elbow{me}"], 0.048 * m_to_px, shirt if sleeve_all else skin)
    img *= (1.0 + 0.04 * _lowpass_noise(rng, (h, w), 4 * scale))[..., None]
    return np.clip(img, 0, 255).astype(np.float32)


# ------------------------------------------------------------------- optics and exposure
#: Largest travel of the hand tip between two sub-frames of the exposure (px) when the
#: count follows the motion: the frame then integrates the moving arm finely enough that
#: its centroid follows the exposure's mean position (``tests/analysis/test_phantom.py``).
SUBFRAME_STEP_PX = 0.25
MIN_SUBFRAMES, MAX_SUBFRAMES = 3, 64


def exposure_offsets_s(exposure_s: float, travel_px: float,
                       n_subframes: int | None = None) -> np.ndarray:
    """Sub-frame times about a frame's time over its exposure (midpoint rule).

    The shutter is open from ``-exposure_s / 2`` to ``+exposure_s / 2`` about the frame's
    timestamp and the sensor integrates the scene uniformly meanwhile; ``K`` equal parts
    are rendered at their centres, ``K = n_subframes`` or, when None, enough that the arm
    moves at most :data:`SUBFRAME_STEP_PX` between them (``travel_px``: the hand tip's
    travel over the exposure), within :data:`MIN_SUBFRAMES`-:data:`MAX_SUBFRAMES`.
    """
    if exposure_s <= 0:
        return np.zeros(1)
    if n_subframes is None:
        n_subframes = int(np.clip(np.ceil(travel_px / SUBFRAME_STEP_PX), MIN_SUBFRAMES,
                                  MAX_SUBFRAMES))
    k = int(n_subframes)
    return ((np.arange(k) + 0.5) / k - 0.5) * exposure_s


def exposure_response(freq_hz: float | np.ndarray, exposure_s: float) -> float | np.ndarray:
    """Amplitude gain of a uniform exposure ``T`` on a sinusoidal motion at ``f``:
    ``sin(π f T) / (π f T)``, what a perfect camera shows of the instantaneous motion
    (1/30 s: 0.978 at 3.5 Hz, 0.900 at 7.5 Hz)."""
    return np.sinc(np.asarray(freq_hz, float) * exposure_s)


def defocus_diameter_px(fx_px: float, aperture_m: float, focus_m: float,
                        distance_m: float) -> float:
    """Diameter of a thin lens's defocus disk in pixels: ``fx · D · |1/s_f − 1/s|`` for an
    aperture (entrance pupil) ``D``, focus distance ``s_f`` and object distance ``s``
    (the blur circle ``D f |s − s_f| / (s (s_f − f))`` on the sensor, in pixels of focal
    length ``fx = f / pitch``, with ``f << s_f``)."""
    return float(fx_px * aperture_m * abs(1.0 / focus_m - 1.0 / distance_m))


def disk_psf(diameter_px: float, oversample: int = 16) -> np.ndarray | None:
    """Normalised disk kernel (defocus PSF) of ``diameter_px``: each pixel weighted by the
    share of its area inside the disk. None for a zero diameter."""
    if diameter_px <= 0:
        return None
    r = 0.5 * diameter_px
    half = int(np.ceil(r - 0.5)) if r > 0.5 else 0
    n = 2 * half + 1
    sub = (np.arange(n * oversample) + 0.5) / oversample - half - 0.5
    yy, xx = np.meshgrid(sub, sub, indexing="ij")
    inside = (xx ** 2 + yy ** 2 <= r * r).astype(np.float64)
    kernel = inside.reshape(n, oversample, n, oversample).mean(axis=(1, 3))
    if kernel.sum() <= 0:  # a disk smaller than the sub-samples: the pixel itself
        kernel[half, half] = 1.0
    return (kernel / kernel.sum()).astype(np.float32)


# ----------------------------------------------------------------------------- sprite
@dataclass
class _Sprite:
    bgra: np.ndarray          # premultiplied float32, supersampled
    origin_px: np.ndarray     # full-resolution image coords of sprite pixel (0,0)'s cell corner
    outline_px: np.ndarray    # (K, 2) image points enclosing the arm at rest


class ArmRenderer:
    """Render frames for given forearm angles (radians, 0 = rest)."""

    def __init__(self, params: SimulationParams, intr: CameraIntrinsics, arm: ArmGeometry,
                 rng: np.random.Generator, marker_rng: np.random.Generator | None = None):
        self.params, self.intr, self.arm = params, intr, arm
        self.ss = int(params.supersample)
        tex_rng, bg_rng, self._noise_rng, pal_rng = (np.random.default_rng(s)
                                                     for s in rng.integers(0, 2**63, 4))
        self.palette = Palette.random(pal_rng)
        self.background = background(params, intr, arm, self.palette, bg_rng)
        texture = arm_texture(params.clothing, self.palette, tex_rng, params.texture_contrast)
        self.marker: MarkerPlacement | None = None
        if params.marker:
            texture = self._with_marker(texture, marker_rng or np.random.default_rng(0))
        self._build_sprite(texture)
        self._psf = disk_psf(params.defocus_px)
        self._psf_half = 0 if self._psf is None else self._psf.shape[0] // 2
        self._seen_background = self._optics(self.background)
        self._bank = self._noise_bank()
        self._last_bank = -1
        self.e_px = camera_to_color_px(arm.elbow_m[None, :], intr)[0]
        self._A = arm.plane_to_image(intr)
        self._Ainv = np.linalg.inv(self._A)
        self.margin_px = int(np.ceil(24 * intr.width / 1920.0)) + 8
        self._occluder = self._thumb() if (self.marker is not None
                                           and params.pose == "limb_touching") else None

    def _with_marker(self, texture: tuple[np.ndarray, float, float], rng: np.random.Generator
                     ) -> tuple[np.ndarray, float, float]:
        tex, s0, r0 = texture
        S, R = texture_grid(self.params.clothing)
        hw = float(_half_width_m(np.array([FOREARM_LENGTH_M - MARKER_PROXIMAL_M]),
                                 self.params.clothing)[0])
        self.marker = place_marker(self.params.marker_size_mm, hw, rng)
        paint_marker(tex, s0, r0, TEXEL_M, self.marker,
                     cylinder_shade(S, R, self.params.clothing), rng)
        return tex, s0, r0

    def marker_centre_px(self, theta_rad: np.ndarray | float = 0.0) -> np.ndarray:
        """Image position of the marker's centre at forearm angles ``theta``: (N, 2), or
        (2,) for a single angle."""
        if self.marker is None:
            raise ValueError("this phantom has no marker")
        th = np.asarray(theta_rad, dtype=np.float64)
        p = self.arm.point_m(np.atleast_1d(th), self.marker.along_m, self.marker.off_m)
        px = camera_to_color_px(p, self.intr)
        return px[0] if th.ndim == 0 else px

    def _thumb(self) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        assert self.marker is not None
        return thumb_occluder(self.marker_centre_px(), self._A @ self.arm.perpendicular[:2],
                              self._A @ self.arm.direction[:2], self.marker.size_m,
                              self.palette.skin_bgr, self.intr.width, self.intr.height)

    def _occlude(self, img: np.ndarray, origin: tuple[int, int]) -> None:
        """Composite the static occluder (if any) over ``img``, whose pixel (0, 0) is the
        image's ``origin`` (x, y)."""
        if self._occluder is None:
            return
        (x0, y0, x1, y1), bgra = self._occluder
        ox, oy = origin
        h, w = img.shape[:2]
        ax0, ay0 = max(x0, ox), max(y0, oy)
        ax1, ay1 = min(x1, ox + w), min(y1, oy + h)
        if ax1 <= ax0 or ay1 <= ay0:
            return
        patch = bgra[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0]
        sub = img[ay0 - oy:ay1 - oy, ax0 - ox:ax1 - ox]
        sub *= 1.0 - patch[..., 3:4]
        sub += patch[..., :3]

    # sprite at rest pose, in image-aligned coordinates
    def _build_sprite(self, texture: tuple[np.ndarray, float, float]) -> None:
        tex, s0, r0 = texture
        intr, arm, ss = self.intr, self.arm, self.ss
        e = camera_to_color_px(arm.elbow_m[None, :], intr)[0]
        A = arm.plane_to_image(intr)
        a_u = A @ arm.direction[:2]       # px per metre along the forearm
        a_n = A @ arm.perpendicular[:2]   # px per metre across
        r_max = _r_max_m(self.params.clothing)
        corners = np.array([e + s * a_u + r * a_n
                            for s in (_S_MIN_M, _S_MAX_M) for r in (-r_max, r_max)])
        lo = np.floor(corners.min(axis=0)) - 2
        hi = np.ceil(corners.max(axis=0)) + 2
        size = ((hi - lo) * ss).astype(int)
        q = np.mgrid[0:size[1], 0:size[0]].astype(np.float64)  # (2, H, W): rows, cols
        x = lo[0] + (q[1] + 0.5) / ss - 0.5
        y = lo[1] + (q[0] + 0.5) / ss - 0.5
        J = np.column_stack([a_u, a_n])
        Jinv = np.linalg.inv(J)
        dx, dy = x - e[0], y - e[1]
        s = Jinv[0, 0] * dx + Jinv[0, 1] * dy
        r = Jinv[1, 0] * dx + Jinv[1, 1] * dy
        # anti-alias the 0.5 mm texture to the sprite's pixel size before sampling it
        sprite_px_m = 1.0 / (np.hypot(*a_u) * ss)
        sigma = SPRITE_BLUR_PX * sprite_px_m / TEXEL_M
        if sigma > 0.6:
            tex = cv2.GaussianBlur(tex, (0, 0), sigma)
        map_x = ((s - s0) / TEXEL_M).astype(np.float32)
        map_y = ((r - r0) / TEXEL_M).astype(np.float32)
        bgra = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0, 0))
        self.sprite = _Sprite(bgra=np.ascontiguousarray(bgra, dtype=np.float32), origin_px=lo,
                              outline_px=corners)

    def _noise_sigma(self, img: np.ndarray) -> np.ndarray:
        p = self.params
        return np.sqrt(p.read_noise_dn ** 2 + p.shot_noise_gain * np.maximum(img, 0.0))

    def _noisy(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        out = img + noise * self._noise_sigma(img)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def _noise_bank(self) -> list[np.ndarray]:
        rng = self._noise_rng
        return [self._noisy(self._seen_background, rng) for _ in range(_NOISE_BANK)]

    def _optics(self, img: np.ndarray) -> np.ndarray:
        """The scene through the lens: convolved with the defocus disk (if any)."""
        if self._psf is None:
            return img
        return cv2.filter2D(img, -1, self._psf, borderType=cv2.BORDER_REFLECT)

    def image_transform(self, theta_rad: float) -> np.ndarray:
        """2x2 image-plane map of the rotation by ``theta`` about the elbow."""
        return self._A @ self.arm.rotation_xy(theta_rad) @ self._Ainv

    def arm_bbox(self, thetas_rad: np.ndarray) -> tuple[int, int, int, int]:
        """Integer image box (x0, y0, x1, y1) holding the arm at all the given angles."""
        pts = np.concatenate([
            self.e_px + (self.sprite.outline_px - self.e_px) @ self.image_transform(float(th)).T
            for th in np.atleast_1d(thetas_rad)])
        x0, y0 = np.floor(pts.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 2
        w, h = self.intr.width, self.intr.height
        return max(0, x0), max(0, y0), min(w, x1), min(h, y1)

    def render_arm(self, thetas_rad: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """Premultiplied BGRA (float32) of the arm in ``box``, averaged over the sub-frames."""
        x0, y0, x1, y1 = box
        ss = self.ss
        dw, dh = (x1 - x0) * ss, (y1 - y0) * ss
        acc: np.ndarray = np.zeros((dh, dw, 4), np.float32)
        c = -0.5 + 0.5 / ss
        e, o = self.e_px, self.sprite.origin_px
        for th in np.atleast_1d(thetas_rad):
            Minv = np.linalg.inv(self.image_transform(float(th)))
            t = ss * e + ss * Minv @ (np.array([x0 + c, y0 + c]) - e) - ss * o + 0.5 * ss - 0.5
            mat = np.hstack([Minv, t[:, None]])
            acc += cv2.warpAffine(self.sprite.bgra, mat, (dw, dh),
                                  flags=_WARP_INTERP | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
        acc *= 1.0 / len(np.atleast_1d(thetas_rad))
        if ss > 1:
            acc = cv2.resize(acc, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        return acc

    def frame(self, thetas_rad: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One uint8 BGR frame: the arm over the exposure's sub-frame angles."""
        box = self.arm_bbox(thetas_rad)
        x0, y0, x1, y1 = box
        m = self.margin_px
        w, h = self.intr.width, self.intr.height
        fx0, fy0, fx1, fy1 = max(0, x0 - m), max(0, y0 - m), min(w, x1 + m), min(h, y1 + m)
        choices = [k for k in range(len(self._bank)) if k != self._last_bank]
        k = choices[int(rng.integers(0, len(choices)))]
        self._last_bank = k
        out = self._bank[k].copy()
        # the scene in the box and margin, plus the defocus disk's reach, then the lens
        p = self._psf_half
        px0, py0, px1, py1 = max(0, fx0 - p), max(0, fy0 - p), min(w, fx1 + p), min(h, fy1 + p)
        region = self.background[py0:py1, px0:px1].copy()
        if x1 > x0 and y1 > y0:
            arm = self.render_arm(thetas_rad, box)
            alpha = np.clip(arm[..., 3:4], 0.0, 1.0)
            sub = region[y0 - py0:y1 - py0, x0 - px0:x1 - px0]
            sub *= (1.0 - alpha)
            sub += arm[..., :3]
        self._occlude(region, (px0, py0))
        seen = self._optics(region)[fy0 - py0:fy1 - py0, fx0 - px0:fx1 - px0]
        out[fy0:fy1, fx0:fx1] = self._noisy(seen, rng)
        return out

    def clean_frame(self, thetas_rad: np.ndarray) -> np.ndarray:
        """Noise-free float32 frame through the lens (for tests and diagnostics)."""
        img = self.background.copy()
        box = self.arm_bbox(thetas_rad)
        x0, y0, x1, y1 = box
        if x1 > x0 and y1 > y0:
            arm = self.render_arm(thetas_rad, box)
            alpha = np.clip(arm[..., 3:4], 0.0, 1.0)
            img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1.0 - alpha) + arm[..., :3]
        self._occlude(img, (0, 0))
        return self._optics(img)
