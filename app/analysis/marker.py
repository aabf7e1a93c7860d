"""The green-marker baseline (thesis §3.4.1): a marker on the wrist tracked in color.

Steps
-----
1. **Seed labels** (:func:`seed_labels`), on one frame: the first frame of the
   stationary window in which the wrist travels least (a window counts as stationary
   by the skeleton's wrist travel, so the first one may still hold the end of the
   voluntary shake, whose blurred, fast marker would be a poor sample). The
   neighbourhood of the skeleton's projected wrist of radius :data:`SEARCH_RADIUS_MM`
   is searched (the marker sits within a few cm of the wrist
   joint; the skeleton's joint noise is a few mm, its latency a few mm more). Each
   pixel's excess green ``g = G - max(R, B)`` is thresholded at levels from
   :data:`MIN_EXCESS_GREEN_DN` to the greenest pixel; the seed is the region, over all
   levels, that lies wholly inside the neighbourhood (a green poster or door frame
   behind the arm reaches past it), has a marker's area, and stands out most from the
   ring around it (so a green sleeve or jacket under the marker is told from it by
   contrast, not by a tuned colour). Negative labels: the rest of the neighbourhood,
   outside a 2-pixel ring around the seed (its blurred, chroma-subsampled edge belongs
   to neither class).
2. **Linear Discriminant Analysis** (:func:`train_classifier`, scikit-learn) on four
   features per pixel (:func:`pixel_features`): hue (as its circular distance from the
   seed's mean hue, degrees, so that a linear boundary can enclose the marker's hue
   from both sides), saturation, value, and the radial distance from the approximate
   centre (the previous centroid), in marker radii.
3. **Tracking** (:func:`track_marker`): frame by frame, only a region of interest around
   the previous centroid is decoded and classified; its size is the marker's radius
   plus the farthest the wrist moves in one frame interval at
   :data:`MAX_SPEED_MM_S`. The marker is the largest connected region of marker
   pixels; it is *found* when its area lies between :data:`MIN_AREA_FRACTION` and
   :data:`MAX_AREA_FRACTION` of the trained area (an occluded marker's centroid is
   biased by the hidden part; a larger region has merged with something else). Its
   centroid is the mean of the coordinates of the pixels within 2 pixels of that region
   that the colour alone calls marker (the discriminant with the radial feature at 0):
   the radial feature picks the marker out of other green things, but left to decide
   the marker's edge pixels it favours those near the previous centroid and pulls the
   centroid back towards it (on the phantom, a 2 mm peak-to-peak tremor at 3 m read
   9 % small). After a lost frame the search goes
   back to the skeleton's wrist plus the marker's trained offset from it. A lost frame
   is NaN, never interpolated.
4. **Depth** (:func:`marker_depths_m`, :func:`window_marker_depth_m`): with the bundle's
   depth frames, in every frame the marker's pixels are mapped into the depth image
   (:mod:`app.analysis.registration`) and the median of their readings within
   :data:`DEPTH_GATE_MM` of the skeleton's wrist depth taken, once more at the measured
   depth; a window's depth is the median of its frames' (one scale per window: the
   sensor's frame-to-frame noise must not enter the tremor as scale jitter). Without
   depth frames, or where fewer than half a window's frames have a marker depth, the
   window takes the skeleton's median wrist depth, and the report's warnings say which
   windows did and why.
5. **Displacement** (:func:`marker_displacement_mm`): the centroid's ray scaled by the
   window's depth, in camera space, along the forearm normal of
   :mod:`app.analysis.geometry` (rotated into the color camera's frame), divided by the
   marker's fraction of the elbow-wrist distance: the forearm turns about the elbow,
   so a point a few cm proximal of the wrist moves that much less than the wrist that
   every method reports.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

from app.analysis.geometry import forearm_normal_m
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import Calibration, CameraIntrinsics, Extrinsics
from app.analysis.registration import color_px_to_depth_px, depth_reading_to_color_z_m

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["MarkerDepth", "MarkerModel", "MarkerNotFound", "MarkerTrack", "marker_depths_m",
           "marker_displacement_mm", "marker_frame_depth_m", "window_marker_depth_m",
           "pixel_features", "seed_labels", "track_marker", "train_classifier",
           "train_on_frame"]

#: Neighbourhood of the projected wrist searched for the marker, mm at the wrist's depth.
SEARCH_RADIUS_MM = 80.0
#: The greenest pixel of a marker exceeds max(R, B) by at least this much (8-bit DN):
#: a saturated green under the clinic's light is 80-120 DN above its red and blue.
MIN_EXCESS_GREEN_DN = 30.0
#: Fewest pixels of a marker in the training frame (a 30 mm marker at 4.5 m is ~45 px).
MIN_MARKER_PX = 12
#: Thresholds tried on the excess green when seeding (between the minimum and the peak).
SEED_LEVELS = 16
#: Pixels within this many pixels of the seed are neither marker nor background labels.
EDGE_RING_PX = 2
#: Fastest wrist motion followed between two frames, mm/s (a 20 mm peak-to-peak tremor
#: at 12 Hz peaks at pi x 12 x 20 = 754 mm/s).
MAX_SPEED_MM_S = 750.0
#: The marker region's area against the trained area for a frame to count as found.
MIN_AREA_FRACTION, MAX_AREA_FRACTION = 1.0 / 3.0, 2.5


class MarkerNotFound(ValueError):
    """No marker of the declared colour where it should be (the message says where)."""


@dataclass(frozen=True)
class MarkerModel:
    """The trained classifier and what the training frame showed."""

    lda: LinearDiscriminantAnalysis
    hue_deg: float
    area_px: float
    radius_px: float
    offset_px: np.ndarray
    n_marker_px: int
    n_background_px: int

    def classify(self, features: np.ndarray) -> np.ndarray:
        """Boolean marker mask of ``(..., 4)`` features."""
        flat = features.reshape(-1, features.shape[-1])
        return (self.lda.decision_function(flat) > 0).reshape(features.shape[:-1])


@dataclass(frozen=True)
class MarkerTrack:
    """The marker's centroid per frame (``frame_index`` of the video), NaN where lost."""

    frame_index: np.ndarray
    centroid_px: np.ndarray
    area_px: np.ndarray
    found: np.ndarray
    model: MarkerModel
    #: Per frame, the marker's pixels the centroid averages (``(K, 2)`` image ``(u, v)``;
    #: empty where lost, and in a training frame).
    pixels_px: list[np.ndarray] = field(default_factory=list)

    def at(self, i0: int, i1: int) -> tuple[np.ndarray, np.ndarray]:
        """Centroids and found flags of frames ``[i0, i1)`` (NaN / False outside the
        tracked range)."""
        idx = np.arange(i0, i1)
        pos = idx - int(self.frame_index[0])
        inside = (pos >= 0) & (pos < self.frame_index.size)
        c = np.full((idx.size, 2), np.nan)
        f = np.zeros(idx.size, bool)
        c[inside] = self.centroid_px[pos[inside]]
        f[inside] = self.found[pos[inside]]
        return c, f


