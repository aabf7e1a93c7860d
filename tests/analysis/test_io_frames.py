"""frames.csv reader."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.errors import InvalidRecording
from app.analysis.io.frames import frame_times_s, read_frames


def _write(tmp_path, text):
    p = tmp_path / "frames.csv"
    p.write_text(text)
    return p


def test_reads_and_times_from_first_frame(tmp_path):
    ts = read_frames(_write(tmp_path, "frame,timestamp_us\r\n0,123456789\r\n1,123490122\r\n"
                                      "2,123556789\r\n"))
    np.testing.assert_array_equal(ts, [123456789, 123490122, 123556789])
    np.testing.assert_allclose(frame_times_s(ts), [0.0, 0.033333, 0.1])


@pytest.mark.parametrize("text, match", [
    ("", "empty"),
    ("frame,time\n0,1\n", "header must be 'frame,timestamp_us'"),
    ("frame,timestamp_us\n", "no frame rows"),
    ("frame,timestamp_us\n0,100\n2,200\n", "frame index 2, expected 1"),
    ("frame,timestamp_us\n0,100\n1,100\n", "not greater than the previous"),
    ("frame,timestamp_us\n0,100\n1,50\n", "strictly increase"),
    ("frame,timestamp_us\n0,100\n1,nan\n", "must be finite"),
    ("frame,timestamp_us\n0,100\n1,abc\n", "must be an integer"),
    ("frame,timestamp_us\n0,100,7\n", "expected 2 columns"),
])
def test_bad_files(tmp_path, text, match):
    with pytest.raises(InvalidRecording, match=match) as exc:
        read_frames(_write(tmp_path, text), name="kinect/frames.csv")
    assert all(p.path == "kinect/frames.csv" for p in exc.value.problems)


def test_reports_several_problems_capped(tmp_path):
    body = "".join(f"{i},{1000 - i}\n" for i in range(20))
    with pytest.raises(InvalidRecording) as exc:
        read_frames(_write(tmp_path, "frame,timestamp_us\n" + body))
    msgs = [p.message for p in exc.value.problems]
    assert len(msgs) == 6 and "14 more rows" in msgs[-1]
