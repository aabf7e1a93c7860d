"""Write Azure Kinect / Orbbec Femto captures: the MKV, the factory calibration, the body JSON.

For synthetic sessions (the phantom) and tests: :func:`write_azure_bundle` turns a
Kinect v2 layout bundle into the ``"capture": "azure_kinect"`` layout of the same
recording, written with the same conventions the readers expect
(``docs/recording-azure-kinect.md``):

* ``azure/recording.mkv``: a COLOR track (MJPEG, the Kinect v2 frames **mirrored
  back**: the Kinect v2 delivers mirrored images, an Azure Kinect does not), a DEPTH
  track (16-bit big-endian mm in the depth mode's size: a plane at the wrist's median
  distance, since POFF takes the wrist's depth from the skeleton), the tags and the
  ``calibration.json`` attachment; block times are device times minus the start offset;
* the factory calibration from the bundle's intrinsics (the inverse of the readers'
  mode mapping; the depth camera co-located with the color camera, as the Kinect v2
  layout assumes);
* ``azure/body.json``: the Body Tracking SDK's layout, 32 joints (the SDK's own joints
  at the nearest Kinect joint with confidence NONE), positions in mm in the SDK's frame
  (x right, y down), confidence from the tracking state.
"""
from __future__ import annotations

import json
import shutil
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.io.bundle_writer import write_manifest_hashes
from app.analysis.io.k4a_calibration import COLOR_MODES, DEPTH_MODES
from app.analysis.io.k4abt_json import K4ABT_JOINTS, KINECT_NAME
from app.analysis.lazy_module import lazy_module
from app.analysis.recording import INFERRED, NOT_TRACKED, TRACKED, CameraIntrinsics

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = ["factory_calibration_json", "write_k4a_mkv", "write_k4abt_json",
           "write_azure_bundle", "color_mode_for"]

_COLOR_SENSOR = (4096, 3072)
_DEPTH_SENSOR = (1024, 1024)
_STATE_TO_CONFIDENCE = {NOT_TRACKED: 0, INFERRED: 1, TRACKED: 2}
#: The SDK joints a Kinect v2 does not have, drawn at the nearest one it has.
_NEAREST = {"CLAVICLE_LEFT": "SpineShoulder", "CLAVICLE_RIGHT": "SpineShoulder",
            "NOSE": "Head", "EYE_LEFT": "Head", "EAR_LEFT": "Head", "EYE_RIGHT": "Head",
            "EAR_RIGHT": "Head"}


def color_mode_for(width: int, height: int) -> str:
    """The color resolution (``720P`` ...) whose image is ``width`` x ``height``."""
    for mode, (_, _, size) in COLOR_MODES.items():
        if size == (width, height):
            return mode
    raise ValueError(f"no Azure Kinect color mode is {width}x{height} (modes: "
                     f"{', '.join(f'{m} {s[2][0]}x{s[2][1]}' for m, s in COLOR_MODES.items())})")


def _normalised(intr: CameraIntrinsics, mode) -> list[float]:
    """The 14 ``ModelParameters`` whose mode intrinsics are ``intr`` (inverse mapping)."""
    (bw, bh), (ox, oy), _ = mode
    d = list(intr.distortion) + [0.0] * (8 - len(intr.distortion))
    k1, k2, p1, p2, k3, k4, k5, k6 = d[:8]
    return [(intr.cx + 0.5 + ox) / bw, (intr.cy + 0.5 + oy) / bh, intr.fx / bw, intr.fy / bh,
            k1, k2, k3, k4, k5, k6, 0.0, 0.0, p2, p1]


def factory_calibration_json(color: CameraIntrinsics, depth: CameraIntrinsics, *,
                             color_mode: str, depth_mode: str,
                             depth_to_color_rotation: np.ndarray | None = None,
                             depth_to_color_translation_mm: np.ndarray | None = None) -> str:
    """A ``CalibrationInformation`` JSON whose cameras in these modes are ``color``/``depth``."""
    rotation = np.eye(3) if depth_to_color_rotation is None else depth_to_color_rotation
    t_mm = np.zeros(3) if depth_to_color_translation_mm is None else depth_to_color_translation_mm

    def camera(intr, mode, location, purpose, sensor, rot, t_m):
        return {"Intrinsics": {"ModelParameterCount": 14,
                               "ModelParameters": _normalised(intr, mode),
                               "ModelType": "CALIBRATION_LensDistortionModelBrownConrady"},
                "Location": location, "Purpose": purpose,
                "Rt": {"Rotation": [float(v) for v in np.ravel(rot)],
                       "Translation": [float(v) for v in t_m]},
                "SensorWidth": sensor[0], "SensorHeight": sensor[1]}

    return json.dumps({"CalibrationInformation": {"Cameras": [
        camera(depth, DEPTH_MODES[depth_mode], "CALIBRATION_CameraLocationD0",
               "CALIBRATION_CameraPurposeDepth", _DEPTH_SENSOR, np.eye(3), np.zeros(3)),
        camera(color, COLOR_MODES[color_mode], "CALIBRATION_CameraLocationPV0",
               "CALIBRATION_CameraPurposePhotoVideo", _COLOR_SENSOR, rotation, t_mm / 1e3),
    ], "Metadata": {"DeviceName": "tremor-phantom"}}})