# --------------------------------------------------------------------------- features
def hsv_of(bgr: np.ndarray) -> np.ndarray:
    """Hue (degrees 0-360), saturation and value (0-1) of uint8 BGR pixels, (..., 3)."""
    hsv = cv2.cvtColor(np.ascontiguousarray(bgr, dtype=np.float32) * (1.0 / 255.0),
                       cv2.COLOR_BGR2HSV)
    return hsv


def excess_green_dn(bgr: np.ndarray) -> np.ndarray:
    """``G - max(R, B)`` of BGR pixels, 8-bit DN (float32)."""
    b = bgr.astype(np.float32)
    return b[..., 1] - np.maximum(b[..., 0], b[..., 2])


def pixel_features(hsv: np.ndarray, hue_ref_deg: float, origin_px: tuple[float, float],
                   centre_px: np.ndarray, radius_px: float) -> np.ndarray:
    """The four LDA features of an HSV patch whose pixel (0, 0) is image pixel
    ``origin_px``: hue distance from ``hue_ref_deg`` (degrees, 0-180), saturation, value,
    and the distance from ``centre_px`` in units of ``radius_px``. Returns
    ``(H, W, 4)``."""
    h, w = hsv.shape[:2]
    dh = np.abs(hsv[..., 0] - hue_ref_deg)
    dh = np.minimum(dh, 360.0 - dh)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    rad = np.hypot(xs + (origin_px[0] - centre_px[0]), ys + (origin_px[1] - centre_px[1]))
    return np.stack([dh, hsv[..., 1], hsv[..., 2], rad / radius_px], axis=-1)


