"""Build tiny, valid session bundles for tests, with keyword options to break them.

``make_bundle(root)`` writes a minimal valid bundle directory (format version 1) and
returns ``root``: a 64x48 MJPG AVI of 20 frames (cv2.VideoWriter), frames.csv,
body.csv (``long``: the limb's shoulder, elbow, wrist and hand for one body, plus a
second, shorter body), calibration.json and manifest.json with every SHA-256. It
takes well under a second.

Options (all keyword-only):

Content
    ``n_frames`` (20), ``width``/``height`` (64x48), ``fourcc`` ("MJPG") and
    ``video_name`` ("kinect/color.avi"); ``limb`` ("right_forearm"); ``station_id``;
    ``body_format`` ("long" or "labanotation_wide"); ``accel``: None, "csv" (200 Hz,
    in g, seconds), "csv_gyro" (the same with ``gx,gy,gz`` in deg/s, the unit in the
    manifest's ``gyroscope_units``), "ide" (a copy of the real ``SSX_Data.IDE`` sample,
    channel 32) or "ide_gyro" (a copy of ``XS5E25D40.IDE``: channel 80 and its rotation
    channel 84, found by the reader);
    ``accel_rate_hz`` (CSV rate, 200.0); ``depth`` (True: a ``kinect/depth/`` folder
    with one 16-bit PNG, and depth intrinsics of its size in calibration.json);
    ``video_source``: copy this video file instead of writing one (it must have
    ``n_frames`` frames of ``width`` x ``height``).

Breaking things
    ``manifest_overrides``: dict deep-merged into the manifest *after* hashing (use
        :data:`DELETE` as a value to remove a key), e.g. ``{"limb": "leg"}``,
        ``{"kinect": {"body_id": 999}}``, ``{"format_version": 2}``.
    ``extra_video_frames``: the video gets this many frames more than frames.csv rows.
    ``drop_joints``: joint names left out of body.csv (e.g. ``{"WristRight"}``).
    ``files_text``: ``{bundle path: text}`` replacing a written file's content *before*
        hashing (the hash then matches: a content problem, not an integrity one), e.g.
        ``{"kinect/frames.csv": "frame,ts\\n0,1\\n"}``.
    ``tamper``: bundle paths whose bytes change *after* hashing (SHA-256 mismatch).
    ``unlisted``: ``{bundle path: bytes}`` extra files written but not in ``files``.
    ``unlist``: bundle paths removed from ``files`` (present but unlisted).
    ``remove``: bundle paths deleted after hashing (listed but missing).
    ``symlink``: a bundle path created as a link to the calibration, after hashing.
    ``mutate``: ``callable(root)`` run after everything else, for anything not above.

``TIMESTAMP0_US`` and ``FRAME_STEP_US`` give the frames.csv clock, ``BODY_ID`` the
limb's body (``OTHER_BODY_ID`` is a bystander with a Head joint only).
"""
from __future__ import annotations

import copy
import json
import os
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path

import cv2
import numpy as np

from app.analysis.io.bundle import sha256_file
from app.analysis.io.calibration import camera_to_color_px
from app.analysis.recording import CameraIntrinsics
from tests.conftest import SAMPLES_DIR

__all__ = ["make_bundle", "DELETE", "TIMESTAMP0_US", "FRAME_STEP_US", "BODY_ID",
           "OTHER_BODY_ID", "STATION_ID"]

DELETE = object()
TIMESTAMP0_US = 123_456_789
FRAME_STEP_US = 33_333
BODY_ID = "72057594037944321"
OTHER_BODY_ID = "72057594037944999"
STATION_ID = "clinic-a-station-1"


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if value is DELETE:
            out.pop(key, None)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _write_video(path: Path, n: int, width: int, height: int, fourcc: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (width, height))
    if not vw.isOpened():
        raise RuntimeError(f"cv2.VideoWriter cannot write {fourcc} to {path}")
    yy, xx = np.mgrid[0:height, 0:width]
    for i in range(n):
        img = ((xx * 4 + yy * 2 + i * 3) % 256).astype(np.uint8)
        vw.write(cv2.merge([img, np.roll(img, 7, axis=1), 255 - img]))
    vw.release()