def write_k4a_mkv(path: Path, *, color_frames: Iterable[tuple[float, np.ndarray]],
                  depth_frames: Iterable[tuple[float, np.ndarray]], color_mode: str,
                  depth_mode: str, calibration_json: str, start_offset_us: float,
                  fps: float = 30.0, jpeg_quality: int = 2) -> Path:
    """Write a k4arecorder-style MKV (COLOR MJPEG, DEPTH b16g, calibration attachment).

    Frame times are device µs; blocks are stamped ``time - start_offset_us``, rounded to
    the millisecond (FFmpeg's Matroska muxer keeps 1 ms time stamps; k4arecorder's
    files keep microseconds).
    ``jpeg_quality`` is FFmpeg's MJPEG ``qscale`` (2: near lossless).
    """
    import av

    time_base = Fraction(1, 1_000_000)
    # raw 16-bit video is stored as k4arecorder stores it: VFW mode, FOURCC b16g
    with av.open(str(path), "w", format="matroska", options={"allow_raw_vfw": "1"}) as out:
        out.metadata["title"] = "Azure Kinect"
        out.metadata["K4A_START_OFFSET_NS"] = str(int(round(start_offset_us * 1e3)))
        out.metadata["K4A_DEPTH_DELAY_NS"] = "0"
        color = out.add_stream("mjpeg", rate=Fraction(fps).limit_denominator(1000))
        _, _, (cw, ch) = COLOR_MODES[color_mode]
        color.width, color.height, color.pix_fmt = cw, ch, "yuvj422p"
        color.time_base = time_base
        color.codec_context.qscale = jpeg_quality  # type: ignore[assignment]
        color.metadata.update({"title": "COLOR", "K4A_COLOR_TRACK": "1",
                               "K4A_COLOR_MODE": f"MJPG_{color_mode}"})
        depth = out.add_stream("rawvideo", rate=Fraction(fps).limit_denominator(1000))
        _, _, (dw, dh) = DEPTH_MODES[depth_mode]
        depth.width, depth.height, depth.pix_fmt = dw, dh, "gray16be"
        depth.time_base = time_base
        depth.codec_context.codec_tag = "b16g"
        depth.metadata.update({"title": "DEPTH", "K4A_DEPTH_TRACK": "2",
                               "K4A_DEPTH_MODE": depth_mode})
        out.add_attachment("calibration.json", "application/octet-stream",
                           calibration_json.encode("utf-8"))
        for (t_us, bgr), (td_us, depth_mm) in zip(color_frames, depth_frames, strict=True):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(bgr), format="bgr24")
            frame.pts, frame.time_base = int(round(t_us - start_offset_us)), time_base
            for packet in color.encode(frame.reformat(format="yuvj422p")):
                out.mux(packet)
            dframe = av.VideoFrame.from_ndarray(depth_mm.astype(np.uint16), format="gray16be")
            dframe.pts, dframe.time_base = int(round(td_us - start_offset_us)), time_base
            for packet in depth.encode(dframe):
                out.mux(packet)
        for stream in (color, depth):
            for packet in stream.encode(None):
                out.mux(packet)
    return path


def write_k4abt_json(path: Path, times_us: np.ndarray, positions_mm: np.ndarray,
                     confidence: np.ndarray, body_id: int = 1) -> Path:
    """The offline processor's JSON: ``positions_mm`` frames x 32 x 3 (SDK frame),
    ``confidence`` frames x 32 (``k4abt_joint_confidence_level_t``)."""
    frames = [{"timestamp_usec": int(round(t)), "frame_id": i, "num_bodies": 1,
               "bodies": [{"body_id": body_id,
                           "joint_positions": positions_mm[i].round(3).tolist(),
                           "joint_orientations": [[1.0, 0.0, 0.0, 0.0]] * len(K4ABT_JOINTS),
                           "confidence_level": confidence[i].astype(int).tolist()}]}
              for i, t in enumerate(times_us)]
    path.write_text(json.dumps({"k4abt_sdk_version": "phantom", "joint_names": list(K4ABT_JOINTS),
                                "frames": frames}), encoding="utf-8")
    return path


