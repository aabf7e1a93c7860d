"""The Kinect baseline: the skeleton's own wrist track as a tremor signal.

Every report carries it beside POFF so a reader sees how much the optical flow adds:
the Kinect v2 skeleton is noisy at the millimetre scale (the thesis saw it fail below
about 6 mm of tremor).
"""
from __future__ import annotations

import numpy as np


def image_plane_normal(elbow_m: np.ndarray, wrist_m: np.ndarray) -> np.ndarray:
    """Unit vector in camera ``(x, y)`` perpendicular to the forearm's image-plane direction.

    The direction is the median elbow→wrist vector of the window projected on the plane
    parallel to the image (``z`` dropped), so it is the same line POFF measures along.
    """
    d = np.nanmedian(np.asarray(wrist_m, float)[:, :2] - np.asarray(elbow_m, float)[:, :2], axis=0)
    n = float(np.hypot(*d))
    if not np.isfinite(n) or n < 1e-3:
        raise ValueError(f"elbow and wrist are {n * 1000:.1f} mm apart in the image plane: "
                         "the forearm's direction is unknown")
    return np.array([-d[1], d[0]]) / n


def wrist_perpendicular_mm(elbow_m: np.ndarray, wrist_m: np.ndarray) -> np.ndarray:
    """Wrist displacement perpendicular to the forearm in the image plane, mm, per frame.

    Parameters
    ----------
    elbow_m, wrist_m : (N, 3)
        Camera-space joint positions (metres) at the color frame times of one window.

    Returns
    -------
    (N,) displacement from the window's median wrist position, mm.
    """
    wrist = np.asarray(wrist_m, float)
    normal = image_plane_normal(elbow_m, wrist)
    xy = wrist[:, :2] - np.nanmedian(wrist[:, :2], axis=0)
    return (xy @ normal) * 1000.0
