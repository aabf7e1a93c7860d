"""Direct registration of the forearm's rotation about the elbow (POFF's sub-pixel step).

Dense flow estimates every pixel's motion from a neighbourhood (Farneback's 15 px
Gaussian window, DIS's patches and smoothing), and a neighbourhood that straddles the
forearm's outline mixes the limb's motion with the static background's. The flow's
gain then depends on the texture, the focus and the flow, with no fixed sign, which no
constant can undo: on the phantom Farneback read 0.91 of a 2 mm tremor at 3 m on a
forearm at a third of its texture contrast, 0.93 at 4 px of defocus and 0.985 sharp
(``bench/amplitude_video.py``, ``docs/benchmarks.md``), and 8 % high on a faint
synthetic limb (``tests/analysis/test_flow_rigid.py``).

This module measures the one motion POFF needs directly on the intensities: each
frame is registered to the window's first frame under the rigid rotation of the
forearm about the elbow, by Gauss-Newton on the sum of squared differences over the
forearm's own pixels only (a band about the elbow-wrist axis, narrower than the arm,
so no background pixel takes part). The single parameter is the wrist's displacement
along the forearm's normal (a rotation by ``w / L``), with a brightness offset; the
flow's track only gives the starting point, so its gain does not enter the result.
Both images are smoothed alike (Gaussian, :data:`SMOOTH_SIGMA_PX`), which changes no
translation and makes the finite-difference gradient that of what is compared. At
the minimum the gradient of the (smoothed) frame and its noise at the same pixel are
uncorrelated, so sensor noise adds spread and little bias (0.985-0.995 of 0.15-1.3 px at
1.5 DN on the synthetic limb, 1.000-1.002 noise-free); motion blur is not undone (a
frame shows the mean position over its exposure, :mod:`app.analysis.amplitude`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    import cv2
    from scipy import ndimage
else:
    cv2 = lazy_module("cv2")
    ndimage = lazy_module("scipy.ndimage")

#: Gaussian smoothing of both images before comparison, px (a central difference then
#: follows the smoothed image's true gradient; 1 px keeps the texture's detail).
SMOOTH_SIGMA_PX = 1.0
#: Gauss-Newton steps per frame from the flow's starting point, and the step (px at the
#: wrist) below which it has converged: a thousandth of a pixel, far below the noise.
MAX_ITERATIONS = 8
CONVERGED_PX = 1e-3
#: Room around the band's pixels in the images that are smoothed and interpolated: the
#: Gaussian's reach (4 sigma) plus the cubic spline's support (2 px), and a tenth of the
#: forearm's length for the motion (half the wrist's displacement moves each image's
#: band: a tenth is 9 px, 25 mm, at 3 m, past any tremor the method reports). Only this
#: crop is smoothed and spline-filtered, not the whole ROI.
CROP_PAD_PX, CROP_MOTION_FRACTION = 6.0, 0.1


@dataclass(frozen=True)
class ForearmBand:
    """Pixels of the reference frame used for the registration (frame coordinates)."""

    points_px: np.ndarray
    along_px: np.ndarray
    across_px: np.ndarray
    elbow_px: np.ndarray
    direction: np.ndarray
    normal: np.ndarray
    length_px: float


def forearm_band(elbow_px: np.ndarray, wrist_px: np.ndarray, normal: np.ndarray,
                 start_fraction: float = 0.2, end_fraction: float = 1.0,
                 half_width_fraction: float = 0.08) -> ForearmBand:
    """Every whole pixel within ``half_width_fraction`` × the forearm length of the
    elbow-wrist axis, from ``start_fraction`` to ``end_fraction`` of it (the area POFF's
    points cover, :func:`app.analysis.tracking.place_forearm_points`: an adult forearm is
    about a quarter of its length wide, so the band stays inside it)."""
    e = np.asarray(elbow_px, float)
    w = np.asarray(wrist_px, float)
    length = float(np.hypot(*(w - e)))
    if length < 4.0:
        raise ValueError(f"forearm of {length:.1f} px is too short to register")
    u = (w - e) / length
    n = np.asarray(normal, float)
    n = n - (n @ u) * u
    n = n / np.linalg.norm(n)
    half = half_width_fraction * length
    corners = np.array([e + a * length * u + c * n for a in (start_fraction, end_fraction)
                        for c in (-half, half)])
    x0, y0 = np.floor(corners.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int)
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    pts = np.column_stack([xx.ravel(), yy.ravel()]).astype(float)
    rel = pts - e
    along, across = rel @ u, rel @ n
    keep = ((along >= start_fraction * length) & (along <= end_fraction * length)
            & (np.abs(across) <= half))
    return ForearmBand(points_px=pts[keep], along_px=along[keep], across_px=across[keep],
                       elbow_px=e, direction=u, normal=n, length_px=length)


def _smooth(gray: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(np.asarray(gray, np.float32), (0, 0), SMOOTH_SIGMA_PX)


class _Spline:
    """An image as a cubic B-spline, sampled at continuous positions. (``cv2.remap``
    rounds positions to 1/32 px, a step in the objective that pulled a 0.4 px motion
    of the synthetic limb 4 % low.)"""

    def __init__(self, img: np.ndarray):
        self.coef = ndimage.spline_filter(np.asarray(img, np.float64), order=3,
                                          mode="nearest")

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        return ndimage.map_coordinates(self.coef, [pts[:, 1], pts[:, 0]], order=3,
                                       mode="nearest", prefilter=False)


class RigidRegistration:
    """Wrist displacement of each frame from the reference frame, px along ``normal``.

    ``reference``: the window's first gray frame (or a crop of it whose top-left corner
    is ``origin_px`` in frame pixels); the elbow and wrist are where POFF lays its
    points in that frame, ``normal`` the forearm normal those points move along.
    """

    def __init__(self, reference: np.ndarray, elbow_px: np.ndarray, wrist_px: np.ndarray,
                 normal: np.ndarray, origin_px: tuple[float, float] = (0.0, 0.0)):
        self.band = forearm_band(elbow_px, wrist_px, normal)
        self._reach_px = CROP_MOTION_FRACTION * self.band.length_px
        pad = CROP_PAD_PX + self._reach_px
        lo = np.floor(self.band.points_px.min(axis=0) - pad)
        hi = np.ceil(self.band.points_px.max(axis=0) + pad)
        self._box = (lo, hi)
        self._given_origin = np.asarray(origin_px, float)
        crop, self._origin = self._crop(reference, self._given_origin)
        ref = _smooth(crop)
        gy, gx = np.gradient(ref)
        self._ref = (_Spline(ref), _Spline(gx), _Spline(gy))
        self.wrist_px: list[float] = [0.0]
        self.iterations: list[int] = [0]
        #: Per frame: registered (converged to :data:`CONVERGED_PX`, finite, the band
        #: inside its crop), or not; the reference frame is.
        self.converged: list[bool] = [True]
        #: Per frame: the last Gauss-Newton step's size, px at the wrist.
        self.last_step_px: list[float] = [0.0]

    def _crop(self, gray: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The part of ``gray`` (whose top-left corner is ``origin`` in frame pixels) the
        band can reach, and that part's own top-left corner."""
        lo, hi = self._box
        h, w = gray.shape[:2]
        x0 = int(np.clip(lo[0] - origin[0], 0, w - 1))
        y0 = int(np.clip(lo[1] - origin[1], 0, h - 1))
        x1 = int(np.clip(hi[0] - origin[0] + 1, x0 + 1, w))
        y1 = int(np.clip(hi[1] - origin[1] + 1, y0 + 1, h))
        return gray[y0:y1, x0:x1], origin + np.array([x0, y0], float)

    def _moved(self, w_px: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the band's pixels are after the rotation that moves the wrist by
        ``w_px`` along the normal, and their derivative with respect to ``w_px``."""
        b = self.band
        phi = w_px / b.length_px
        c, s = np.cos(phi), np.sin(phi)
        rot_u = c * b.direction + s * b.normal
        rot_n = -s * b.direction + c * b.normal
        pts = b.elbow_px + b.along_px[:, None] * rot_u + b.across_px[:, None] * rot_n
        d_u = (-s * b.direction + c * b.normal) / b.length_px
        d_n = (-c * b.direction - s * b.normal) / b.length_px
        deriv = b.along_px[:, None] * d_u + b.across_px[:, None] * d_n
        return pts, deriv

    def measure(self, gray: np.ndarray, guess_px: float,
                origin_px: tuple[float, float] | None = None) -> float:
        """Register one frame (same crop as the reference unless ``origin_px``), starting
        from ``guess_px`` (the flow's wrist displacement); appends and returns it.

        Symmetric: the band is rotated half-way forwards into the frame and half-way
        backwards into the reference, and the two are compared, so both are
        interpolated at mirrored sub-pixel offsets and lose the same detail.
        """
        crop, origin = self._crop(gray, self._given_origin if origin_px is None
                                  else np.asarray(origin_px, float))
        smooth = _smooth(crop)
        gy_img, gx_img = np.gradient(smooth)
        img, gx, gy = _Spline(smooth), _Spline(gx_img), _Spline(gy_img)
        ref, rgx, rgy = self._ref
        w, offset = float(guess_px), 0.0
        k, converged, last = 0, False, float("inf")
        while k < MAX_ITERATIONS:
            k += 1
            fwd, d_fwd = self._moved(0.5 * w)
            back, d_back = self._moved(-0.5 * w)
            fwd, back = fwd - origin, back - self._origin
            resid = img(fwd) - ref(back) - offset
            jac_w = 0.5 * (gx(fwd) * d_fwd[:, 0] + gy(fwd) * d_fwd[:, 1]
                           + rgx(back) * d_back[:, 0] + rgy(back) * d_back[:, 1])
            a = np.array([[jac_w @ jac_w, jac_w.sum()], [jac_w.sum(), float(resid.size)]])
            rhs = -np.array([jac_w @ resid, resid.sum()])
            try:
                step = np.linalg.solve(a, rhs)
            except np.linalg.LinAlgError:
                break
            w += float(step[0])
            last = abs(float(step[0]))
            offset += float(step[1])
            if not np.isfinite(w):
                break
            if abs(step[0]) < CONVERGED_PX:
                converged = True
                break
        self.wrist_px.append(w)
        self.iterations.append(k)
        self.last_step_px.append(last)
        self.converged.append(converged and bool(np.isfinite(w))
                              and abs(w) <= 2.0 * self._reach_px)
        return w
