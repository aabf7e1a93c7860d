"""Gyroscope channels of the accelerometer readers: IDE rotation channels, CSV gyroscope
columns with or without units, their refusals and the saturation note."""
from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from app.analysis.errors import InvalidRecording
from app.analysis.io.accel import (
    MAX_GYRO_RAD_S,
    gyro_clipping,
    read_accel,
    read_accel_csv,
    read_ide,
)
from app.analysis.io.manifest import AccelerometerPart
from tests.conftest import SAMPLES_DIR

SLAMSTICK = SAMPLES_DIR / "slamstick"
IMU = SAMPLES_DIR / "imu_tremor"


def test_ide_rotation_channel_84_chosen_as_the_only_one():
    rec = read_ide(SLAMSTICK / "XS5E25D40.IDE", name="accel/rec.IDE")
    assert rec.channel == 80
    assert rec.gyro_rad_s is not None and rec.gyro_times_s is not None
    assert rec.gyro_rad_s.shape == (625, 3) and rec.gyro_times_s.size == 625
    rate_hz = 1.0 / np.median(np.diff(rec.gyro_times_s))
    assert 395 < rate_hz < 410
    # the first sample in the file is (0.183, -0.366, 0.305) deg/s at 55267 µs
    np.testing.assert_allclose(rec.gyro_rad_s[0], np.radians([0.183, -0.366, 0.305]))
    assert rec.gyro_times_s[0] == pytest.approx(0.055267)
    # the device lies still: an offset of about 1 deg/s per axis, noise of about 2 deg/s
    assert np.abs(rec.gyro_rad_s.mean(axis=0)).max() < np.radians(2)
    assert rec.gyro_rad_s.std(axis=0).max() < np.radians(4)
    assert rec.notes == ("accel/rec.IDE: gyroscope read from channel 84 (Rotation), the file's "
                         "only rotation channel",)


def test_ide_rotation_channel_named_and_refused():
    rec = read_accel(SLAMSTICK / "XS5E25D40.IDE", "ide", gyroscope_channel=84)
    assert rec.gyro_rad_s is not None and rec.notes == ()
    with pytest.raises(InvalidRecording, match=r"gyroscope channel 85 is not in the file; "
                                                r"rotation channels in the file: 84 \(Rotation\)"):
        read_ide(SLAMSTICK / "XS5E25D40.IDE", gyroscope_channel=85)
    with pytest.raises(InvalidRecording, match=r"channel 76 \(Light Sensor\) has no X, Y, Z"):
        read_ide(SLAMSTICK / "XS5E25D40.IDE", gyroscope_channel=76)
    with pytest.raises(InvalidRecording, match=r"channel 8 \(25g PE Acceleration\) is in g, "
                                                "not an angular rate"):
        read_ide(SLAMSTICK / "XS5E25D40.IDE", gyroscope_channel=8)


def test_ide_without_rotation_channel_has_no_gyroscope():
    # SSX66115 has a quaternion channel (70, unitless): not an angular rate
    rec = read_ide(SLAMSTICK / "SSX66115.IDE")
    assert rec.gyro_rad_s is None and rec.gyro_times_s is None and rec.notes == ()


def _csv(tmp_path, text):
    p = tmp_path / "imu.csv"
    p.write_text(text)
    return p


def _rows(n=400, fs=200.0, rate=1.0):
    t = np.arange(n) / fs
    return "".join(f"{ti:.4f},0,0,1,{rate * np.sin(2 * np.pi * 5 * ti):.6f},0.5,-0.25\n"
                   for ti in t)


@pytest.mark.parametrize("header, gyro_units, scale", [
    ("time (s),x (g),y (g),z (g),gx (deg/s),gy (deg/s),gz (deg/s)", None, np.pi / 180),
    ("Time (s),X (g),Y (g),Z (g),gx[rad/s],gy[rad/s],gz[rad/s]", None, 1.0),
    ("time_s,accelx,accely,accelz,gyrox,gyroy,gyroz", "deg/s", np.pi / 180),
    ("time_s,ax_g,ay_g,az_g,gyro_x,gyro_y,gyro_z", "rad/s", 1.0),
    ("time_s,x_g,y_g,z_g,gx_dps,gy_dps,gz_dps", None, np.pi / 180),
    ("Time (s),X (g),Y (g),Z (g),Gyroscope X (°/s),Gyroscope Y (°/s),Gyroscope Z (°/s)",
     "deg/s", np.pi / 180),
])
def test_csv_gyroscope_headers(tmp_path, header, gyro_units, scale):
    units = None if "(g)" in header or "_g" in header else "g"
    rec = read_accel_csv(_csv(tmp_path, header + "\n" + _rows()), units=units,
                         gyroscope_units=gyro_units)
    assert rec.gyro_rad_s is not None and rec.gyro_rad_s.shape == (400, 3)
    assert rec.gyro_times_s is rec.times_s or np.array_equal(rec.gyro_times_s, rec.times_s)
    np.testing.assert_allclose(rec.gyro_rad_s[0], np.array([0.0, 0.5, -0.25]) * scale)
    np.testing.assert_allclose(rec.accel_ms2[0], [0, 0, 9.80665])


def test_csv_gyroscope_columns_in_any_order(tmp_path):
    text = "gz (rad/s),time (s),gx (rad/s),x (g),y (g),z (g),gy (rad/s)\n" + "".join(
        f"3,{i / 100:.2f},1,0,0,1,2\n" for i in range(20))
    rec = read_accel_csv(_csv(tmp_path, text))
    np.testing.assert_allclose(rec.gyro_rad_s[-1], [1, 2, 3])


