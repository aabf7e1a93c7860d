"""Accelerometer readers: the four real Slam Stick / enDAQ files and CSV."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.errors import InvalidRecording
from app.analysis.io.accel import (
    STANDARD_GRAVITY_MS2,
    read_accel,
    read_accel_csv,
    read_ide,
    validate_accel,
)
from tests.conftest import SAMPLES_DIR

SLAM = SAMPLES_DIR / "slamstick"

# shared/samples/README.md: file, default channel, samples, rate "about" Hz, duration s,
# median |a| in g when the device is at rest throughout (None when it is shaken).
FIGURES = [
    ("SSX_Data.IDE", 32, 8580, 3134, 2.74, 1.00),
    ("SSX66115.IDE", 32, 40890, 3134, 13.05, None),
    ("SSX70065.IDE", 32, 37361, 3072, 12.16, None),
    ("XS5E25D40.IDE", 80, 6050, 4023, 1.50, 0.98),
]


def _mean_rate_hz(t):
    return (t.size - 1) / (t[-1] - t[0])


@pytest.mark.parametrize("fname, channel, n, rate_hz, duration_s, rest_g", FIGURES)
def test_ide_samples_default_channel(fname, channel, n, rate_hz, duration_s, rest_g):
    rec = read_ide(SLAM / fname)
    assert rec.source == "ide" and rec.channel == channel
    assert rec.times_s.shape == (n,) and rec.accel_ms2.shape == (n, 3)
    assert _mean_rate_hz(rec.times_s) == pytest.approx(rate_hz, abs=1.0)
    assert rec.rate_hz == pytest.approx(rate_hz, rel=0.001)
    assert rec.times_s[-1] - rec.times_s[0] == pytest.approx(duration_s, abs=0.005)
    if rest_g is not None:
        mag_g = np.median(np.linalg.norm(rec.accel_ms2, axis=1)) / STANDARD_GRAVITY_MS2
        assert mag_g == pytest.approx(rest_g, abs=0.01)


@pytest.mark.parametrize("fname, n, rate_hz, duration_s", [
    ("SSX_Data.IDE", 13440, 5000, 2.69), ("SSX66115.IDE", 65184, 5000, 13.04),
    ("XS5E25D40.IDE", 7420, 5000, 1.48)])
def test_ide_samples_channel_8(fname, n, rate_hz, duration_s):
    rec = read_ide(SLAM / fname, channel=8)
    assert rec.channel == 8 and rec.times_s.size == n
    assert _mean_rate_hz(rec.times_s) == pytest.approx(rate_hz, abs=1.0)
    assert rec.times_s[-1] - rec.times_s[0] == pytest.approx(duration_s, abs=0.005)


def test_ide_uneven_steps_and_sine_on_x():
    rec = read_ide(SLAM / "SSX66115.IDE")
    steps_us = np.diff(rec.times_s) * 1e6
    assert steps_us.min() == pytest.approx(305, abs=0.5)
    assert steps_us.max() == pytest.approx(319, abs=0.5)
    # 100 Hz sine of about 10 g peak on X between 4 and 10 s; at rest before.
    t, x = rec.times_s - rec.times_s[0], rec.accel_ms2[:, 0] / STANDARD_GRAVITY_MS2
    assert np.ptp(x[(t > 5) & (t < 9)]) / 2 == pytest.approx(10, rel=0.25)
    assert np.std(x[t < 3]) < 0.1 and np.std(x[t > 11]) < 0.2


def test_ide_channel_32_identical_in_ssx_data_and_ssx66115():
    a, b = read_ide(SLAM / "SSX_Data.IDE"), read_ide(SLAM / "SSX66115.IDE")
    np.testing.assert_array_equal(a.times_s, b.times_s[:a.times_s.size])
    np.testing.assert_array_equal(a.accel_ms2, b.accel_ms2[:a.times_s.size])


@pytest.mark.parametrize("fname, channel, match", [
    ("SSX70065.IDE", 80, r"channel 80 is not in the file; acceleration channels in the file: "
                         r"32 \(Acceleration\)"),
    ("SSX66115.IDE", 36, "has no X, Y, Z subchannels"),
    ("SSX66115.IDE", 70, "not an acceleration"),
])
def test_ide_wrong_channel(fname, channel, match):
    with pytest.raises(InvalidRecording, match=match):
        read_ide(SLAM / fname, channel=channel)


def test_ide_not_an_ide_file(tmp_path):
    p = tmp_path / "recording.IDE"
    p.write_text("time,x,y,z\n")
    with pytest.raises(InvalidRecording, match="accel/recording.IDE: not a readable IDE file"):
        read_accel(p, "ide", name="accel/recording.IDE")


def _csv(tmp_path, text):
    p = tmp_path / "recording.csv"
    p.write_text(text)
    return p


def test_csv_g_seconds_with_spaces(tmp_path):
    rows = "".join(f"{i / 200:.3f}, 0.0, 0.5, 1.0\n" for i in range(400))
    rec = read_accel_csv(_csv(tmp_path, "time, x, y, z\n" + rows), units="g", time_unit="s")
    assert rec.source == "csv" and rec.channel is None and rec.times_s.size == 400
    assert rec.rate_hz == pytest.approx(200)
    np.testing.assert_allclose(rec.accel_ms2[0], [0, 0.5 * 9.80665, 9.80665])


def test_csv_ms2_microseconds(tmp_path):
    rows = "".join(f"{1_000_000 + i * 5000},1,2,9.8\n" for i in range(10))
    rec = read_accel(_csv(tmp_path, "Time,X,Y,Z\r\n" + rows.replace("\n", "\r\n")), "csv",
                     units="m/s2", time_unit="us")
    assert rec.times_s[0] == 1.0 and rec.rate_hz == pytest.approx(200)
    np.testing.assert_allclose(rec.accel_ms2[-1], [1, 2, 9.8])


@pytest.mark.parametrize("text, match", [
    ("", "file is empty"),
    ("tick,x,y,z\n0,1,1,1\n", "header 'tick,x,y,z': no time column; unexpected column.s. 'tick'"),
    ("time,x,y,z,w\n0,1,1,1,1\n", "unexpected column.s. 'w'"),
    ("time,x,x,z\n0,1,1,1\n", "no y column"),
    ("time,x,y,z\n", "no samples"),
    ("time,x,y,z\n0,1,1\n0.01,1,1\n", "bad data row"),
    ("time,x,y,z\n0,1,1,1\n0.01,1,,1\n", "bad data row"),
    ("time,x,y,z\n0,1,1,1\n0.005,nan,1,1\n0.01,1,1,1\n",
     "1 samples hold NaN or inf .first at sample 1"),
    ("time,x,y,z\n0,1,1,1\n0.01,1,1,1\n0.005,1,1,1\n", "time does not strictly increase: sample 2"),
    ("time,x,y,z\n0,1,1,1\n0.04,1,1,1\n0.08,1,1,1\n",
     "sample rate 25.0 Hz is below the minimum of 50 Hz"),
])
def test_csv_bad(tmp_path, text, match):
    with pytest.raises(InvalidRecording, match=match) as exc:
        read_accel_csv(_csv(tmp_path, text), units="g", time_unit="s", name="accel/recording.csv")
    assert exc.value.problems[0].path == "accel/recording.csv"


def test_csv_units_checked_and_required(tmp_path):
    with pytest.raises(ValueError, match="units must be"):
        read_accel_csv("x.csv", units="ft/s2", time_unit="s")
    plain = _csv(tmp_path, "time,x,y,z\n0,1,1,1\n0.01,1,1,1\n")
    with pytest.raises(InvalidRecording, match="acceleration unit is unknown") as exc:
        read_accel(plain, "csv", units=None, time_unit="s")
    assert len(exc.value.problems) == 1
    with pytest.raises(InvalidRecording, match="time unit is unknown"):
        read_accel(plain, "csv", units="g", time_unit=None)


SLAM_STICK_ROWS = "".join(f"{i / 200:.4f},0.0,0.5,1.0\n" for i in range(400))


@pytest.mark.parametrize("header, units, time_unit", [
    ("Time (s),X (g),Y (g),Z (g)", None, None),  # the Slam Stick's own export
    ("time_s,x_g,y_g,z_g", None, None),
    ("TIME [S], AX [G], AY [G], AZ [G]", "g", "s"),  # agreeing with the manifest
    ("t (sec),Acceleration X (g),Acceleration Y (g),Acceleration Z (g)", None, None),
    ("timestamp,acc_x,acc_y,acc_z", "g", "s"),  # units only in the manifest
    ("Time (s),X (gn),Y (gn),Z (gn),", None, None),  # trailing comma
])
def test_csv_headers_as_devices_write_them(tmp_path, header, units, time_unit):
    rows = SLAM_STICK_ROWS if not header.endswith(",") else SLAM_STICK_ROWS.replace("\n", ",\n")
    path = tmp_path / "rec.csv"
    path.write_bytes(("\ufeff" + header + "\r\n" + rows.replace("\n", "\r\n")).encode())
    rec = read_accel_csv(path, units=units, time_unit=time_unit)
    assert rec.times_s.size == 400 and rec.rate_hz == pytest.approx(200)
    np.testing.assert_allclose(rec.accel_ms2[0], [0, 0.5 * 9.80665, 9.80665])


def test_csv_header_units_in_m_s2_and_us_and_column_order(tmp_path):
    rows = "".join(f"9.8,{1_000_000 + i * 5000},1,2\n" for i in range(10))
    rec = read_accel_csv(_csv(tmp_path, "az [m/s^2],Time (µs),ax [m/s²],ay [m s-2]\n" + rows))
    assert rec.times_s[0] == 1.0 and rec.rate_hz == pytest.approx(200)
    np.testing.assert_allclose(rec.accel_ms2[-1], [1, 2, 9.8])


@pytest.mark.parametrize("header, units, time_unit, match", [
    ("Time (s),X (g),Y (g),Z (g)", "m/s2", "s",
     "gives acceleration in g but the manifest says m/s2"),
    ("Time (us),X (g),Y (g),Z (g)", "g", "s", "gives time in us but the manifest says s"),
    ("Time (ms),X (g),Y (g),Z (g)", None, None, "time in ms is not supported"),
    ("Time (s),X (g),Y (m/s2),Z (g)", None, None, "different units: x in g, y in m/s2, z in g"),
    ("Time (s),X (ft/s2),Y (ft/s2),Z (ft/s2)", None, None, "unknown acceleration unit 'ft/s2'"),
    ("Time (h),X (g),Y (g),Z (g)", None, None, "unknown time unit 'h'"),
])
def test_csv_header_units_conflicting_or_unknown_are_problems(tmp_path, header, units,
                                                              time_unit, match):
    with pytest.raises(InvalidRecording, match=match):
        read_accel_csv(_csv(tmp_path, header + "\n" + SLAM_STICK_ROWS), units=units,
                       time_unit=time_unit)


def test_analyze_accel_reads_a_header_with_units(tmp_path, capsys):
    from app.cli import main

    t = np.arange(0, 12, 1 / 200)
    rows = "".join(f"{ti:.5f},{0.02 * np.sin(2 * np.pi * 5 * ti):.6f},0,1\n" for ti in t)
    path = _csv(tmp_path, "Time (s),X (g),Y (g),Z (g)\n" + rows)
    assert main(["analyze-accel", str(path), "--format", "csv", "--json"]) == 0
    import json

    assert json.loads(capsys.readouterr().out)  # the report (its schema is tested elsewhere)
    assert main(["analyze-accel", str(path), "--format", "csv", "--units", "m/s2"]) == 2
    assert "manifest says m/s2" in capsys.readouterr().err


def test_validate_accel_rate_boundary():
    t = np.arange(10) / 50.0
    assert validate_accel(t, np.zeros((10, 3)), "a") == []
    assert "49.0 Hz" in validate_accel(np.arange(10) / 49.0, np.zeros((10, 3)), "a")[0].message
