"""Bundles whose wrist IMU has a gyroscope: the service's bundle check, the reader and
the station's local check accept them, and refuse one whose gyroscope unit is unknown."""
from __future__ import annotations

import io

import pytest

from app.analysis.io.bundle import check_bundle, open_bundle
from app.client.bundle_check import check_bundle_locally
from app.client.errors import BundleRefused
from app.client.progress import Progress
from tests.analysis.bundle_factory import DELETE, make_bundle


def _progress() -> Progress:
    return Progress("log", io.StringIO())


def test_a_csv_bundle_with_gyroscope_columns_passes_and_reads(tmp_path):
    root = make_bundle(tmp_path / "b", accel="csv_gyro")
    assert check_bundle(root) == []
    with open_bundle(root) as rec:
        acc = rec.accelerometer
        assert acc is not None and acc.gyro_rad_s is not None
        assert acc.gyro_rad_s.shape == acc.accel_ms2.shape
        assert acc.gyro_rad_s[0, 1] == pytest.approx(0.5 * 3.141592653589793 / 180)
    assert check_bundle_locally(root, _progress()).label


def test_an_ide_bundle_takes_the_only_rotation_channel_and_says_so(tmp_path):
    root = make_bundle(tmp_path / "b", accel="ide_gyro")
    assert check_bundle(root) == []
    with open_bundle(root) as rec:
        assert rec.accelerometer is not None and rec.accelerometer.gyro_rad_s is not None
        assert any("gyroscope read from channel 84 (Rotation)" in n for n in rec.notes)
    named = make_bundle(tmp_path / "n", accel="ide_gyro",
                        manifest_overrides={"accelerometer": {"gyroscope_channel": 84}})
    # (overrides are merged after hashing: the manifest is not re-hashed, nor listed)
    assert check_bundle(named) == []
    with open_bundle(named) as rec:
        assert rec.accelerometer is not None and rec.accelerometer.gyro_rad_s is not None
        assert not any("gyroscope read from" in n for n in rec.notes)


def test_a_gyroscope_unit_named_nowhere_is_refused_by_service_and_station(tmp_path):
    root = make_bundle(tmp_path / "b", accel="csv_gyro",
                       manifest_overrides={"accelerometer": {"gyroscope_units": DELETE}})
    problems = check_bundle(root)
    assert [p.path for p in problems] == ["accel/recording.csv"]
    assert "angular rate unit is unknown" in problems[0].message
    with pytest.raises(BundleRefused) as exc:
        check_bundle_locally(root, _progress())
    assert [e["path"] for e in exc.value.errors] == ["accel/recording.csv"]
    assert "angular rate unit is unknown" in exc.value.errors[0]["message"]


@pytest.mark.parametrize("accel, override, match", [
    ("csv_gyro", {"gyroscope_channel": 84}, "gyroscope_channel is for an ide file"),
    ("ide_gyro", {"gyroscope_units": "deg/s"}, "gyroscope_units is for a csv file"),
    ("ide_gyro", {"gyroscope_channel": 85}, "gyroscope channel 85 is not in the file"),
    ("csv_gyro", {"gyroscope_units": "rps"}, "gyroscope_units"),
])
def test_gyroscope_fields_that_do_not_fit_are_problems(tmp_path, accel, override, match):
    root = make_bundle(tmp_path / "b", accel=accel,
                       manifest_overrides={"accelerometer": override})
    problems = check_bundle(root)
    assert problems and any(match in p.message or match in p.path for p in problems), problems