@pytest.mark.parametrize("header, gyro_units, match", [
    ("time_s,x_g,y_g,z_g,gx,gy,gz", None, r"angular rate unit is unknown: name it in the "
                                          r"header \(e.g. gx \(deg/s\)\) or in the manifest "
                                          r"\(gyroscope_units\)"),
    ("time_s,x_g,y_g,z_g,gx (deg/s),gy (deg/s),gz (deg/s)", "rad/s",
     "the header gives angular rate in deg/s but the manifest says rad/s"),
    ("time_s,x_g,y_g,z_g,gx (rps),gy (rps),gz (rps)", None, "unknown angular rate unit 'rps'"),
    ("time_s,x_g,y_g,z_g,gx (deg/s),gy (rad/s),gz (deg/s)", None,
     "gyroscope axes are in different units"),
    ("time_s,x_g,y_g,z_g,gx,gy", "deg/s", "no gyroscope z column"),
])
def test_csv_gyroscope_refusals(tmp_path, header, gyro_units, match):
    body = _rows() if header.count(",") == 6 else _rows().replace(",-0.25\n", "\n")
    with pytest.raises(InvalidRecording, match=match):
        read_accel_csv(_csv(tmp_path, header + "\n" + body), gyroscope_units=gyro_units)


def test_csv_gyroscope_in_degrees_declared_as_radians_is_refused(tmp_path):
    # 100 deg/s peak written as rad/s: 100 rad/s is beyond any wearable gyroscope
    with pytest.raises(InvalidRecording, match=r"\(gyroscope\).*angular rate reaches 100 rad/s"
                                                r".*are the units deg/s\?"):
        read_accel_csv(_csv(tmp_path, "time_s,x_g,y_g,z_g,gx,gy,gz\n" + _rows(rate=100)),
                       gyroscope_units="rad/s")
    assert 34 < MAX_GYRO_RAD_S < 35


def test_csv_gyroscope_nan_is_refused_like_acceleration(tmp_path):
    rows = _rows().splitlines(keepends=True)
    rows[7] = rows[7].replace(",0.5,", ",nan,")
    with pytest.raises(InvalidRecording, match=r"imu.csv \(gyroscope\).*1 samples hold NaN"):
        read_accel_csv(_csv(tmp_path, "time_s,x_g,y_g,z_g,gx,gy,gz\n" + "".join(rows)),
                       gyroscope_units="rad/s")


def test_gyro_clipping_rule():
    t = np.arange(1000) / 200
    clean = np.column_stack([np.sin(2 * np.pi * 5 * t + 0.1), 0.5 * np.cos(t), 0 * t])
    assert gyro_clipping(clean) == []
    clipped = clean.copy()
    clipped[:, 0] = np.clip(2 * clean[:, 0], -1.5, 1.5)
    found = gyro_clipping(clipped)
    assert len(found) == 1 and found[0].startswith("x: ") and "±1.5 rad/s" in found[0]


# units of each real subject (from the samples README: mg and deg/s, or m/s² and rad/s)
MG_DEG_S = {"001", "002", "005", "006", "007"}


@pytest.mark.parametrize("subject", [f"{i:03d}" for i in range(1, 11)])
def test_real_imu_subjects_read_with_units_from_the_manifest(subject):
    units, gyro_units = ("mg", "deg/s") if subject in MG_DEG_S else ("m/s2", "rad/s")
    rec = read_accel(IMU / f"subject_{subject}.csv", "csv", units=units, time_unit=None,
                     gyroscope_units=gyro_units)
    assert rec.rate_hz == pytest.approx(200.0)
    assert rec.gyro_rad_s is not None and rec.gyro_rad_s.shape == rec.accel_ms2.shape
    g_ms2 = float(np.median(np.linalg.norm(rec.accel_ms2, axis=1)))
    assert 8.0 < g_ms2 < 23.0  # 005 has a large tremor: median |a| of 2.25 g
    # in rad/s, not degrees (005's large tremor turns the wrist at up to 16 rad/s)
    assert 0.1 < float(np.abs(rec.gyro_rad_s).max()) < 20.0
    saturated = [n for n in rec.notes if "gyroscope saturates" in n]
    if subject == "004":
        assert len(saturated) == 1 and "y: 409 samples at ±2.5018 rad/s" in saturated[0]
        assert "x: 5 samples" in saturated[0]
    elif subject == "010":
        assert len(saturated) == 1 and "y: 12 samples at ±2.5018 rad/s" in saturated[0]
    else:
        assert saturated == []


def test_real_imu_subject_without_units_is_refused():
    with pytest.raises(InvalidRecording, match="angular rate unit is unknown"):
        read_accel(IMU / "subject_003.csv", "csv", units="m/s2")


def test_manifest_gyroscope_fields():
    part = AccelerometerPart(file="accel/imu.csv", format="csv", units="mg",
                             gyroscope_units="deg/s")
    assert part.gyroscope_units == "deg/s" and part.gyroscope_channel is None
    assert AccelerometerPart(file="a.IDE", format="ide", gyroscope_channel=84
                             ).gyroscope_channel == 84
    with pytest.raises(ValidationError, match="gyroscope_channel is for an ide file"):
        AccelerometerPart(file="a.csv", format="csv", gyroscope_channel=84)
    with pytest.raises(ValidationError, match="gyroscope_units is for a csv file"):
        AccelerometerPart(file="a.IDE", format="ide", gyroscope_units="rad/s")
    with pytest.raises(ValidationError):
        AccelerometerPart(file="a.csv", format="csv", gyroscope_units="rps")
    assert json.loads(part.model_dump_json())["gyroscope_units"] == "deg/s"
