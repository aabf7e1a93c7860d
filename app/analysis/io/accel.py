"""Accelerometer files: Slam Stick / enDAQ ``.IDE`` (through idelib) and CSV.

Both give an :class:`~app.analysis.recording.AccelRecording`: times in seconds on the
file's own clock (as the file gives them, no shift), acceleration in m/s² with
gravity included and, when the file has one, the gyroscope's angular rate in rad/s
(sensor axes, same clock). Sample steps may be uneven (the Slam Stick's DC channel
steps between 305 and 319 µs); the checks, the same for both series, are that time
strictly increases, every value is finite and the median rate is at least
:data:`MIN_RATE_HZ`. A gyroscope that saturates (several samples, two of them in a
row, at exactly the axis's largest magnitude) is noted in the recording's ``notes``.
"""
from __future__ import annotations

import csv
import warnings
from pathlib import Path

import numpy as np

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io.accel_header import EXPECTED_HEADER, AccelHeader, parse_accel_header
from app.analysis.recording import AccelRecording

__all__ = ["STANDARD_GRAVITY_MS2", "MIN_RATE_HZ", "DEFAULT_IDE_CHANNELS", "MAX_GYRO_RAD_S",
           "read_ide", "read_accel_csv", "read_accel", "validate_accel", "validate_gyro",
           "gyro_clipping"]

STANDARD_GRAVITY_MS2 = 9.80665
MIN_RATE_HZ = 50.0
# Slam Stick X DC MEMS accelerometer, then the enDAQ S-series 40 g DC accelerometer.
DEFAULT_IDE_CHANNELS = (32, 80)

_G_UNITS = {"g", "gn", "g0"}
_MS2_UNITS = {"m/s2", "m/s²", "m/s^2", "m/s/s"}
_DEG_S_UNITS = {"deg/s", "dps", "°/s", "&#176;/s", "degrees/s", "deg/sec"}
_RAD_S_UNITS = {"rad/s", "radians/s", "rad/sec"}
_ACCEL_SCALE = {"g": STANDARD_GRAVITY_MS2, "mg": STANDARD_GRAVITY_MS2 / 1000.0, "m/s2": 1.0}
_GYRO_SCALE = {"deg/s": np.pi / 180.0, "rad/s": 1.0}
#: Largest angular rate accepted, rad/s: 2000 deg/s, the widest full-scale range of the
#: MEMS gyroscopes in wearable IMUs (an arm never turns that fast; a larger value means
#: degrees read as radians).
MAX_GYRO_RAD_S = float(np.radians(2000.0))
#: Fewest samples at the exact extreme of an axis for it to count as saturated.
MIN_CLIPPED_SAMPLES = 3


def validate_accel(times_s: np.ndarray, accel_ms2: np.ndarray, name: str,
                   what: str = "") -> list[Problem]:
    """Problems with an acceleration (or, ``what="gyroscope"``, angular rate) series:
    shape, NaNs, time order, rate below 50 Hz. ``what`` is added to ``name`` in
    brackets."""
    problems = []
    name = f"{name} ({what})" if what else name
    if times_s.ndim != 1 or accel_ms2.shape != (times_s.size, 3):
        return [Problem(name, f"expected N times and N x 3 values, got {times_s.shape} and "
                              f"{accel_ms2.shape}")]
    if times_s.size < 2:
        return [Problem(name, f"needs at least 2 samples, got {times_s.size}")]
    bad_t = ~np.isfinite(times_s)
    bad_a = ~np.isfinite(accel_ms2).all(axis=1)
    if bad_t.any() or bad_a.any():
        first = int(np.flatnonzero(bad_t | bad_a)[0])
        problems.append(Problem(name, f"{int((bad_t | bad_a).sum())} samples hold NaN or inf "
                                      f"(first at sample {first})"))
        return problems
    steps = np.diff(times_s)
    if (steps <= 0).any():
        first = int(np.flatnonzero(steps <= 0)[0]) + 1
        problems.append(Problem(name, f"time does not strictly increase: sample {first} at "
                                      f"{times_s[first]:.6f} s follows {times_s[first - 1]:.6f} s "
                                      f"({int((steps <= 0).sum())} such steps)"))
        return problems
    rate_hz = 1.0 / float(np.median(steps))
    if rate_hz < MIN_RATE_HZ:
        problems.append(Problem(name, f"sample rate {rate_hz:.1f} Hz is below the minimum of "
                                      f"{MIN_RATE_HZ:.0f} Hz"))
    return problems


