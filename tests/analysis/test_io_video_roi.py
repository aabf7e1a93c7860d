"""ROI decoding: partial JPEG decode of MJPEG packets against the full reference decodes."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.analysis import AnalysisParameters, analyze_bundle
from app.analysis.errors import InvalidRecording
from app.analysis.io import video
from app.analysis.io.video import (
    decode_jpeg_gray_rows,
    iter_gray_frames,
    iter_gray_roi_frames,
    jpeg_sequential_sof_offset,
    roi_fast_path,
)
from app.analysis.phantom import SimulationParams, simulate_bundle

SMALL = SimulationParams(seconds=6.0, width=320, height=180, distance_m=2.0, amplitude_mm=6.0,
                         freq_hz=5.5, shake_s=0.0, accelerometer=False, seed=9)
ROI = (101, 37, 230, 118)  # (x0, y0, x1, y1): odd edges, not on 8 px block boundaries


@pytest.fixture(scope="module")
def mjpeg_phantom(tmp_path_factory):
    out = tmp_path_factory.mktemp("roi_phantom")
    simulate_bundle(out, SMALL)  # the phantom's default codec: MJPEG quality 95 in AVI
    bundle = out / "bundle"
    manifest = json.loads((bundle / "manifest.json").read_text())
    return bundle, bundle / manifest["kinect"]["video"], json.loads((out / "truth.json").read_text())


def _packets(path, n):
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    assert cap.set(cv2.CAP_PROP_FORMAT, -1)
    out = []
    for _ in range(n):
        ok, packet = cap.read()
        assert ok
        out.append(packet.reshape(-1).copy())
    cap.release()
    return out


def _textured(h=120, w=96):
    rng = np.random.default_rng(4)
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (3, 3), 0)


def test_rows_are_those_of_the_full_gray_decode():
    img = _textured()
    packet = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].reshape(-1)
    full = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)
    original = packet.copy()
    assert jpeg_sequential_sof_offset(packet) is not None
    for rows in (1, 7, 16, 17, 64, 119, 120):
        np.testing.assert_array_equal(decode_jpeg_gray_rows(packet, rows), full[:rows])
    np.testing.assert_array_equal(packet, original)  # the header edit is undone
    with pytest.raises(ValueError, match=r"rows_px must be in \[1, 120\]"):
        decode_jpeg_gray_rows(packet, 121)


def test_progressive_jpeg_is_decoded_whole_and_cut():
    img = _textured()
    packet = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90,
                                        cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].reshape(-1)
    assert jpeg_sequential_sof_offset(packet) is None
    full = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(decode_jpeg_gray_rows(packet, 50), full[:50])
    assert jpeg_sequential_sof_offset(b"\x00\x00\x00\x01\x67") is None  # H.264 start code
    with pytest.raises(ValueError, match="not a decodable JPEG"):
        decode_jpeg_gray_rows(np.frombuffer(b"\xff\xd8\xff\xd9", np.uint8).copy(), 1)


def test_mjpeg_roi_matches_the_reference_decodes(mjpeg_phantom):
    _, path, _ = mjpeg_phantom
    assert roi_fast_path(path)
    x0, y0, x1, y1 = ROI
    fast = list(iter_gray_roi_frames(path, ROI, 3, 15))
    assert len(fast) == 12 and fast[0].shape == (y1 - y0, x1 - x0) and fast[0].dtype == np.uint8
    # pixel-identical to libjpeg-turbo's full gray decode of the same packets
    for got, packet in zip(fast, _packets(path, 15)[3:]):
        np.testing.assert_array_equal(got, cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)[y0:y1, x0:x1])
    # within 1 grey level of FFmpeg's luma (another inverse DCT), the path before
    for got, ref in zip(fast, iter_gray_frames(path, 3, 15)):
        assert np.abs(got.astype(int) - ref[y0:y1, x0:x1]).max() <= 1
    slow = list(iter_gray_roi_frames(path, ROI, 3, 15, fast=False))
    assert all(np.abs(a.astype(int) - b).max() <= 1 for a, b in zip(fast, slow))


def test_roi_frames_bounds_and_end_of_video(mjpeg_phantom):
    _, path, truth = mjpeg_phantom
    n = truth["frames"]["n"]
    assert len(list(iter_gray_roi_frames(path, ROI, n - 2))) == 2
    with pytest.raises(InvalidRecording, match=f"video ends at frame {n}, before the requested stop"):
        list(iter_gray_roi_frames(path, ROI, n - 2, n + 1))
    with pytest.raises(ValueError, match="exceeds the 320x180 frame"):
        list(iter_gray_roi_frames(path, (0, 0, 321, 10)))
    with pytest.raises(ValueError, match="need 0 <= x0 < x1"):
        list(iter_gray_roi_frames(path, (5, 0, 5, 10)))


def test_other_codecs_keep_the_ffmpeg_path(tmp_path):
    path = tmp_path / "v.mp4"
    img = _textured(48, 64)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    for i in range(5):
        vw.write(np.roll(img, i, axis=1))
    vw.release()
    assert not roi_fast_path(path)
    with pytest.raises(ValueError, match="needs MJPEG video"):
        list(iter_gray_roi_frames(path, (1, 2, 40, 30), fast=True))
    got = list(iter_gray_roi_frames(path, (1, 2, 40, 30)))
    ref = [g[2:30, 1:40] for g in iter_gray_frames(path)]
    assert len(got) == 5
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_poff_result_unchanged_by_the_fast_path(mjpeg_phantom, monkeypatch):
    bundle, _, truth = mjpeg_phantom
    fast = analyze_bundle(bundle, AnalysisParameters(mode="roi"))
    monkeypatch.setattr(video, "roi_fast_path", lambda path: False)  # FFmpeg full decode
    ref = analyze_bundle(bundle, AnalysisParameters(mode="roi"))
    f, r = fast.methods.poff.summary, ref.methods.poff.summary
    assert f.n_windows == r.n_windows >= 1
    assert f.dominant_frequency_hz == pytest.approx(r.dominant_frequency_hz, abs=1e-3)
    assert f.dominant_frequency_hz == pytest.approx(truth["frequency_hz"], abs=0.1)
    assert f.amplitude_mm == pytest.approx(r.amplitude_mm, rel=0.01)