def _ring_mean(g: np.ndarray, region: np.ndarray, near: np.ndarray) -> float:
    """Mean of ``g`` over the 2-pixel ring just outside ``region`` (within ``near``)."""
    k = np.ones((2 * EDGE_RING_PX + 1,) * 2, np.uint8)
    ring = (cv2.dilate(region.astype(np.uint8), k) > 0) & ~region & near
    return float(g[ring].mean()) if ring.any() else float("nan")


def seed_labels(bgr: np.ndarray, centre_px: np.ndarray, radius_px: float,
                origin_px: tuple[int, int] = (0, 0), max_side_px: float | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Seed marker and background masks in a patch around the projected wrist (step 1).

    ``bgr`` is the patch (uint8), its pixel (0, 0) the image's ``origin_px``;
    ``centre_px`` the projected wrist, ``radius_px`` the search radius and
    ``max_side_px`` the largest marker side accepted (default: half the radius).
    Candidates are the connected regions of ``g >= t`` (excess green) for thresholds
    ``t`` in :data:`SEED_LEVELS` steps from :data:`MIN_EXCESS_GREEN_DN` to the
    neighbourhood's greenest pixel, that lie wholly inside the neighbourhood (a green
    object behind the arm reaches past it) and whose area suits a marker; the seed is
    the one that stands out most from its surroundings (mean ``g`` inside minus in the
    2-pixel ring around it). Raises :class:`MarkerNotFound` without a marker there.
    """
    h, w = bgr.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w]
    dist = np.hypot(xs + origin_px[0] - centre_px[0], ys + origin_px[1] - centre_px[1])
    near = dist <= radius_px
    inner = dist <= radius_px - 1.5
    if near.sum() < 4 * MIN_MARKER_PX:
        raise MarkerNotFound("the wrist's neighbourhood lies outside the image")
    g = excess_green_dn(bgr)
    peak = float(g[near].max())
    if peak < MIN_EXCESS_GREEN_DN:
        raise MarkerNotFound(f"no green within {SEARCH_RADIUS_MM:g} mm of the wrist (greenest "
                             f"pixel {peak:.0f} DN above red and blue, a marker reaches "
                             f"{MIN_EXCESS_GREEN_DN:g})")
    max_area = (0.5 * radius_px if max_side_px is None else max_side_px) ** 2 * 1.5
    best, best_contrast = None, -np.inf
    for t in np.linspace(MIN_EXCESS_GREEN_DN, peak, SEED_LEVELS, endpoint=False):
        mask = ((g >= t) & near).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for k in range(1, n):
            area = stats[k, cv2.CC_STAT_AREA]
            if not MIN_MARKER_PX <= area <= max_area:
                continue
            region = labels == k
            if not inner[region].all():
                continue
            contrast = float(g[region].mean()) - _ring_mean(g, region, near)
            if contrast > best_contrast:
                best, best_contrast = region, contrast
    if best is None:
        raise MarkerNotFound(f"no green region of a marker's size stands out within "
                             f"{SEARCH_RADIUS_MM:g} mm of the wrist")
    ring = cv2.dilate(best.astype(np.uint8), np.ones((2 * EDGE_RING_PX + 1,) * 2, np.uint8)) > 0
    return best, near & ~ring


def train_classifier(bgr: np.ndarray, wrist_px: np.ndarray, radius_px: float,
                     origin_px: tuple[int, int] = (0, 0)) -> tuple[MarkerModel, np.ndarray]:
    """Seed labels and LDA on the training patch (steps 1-2).

    Returns the model and the seed's centroid (image pixels)."""
    seed, background = seed_labels(bgr, wrist_px, radius_px, origin_px)
    ys, xs = np.nonzero(seed)
    centroid = np.array([xs.mean() + origin_px[0], ys.mean() + origin_px[1]])
    area = float(seed.sum())
    marker_radius = float(np.sqrt(area / np.pi))
    hsv = hsv_of(bgr)
    hue = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(hsv[..., 0][seed]))))) % 360)
    feats = pixel_features(hsv, hue, origin_px, centroid, marker_radius)
    x = np.concatenate([feats[seed], feats[background]])
    y = np.concatenate([np.ones(int(seed.sum()), int), np.zeros(int(background.sum()), int)])
    lda = LinearDiscriminantAnalysis()
    lda.fit(x, y)
    model = MarkerModel(lda=lda, hue_deg=hue, area_px=area, radius_px=marker_radius,
                        offset_px=centroid - np.asarray(wrist_px, float),
                        n_marker_px=int(seed.sum()), n_background_px=int(background.sum()))
    return model, centroid