def _sdk_skeleton(skeleton, t0_us: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kinect joints to the SDK's 32: times (device µs), positions (mm), confidence.

    An SDK joint the skeleton lacks (the SDK's own, or one the Kinect file left out) is
    written at the nearest joint it has, with confidence NONE (not tracked).
    """
    first = skeleton.joints.get("SpineBase") or next(iter(skeleton.joints.values()))
    times_us = first.times_s * 1e6 + t0_us
    positions = np.empty((times_us.size, len(K4ABT_JOINTS), 3))
    confidence = np.zeros((times_us.size, len(K4ABT_JOINTS)), dtype=int)
    for i, sdk in enumerate(K4ABT_JOINTS):
        own = skeleton.joints.get(KINECT_NAME[sdk])
        track = own or skeleton.joints.get(_NEAREST.get(sdk, "")) or first
        if track.times_s.size != times_us.size:
            raise ValueError(f"joint {track.name} has {track.times_s.size} body frames, "
                             f"{first.name} {times_us.size}: the SDK's JSON needs every joint "
                             "in every frame")
        positions[:, i] = track.position_m * np.array([-1000.0, -1000.0, 1000.0])
        if own is not None:
            confidence[:, i] = [_STATE_TO_CONFIDENCE[int(s)] for s in own.state]
    return times_us, positions, confidence


def write_azure_bundle(kinect_v2_bundle: Path, out_dir: Path, *,
                       depth_mode: str = "NFOV_UNBINNED") -> Path:
    """Write the ``azure_kinect`` layout of a Kinect v2 layout bundle into ``out_dir``.

    The color frames are mirrored back and re-encoded as MJPEG; the skeleton, the
    calibration, the accelerometer file and the manifest's other fields are kept.

    Raises
    ------
    ValueError
        The video's size is not an Azure Kinect color mode (e.g. 1280x720).
    """
    from app.analysis.io.bundle import load_session

    rec = load_session(Path(kinect_v2_bundle))
    color_mode = color_mode_for(rec.video.width, rec.video.height)
    c = rec.calibration.color
    color = CameraIntrinsics(c.width, c.height, c.fx, c.fy, cx=c.width - 1 - c.cx, cy=c.cy)
    _, _, (dw, dh) = DEPTH_MODES[depth_mode]
    depth_intr = CameraIntrinsics(dw, dh, fx=0.78 * dw, fy=0.78 * dw, cx=(dw - 1) / 2,
                                  cy=(dh - 1) / 2)
    out = Path(out_dir)
    (out / "azure").mkdir(parents=True, exist_ok=True)
    t0_us = float(rec.video.timestamps_us[0])
    wrist = rec.skeleton.joints[f"Wrist{rec.side}"].position_m[:, 2]
    plane = np.full((dh, dw), int(round(float(np.nanmedian(wrist)) * 1000)), dtype=np.uint16)
    cap = cv2.VideoCapture(str(rec.video.path))

    def frames():
        for t_us in rec.video.timestamps_us:
            ok, bgr = cap.read()
            if not ok:
                raise ValueError(f"{rec.video.path}: fewer frames than frames.csv")
            yield float(t_us), cv2.flip(bgr, 1)

    try:
        write_k4a_mkv(out / "azure" / "recording.mkv", color_frames=frames(),
                      depth_frames=((float(t), plane) for t in rec.video.timestamps_us),
                      color_mode=color_mode, depth_mode=depth_mode,
                      calibration_json=factory_calibration_json(
                          color, depth_intr, color_mode=color_mode, depth_mode=depth_mode),
                      start_offset_us=t0_us - 100_000.0, fps=rec.video.fps)
    finally:
        cap.release()
    times_us, positions, confidence = _sdk_skeleton(rec.skeleton, t0_us)
    write_k4abt_json(out / "azure" / "body.json", times_us, positions, confidence)
    manifest = json.loads((Path(kinect_v2_bundle) / "manifest.json").read_text())
    manifest.pop("kinect")
    manifest |= {"capture": "azure_kinect",
                 "azure_kinect": {"recording": "azure/recording.mkv", "body": "azure/body.json"}}
    if rec.manifest.accelerometer is not None:
        target = out / rec.manifest.accelerometer.file
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(kinect_v2_bundle) / rec.manifest.accelerometer.file, target)
    write_manifest_hashes(out, manifest)
    return out
