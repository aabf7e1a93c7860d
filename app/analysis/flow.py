"""Dense optical flow between consecutive gray frames, and its sampling at points.

POFF needs the motion of the forearm to a small fraction of a pixel: a 1 mm tremor at
3 m moves the wrist by about 0.36 px in a 1080p Kinect v2 color frame. Two OpenCV
methods are offered:

* Farneback (polynomial expansion, the default): on the 1080p phantom grid it recovers
  the wrist amplitude within 2-3 % from 0.5 to 4 mm (DIS: 2-11 %, its variational
  smoothing leaks the static background into the thin forearm) with a lower frequency
  error at 0.5-1 mm, and costs about a quarter of DIS's time on a forearm ROI (5 ms
  against 20 ms per frame here). Its window reads a weakly textured sleeve as nearly
  static, which the rigid fit survives for small tremors but not large ones (it
  under-read 8 mm by half at 2 m): both flows read one probe window, and a Farneback
  request runs DIS when DIS reads that window higher by more than the amplitude goal's
  tolerance (:func:`flow_after_probe`);
* DIS (Dense Inverse Search, Kroeger et al. 2016), tuned for accuracy rather than speed:
  patches matched down to the finest pyramid level (``finest_scale=0``; OpenCV's presets
  stop one or two levels above, which loses sub-pixel motion) and variational refinement.

The figures and the commands behind the choice are in ``docs/benchmarks.md``
(``bench/accuracy.py --flow dis farneback``, ``bench/speed.py``). Both flows' gain
depends on the limb's texture and focus (Farneback read 0.91-0.93 of a 2 mm tremor on a
faint or defocused phantom forearm, ``bench/amplitude_video.py``):
:mod:`app.analysis.flow_rigid` registers the forearm's rotation on its own pixels,
started from the flow's track.

Flow arrays are ``float32`` of shape ``(H, W, 2)``: ``flow[y, x] = (dx, dy)`` in pixels
per frame, from the earlier frame to the later one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

FlowMethod = Literal["dis", "farneback"]
FLOW_METHODS: tuple[str, ...] = ("farneback", "dis")
DEFAULT_FLOW_METHOD = "farneback"
#: The amplitude goal's tolerance (``|error| <= 10 % + 0.1 mm`` of the peak amplitude):
#: since neither flow reads high, a Farneback reading lower than DIS's by more than this
#: is outside the goal (see :func:`flow_after_probe`).
AGREEMENT_RELATIVE = 0.10
AGREEMENT_ABSOLUTE_MM = 0.1


def flow_after_probe(requested: str, farneback_amplitude_mm: float,
                     dis_amplitude_mm: float) -> str:
    """The flow to run for a session, from both flows' reading of one probe window.

    Farneback's 15 px window reads weakly textured cloth (a plain sleeve or jacket) as
    nearly static; for small tremors the rigid fit still reads the wrist right, but a
    large one is under-read by up to half, as the static majority of points wins. DIS's
    patch propagation and variational refinement carry the edges' motion into plain
    cloth. Both flows fail the same way, by reading part of the static background, so
    they read *low*, never high: when DIS reads the probe window's wrist higher than
    Farneback by more than the amplitude goal's tolerance (:data:`AGREEMENT_RELATIVE` of
    Farneback's reading + :data:`AGREEMENT_ABSOLUTE_MM`), Farneback cannot be within the
    goal there and the session runs DIS. The rule uses neither the skeleton's noise nor
    any amplitude threshold, only the goal and the two flows' own readings.

    Parameters
    ----------
    requested : {"farneback", "dis"}
        The flow asked for; ``"dis"`` is always honoured.
    farneback_amplitude_mm, dis_amplitude_mm : float
        The probe window's wrist amplitude (sinusoid-equivalent peak, mm) by each flow;
        ``nan`` when a flow could not read it (then the request stands).
    """
    if requested not in FLOW_METHODS:
        raise ValueError(f"flow method {requested!r} is not one of {', '.join(FLOW_METHODS)}")
    if requested == "dis" or not (np.isfinite(farneback_amplitude_mm)
                                  and np.isfinite(dis_amplitude_mm)):
        return requested
    limit = (1.0 + AGREEMENT_RELATIVE) * farneback_amplitude_mm + AGREEMENT_ABSOLUTE_MM
    return "dis" if dis_amplitude_mm > limit else requested


@dataclass(frozen=True)
class DisSettings:
    """DIS parameters (OpenCV names). The defaults favour sub-pixel accuracy.

    ``finest_scale=0`` matches patches on the full-resolution image (OpenCV's presets stop
    one or two pyramid levels above, which blurs sub-pixel motion); a patch of 8 px with a
    stride of 4 keeps the cost near the "medium" preset.
    """

    finest_scale: int = 0
    patch_size: int = 8
    patch_stride: int = 4
    gradient_descent_iterations: int = 16
    variational_iterations: int = 5
    variational_alpha: float = 20.0
    variational_delta: float = 5.0
    variational_gamma: float = 10.0
    mean_normalization: bool = True
    spatial_propagation: bool = True


@dataclass(frozen=True)
class FarnebackSettings:
    """``cv2.calcOpticalFlowFarneback`` parameters."""

    pyr_scale: float = 0.5
    levels: int = 3
    winsize: int = 15
    iterations: int = 3
    poly_n: int = 5
    poly_sigma: float = 1.1


class DenseFlow:
    """Computes dense flow from one gray frame to the next with the chosen method.

    One instance holds one OpenCV algorithm object; it is cheap to create but not
    thread-safe, so use one per thread.
    """

    def __init__(self, method: str = "farneback", dis: DisSettings | None = None,
                 farneback: FarnebackSettings | None = None):
        if method not in FLOW_METHODS:
            raise ValueError(f"flow method {method!r} is not one of {', '.join(FLOW_METHODS)}")
        self.method = method
        self.dis_settings = dis or DisSettings()
        self.farneback_settings = farneback or FarnebackSettings()
        self._dis = self._make_dis(self.dis_settings) if method == "dis" else None

    @staticmethod
    def _make_dis(s: DisSettings) -> cv2.DISOpticalFlow:
        dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(s.finest_scale)
        dis.setPatchSize(s.patch_size)
        dis.setPatchStride(s.patch_stride)
        dis.setGradientDescentIterations(s.gradient_descent_iterations)
        dis.setVariationalRefinementIterations(s.variational_iterations)
        dis.setVariationalRefinementAlpha(s.variational_alpha)
        dis.setVariationalRefinementDelta(s.variational_delta)
        dis.setVariationalRefinementGamma(s.variational_gamma)
        dis.setUseMeanNormalization(s.mean_normalization)
        dis.setUseSpatialPropagation(s.spatial_propagation)
        return dis

    def __call__(self, prev_gray: np.ndarray, next_gray: np.ndarray) -> np.ndarray:
        """Flow from ``prev_gray`` to ``next_gray`` (both 2-D ``uint8`` of one shape)."""
        if prev_gray.shape != next_gray.shape or prev_gray.ndim != 2:
            raise ValueError(f"flow needs two 2-D frames of one shape, got {prev_gray.shape} "
                             f"and {next_gray.shape}")
        if min(prev_gray.shape) < 2 * self.dis_settings.patch_size:
            raise ValueError(f"frame {prev_gray.shape} is smaller than two flow patches "
                             f"({2 * self.dis_settings.patch_size} px)")
        prev_gray = np.ascontiguousarray(prev_gray, dtype=np.uint8)
        next_gray = np.ascontiguousarray(next_gray, dtype=np.uint8)
        if self._dis is not None:
            return self._dis.calc(prev_gray, next_gray, None)  # type: ignore[call-overload]
        f = self.farneback_settings
        return cv2.calcOpticalFlowFarneback(prev_gray, next_gray, None, f.pyr_scale, f.levels,
                                            f.winsize, f.iterations, f.poly_n, f.poly_sigma, 0)


def sample_flow_px(flow: np.ndarray, points_px: np.ndarray) -> np.ndarray:
    """Flow at sub-pixel points, bilinearly interpolated (``cv2.remap``).

    Parameters
    ----------
    flow : (H, W, 2) float32
        Dense flow in pixels per frame.
    points_px : (N, 2)
        ``(x, y)`` positions in the flow array's pixel coordinates. Points outside the
        array take the value at the nearest border.

    Returns
    -------
    (N, 2) float64 flow vectors ``(dx, dy)``.
    """
    pts = np.asarray(points_px, dtype=np.float32).reshape(1, -1, 2)
    if pts.shape[1] == 0:
        return np.zeros((0, 2))
    sampled = cv2.remap(np.ascontiguousarray(flow, dtype=np.float32), pts[..., 0], pts[..., 1],
                        interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return sampled.reshape(-1, 2).astype(np.float64)