def validate_gyro(times_s: np.ndarray, gyro_rad_s: np.ndarray, name: str) -> list[Problem]:
    """Problems with an angular rate series: those of :func:`validate_accel`, and a rate
    beyond :data:`MAX_GYRO_RAD_S` (degrees per second declared as radians)."""
    problems = validate_accel(times_s, gyro_rad_s, name, what="gyroscope")
    if problems:
        return problems
    peak = float(np.abs(gyro_rad_s).max())
    if peak > MAX_GYRO_RAD_S:
        problems.append(Problem(f"{name} (gyroscope)", f"angular rate reaches {peak:.4g} rad/s, "
                                f"beyond any wearable gyroscope's range ({MAX_GYRO_RAD_S:.4g} "
                                "rad/s = 2000 deg/s): are the units deg/s?"))
    return problems


def gyro_clipping(gyro_rad_s: np.ndarray) -> list[str]:
    """Axes that saturate: at least :data:`MIN_CLIPPED_SAMPLES` samples at exactly the
    axis's largest magnitude, two of them consecutive. A continuous rate at 50 Hz or more
    changes between samples at its peak by far more than a quantisation step, so equal
    neighbours at the extreme are the range's end, not the signal's."""
    found = []
    for k, axis in enumerate("xyz"):
        v = np.abs(gyro_rad_s[:, k])
        peak = float(v.max())
        if not peak > 0:
            continue
        at = v == peak
        if int(at.sum()) >= MIN_CLIPPED_SAMPLES and bool(np.any(at[1:] & at[:-1])):
            found.append(f"{axis}: {int(at.sum())} samples at ±{peak:.5g} rad/s")
    return found


def _finish(times_s: np.ndarray, accel_ms2: np.ndarray, name: str, source: str,
            channel: int | None, gyro: tuple[np.ndarray, np.ndarray] | None = None,
            notes: tuple[str, ...] = ()) -> AccelRecording:
    problems = validate_accel(times_s, accel_ms2, name)
    if gyro is not None:
        problems += validate_gyro(gyro[0], gyro[1], name)
    if problems:
        raise InvalidRecording(problems)
    if gyro is not None:
        clipped = gyro_clipping(gyro[1])
        if clipped:
            notes = (*notes, f"{name}: the gyroscope saturates ({'; '.join(clipped)}): the "
                             "orientation integrated from it falls short of the true rotation "
                             "there, and gravity is removed less exactly")
    return AccelRecording(times_s=times_s, accel_ms2=accel_ms2, source=source, channel=channel,
                          gyro_times_s=None if gyro is None else gyro[0],
                          gyro_rad_s=None if gyro is None else gyro[1], notes=notes)


# --------------------------------------------------------------------------- IDE
def _axis_index(subchannel_names: list[str], axis: str) -> int | None:
    for i, sub in enumerate(subchannel_names):
        if sub.strip().upper().split(" ")[0] == axis:
            return i
    return None