def _arm_m(side: str, t_s: float) -> dict[str, np.ndarray]:
    """A forearm held out at 2.5 m, moving by a few mm (x to the sensor's left)."""
    s = -1.0 if side == "Left" else 1.0  # a subject's right arm is on the sensor's left
    wobble = 0.003 * np.sin(2 * np.pi * 5.0 * t_s)
    return {f"Shoulder{side}": np.array([0.18 * s, 0.40, 2.50]),
            f"Elbow{side}": np.array([0.20 * s, 0.15, 2.45]),
            f"Wrist{side}": np.array([0.22 * s, -0.08 + wobble, 2.40]),
            f"Hand{side}": np.array([0.23 * s, -0.14 + wobble, 2.38])}


# one branch per optional part of a bundle (accelerometer, depth, body format, video)
def make_bundle(root: Path, *, n_frames: int = 20, width: int = 64,  # noqa: C901
                height: int = 48,
                fourcc: str = "MJPG", video_name: str = "kinect/color.avi",
                limb: str = "right_forearm", station_id: str = STATION_ID,
                body_format: str = "long", accel: str | None = None,
                accel_rate_hz: float = 200.0, depth: bool = False,
                video_source: Path | None = None,
                manifest_overrides: dict | None = None, extra_video_frames: int = 0,
                drop_joints: Iterable[str] = (), files_text: dict[str, str] | None = None,
                tamper: Iterable[str] = (), unlisted: dict[str, bytes] | None = None,
                unlist: Iterable[str] = (), remove: Iterable[str] = (),
                symlink: str | None = None, mutate: Callable[[Path], None] | None = None
                ) -> Path:
    """Write a minimal bundle directory at ``root`` (created) and return ``root``."""
    root = Path(root)
    (root / "kinect").mkdir(parents=True, exist_ok=True)
    side = "Right" if limb == "right_forearm" else "Left"
    drop = set(drop_joints)

    if video_source is not None:
        (root / video_name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(video_source, root / video_name)
    else:
        _write_video(root / video_name, n_frames + extra_video_frames, width, height, fourcc)
    stamps = TIMESTAMP0_US + FRAME_STEP_US * np.arange(n_frames)
    (root / "kinect/frames.csv").write_text(
        "frame,timestamp_us\n" + "".join(f"{i},{t}\n" for i, t in enumerate(stamps)))

    intr = CameraIntrinsics(width, height, fx=width * 0.9, fy=width * 0.9,
                            cx=(width - 1) / 2, cy=(height - 1) / 2)
    calib: dict = {"color": {"width": width, "height": height, "fx": intr.fx, "fy": intr.fy,
                             "cx": intr.cx, "cy": intr.cy, "distortion": [0, 0, 0, 0, 0]}}
    if depth:  # a depth frame is read at the depth intrinsics' size
        calib["depth"] = {"width": 16, "height": 12, "fx": 12.0, "fy": 12.0, "cx": 7.5,
                          "cy": 5.5, "distortion": [0, 0, 0, 0, 0]}
    (root / "kinect/calibration.json").write_text(json.dumps(calib))

    # Body frames 5 ms after each color frame (not locked to color), one frame more.
    body_t_us = [int(t) + 5000 for t in stamps] + [int(stamps[-1]) + FRAME_STEP_US + 5000]
    if body_format == "long":
        lines = ["timestamp_us,body_id,joint,state,x_m,y_m,z_m,color_u,color_v"]
        for k, t_us in enumerate(body_t_us):
            arm = _arm_m(side, (t_us - TIMESTAMP0_US) / 1e6)
            for joint, xyz in arm.items():
                if joint in drop:
                    continue
                u, v = camera_to_color_px(xyz[None, :], intr)[0]
                state = "Inferred" if (joint.startswith("Hand") and k % 5 == 0) else "Tracked"
                lines.append(f"{t_us},{BODY_ID},{joint},{state},{xyz[0]:.5f},{xyz[1]:.5f},"
                             f"{xyz[2]:.5f},{u:.3f},{v:.3f}")
            if k < 3:  # a bystander tracked briefly
                lines.append(f"{t_us},{OTHER_BODY_ID},Head,2,-0.9,0.6,3.5,,")
        (root / "kinect/body.csv").write_text("\n".join(lines) + "\n")
    elif body_format == "labanotation_wide":
        from app.analysis.io.body import JOINT_NAMES

        rows = []
        for t_us in body_t_us:
            arm = _arm_m(side, (t_us - TIMESTAMP0_US) / 1e6)
            cells = [str(t_us * 10)]
            for joint in JOINT_NAMES:
                xyz = arm.get(joint, np.array([0.0, 0.0, 2.6]))
                cells += [f"{xyz[0]:.5f}", f"{xyz[1]:.5f}", f"{xyz[2]:.5f}", "2"]
            rows.append(",".join(cells) + ",")
        (root / "kinect/body.csv").write_text("\n".join(rows) + "\n")
    else:
        raise ValueError(f"body_format {body_format!r}")

    manifest: dict = {
        "format": "tremor-session", "format_version": 1,
        "patient": {"external_id": "MRN-0042"},
        "acquired_at": "2026-12-01T10:00:00Z", "station_id": station_id, "limb": limb,
        "pose": "outstretched", "clothing": "t-shirt",
        "kinect": {"video": video_name, "frames": "kinect/frames.csv", "body": "kinect/body.csv",
                   "body_format": body_format, "body_id": None,
                   "calibration": "kinect/calibration.json", "depth": None},
        "accelerometer": None, "files": {},
    }
    if accel in ("csv", "csv_gyro"):
        (root / "accel").mkdir(exist_ok=True)
        n = int(accel_rate_hz * 2)
        t = 10.0 + np.arange(n) / accel_rate_hz
        gyro = accel == "csv_gyro"
        (root / "accel/recording.csv").write_text(
            ("time, x, y, z, gx, gy, gz\n" if gyro else "time, x, y, z\n") + "".join(
                f"{ti:.6f}, {0.01 * np.sin(2 * np.pi * 5 * ti):.6f}, 0.0, 1.0"
                + (f", {2.0 * np.cos(2 * np.pi * 5 * ti):.6f}, 0.5, -0.5" if gyro else "")
                + "\n" for ti in t))
        manifest["accelerometer"] = {"file": "accel/recording.csv", "format": "csv",
                                     "units": "g", "time_unit": "s", "device": "test",
                                     "placement": "dorsal forearm near wrist"}
        if gyro:
            manifest["accelerometer"]["gyroscope_units"] = "deg/s"
    elif accel == "ide":
        (root / "accel").mkdir(exist_ok=True)
        shutil.copyfile(SAMPLES_DIR / "slamstick" / "SSX_Data.IDE", root / "accel/recording.IDE")
        manifest["accelerometer"] = {"file": "accel/recording.IDE", "format": "ide",
                                     "channel": 32, "device": "Slam Stick X"}
    elif accel == "ide_gyro":
        (root / "accel").mkdir(exist_ok=True)
        shutil.copyfile(SAMPLES_DIR / "slamstick" / "XS5E25D40.IDE", root / "accel/recording.IDE")
        manifest["accelerometer"] = {"file": "accel/recording.IDE", "format": "ide",
                                     "channel": 80, "device": "enDAQ S5-E25D40"}
    elif accel is not None:
        raise ValueError(f"accel {accel!r}")
    if depth:
        (root / "kinect/depth").mkdir(exist_ok=True)
        cv2.imwrite(str(root / "kinect/depth/0.png"), np.full((12, 16), 2500, dtype=np.uint16))
        manifest["kinect"]["depth"] = "kinect/depth"

    for rel, text in (files_text or {}).items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)

    # Hash every file (the format requires it), then break what was asked.
    for dirpath, _dirs, names in os.walk(root):
        for fname in names:
            rel = (Path(dirpath) / fname).relative_to(root).as_posix()
            if rel != "manifest.json":
                manifest["files"][rel] = sha256_file(root / rel)
    for rel in unlist:
        manifest["files"].pop(rel, None)
    for rel in tamper:
        with open(root / rel, "ab") as fh:
            fh.write(b"\n")
    for rel in remove:
        (root / rel).unlink()
    for rel, data in (unlisted or {}).items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    if symlink is not None:
        (root / symlink).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(root / "kinect/calibration.json", root / symlink)
    if manifest_overrides:
        manifest = _deep_merge(manifest, manifest_overrides)
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2))
    if mutate is not None:
        mutate(root)
    return root
