"""The header of an accelerometer CSV as devices write it: time, three acceleration axes
and, optionally, three gyroscope axes; units optional.

Accepted column names (any case, surrounding spaces ignored):

* time: ``time``, ``t``, ``timestamp``, ``elapsed``, with an optional unit;
* axes: ``x``, ``y``, ``z``, optionally led by ``a``, ``acc``, ``accel`` or
  ``acceleration`` (``ax``, ``acc_x``, ``Acceleration X``), with an optional unit;
* gyroscope axes (all three or none): ``x``, ``y``, ``z`` led by ``g``, ``gyr``,
  ``gyro``, ``gyroscope``, ``rot`` or ``rotation`` (``gx``, ``gyrox``, ``gyro_x``,
  ``Gyroscope X``), with an optional unit.

A unit is written in parentheses or brackets (``Time (s)``, ``X (g)``, ``ax [m/s^2]``,
as the Slam Stick's own export writes it) or after an underscore (``time_s``, ``x_g``).
Time units: ``s`` and ``us`` (also ``sec``, ``µs``, ``microseconds``); other time units
(``ms``, ``ns``) are named but refused, since the manifest's ``time_unit`` is ``s`` or
``us``. Acceleration units: ``g``, ``mg`` and ``m/s2`` (also ``m/s^2``, ``m/s²``,
``m s-2``, ``m/s/s``). Angular rate units: ``deg/s`` (also ``°/s``, ``dps``,
``deg s-1``) and ``rad/s`` (also ``rad s-1``, ``rad/sec``); ``rps`` and ``rpm`` are
refused (revolutions or radians per second? and a unit no IMU writes). Units in the
header are compared with the manifest's: a conflict is a problem, never a guess.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from app.analysis.errors import Problem

__all__ = ["AccelHeader", "parse_accel_header", "EXPECTED_HEADER"]

EXPECTED_HEADER = ("time, x, y, z and optionally gx, gy, gz (units optional, e.g. "
                   "'Time (s),X (g),Y (g),Z (g),gx (deg/s),gy (deg/s),gz (deg/s)')")

_TIME_NAMES = frozenset({"time", "t", "timestamp", "elapsed", "elapsed time"})
_AXIS_RE = re.compile(r"^(?:a|acc|accel|acceleration)?[ _-]?([xyz])$")
_GYRO_RE = re.compile(r"^(?:g|gyr|gyro|gyroscope|rot|rotation)[ _-]?([xyz])$")
_BRACKETED_RE = re.compile(r"^(?P<name>.*?)\s*[(\[](?P<unit>[^)\]]*)[)\]]$")

_TIME_UNITS = {"s": "s", "sec": "s", "secs": "s", "second": "s", "seconds": "s",
               "us": "us", "µs": "us", "μs": "us", "usec": "us", "microsecond": "us",
               "microseconds": "us", "ms": "ms", "msec": "ms", "milliseconds": "ms",
               "ns": "ns", "nanoseconds": "ns"}
_ACCEL_UNITS = {"g": "g", "gn": "g", "g0": "g",
                "m/s2": "m/s2", "m/s^2": "m/s2", "m/s²": "m/s2", "m s-2": "m/s2",
                "m*s^-2": "m/s2", "ms-2": "m/s2", "ms^-2": "m/s2", "m/s/s": "m/s2",
                "mps2": "m/s2", "ms2": "m/s2", "mg": "mg", "milli-g": "mg"}
_GYRO_UNITS = {"deg/s": "deg/s", "°/s": "deg/s", "dps": "deg/s", "deg s-1": "deg/s",
               "deg*s^-1": "deg/s", "deg/sec": "deg/s", "degrees/s": "deg/s",
               "rad/s": "rad/s", "rad s-1": "rad/s", "rad*s^-1": "rad/s", "rad/sec": "rad/s",
               "radians/s": "rad/s"}


@dataclass(frozen=True)
class AccelHeader:
    """Where time and the axes are, and the units the header declares (or ``None``)."""

    #: Column indices of time, x, y, z in the file.
    columns: tuple[int, int, int, int]
    time_unit: str | None
    units: str | None
    #: Column indices of the gyroscope's x, y, z; ``None`` without gyroscope columns.
    gyro_columns: tuple[int, int, int] | None = None
    #: ``"deg/s"`` or ``"rad/s"`` as the header names it, else ``None``.
    gyro_units: str | None = None


def _split(cell: str) -> tuple[str, str | None]:
    """``"X (g)"`` -> ``("x", "g")``; ``"time_s"`` -> ``("time", "s")``; ``"x"`` ->
    ``("x", None)``."""
    text = cell.strip().lower()
    m = _BRACKETED_RE.match(text)
    if m:
        return m["name"].strip(), m["unit"].strip()
    if "_" in text:
        name, _, unit = text.rpartition("_")
        if unit in _TIME_UNITS or unit in _ACCEL_UNITS or unit in _GYRO_UNITS:
            return name.strip(), unit
    return text, None


def _role(name: str) -> str | None:
    if name in _TIME_NAMES:
        return "time"
    m = _AXIS_RE.match(name)
    if m:
        return m[1]
    m = _GYRO_RE.match(name)
    return "g" + m[1] if m else None


def _unit_problems(cells: list[str], roles: dict[str, tuple[int, str | None]],
                   ) -> tuple[str | None, str | None, list[str]]:
    problems: list[str] = []
    time_unit = None
    raw_time = roles["time"][1]
    if raw_time is not None:
        time_unit = _TIME_UNITS.get(raw_time)
        if time_unit is None:
            problems.append(f"column {cells[roles['time'][0]]!r}: unknown time unit "
                            f"{raw_time!r} (s or us)")
        elif time_unit not in ("s", "us"):
            problems.append(f"column {cells[roles['time'][0]]!r}: time in {time_unit} is not "
                            "supported (write it in s or us)")
            time_unit = None
    units, more = _axes_unit(cells, roles, ("x", "y", "z"), _ACCEL_UNITS,
                             "acceleration unit", "g, mg or m/s2", "the axes")
    return time_unit, units, problems + more


def _gyro_unit(cells: list[str], roles: dict[str, tuple[int, str | None]]
               ) -> tuple[str | None, list[str]]:
    return _axes_unit(cells, roles, ("gx", "gy", "gz"), _GYRO_UNITS,
                      "angular rate unit", "deg/s or rad/s", "the gyroscope axes")


def _axes_unit(cells: list[str], roles: dict[str, tuple[int, str | None]],
               axes: tuple[str, ...], known: dict[str, str], what: str, expected: str,
               whose: str) -> tuple[str | None, list[str]]:
    """The one unit the header gives ``axes`` (``None`` when none or several), with a
    problem per unknown unit and one when the axes disagree."""
    problems: list[str] = []
    found = {}
    for axis in axes:
        raw = roles[axis][1]
        if raw is None:
            continue
        unit = known.get(raw)
        if unit is None:
            problems.append(f"column {cells[roles[axis][0]]!r}: unknown {what} {raw!r} "
                            f"({expected})")
        else:
            found[axis] = unit
    if len(set(found.values())) > 1:
        problems.append(f"{whose} are in different units: " + ", ".join(
            f"{a} in {u}" for a, u in found.items()))
    return (next(iter(found.values())) if len(set(found.values())) == 1 else None), problems


def parse_accel_header(cells: list[str], name: str) -> tuple[AccelHeader | None, list[Problem]]:
    """Find time and the three axes in a header row; the header's units.

    Parameters
    ----------
    cells
        The header row split at commas (a trailing empty cell, from a trailing comma,
        is ignored).
    name
        How problems name the file.

    Returns
    -------
    (header, problems)
        ``header`` is ``None`` when the columns cannot be identified.
    """
    cells = list(cells)
    while cells and not cells[-1].strip():
        cells.pop()
    roles: dict[str, tuple[int, str | None]] = {}
    unknown: list[str] = []
    for i, cell in enumerate(cells):
        col, unit = _split(cell)
        role = _role(col)
        if role is None or role in roles:
            unknown.append(cell.strip())
            continue
        roles[role] = (i, unit)
    missing = [r for r in ("time", "x", "y", "z") if r not in roles]
    gyro = [r for r in ("gx", "gy", "gz") if r in roles]
    if gyro and len(gyro) < 3:
        missing += ["gyroscope " + r[1] for r in ("gx", "gy", "gz") if r not in roles]
    if missing or unknown:
        what = []
        if missing:
            what.append("no " + ", ".join(missing) + " column")
        if unknown:
            what.append("unexpected column(s) " + ", ".join(repr(u) for u in unknown))
        return None, [Problem(name, f"header {','.join(c.strip() for c in cells)!r}: "
                                    f"{'; '.join(what)}; expected {EXPECTED_HEADER}")]
    time_unit, units, messages = _unit_problems(cells, roles)
    gyro_columns, gyro_units = None, None
    if gyro:
        gyro_columns = (roles["gx"][0], roles["gy"][0], roles["gz"][0])
        gyro_units, more = _gyro_unit(cells, roles)
        messages += more
    header = AccelHeader(columns=(roles["time"][0], roles["x"][0], roles["y"][0], roles["z"][0]),
                         time_unit=time_unit, units=units, gyro_columns=gyro_columns,
                         gyro_units=gyro_units)
    return header, [Problem(name, m) for m in messages]