def read_ide(path: Path | str, *, channel: int | None = None,
             gyroscope_channel: int | None = None, name: str | None = None) -> AccelRecording:
    """Read a tri-axial acceleration channel of a Slam Stick / enDAQ ``.IDE`` file, and
    its rotation (gyroscope) channel when there is one.

    Parameters
    ----------
    path : the .IDE file.
    channel : idelib channel id; default 32 (Slam Stick X DC MEMS), else 80 (enDAQ 40 g DC).
    gyroscope_channel : idelib channel id of the angular rate (e.g. 84 "Rotation" on an
        enDAQ S); default: the file's only rotation channel (noted in the recording's
        ``notes``), none when it has no rotation channel; more than one is refused.
    name : how problems name the file (its path in the bundle).

    The channel's X, Y and Z subchannels are read with idelib's array access
    (``EventArray.arraySlice``); times in µs become seconds, values in g become m/s²,
    angular rates in deg/s or rad/s (the subchannels' own unit string) become rad/s.
    """
    import idelib  # imported here: idelib is slow to import and only IDE files need it

    path = Path(path)
    name = name or path.name
    try:
        doc = idelib.importFile(str(path))
    except Exception as exc:  # idelib raises many types on foreign or truncated files
        raise InvalidRecording(Problem(name, f"not a readable IDE file ({type(exc).__name__}: "
                                             f"{exc})")) from None
    try:
        channels = doc.channels
        if channel is None:
            chosen = next((c for c in DEFAULT_IDE_CHANNELS if c in channels), None)
            if chosen is None:
                raise InvalidRecording(Problem(name, _no_channel_msg(doc, "neither channel 32 nor "
                                                                          "channel 80 is present")))
        else:
            chosen = int(channel)
            if chosen not in channels:
                raise InvalidRecording(Problem(name, _no_channel_msg(doc, f"channel {chosen} is "
                                                                          "not in the file")))
        times_s, accel_ms2 = _ide_xyz(channels[chosen], chosen, name, _ACCEL_UNITS_IDE,
                                      "an acceleration in g or m/s²")
        gyro_id, notes = _gyro_channel(doc, gyroscope_channel, name)
        gyro = None
        if gyro_id is not None:
            gyro = _ide_xyz(channels[gyro_id], gyro_id, name, _GYRO_UNITS_IDE,
                            "an angular rate in deg/s or rad/s")
    finally:
        doc.close()
    return _finish(times_s, accel_ms2, name, source="ide", channel=chosen, gyro=gyro,
                   notes=notes)


_ACCEL_UNITS_IDE = {**{u: STANDARD_GRAVITY_MS2 for u in _G_UNITS}, **{u: 1.0 for u in _MS2_UNITS}}
_GYRO_UNITS_IDE = {**{u: np.pi / 180.0 for u in _DEG_S_UNITS}, **{u: 1.0 for u in _RAD_S_UNITS}}


