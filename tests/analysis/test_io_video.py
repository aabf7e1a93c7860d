"""Video probe, frame count and grayscale frames on tiny real videos."""
from __future__ import annotations

import subprocess

import cv2
import imageio_ffmpeg
import numpy as np
import pytest

from app.analysis.errors import InvalidRecording
from app.analysis.io.video import container_of, count_frames, iter_gray_frames, probe_video

W, H = 64, 48


def _frame(i):
    yy, xx = np.mgrid[0:H, 0:W]
    img = ((xx * 4 + yy * 2 + i * 9) % 256).astype(np.uint8)
    return cv2.merge([img, img, img])


def _cv2_video(path, fourcc, n=12):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (W, H))
    assert vw.isOpened()
    for i in range(n):
        vw.write(_frame(i))
    vw.release()
    return path


@pytest.mark.parametrize("fourcc, ext, container", [("MJPG", "avi", "avi"), ("mp4v", "mp4", "mp4"),
                                                    ("FFV1", "mkv", "mkv")])
def test_probe_cv2_written(tmp_path, fourcc, ext, container):
    p = _cv2_video(tmp_path / f"v.{ext}", fourcc)
    probe = probe_video(p)
    assert (probe.n_frames, probe.width, probe.height) == (12, W, H)
    assert container_of(p) == container
    assert probe.count_method == ("container" if container == "mp4" else "ffmpeg-copy")
    assert count_frames(p, exact=True) == (12, "grab")


def test_vfr_mkv_count_is_decoded_count_not_container_estimate(tmp_path):
    """The Kinect halves its rate in low light; MKV's duration x fps estimate is then wrong."""
    src = _cv2_video(tmp_path / "src.avi", "MJPG", n=20)
    out = tmp_path / "vfr.mkv"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-i", str(src),
                    "-vf", "select='lte(n\\,9)+gt(n\\,9)*not(mod(n\\,2))'", "-fps_mode", "vfr",
                    "-c:v", "libx264", "-pix_fmt", "yuv420p", str(out)], check=True)
    cap = cv2.VideoCapture(str(out))
    reported = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    decoded, _ = count_frames(out, exact=True)
    assert decoded == 15 and reported != decoded
    probe = probe_video(out)
    assert probe.n_frames == 15 and probe.codec == "h264"


def test_iter_gray_frames_range_and_content(tmp_path):
    p = _cv2_video(tmp_path / "v.avi", "MJPG")
    frames = list(iter_gray_frames(p))
    assert len(frames) == 12 and frames[0].shape == (H, W) and frames[0].dtype == np.uint8
    part = list(iter_gray_frames(p, 5, 8))
    assert len(part) == 3
    for k, g in enumerate(part):
        np.testing.assert_array_equal(g, frames[5 + k])
        ref = cv2.cvtColor(_frame(5 + k), cv2.COLOR_BGR2GRAY).astype(float)
        assert np.corrcoef(g.ravel().astype(float), ref.ravel())[0, 1] > 0.98
    assert list(iter_gray_frames(p, 12, 12)) == []


def test_iter_gray_frames_packed_rgb_falls_back_to_bgr2gray(tmp_path):
    p = _cv2_video(tmp_path / "v.mkv", "FFV1", n=3)  # FFV1 from cv2 is bgr0 (lossless)
    g = next(iter_gray_frames(p))
    np.testing.assert_array_equal(g, cv2.cvtColor(_frame(0), cv2.COLOR_BGR2GRAY))


def test_iter_gray_frames_errors(tmp_path):
    p = _cv2_video(tmp_path / "v.avi", "MJPG", n=4)
    with pytest.raises(InvalidRecording, match="video ends at frame 4, before the requested stop"):
        list(iter_gray_frames(p, 2, 6))
    with pytest.raises(InvalidRecording, match="before the requested start frame 9"):
        list(iter_gray_frames(p, 9))
    with pytest.raises(ValueError):
        list(iter_gray_frames(p, 3, 2))


def test_probe_rejects_non_video(tmp_path):
    p = tmp_path / "color.mp4"
    p.write_bytes(b"not a video at all" * 100)
    with pytest.raises(InvalidRecording, match="kinect/color.mp4: OpenCV cannot"):
        probe_video(p, name="kinect/color.mp4")
    with pytest.raises(InvalidRecording, match="video file not found"):
        probe_video(tmp_path / "missing.avi")
