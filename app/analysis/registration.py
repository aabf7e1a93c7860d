"""Color pixels to depth pixels, and depth readings back to the color camera.

A color pixel fixes a ray, not a point: with an approximate depth ``z`` along it (the
color camera's ``z``, metres) the point is ``ray * z`` in the color camera's frame,
``p_depth = rotation^T (p_color - translation_m)`` in camera space (the inverse of
``depth_to_color``), and its projection through the depth intrinsics is the depth pixel.
The depth error moves the result by ``fx_depth * baseline * dz / z^2`` depth pixels (0.08
px for 40 mm at 3 m with the Kinect v2's 52 mm baseline), so a skeleton's depth is close
enough to find the pixels and a measured depth refines it.

Both images use the Kinect's mirrored convention of
:func:`app.analysis.io.calibration.camera_to_color_px`: ``u = cx + fx x/z``,
``v = cy - fy y/z`` (then OpenCV distortion).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from app.analysis.io.calibration import camera_to_color_px
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import CameraIntrinsics, Extrinsics

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["IDENTITY", "color_px_to_depth_px", "depth_reading_to_color_z_m", "pixel_rays"]

IDENTITY = Extrinsics(rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                      translation_m=(0.0, 0.0, 0.0))


def pixel_rays(px: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Camera-axes rays ``(x/z, y/z, 1)`` of image pixels ``(N, 2)`` (undistorted)."""
    pts = np.asarray(px, np.float64).reshape(-1, 2)
    if any(intr.distortion):
        k = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]])
        norm = cv2.undistortPoints(pts.reshape(-1, 1, 2), k,
                                   np.asarray(intr.distortion, np.float64)).reshape(-1, 2)
    else:
        norm = np.column_stack([(pts[:, 0] - intr.cx) / intr.fx, (pts[:, 1] - intr.cy) / intr.fy])
    return np.column_stack([norm[:, 0], -norm[:, 1], np.ones(len(norm))])


def color_px_to_depth_px(color_px: np.ndarray, color_z_m: np.ndarray | float,
                         color: CameraIntrinsics, depth: CameraIntrinsics,
                         depth_to_color: Extrinsics | None) -> np.ndarray:
    """Depth-image pixels ``(N, 2)`` of color pixels at color-camera depths ``color_z_m``
    (scalar or ``(N,)``); ``depth_to_color`` None: the cameras coincide."""
    ext = depth_to_color or IDENTITY
    p_color = pixel_rays(color_px, color) * np.asarray(color_z_m, np.float64).reshape(-1, 1)
    rot = np.asarray(ext.rotation, np.float64)
    p_depth = (p_color - np.asarray(ext.translation_m)) @ rot  # rot^T applied to rows
    return camera_to_color_px(p_depth, depth)


def depth_reading_to_color_z_m(depth_px: np.ndarray, reading_m: np.ndarray,
                               depth: CameraIntrinsics, depth_to_color: Extrinsics | None
                               ) -> np.ndarray:
    """The color camera's ``z`` (m) of depth pixels ``(N, 2)`` whose readings (the depth
    camera's ``z``) are ``reading_m``."""
    ext = depth_to_color or IDENTITY
    p_depth = pixel_rays(depth_px, depth) * np.asarray(reading_m, np.float64).reshape(-1, 1)
    return ext.apply(p_depth)[:, 2]