def _ide_xyz(ch, cid: int, name: str, scales: dict[str, float], what: str
             ) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and the X, Y, Z subchannels (N x 3, scaled by their unit) of a channel."""
    subs = list(ch.subchannels)
    names = [s.name for s in subs]
    found = [_axis_index(names, axis) for axis in ("X", "Y", "Z")]
    idx = [i for i in found if i is not None]
    if len(idx) != 3:
        raise InvalidRecording(Problem(name, f"channel {cid} ({ch.name}) has no X, Y, Z "
                                             f"subchannels (it has {', '.join(names)})"))
    units = {str(subs[i].units[1]).strip().lower() for i in idx}
    if len(units) != 1 or next(iter(units)) not in scales:
        raise InvalidRecording(Problem(name, f"channel {cid} ({ch.name}) is in "
                                             f"{', '.join(sorted(units))}, not {what}"))
    scale = scales[next(iter(units))]
    events = ch.getSession()
    if len(events) == 0:
        raise InvalidRecording(Problem(name, f"channel {cid} ({ch.name}) holds no samples"))
    block = np.asarray(events.arraySlice(), dtype=np.float64)  # rows: time_us, sub0, sub1...
    return block[0] / 1e6, np.ascontiguousarray(block[[1 + i for i in idx]].T) * scale


def _is_rotation(ch) -> bool:
    """A channel whose subchannels are all in an angular rate unit (a quaternion channel,
    also named "Rotation" in some files, is unitless and does not count)."""
    subs = list(ch.subchannels)
    return bool(subs) and all(str(s.units[1]).strip().lower() in _DEG_S_UNITS | _RAD_S_UNITS
                              for s in subs)


def _gyro_channel(doc, requested: int | None, name: str) -> tuple[int | None, tuple[str, ...]]:
    """The rotation channel to read, and a note when it was chosen without being asked."""
    rotation = sorted(cid for cid, ch in doc.channels.items() if _is_rotation(ch))
    if requested is not None:
        if int(requested) not in doc.channels:
            listed = ", ".join(f"{c} ({doc.channels[c].name})" for c in rotation) or "none"
            raise InvalidRecording(Problem(name, f"gyroscope channel {requested} is not in the "
                                                 f"file; rotation channels in the file: {listed}"))
        return int(requested), ()
    if not rotation:
        return None, ()
    if len(rotation) > 1:
        listed = ", ".join(f"{c} ({doc.channels[c].name})" for c in rotation)
        raise InvalidRecording(Problem(name, f"the file has several rotation channels ({listed}): "
                                             "name one as accelerometer.gyroscope_channel"))
    cid = rotation[0]
    return cid, (f"{name}: gyroscope read from channel {cid} ({doc.channels[cid].name}), the "
                 "file's only rotation channel",)


def _no_channel_msg(doc, what: str) -> str:
    """The refusal for a missing acceleration channel, listing those the file has."""
    accel = [f"{cid} ({ch.name})" for cid, ch in sorted(doc.channels.items())
             if any(str(s.units[0]).lower().startswith("acceleration") for s in ch.subchannels)]
    listed = ", ".join(accel) if accel else "none"
    return f"{what}; acceleration channels in the file: {listed}"


# --------------------------------------------------------------------------- CSV
def _resolve_unit(what: str, header_unit: str | None, manifest_unit: str | None,
                  name: str) -> tuple[str | None, Problem | None]:
    """The unit to read with: the header's and the manifest's must agree where both exist."""
    if header_unit is not None and manifest_unit is not None and header_unit != manifest_unit:
        return None, Problem(name, f"the header gives {what} in {header_unit} but the manifest "
                                   f"says {manifest_unit}: correct one of them")
    unit = header_unit or manifest_unit
    if unit is None:
        example, field = {"time": ("Time (s)", "time_unit"),
                          "acceleration": ("X (g)", "units"),
                          "angular rate": ("gx (deg/s)", "gyroscope_units")}[what]
        return None, Problem(name, f"the {what} unit is unknown: name it in the header (e.g. "
                                   f"{example}) or in the manifest ({field})")
    return unit, None


def _read_header(handle, name: str) -> AccelHeader:
    line = handle.readline()
    if not line.strip():
        raise InvalidRecording(Problem(name, f"file is empty (expected header {EXPECTED_HEADER})"))
    cells = next(csv.reader([line.rstrip("\r\n")], skipinitialspace=True), [])
    header, problems = parse_accel_header(cells, name)
    if header is None or problems:
        raise InvalidRecording(problems)
    return header


def read_accel_csv(path: Path | str, *, units: str | None = None, time_unit: str | None = None,
                   gyroscope_units: str | None = None, name: str | None = None
                   ) -> AccelRecording:
    """Read an accelerometer CSV: a header naming time and three axes, one sample per row.

    Parameters
    ----------
    path : the CSV file (UTF-8 with or without a BOM, LF or CR/LF, trailing commas allowed).
    units : the axes' unit from the manifest, ``"g"``, ``"mg"`` or ``"m/s2"``; ``None``
        when the header names it.
    time_unit : the time column's unit from the manifest, ``"s"`` or ``"us"`` (any
        origin); ``None`` when the header names it.
    gyroscope_units : the gyroscope columns' unit from the manifest, ``"deg/s"`` or
        ``"rad/s"``; ``None`` when the header names it or there are no such columns.
    name : how problems name the file (its path in the bundle).

    The header is read by :func:`~app.analysis.io.accel_header.parse_accel_header`
    (``time,x,y,z``, ``Time (s),X (g),Y (g),Z (g)``, ``time_s,x_g,y_g,z_g``,
    ``time_s,accelx,accely,accelz,gyrox,gyroy,gyroz``, ...); a unit named both in the
    header and by the caller must agree, and a unit named nowhere is refused.
    """
    if units not in (None, "g", "mg", "m/s2"):
        raise ValueError(f"units must be 'g', 'mg' or 'm/s2', got {units!r}")
    if gyroscope_units not in (None, "deg/s", "rad/s"):
        raise ValueError(f"gyroscope_units must be 'deg/s' or 'rad/s', got {gyroscope_units!r}")
    if time_unit not in (None, "s", "us"):
        raise ValueError(f"time_unit must be 's' or 'us', got {time_unit!r}")
    path = Path(path)
    name = name or path.name
    try:
        with path.open("r", encoding="utf-8-sig", newline="") as handle:
            header = _read_header(handle, name)
            t_unit, t_problem = _resolve_unit("time", header.time_unit, time_unit, name)
            a_unit, a_problem = _resolve_unit("acceleration", header.units, units, name)
            g_unit, g_problem = None, None
            if header.gyro_columns is not None:
                g_unit, g_problem = _resolve_unit("angular rate", header.gyro_units,
                                                  gyroscope_units, name)
            problems = [p for p in (t_problem, a_problem, g_problem) if p is not None]
            if problems:
                raise InvalidRecording(problems)
            data = _load_rows(handle, header, name)
    except OSError as exc:
        raise InvalidRecording(Problem(name, f"cannot open: {exc}")) from None
    except UnicodeDecodeError as exc:
        raise InvalidRecording(Problem(name, f"not a UTF-8 text file: {exc}")) from None
    times_s = data[:, 0] / (1e6 if t_unit == "us" else 1.0)
    accel_ms2 = data[:, 1:4] * _ACCEL_SCALE[str(a_unit)]
    gyro = None
    if header.gyro_columns is not None:
        gyro = (times_s, np.ascontiguousarray(data[:, 4:7] * _GYRO_SCALE[str(g_unit)]))
    return _finish(times_s, np.ascontiguousarray(accel_ms2), name, source="csv", channel=None,
                   gyro=gyro)


def _load_rows(handle, header: AccelHeader, name: str) -> np.ndarray:
    """The data rows' time, x, y, z (then gx, gy, gz) columns as N x 4 (or N x 7)."""
    columns = header.columns + (header.gyro_columns or ())
    try:
        with warnings.catch_warnings():  # an empty body is reported below
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(handle, delimiter=",", dtype=np.float64, ndmin=2,
                              usecols=columns)
    except ValueError as exc:
        raise InvalidRecording(Problem(name, f"bad data row ({exc}); every row must hold "
                                             "a number in each header column")) from None
    if data.shape[0] == 0:
        raise InvalidRecording(Problem(name, "no samples after the header"))
    return data


def read_accel(path: Path | str, file_format: str, *, channel: int | None = None,
               units: str | None = None, time_unit: str | None = None,
               gyroscope_channel: int | None = None, gyroscope_units: str | None = None,
               name: str | None = None) -> AccelRecording:
    """Read an accelerometer file in the manifest's format (``ide`` or ``csv``).

    ``units``, ``time_unit`` and ``gyroscope_units`` (csv only) may be ``None`` when the
    CSV header names them; ``gyroscope_channel`` (ide only) picks the rotation channel.
    """
    if file_format == "ide":
        if gyroscope_units is not None:
            raise ValueError("gyroscope_units is for csv files (an IDE channel names its unit)")
        return read_ide(path, channel=channel, gyroscope_channel=gyroscope_channel, name=name)
    if file_format == "csv":
        if gyroscope_channel is not None:
            raise ValueError("gyroscope_channel is for ide files")
        return read_accel_csv(path, units=units, time_unit=time_unit,
                              gyroscope_units=gyroscope_units, name=name)
    raise ValueError(f"accelerometer format must be 'ide' or 'csv', got {file_format!r}")
