"""Depth frames: the PNG reader and its refusals, the bundle check of the listed frames,
and the color-to-depth pixel mapping against a closed-form case."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.analysis.errors import InvalidRecording
from app.analysis.io.depth import DepthFrames, check_depth_files, read_depth_png
from app.analysis.recording import CameraIntrinsics, Extrinsics
from app.analysis.registration import color_px_to_depth_px, depth_reading_to_color_z_m

DEPTH = CameraIntrinsics(width=512, height=424, fx=365.46, fy=365.46, cx=257.0, cy=207.0)
COLOR = CameraIntrinsics(width=1920, height=1080, fx=1081.37, fy=1081.37, cx=959.5, cy=539.5)
BASELINE = Extrinsics(rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                      translation_m=(0.052, 0.0, 0.0))


def _write(path, img) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def test_reader_returns_the_millimetres_opencv_wrote(tmp_path) -> None:
    img = np.random.default_rng(0).integers(0, 8000, (424, 512)).astype(np.uint16)
    img[10, 20] = 0
    _write(tmp_path / "depth" / "7.png", img)
    frames = DepthFrames(tmp_path / "depth", DEPTH)
    got = frames.read_mm(7)
    assert got is not None and got.dtype == np.uint16
    np.testing.assert_array_equal(got, img)
    assert frames.read_mm(8) is None  # no file: no frame, not an error


@pytest.mark.parametrize("img, words", [
    (np.zeros((424, 512), np.uint8), "uint8"),
    (np.zeros((424, 512, 3), np.uint16), "3 channel"),
    (np.zeros((240, 320), np.uint16), "320x240"),
])
def test_reader_refuses_what_is_not_a_depth_frame(tmp_path, img, words) -> None:
    _write(tmp_path / "0.png", img)
    with pytest.raises(InvalidRecording, match=words):
        read_depth_png(tmp_path / "0.png", DEPTH)


def test_reader_refuses_a_file_that_is_not_a_png(tmp_path) -> None:
    (tmp_path / "0.png").write_bytes(b"not an image")
    with pytest.raises(InvalidRecording, match="cannot be decoded"):
        read_depth_png(tmp_path / "0.png", DEPTH)


def test_bundle_check_lists_misnamed_and_wrong_format_frames(tmp_path) -> None:
    good = np.full((424, 512), 2500, np.uint16)
    _write(tmp_path / "kinect/depth/0.png", good)
    _write(tmp_path / "kinect/depth/1.png", good.astype(np.uint8))
    _write(tmp_path / "kinect/depth/frame2.png", good)
    _write(tmp_path / "kinect/depth/9.png", good)
    files = ["kinect/color.mp4", "kinect/depth/0.png", "kinect/depth/1.png",
             "kinect/depth/frame2.png", "kinect/depth/9.png"]
    problems = check_depth_files(tmp_path, "kinect/depth", files, DEPTH, n_color_frames=5)
    by_path = {p.path: p.message for p in problems}
    assert set(by_path) == {"kinect/depth/1.png", "kinect/depth/frame2.png",
                            "kinect/depth/9.png"}, problems
    assert "8-bit" in by_path["kinect/depth/1.png"]
    assert "color frame index" in by_path["kinect/depth/9.png"]
    assert check_depth_files(tmp_path, "kinect/depth", files[:2], DEPTH, 5) == []
    no_intr = check_depth_files(tmp_path, "kinect/depth", files, None, 5)
    assert len(no_intr) == 1 and "no 'depth' intrinsics" in no_intr[0].message
    none_listed = check_depth_files(tmp_path, "kinect/depth", ["kinect/color.mp4"], DEPTH, 5)
    assert len(none_listed) == 1 and "lists no depth frame" in none_listed[0].message


def test_color_to_depth_pixel_closed_form() -> None:
    """Undistorted cameras 52 mm apart along x, no rotation: a color pixel ``(u, v)`` at
    depth ``z`` is the point ``x = (u - cx) z / fx``, ``y = -(v - cy) z / fy``; in the
    depth camera ``x - 0.052``, so ``u_d = cx_d + fx_d (x - 0.052) / z`` and
    ``v_d = cy_d + fy_d (v - cy) / fy``."""
    uv = np.array([[959.5, 539.5], [1200.25, 300.75], [100.0, 1000.0]])
    z = np.array([2.0, 3.0, 4.5])
    got = color_px_to_depth_px(uv, z, COLOR, DEPTH, BASELINE)
    x = (uv[:, 0] - COLOR.cx) * z / COLOR.fx
    want_u = DEPTH.cx + DEPTH.fx * (x - 0.052) / z
    want_v = DEPTH.cy + DEPTH.fy * (uv[:, 1] - COLOR.cy) / COLOR.fy
    np.testing.assert_allclose(got[:, 0], want_u, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], want_v, atol=1e-9)
    # the centre pixel at 2 m sits fx_d * 52 mm / 2 m = 9.5 depth pixels to the left
    assert got[0, 0] == pytest.approx(DEPTH.cx - 365.46 * 0.026, abs=1e-9)
    # and back: the reading (the depth camera's z) gives the color camera's z
    np.testing.assert_allclose(depth_reading_to_color_z_m(got, z, DEPTH, BASELINE), z)


def test_color_to_depth_with_distortion_round_trips_through_the_point() -> None:
    """With the depth camera's distortion the mapped pixel is where OpenCV projects the
    point; reading it back at its depth returns the color camera's depth."""
    distorted = CameraIntrinsics(width=512, height=424, fx=365.46, fy=365.46, cx=257.0,
                                 cy=207.0, distortion=(0.09, -0.27, 0.0, 0.0, 0.10))
    uv = np.array([[700.0, 400.0], [1500.0, 800.0]])
    z = np.array([2.5, 3.5])
    dpx = color_px_to_depth_px(uv, z, COLOR, distorted, BASELINE)
    plain = color_px_to_depth_px(uv, z, COLOR, DEPTH, BASELINE)
    assert np.abs(dpx - plain).max() > 0.5  # the distortion matters there
    np.testing.assert_allclose(depth_reading_to_color_z_m(dpx, z, distorted, BASELINE), z,
                               atol=1e-9)
