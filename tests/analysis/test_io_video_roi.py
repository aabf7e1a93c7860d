"""ROI decoding: partial JPEG decode of MJPEG packets against the full reference decodes."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.analysis import AnalysisParameters, analyze_bundle
from app.analysis.errors import InvalidRecording
from app.analysis.io import video
from app.analysis.io.jpeg_band import (
    decode_jpeg_gray_band,
    decode_jpeg_gray_rows,
    jpeg_restart_band,
    jpeg_restart_interval,
    jpeg_sequential_sof_offset,
)
from app.analysis.io.video import (
    count_frames,
    iter_gray_frames,
    iter_gray_roi_frames,
    roi_fast_path,
)
from app.analysis.phantom import SimulationParams, _video
from tests.conftest import require_service

SMALL = SimulationParams(seconds=6.0, width=320, height=180, distance_m=2.0, peak_to_peak_mm=12.0,
                         freq_hz=5.5, shake_s=0.0, accelerometer=False, seed=9)
ROI = (101, 37, 230, 118)  # (x0, y0, x1, y1): odd edges, not on 8 px block boundaries


@pytest.fixture(scope="module")
def mjpeg_phantom(phantoms):
    result = phantoms.get(SMALL)  # the phantom's default codec: MJPEG quality 95 in AVI
    bundle = result.bundle_dir
    manifest = json.loads((bundle / "manifest.json").read_text())
    return (bundle, bundle / manifest["kinect"]["video"],
            json.loads(result.truth_path.read_text()))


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
    for got, packet in zip(fast, _packets(path, 15)[3:], strict=True):
        np.testing.assert_array_equal(got, cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)[y0:y1, x0:x1])
    # within 1 grey level of FFmpeg's luma (another inverse DCT), the path before
    for got, ref in zip(fast, iter_gray_frames(path, 3, 15), strict=True):
        assert np.abs(got.astype(int) - ref[y0:y1, x0:x1]).max() <= 1
    slow = list(iter_gray_roi_frames(path, ROI, 3, 15, fast=False))
    assert all(np.abs(a.astype(int) - b).max() <= 1 for a, b in zip(fast, slow, strict=True))


def test_roi_frames_bounds_and_end_of_video(mjpeg_phantom):
    _, path, truth = mjpeg_phantom
    n = truth["frames"]["n"]
    assert len(list(iter_gray_roi_frames(path, ROI, n - 2))) == 2
    with pytest.raises(InvalidRecording,
                       match=f"video ends at frame {n}, before the requested stop"):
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
    for a, b in zip(got, ref, strict=True):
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
    assert f.peak_to_peak_mm == pytest.approx(r.peak_to_peak_mm, rel=0.01)


# --------------------------------------------------------------------------- restart markers
#: The real Azure Kinect recording, under the shared samples.
KINECT_SAMPLE = Path("azure_kinect") / "recording.mkv"
S420, S422 = cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422


def _jpeg(img, restart_mcus=0, sampling=S420, quality=92):
    params = [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_RST_INTERVAL, restart_mcus]
    if img.ndim == 3:
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling]
    return cv2.imencode(".jpg", img, params)[1].reshape(-1)


def _bands(height):
    """(y0, y1) pairs: on and off MCU-row boundaries, one row, the top, the last rows."""
    pairs = {(0, 1), (0, height), (16, 32), (37, 59), (40, 41), (height - 1, height),
             (height - 9, height), (24, height - 3), (33, 34)}
    return sorted((y0, y1) for y0, y1 in pairs if 0 <= y0 < y1 <= height)


@pytest.mark.parametrize(("shape", "sampling", "restart_mcus", "first_rows"), [
    ((120, 96, 3), S420, 6, 16),    # 4:2:0, MCU 16x16, 6 MCUs a row: one interval per row
    ((120, 96, 3), S420, 18, 48),   # three rows per interval
    ((120, 96, 3), S420, 7, 112),   # not row-aligned: a restart at column 0 every 42 MCUs
    ((100, 200, 3), S420, 13, 16),  # 100 rows: the last MCU row is partial (4 of 16 rows)
    ((100, 200, 3), S420, 26, 32),  # 13 MCUs a row, two rows per interval, partial last row
    ((120, 160, 3), S422, 45, 72),  # 4:2:2 (MCU 16x8), 10 a row, 45 per interval (Kinect-like)
    ((61, 52), None, 5, 40),        # one component: the MCU is one 8x8 block, 7 a row
])
def test_restart_band_rows_are_those_of_the_full_decode(shape, sampling, restart_mcus,
                                                        first_rows):
    rng = np.random.default_rng(11)
    img = cv2.GaussianBlur(rng.integers(0, 256, shape, dtype=np.uint8), (3, 3), 0)
    packet = _jpeg(img, restart_mcus, sampling)
    original = packet.copy()
    full = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)
    height = shape[0]
    assert jpeg_restart_interval(packet) == restart_mcus
    skipped = 0
    for y0, y1 in _bands(height):
        band = jpeg_restart_band(packet, y0, y1)
        assert band is not None, (y0, y1)
        data, offset, _ = band
        small = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        # the small JPEG starts at the last restart at column 0 at or above y0 (one comes
        # every `first_rows` rows) and ends at y1
        top = y0 - offset
        assert top == y0 // first_rows * first_rows and small.shape[0] == y1 - top
        skipped += top > 0
        np.testing.assert_array_equal(small[offset:], full[y0:y1])
        np.testing.assert_array_equal(decode_jpeg_gray_band(packet, y0, y1), full[y0:y1])
    assert skipped >= 1  # the last rows' band at least leaves rows above out
    np.testing.assert_array_equal(packet, original)


def _markers(packet):
    body = bytes(packet)
    return [i for i in range(len(body) - 1)
            if body[i] == 0xFF and 0xD0 <= body[i + 1] <= 0xD7]


def test_restart_band_refuses_what_it_does_not_expect():
    rng = np.random.default_rng(12)
    img = cv2.GaussianBlur(rng.integers(0, 256, (96, 96, 3), dtype=np.uint8), (3, 3), 0)
    y0, y1 = 40, 70

    plain = _jpeg(img)  # no DRI: the top-down decode
    assert jpeg_restart_interval(plain) is None and jpeg_restart_band(plain, y0, y1) is None
    np.testing.assert_array_equal(decode_jpeg_gray_band(plain, y0, y1),
                                  cv2.imdecode(plain, cv2.IMREAD_GRAYSCALE)[y0:y1])

    good = _jpeg(img, 6)  # 6 MCUs a row, 6 rows: 5 markers
    marks = _markers(good)
    assert len(marks) == 5 and jpeg_restart_band(good, y0, y1) is not None
    dri = bytes(good).find(b"\xff\xdd")
    assert bytes(good[dri:dri + 6]) == b"\xff\xdd\x00\x04\x00\x06"

    def edited(fn):
        data = bytearray(good.tobytes())
        fn(data)
        return np.frombuffer(bytes(data), np.uint8).copy()

    def misnumber(d):
        d[marks[2] + 1] = 0xD5

    def drop_marker(d):
        del d[marks[3]:marks[3] + 2]

    def interval(n):
        def set_dri(d):
            d[dri + 4:dri + 6] = n.to_bytes(2, "big")
        return set_dri

    cases = [edited(misnumber), edited(drop_marker), edited(interval(3)), edited(interval(12)),
             edited(interval(0))]
    for bad in cases:
        assert jpeg_restart_band(bad, y0, y1) is None
        # the fallback is the top-down decode of the same packet, rows 0 .. y1
        np.testing.assert_array_equal(decode_jpeg_gray_band(bad.copy(), y0, y1),
                                      decode_jpeg_gray_rows(bad.copy(), y1)[y0:])
    progressive = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1,
                                             cv2.IMWRITE_JPEG_RST_INTERVAL, 6])[1].reshape(-1)
    assert jpeg_restart_band(progressive, y0, y1) is None
    np.testing.assert_array_equal(decode_jpeg_gray_band(progressive, y0, y1),
                                  cv2.imdecode(progressive, cv2.IMREAD_GRAYSCALE)[y0:y1])
    with pytest.raises(ValueError, match="need 0 <= y0_px < y1_px"):
        jpeg_restart_band(good, 10, 97)
    with pytest.raises(ValueError, match="need 0 <= y0_px < y1_px"):
        decode_jpeg_gray_band(good, 10, 10)


def test_azure_kinect_mjpeg_restart_band(samples_dir: Path):
    """The real Kinect's MJPEG: 1280x720 4:2:2, DRI 450 MCUs (80 a row, not row-aligned:
    a restart falls at column 0 every 8 intervals, 360 rows)."""
    sample = samples_dir / KINECT_SAMPLE
    if not sample.is_file():
        require_service("Azure Kinect sample", f"{sample} not found")
    cap = cv2.VideoCapture(str(sample), cv2.CAP_FFMPEG)
    assert cap.set(cv2.CAP_PROP_FORMAT, -1)
    ok, packet = cap.read()
    cap.release()
    assert ok
    packet = packet.reshape(-1).copy()
    full = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)
    assert full.shape == (720, 1280) and jpeg_restart_interval(packet) == 450
    for y0, y1 in [(0, 8), (300, 420), (360, 361), (400, 520), (713, 720), (0, 720)]:
        _, offset, _ = jpeg_restart_band(packet, y0, y1)
        assert y0 - offset == (360 if y0 >= 360 else 0)
        np.testing.assert_array_equal(decode_jpeg_gray_band(packet, y0, y1), full[y0:y1])


def test_phantom_mjpeg_has_one_restart_interval_per_mcu_row(mjpeg_phantom):
    _, path, _ = mjpeg_phantom
    packet = _packets(path, 1)[0]
    assert jpeg_restart_interval(packet) == 20  # 320 px / 16 px MCUs
    assert len(_markers(packet)) == 12 - 1  # 180 rows: 12 MCU rows (the last partial)
    y0, y1 = ROI[1], ROI[3]
    _, offset, exact = jpeg_restart_band(packet, y0, y1)
    assert y0 - offset == 32 and exact


def test_phantom_restart_markers_change_no_pixel(tmp_path):
    rng = np.random.default_rng(13)
    frames = [cv2.GaussianBlur(rng.integers(0, 256, (72, 104, 3), dtype=np.uint8), (3, 3), 0)
              for _ in range(4)]
    paths = {}
    for restart in (True, False):
        paths[restart] = tmp_path / f"rst{int(restart)}.avi"
        with _video.VideoSink(paths[restart], "mjpg", 104, 72, 30.0,
                              restart_markers=restart) as sink:
            for frame in frames:
                sink.write(frame)
    with_rst, without = _packets(paths[True], 4), _packets(paths[False], 4)
    for a, b in zip(with_rst, without, strict=True):
        assert jpeg_restart_interval(a) == 7 and jpeg_restart_interval(b) is None  # 104/16 -> 7
        assert len(_markers(a)) == 5 - 1 and not _markers(b)  # 72 rows: 5 MCU rows
        np.testing.assert_array_equal(cv2.imdecode(a, cv2.IMREAD_GRAYSCALE),
                                      cv2.imdecode(b, cv2.IMREAD_GRAYSCALE))
    for path in paths.values():
        assert count_frames(path)[0] == count_frames(path, exact=True)[0] == 4