# --------------------------------------------------------------------------- tracking
_NO_PIXELS = np.zeros((0, 2), np.float32)


def _box(centre_px: np.ndarray, half_px: float, width: int, height: int
         ) -> tuple[int, int, int, int] | None:
    x0 = max(0, int(np.floor(centre_px[0] - half_px)))
    y0 = max(0, int(np.floor(centre_px[1] - half_px)))
    x1 = min(width, int(np.ceil(centre_px[0] + half_px)) + 1)
    y1 = min(height, int(np.ceil(centre_px[1] + half_px)) + 1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return x0, y0, x1, y1


def locate(model: MarkerModel, bgr: np.ndarray, origin_px: tuple[int, int],
           centre_px: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """The marker's centroid (image pixels), area and pixels (``(K, 2)`` image ``(u, v)``,
    those the centroid averages) in one ROI patch, classified with ``model`` around the
    approximate ``centre_px`` (step 3); NaN centroid, the largest area seen and no pixels
    when the marker is not found there."""
    feats = pixel_features(hsv_of(bgr), model.hue_deg, origin_px, centre_px, model.radius_px)
    mask = model.classify(feats).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return np.full(2, np.nan), 0.0, _NO_PIXELS
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = float(stats[k, cv2.CC_STAT_AREA])
    if not MIN_AREA_FRACTION * model.area_px <= area <= MAX_AREA_FRACTION * model.area_px:
        return np.full(2, np.nan), area, _NO_PIXELS
    near = cv2.dilate((labels == k).astype(np.uint8),
                      np.ones((2 * EDGE_RING_PX + 1,) * 2, np.uint8)) > 0
    ys, xs = np.nonzero(near)
    colour = feats[ys, xs]  # (K, 4) copy: only the region and its ring are asked again
    colour[:, 3] = 0.0  # the colour's own verdict on the region's edge (see step 3)
    keep = model.classify(colour)
    ys, xs = ys[keep], xs[keep]
    pixels = np.column_stack([xs + origin_px[0], ys + origin_px[1]]).astype(np.float32)
    return pixels.mean(axis=0, dtype=np.float64), area, pixels


def train_on_frame(frame, index: int, wrist_px: np.ndarray, px_per_mm: np.ndarray,
                   width: int, height: int) -> tuple[MarkerModel, np.ndarray]:
    """Steps 1-2 on one :class:`~app.analysis.io.video.ColorFrame` (video frame
    ``index``): the model and the marker's centroid there."""
    radius = SEARCH_RADIUS_MM * float(px_per_mm[index])
    known = np.isfinite(wrist_px[index]).all() and np.isfinite(radius) and radius > 0
    box = _box(wrist_px[index], radius, width, height) if known else None
    if box is None:
        raise MarkerNotFound("the wrist's position or depth is unknown, or outside the "
                             "image, in the training frame")
    x0, y0, x1, y1 = box
    return train_classifier(frame.rows(y0, y1)[:, x0:x1], wrist_px[index], radius, (x0, y0))


def track_marker(frames: Iterable, first_index: int, wrist_px: np.ndarray,
                 px_per_mm: np.ndarray, frame_times_s: np.ndarray, width: int, height: int,
                 progress: Callable[[float], None] | None = None,
                 model: MarkerModel | None = None) -> MarkerTrack:
    """Follow the marker over every frame (step 3), trained on the first frame unless a
    ``model`` is given (from :func:`train_on_frame` on another frame: the search then
    starts from the skeleton's wrist plus the trained offset).

    Parameters
    ----------
    frames : :class:`~app.analysis.io.video.ColorFrame` objects (``rows(y0, y1)``),
        frames ``first_index, first_index + 1, ...`` of the video.
    wrist_px, px_per_mm, frame_times_s : the skeleton's projected wrist (N, 2), the image
        scale at the wrist's depth (N,) and the frame times (N,), indexed by the video's
        frame index.

    Raises :class:`MarkerNotFound` when the training frame shows no marker.
    """
    idx, cents, areas = [], [], []
    pixels: list[np.ndarray] = []
    prev = np.full(2, np.nan)
    trained_scale = float(np.nanmedian(px_per_mm))
    for k, frame in enumerate(frames):
        i = first_index + k
        if model is None:
            model, prev = train_on_frame(frame, i, wrist_px, px_per_mm, width, height)
            trained_scale = float(px_per_mm[i])
            c, a, pix = prev, model.area_px, _NO_PIXELS
        else:
            dt = float(frame_times_s[i] - frame_times_s[i - 1]) if i > 0 else 0.0
            scale = float(px_per_mm[i]) if np.isfinite(px_per_mm[i]) else trained_scale
            step = MAX_SPEED_MM_S * max(dt, 0.0) * scale
            if np.isfinite(prev).all():
                centre, half = prev, model.radius_px + step + 2.0
            else:  # lost: back to the skeleton's wrist plus the trained offset
                centre = wrist_px[i] + model.offset_px
                half = model.radius_px + SEARCH_RADIUS_MM * 0.5 * scale
            box = _box(centre, half, width, height) if np.isfinite(centre).all() else None
            if box is None:
                c, a, pix = np.full(2, np.nan), 0.0, _NO_PIXELS
            else:
                x0, y0, x1, y1 = box
                c, a, pix = locate(model, frame.rows(y0, y1)[:, x0:x1], (x0, y0), centre)
        idx.append(i)
        cents.append(c)
        areas.append(a)
        pixels.append(pix)
        prev = c
        if progress is not None and k % 30 == 0:
            progress(float(k))
    if model is None:
        raise MarkerNotFound("no frame to track the marker in")
    centroid = np.array(cents, float).reshape(-1, 2)
    return MarkerTrack(frame_index=np.array(idx), centroid_px=centroid,
                       area_px=np.array(areas, float),
                       found=np.isfinite(centroid).all(axis=1), model=model, pixels_px=pixels)


# --------------------------------------------------------------------------- displacement
def _rays(centroid_px: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Camera-axes ``(x/z, y/z)`` of color pixels (undistorted), (N, 2)."""
    pts = np.asarray(centroid_px, np.float64).reshape(-1, 1, 2)
    if any(intr.distortion):
        k = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]])
        norm = cv2.undistortPoints(pts, k, np.asarray(intr.distortion, np.float64)).reshape(-1, 2)
    else:
        norm = np.column_stack([(pts[:, 0, 0] - intr.cx) / intr.fx,
                                (pts[:, 0, 1] - intr.cy) / intr.fy])
    return norm * np.array([1.0, -1.0])  # v grows with -y


def along_fraction(centroid_px: np.ndarray, elbow_px: np.ndarray, wrist_px: np.ndarray
                   ) -> float:
    """Where the marker sits between elbow (0) and wrist (1): the median projection of
    its centroid on the elbow-wrist segment, in pixels."""
    d = np.asarray(wrist_px, float) - np.asarray(elbow_px, float)
    rel = np.asarray(centroid_px, float) - np.asarray(elbow_px, float)
    frac = np.sum(rel * d, axis=1) / np.sum(d * d, axis=1)
    return float(np.nanmedian(frac))


#: The marker's along-forearm fraction accepted: it is taped near the wrist.
MIN_ALONG_FRACTION, MAX_ALONG_FRACTION = 0.5, 1.2


def marker_displacement_mm(centroid_px: np.ndarray, depth_m: float, intr: CameraIntrinsics,
                           elbow_m: np.ndarray, wrist_m: np.ndarray, elbow_px: np.ndarray,
                           wrist_px: np.ndarray, side: str,
                           depth_to_color: Extrinsics | None = None) -> np.ndarray:
    """The wrist's displacement along the forearm normal, mm, from the marker's centroids
    of one window (step 4). Raises ``ValueError`` for a lost frame, an unknown depth or
    a marker that does not sit near the wrist."""
    c = np.asarray(centroid_px, np.float64)
    lost = ~np.isfinite(c).all(axis=1)
    if lost.any():
        raise ValueError(f"the marker was not found in {int(lost.sum())} of {lost.size} frames")
    if not (np.isfinite(depth_m) and depth_m > 0):
        raise ValueError("the wrist's depth is unknown")
    frac = along_fraction(c, elbow_px, wrist_px)
    if not MIN_ALONG_FRACTION <= frac <= MAX_ALONG_FRACTION:
        raise ValueError(f"the marker sits at {frac:.2f} of the elbow-wrist distance, not near "
                         f"the wrist ({MIN_ALONG_FRACTION:g}-{MAX_ALONG_FRACTION:g})")
    xy_m = _rays(c, intr) * depth_m
    normal = forearm_normal_m(elbow_m, wrist_m, side)
    if depth_to_color is not None:
        normal = np.asarray(depth_to_color.rotation, np.float64) @ normal
    xy = xy_m - np.median(xy_m, axis=0)
    return (xy @ normal[:2]) * 1000.0 / frac


# --------------------------------------------------------------------------- depth
#: Depth readings of the marker kept: within this of the skeleton's wrist depth, mm. The
#: marker lies on the forearm's surface, up to a forearm's radius (~45 mm) in front of the
#: wrist joint at the forearm's axis; the skeleton's depth errs by a few cm at most.
#: Background and a torso more than 10 cm behind fall outside, as does a sensor dropout.
DEPTH_GATE_MM = 100.0
#: Fewest gated readings for a frame's marker depth: a 20 mm marker at 4.5 m covers
#: about 2 x 2 depth pixels (12 mm each), a 35 mm one at 3 m about 4 x 4.
MIN_DEPTH_READINGS = 3
#: A window's depth comes from the depth frames when at least this fraction of its frames
#: have a marker depth; otherwise from the skeleton's wrist.
MIN_DEPTH_FRAME_FRACTION = 0.5


@dataclass(frozen=True)
class MarkerDepth:
    """Per tracked frame (``MarkerTrack.frame_index``), the marker's depth in the color
    camera's frame, m (NaN without one), and why not where NaN."""

    frame_index: np.ndarray
    depth_m: np.ndarray
    reason: list[str | None]


def marker_frame_depth_m(pixels_px: np.ndarray, wrist_z_m: float, depth_mm: np.ndarray,
                         calibration: Calibration) -> tuple[float, int]:
    """The marker's depth in one depth frame (color camera ``z``, m) and the number of
    readings it rests on: NaN when fewer than :data:`MIN_DEPTH_READINGS`.

    The marker's color pixels are mapped into the depth image at the skeleton's wrist
    depth ``wrist_z_m`` (:func:`~app.analysis.registration.color_px_to_depth_px`), the
    nearest depth pixel read, readings outside :data:`DEPTH_GATE_MM` of the wrist and
    zeros (no reading) dropped, and the rest's median taken: edge pixels of the marker
    can land on depth pixels across the forearm's silhouette (a torso within the gate, a
    pixel mixing arm and background), and the median ignores such a minority, where the
    sensor's own noise (a few mm) costs it little. The mapping is then repeated once at
    the measured depth (the skeleton's depth is the forearm's axis, the marker its
    surface)."""
    assert calibration.depth is not None
    depth_intr, ext = calibration.depth, calibration.depth_to_color
    if pixels_px.size == 0 or not np.isfinite(wrist_z_m):
        return float("nan"), 0
    h, w = depth_mm.shape
    z_m, result, n_ok = wrist_z_m, float("nan"), 0
    for _ in range(2):
        dpx = color_px_to_depth_px(pixels_px, z_m, calibration.color, depth_intr, ext)
        finite = np.isfinite(dpx).all(axis=1)
        ui = np.rint(np.where(finite, dpx[:, 0], -1)).astype(np.int64)
        vi = np.rint(np.where(finite, dpx[:, 1], -1)).astype(np.int64)
        inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        reading_m = np.zeros(ui.size)
        reading_m[inside] = depth_mm[vi[inside], ui[inside]] * 1e-3
        ok = reading_m > 0
        z_color = np.full(ui.size, np.nan)
        if ok.any():
            z_color[ok] = depth_reading_to_color_z_m(dpx[ok], reading_m[ok], depth_intr, ext)
        ok &= np.abs(z_color - wrist_z_m) * 1e3 <= DEPTH_GATE_MM
        n_ok = int(ok.sum())
        if n_ok < MIN_DEPTH_READINGS:
            return float("nan"), n_ok
        result = float(np.median(z_color[ok]))
        z_m = result
    return result, n_ok


def marker_depths_m(track: MarkerTrack, read_depth_mm: Callable[[int], np.ndarray | None],
                    wrist_z_m: np.ndarray, calibration: Calibration) -> MarkerDepth:
    """:func:`marker_frame_depth_m` in every frame where the marker was found;
    ``read_depth_mm(frame)`` gives that frame's depth image (None: the bundle has none),
    read one frame at a time; ``wrist_z_m`` the skeleton's wrist depth by frame index."""
    depth = np.full(track.frame_index.size, np.nan)
    reasons: list[str | None] = []
    for k, i in enumerate(track.frame_index):
        pix = track.pixels_px[k] if k < len(track.pixels_px) else _NO_PIXELS
        if not track.found[k] or pix.size == 0:
            reasons.append("the marker was not found")
            continue
        try:
            img = read_depth_mm(int(i))
        except ValueError as exc:  # InvalidRecording: a frame past validation's sample
            reasons.append(f"unreadable depth frame ({exc})")
            continue
        if img is None:
            reasons.append("no depth frame")
            continue
        depth[k], n_ok = marker_frame_depth_m(pix, float(wrist_z_m[i]), img, calibration)
        reasons.append(None if np.isfinite(depth[k]) else
                       f"{n_ok} depth readings of the marker within {DEPTH_GATE_MM:g} mm of "
                       f"the wrist (at least {MIN_DEPTH_READINGS} needed)")
    return MarkerDepth(frame_index=track.frame_index, depth_m=depth, reason=reasons)


def window_marker_depth_m(depth: MarkerDepth, i0: int, i1: int) -> tuple[float, str | None]:
    """The window ``[i0, i1)``'s marker depth (m): the median of its frames' depths when
    at least :data:`MIN_DEPTH_FRAME_FRACTION` of them have one, else NaN and why in words.

    One depth for the window, not one per frame: the depth sets the mm-per-pixel scale,
    and a per-frame depth would add the sensor's frame-to-frame noise (1-3 mm at 2-4 m,
    ~0.1 % of the depth) to the tremor as scale jitter, while the wrist's true depth
    changes within a window by the tremor's out-of-plane part only."""
    pos = np.arange(i0, i1) - int(depth.frame_index[0]) if depth.frame_index.size else None
    if pos is None or pos.size == 0:
        return float("nan"), "the marker was not tracked in this window"
    inside = pos[(pos >= 0) & (pos < depth.frame_index.size)]
    z = depth.depth_m[inside]
    good = np.isfinite(z)
    if inside.size < pos.size or good.sum() < MIN_DEPTH_FRAME_FRACTION * pos.size:
        why: dict[str, int] = {}
        for k in inside[~good]:
            r = depth.reason[k] or "no depth"
            why[r] = why.get(r, 0) + 1
        if inside.size < pos.size:
            why["outside the tracked frames"] = pos.size - inside.size
        detail = "; ".join(f"{r} in {c} frames" for r, c in sorted(why.items(),
                                                                     key=lambda rc: -rc[1]))
        return float("nan"), (f"{int(good.sum())} of {pos.size} frames have a marker depth from "
                              f"the depth frames ({detail})")
    return float(np.median(z[good])), None
