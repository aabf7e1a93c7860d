"""``kinect/body.csv``: Kinect v2 skeleton joints, in two layouts.

``long`` (the bundle default), one row per body frame x joint::

    timestamp_us,body_id,joint,state,x_m,y_m,z_m,color_u,color_v

``state`` is ``NotTracked``/``Inferred``/``Tracked`` or 0/1/2; ``color_u``/``color_v``
may be empty (unmappable joint: NaN). A file may hold several bodies.

``labanotation_wide`` (the KinectReader tool of microsoft/LabanotationSuite), no
header, one row per body frame: ``Timestamp`` in 100 ns ticks, then 25 x
``X,Y,Z,TrackingState`` in JointType order (:data:`JOINT_NAMES`), usually with a
trailing comma. It has no color coordinates: they are computed with
:func:`~app.analysis.io.calibration.joints_to_color_px`.

Times become seconds from the first color frame: ``(timestamp_us - t0_us) / 1e6``,
with ``t0_us`` the first row of ``frames.csv``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io._csvtext import ProblemList, open_rows
from app.analysis.io.calibration import joints_to_color_px
from app.analysis.recording import INFERRED, NOT_TRACKED, TRACKED, Calibration, JointTrack, Skeleton

__all__ = ["JOINT_NAMES", "LONG_HEADER", "WIDE_BODY_ID", "read_body", "read_body_long",
           "read_body_wide", "interpolate_joint", "limb_joints"]

# Kinect v2 JointType order (values 0..24).
JOINT_NAMES: tuple[str, ...] = (
    "SpineBase", "SpineMid", "Neck", "Head",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
    "SpineShoulder", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight",
)
_JOINT_SET = frozenset(JOINT_NAMES)

LONG_HEADER = ["timestamp_us", "body_id", "joint", "state", "x_m", "y_m", "z_m",
               "color_u", "color_v"]

# The wide layout holds one body and no id.
WIDE_BODY_ID = "0"

_STATES = {"nottracked": NOT_TRACKED, "inferred": INFERRED, "tracked": TRACKED,
           "0": NOT_TRACKED, "1": INFERRED, "2": TRACKED}


def limb_joints(side: str) -> tuple[str, str, str]:
    """The shoulder, elbow and wrist joint names of ``side`` (``"Right"`` or ``"Left"``)."""
    if side not in ("Right", "Left"):
        raise ValueError(f"side must be 'Right' or 'Left', got {side!r}")
    return f"Shoulder{side}", f"Elbow{side}", f"Wrist{side}"


def _track(name: str, t_us: np.ndarray, pos: np.ndarray, px: np.ndarray, state: np.ndarray,
           t0_us: float) -> JointTrack:
    return JointTrack(name=name, times_s=(np.asarray(t_us, dtype=np.float64) - t0_us) / 1e6,
                      position_m=np.asarray(pos, dtype=np.float64).reshape(-1, 3),
                      color_px=np.asarray(px, dtype=np.float64).reshape(-1, 2),
                      state=np.asarray(state, dtype=np.int8))


# --------------------------------------------------------------------------- long
def read_body_long(path: Path | str, *, t0_us: float, body_id: int | str | None = None,
                   name: str | None = None) -> Skeleton:
    """Read a ``long`` body.csv and return the chosen body.

    Parameters
    ----------
    path : the CSV file.
    t0_us : timestamp of the first color frame (µs, same clock).
    body_id : the body to return (the manifest's ``kinect.body_id``); default the body
        tracked longest (most body frames with a Tracked or Inferred joint; ties go to
        the body seen first).
    name : how problems name the file (its path in the bundle).
    """
    path = Path(path)
    name = name or path.name
    rows = open_rows(path, name, strip=False)  # cells are stripped per column below
    header = next(rows, None)
    if header is None:
        raise InvalidRecording(Problem(name, f"file is empty (expected header "
                                             f"{','.join(LONG_HEADER)!r})"))
    header = [h.strip() for h in header]
    lowered = [h.lower() for h in header]
    missing = [c for c in LONG_HEADER if c not in lowered]
    unknown = [h for h in header if h.lower() not in LONG_HEADER]
    if missing or unknown or len(set(lowered)) != len(lowered):
        parts = []
        if missing:
            parts.append(f"missing column(s) {', '.join(missing)}")
        if unknown:
            parts.append(f"unknown column(s) {', '.join(unknown)}")
        if len(set(lowered)) != len(lowered):
            parts.append("repeated column names")
        raise InvalidRecording(Problem(name, f"bad header ({'; '.join(parts)}): expected "
                                             f"{','.join(LONG_HEADER)!r}"))
    col = {c: lowered.index(c) for c in LONG_HEADER}
    numbered = [(line_no, row) for line_no, row in enumerate(rows, start=2)
                if row and not (len(row) == 1 and not row[0].strip())]
    parsed = _long_fast([row for _, row in numbered], col, len(header))
    if parsed is None:  # something is wrong: the row-by-row pass names each problem
        parsed = _long_slow(numbered, col, len(header), name)
    samples, body_frames = parsed

    bodies = list(body_frames)  # insertion order = order first seen
    if body_id is not None:
        chosen = str(body_id)
        if chosen not in body_frames:
            raise InvalidRecording(Problem(name, f"body_id {chosen} from the manifest is not in "
                                                 f"the file (bodies present: {', '.join(bodies)})"))
    else:
        chosen = max(bodies, key=lambda b: body_frames[b])  # max keeps the first of ties
    joints = {}
    for (body, joint), arr in samples.items():
        if body == chosen:
            joints[joint] = _track(joint, arr[:, 0], arr[:, 1:4], arr[:, 4:6], arr[:, 6], t0_us)
    return Skeleton(body_id=chosen, joints=joints)


_Parsed = tuple[dict[tuple[str, str], np.ndarray], dict[str, int]]


def _long_fast(rows: list[list[str]], col: dict[str, int], n_cols: int) -> _Parsed | None:
    """Vectorised parse of valid rows; None as soon as any row breaks a rule."""
    if not rows or any(len(r) != n_cols for r in rows):
        return None
    cols = list(zip(*rows, strict=True))
    try:
        t = np.array(cols[col["timestamp_us"]], dtype=np.float64)
        xyz = np.array([cols[col[c]] for c in ("x_m", "y_m", "z_m")], dtype=np.float64).T
        uv = np.array([[c or "nan" for c in cols[col[k]]] for k in ("color_u", "color_v")],
                      dtype=np.float64).T
    except ValueError:
        return None
    if not (np.isfinite(t).all() and np.isfinite(xyz).all()) or (np.diff(t) < 0).any():
        return None
    if any(s.lower() in ("nan", "inf", "-inf", "infinity") for s in
           set(cols[col["color_u"]]) | set(cols[col["color_v"]])):
        uv = np.where(np.isfinite(uv), uv, np.nan)
    # Text columns: strip and map each distinct value once, then index by code.
    state_of = {v: _STATES.get(v.strip().lower()) for v in set(cols[col["state"]])}
    joint_of = {v: v.strip() for v in set(cols[col["joint"]])}
    body_names = list(dict.fromkeys(v.strip() for v in cols[col["body_id"]]))
    if (None in state_of.values() or not set(joint_of.values()) <= _JOINT_SET
            or "" in body_names):
        return None
    state = np.array([state_of[v] for v in cols[col["state"]]], dtype=np.float64)
    joint_code = {j: i for i, j in enumerate(JOINT_NAMES)}
    body_code = {b: i for i, b in enumerate(body_names)}
    jc = np.array([joint_code[joint_of[v]] for v in cols[col["joint"]]], dtype=np.int64)
    bc = np.array([body_code[v.strip()] for v in cols[col["body_id"]]], dtype=np.int64)
    key = bc * len(JOINT_NAMES) + jc
    order = np.argsort(key, kind="stable")  # file order (= time order) inside each group
    table = np.column_stack([t, xyz, uv, state])[order]
    sorted_key = key[order]
    cuts = np.flatnonzero(np.diff(sorted_key)) + 1
    samples, frames = {}, {}
    for idx_start, idx_end in zip(np.r_[0, cuts], np.r_[cuts, sorted_key.size], strict=True):
        arr = table[idx_start:idx_end]
        if (np.diff(arr[:, 0]) == 0).any():
            return None
        k = int(sorted_key[idx_start])
        samples[(body_names[k // len(JOINT_NAMES)], JOINT_NAMES[k % len(JOINT_NAMES)])] = arr
    seen_t = t[state != NOT_TRACKED]
    seen_b = bc[state != NOT_TRACKED]
    for i, body in enumerate(body_names):
        frames[body] = int(np.unique(seen_t[seen_b == i]).size)
    return samples, frames


# one check per rule of the long format, each reporting its own problem: a flat sequence
def _long_slow(numbered: list[tuple[int, list[str]]], col: dict[str, int],  # noqa: C901
               n_cols: int, name: str) -> _Parsed:
    """Row-by-row parse that reports each broken rule (a few per kind), then raises."""
    found = ProblemList(name)
    samples: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    body_frames: dict[str, set[float]] = {}
    prev_t = -math.inf
    for line_no, raw in numbered:
        row = [cell.strip() for cell in raw]
        if len(row) != n_cols:
            found.add("columns", f"line {line_no}: expected {n_cols} columns, got {len(row)}")
            continue
        joint = row[col["joint"]]
        if joint not in _JOINT_SET:
            found.add("joint", f"line {line_no}: unknown joint {joint!r} (expected a Kinect v2 "
                               "JointType name such as WristRight)")
            continue
        state = _STATES.get(row[col["state"]].lower())
        if state is None:
            found.add("state", f"line {line_no}: state {row[col['state']]!r} must be NotTracked, "
                               "Inferred, Tracked or 0, 1, 2")
            continue
        try:
            t_us = float(row[col["timestamp_us"]])
            xyz = tuple(float(row[col[c]]) for c in ("x_m", "y_m", "z_m"))
        except ValueError:
            found.add("number", f"line {line_no}: timestamp_us, x_m, y_m, z_m must be numbers")
            continue
        if not (math.isfinite(t_us) and all(map(math.isfinite, xyz))):
            found.add("finite", f"line {line_no}: timestamp_us, x_m, y_m, z_m must be finite "
                                "(NaN or inf found)")
            continue
        u_txt, v_txt = row[col["color_u"]], row[col["color_v"]]
        try:
            u = float(u_txt) if u_txt else math.nan
            v = float(v_txt) if v_txt else math.nan
        except ValueError:
            found.add("pixel", f"line {line_no}: color_u, color_v must be numbers or empty, "
                               f"got {u_txt!r}, {v_txt!r}")
            continue
        if t_us < prev_t:
            found.add("order", f"line {line_no}: timestamp_us {row[col['timestamp_us']]} is "
                               f"before the previous row's {prev_t:.0f} "
                               "(rows must be in time order)")
            continue
        prev_t = t_us
        body = row[col["body_id"]]
        if not body:
            found.add("body", f"line {line_no}: body_id is empty")
            continue
        track = samples.setdefault((body, joint), [])
        if track and track[-1][0] == t_us:
            found.add("duplicate", f"line {line_no}: {joint} of body {body} appears twice at "
                                   f"timestamp_us {row[col['timestamp_us']]}")
            continue
        track.append((t_us, *xyz, u, v, float(state)))
        frames = body_frames.setdefault(body, set())
        if state != NOT_TRACKED:
            frames.add(t_us)
    if not samples and not found.problems:
        found.add("empty", "no joint rows after the header")
    found.raise_if_any()
    return ({k: np.asarray(v, dtype=np.float64) for k, v in samples.items()},
            {b: len(f) for b, f in body_frames.items()})


# --------------------------------------------------------------------------- wide
def read_body_wide(path: Path | str, *, t0_us: float, calibration: Calibration,
                   name: str | None = None) -> Skeleton:
    """Read a ``labanotation_wide`` skeleton; color pixels come from the calibration.

    Parameters
    ----------
    path : the CSV file (no header; ``Timestamp`` in 100 ns ticks, then 25 x X,Y,Z,state).
    t0_us : timestamp of the first color frame (µs; ticks / 10 on the same clock).
    calibration : gives the color camera and the depth-to-color extrinsics used to
        compute ``color_px`` (:func:`~app.analysis.io.calibration.joints_to_color_px`).
    """
    path = Path(path)
    name = name or path.name
    n_fields = 1 + 4 * len(JOINT_NAMES)
    found = ProblemList(name)
    values: list[list[float]] = []
    prev = -math.inf
    for line_no, row in enumerate(open_rows(path, name), start=1):
        if not row or row == [""]:
            continue
        if len(row) == n_fields + 1 and row[-1] == "":
            row = row[:-1]  # the KinectReader tool ends every line with a comma
        if len(row) != n_fields:
            hint = " (is this a 'long' body.csv with a header?)" if line_no == 1 else ""
            found.add("columns", f"line {line_no}: expected {n_fields} fields (Timestamp + 25 x "
                                 f"X,Y,Z,TrackingState), got {len(row)}{hint}")
            continue
        try:
            nums = [float(c) for c in row]
        except ValueError:
            found.add("number", f"line {line_no}: every field must be a number")
            continue
        if not all(map(math.isfinite, nums)):
            found.add("finite", f"line {line_no}: NaN or inf found")
            continue
        states = nums[4::4]
        if any(s not in (0.0, 1.0, 2.0) for s in states):
            found.add("state", f"line {line_no}: TrackingState must be 0, 1 or 2")
            continue
        if nums[0] <= prev:
            found.add("order", f"line {line_no}: Timestamp {row[0]} is not greater than the "
                               "previous row's (timestamps must strictly increase)")
            continue
        prev = nums[0]
        values.append(nums)
    if not values and not found.problems:
        found.add("empty", "no rows")
    found.raise_if_any()
    arr = np.asarray(values, dtype=np.float64)
    t_us = arr[:, 0] / 10.0
    joints = {}
    for j, joint in enumerate(JOINT_NAMES):
        pos = arr[:, 1 + 4 * j: 4 + 4 * j]
        px = joints_to_color_px(pos, calibration)
        joints[joint] = _track(joint, t_us, pos, px, arr[:, 4 + 4 * j], t0_us)
    return Skeleton(body_id=WIDE_BODY_ID, joints=joints)


def read_body(path: Path | str, body_format: str, *, t0_us: float, calibration: Calibration,
              body_id: int | str | None = None, name: str | None = None) -> Skeleton:
    """Read body.csv in the manifest's ``body_format`` (``long`` or ``labanotation_wide``)."""
    if body_format == "long":
        return read_body_long(path, t0_us=t0_us, body_id=body_id, name=name)
    if body_format == "labanotation_wide":
        if body_id is not None and str(body_id) != WIDE_BODY_ID:
            raise InvalidRecording(Problem(name or Path(path).name,
                                           f"body_id {body_id} given, but the labanotation_wide "
                                           "layout holds a single body with no id"))
        return read_body_wide(path, t0_us=t0_us, calibration=calibration, name=name)
    raise ValueError(f"body_format must be 'long' or 'labanotation_wide', got {body_format!r}")


# --------------------------------------------------------------------------- resampling
def _lerp(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linear blend; exactly ``a`` at w = 0 and ``b`` at w = 1 even if the other is NaN."""
    mixed = a * (1 - w) + b * w
    return np.where(w == 0, a, np.where(w == 1, b, mixed))


def interpolate_joint(track: JointTrack, times_s: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a joint at ``times_s`` (e.g. the color frame times).

    Positions and pixels are linear between body frames (a NaN neighbour gives NaN);
    the state is the nearest body frame's. Outside the track's time span positions
    and pixels are NaN and the state is ``NOT_TRACKED``.

    Returns
    -------
    position_m : (M, 3), color_px : (M, 2), state : (M,) int8
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    m = t.size
    pos = np.full((m, 3), np.nan)
    px = np.full((m, 2), np.nan)
    state = np.full(m, NOT_TRACKED, dtype=np.int8)
    tt = track.times_s
    if tt.size == 0 or m == 0:
        return pos, px, state
    inside = (t >= tt[0]) & (t <= tt[-1])
    if not inside.any():
        return pos, px, state
    ti = t[inside]
    if tt.size == 1:
        pos[inside] = track.position_m[0]
        px[inside] = track.color_px[0]
        state[inside] = track.state[0]
        return pos, px, state
    # Index of the interval [tt[k], tt[k+1]] holding each time, and its weight.
    k = np.clip(np.searchsorted(tt, ti, side="right") - 1, 0, tt.size - 2)
    w = ((ti - tt[k]) / (tt[k + 1] - tt[k]))[:, None]
    pos[inside] = _lerp(track.position_m[k], track.position_m[k + 1], w)
    px[inside] = _lerp(track.color_px[k], track.color_px[k + 1], w)
    nearest = np.where(w[:, 0] <= 0.5, k, k + 1)
    state[inside] = track.state[nearest]
    return pos, px, state
