"""Write one phantom session: a complete bundle and its ``truth.json``."""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.analysis.io.bundle_writer import ArchiveFormat, pack_bundle, write_manifest_hashes
from app.analysis.io.calibration import (
    NOMINAL_DEPTH_TO_COLOR,
    IntrinsicsModel,
    camera_to_color_px,
)
from app.analysis.phantom._accel import (
    ROLL_FREQ_HZ,
    SENSOR_ALONG_M,
    SENSOR_OFF_M,
    SimulatedGyro,
    simulate_accel,
    write_accel_csv,
)
from app.analysis.phantom._depth import (
    EDGE_DROPOUT,
    EDGE_JUMP_MM,
    NOISE_MM_AT_2M,
    WALL_BEHIND_M,
    DepthRenderer,
    write_depth_png,
)
from app.analysis.phantom._geometry import (
    HAND_TIP_M,
    ArmGeometry,
    body_joints_m,
    make_arm,
    scaled_intrinsics,
)
from app.analysis.phantom._motion import (
    ModulatedTone,
    WristMotion,
    drift_term,
    modulated_tremor_term,
    shake_term,
    still_arm_term,
    tremor_term,
)
from app.analysis.phantom._params import (
    FOREARM_LENGTH_M,
    HAND_LENGTH_M,
    REF_FX_PX,
    SimulationParams,
)
from app.analysis.phantom._render import ArmRenderer, exposure_offsets_s, exposure_response
from app.analysis.phantom._skeleton import (
    TOUCHING_INFERRED_FRACTION,
    SimulatedSkeleton,
    add_depth_pixel_jitter,
    body_frame_times_us,
    in_depth_frame,
    jitter_std_m,
    passer_by,
    simulate_skeleton,
    write_body_long,
    write_body_wide,
)
from app.analysis.phantom._video import H264_PRESET, VideoSink
from app.analysis.recording import CameraIntrinsics, Extrinsics

Progress = Callable[[str, float], None]

BUNDLE_DIR = "bundle"
TRUTH_FILE = "truth.json"
VIDEO_PATH = "kinect/color"
FRAMES_PATH = "kinect/frames.csv"
BODY_PATH = "kinect/body.csv"
CALIBRATION_PATH = "kinect/calibration.json"
ACCEL_PATH = "accel/recording.csv"
DEPTH_DIR = "kinect/depth"
_SAME_ORIGIN = Extrinsics(rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                          translation_m=(0.0, 0.0, 0.0))

# Depth intrinsics of RECORDING_FORMAT.md's example (not used by the phantom's images).
_DEPTH_INTRINSICS = {"width": 512, "height": 424, "fx": 365.46, "fy": 365.46, "cx": 257.0,
                     "cy": 207.0, "distortion": [0.09, -0.27, 0, 0, 0.10]}


@dataclass(frozen=True)
class SimulationResult:
    """Where the phantom went, and how fast it was made."""

    out_dir: Path
    bundle_dir: Path
    truth_path: Path
    manifest: dict
    truth: dict
    n_frames: int
    render_fps: float = field(metadata={"unit": "frames per second of rendering alone"})
    total_fps: float = field(metadata={"unit": "frames per second including encoding and files"})
    archive_path: Path | None = None
    depth_ms_per_frame: float | None = field(
        default=None, metadata={"unit": "ms to render one depth frame (None: no depth frames)"})

    @property
    def video_path(self) -> Path:
        return self.bundle_dir / self.manifest["kinect"]["video"]


def _streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent random streams per component (adding one never shifts the others)."""
    names = ("geometry", "motion", "frames", "render", "noise", "skeleton", "accel", "passer_by",
             "jitter", "gyro", "marker", "depth")
    seqs = np.random.SeedSequence(seed).spawn(len(names))
    return {n: np.random.default_rng(s) for n, s in zip(names, seqs, strict=True)}


def build_motion(params: SimulationParams, rng: np.random.Generator) -> WristMotion:
    amplitude_m = 0.5 * params.peak_to_peak_mm * 1e-3
    if params.tremor_modulated:
        rng.uniform(0, 2 * np.pi, 2)  # tremor_term's phases: the later draws stay as they were
        terms = [modulated_tremor_term(params.freq_hz, amplitude_m, params.harmonic,
                                       params.tremor_onset_s, params.tremor_fm_depth_hz,
                                       params.tremor_fm_period_s, params.tremor_am_ratio,
                                       params.tremor_am_period_s, rng)]
    else:
        terms = [tremor_term(params.freq_hz, amplitude_m, params.harmonic,
                             params.tremor_onset_s, rng)]
    if params.drift_mm > 0:
        terms.append(drift_term(params.drift_mm * 1e-3, rng))
    shake = shake_term(params.shake_start_s, params.shake_s, params.shake_range_mm * 1e-3, rng)
    if shake is not None:
        terms.append(shake)
    still = still_arm_term(params.micro_motion_mm, params.sway_mm, _still_rng(params))
    if still is not None:
        terms.append(still)
    return WristMotion(tuple(terms), FOREARM_LENGTH_M)


def _still_rng(params: SimulationParams) -> np.random.Generator:
    """The still arm's own stream (drawing it from the motion stream would shift the
    other terms of every session that has it)."""
    return np.random.default_rng(np.random.SeedSequence([params.seed, 0x57177]))


@dataclass
class Scene:
    """Everything random about a phantom except the per-frame noise and the files."""

    rng: dict[str, np.random.Generator]
    intr: CameraIntrinsics
    arm: ArmGeometry
    motion: WristMotion
    renderer: ArmRenderer


def build_scene(params: SimulationParams) -> Scene:
    """The phantom's geometry, motion and renderer, exactly as :func:`simulate_bundle`
    builds them for ``params.seed`` (tests use it for noise-free reference frames)."""
    rng = _streams(params.seed)
    intr = scaled_intrinsics(params.width, params.height)
    arm = make_arm(params, rng["geometry"])
    motion = build_motion(params, rng["motion"])
    renderer = ArmRenderer(params, intr, arm, rng["render"], rng["marker"])
    return Scene(rng=rng, intr=intr, arm=arm, motion=motion, renderer=renderer)


def hand_travel_px(params: SimulationParams, arm: ArmGeometry, intr: CameraIntrinsics,
                   motion: WristMotion, t_s: np.ndarray) -> np.ndarray:
    """How far the hand tip (the arm's farthest point from the elbow) travels in the image
    during each frame's exposure, px: it sets the sub-frames of the motion blur."""
    if params.exposure_s <= 0:
        return np.zeros(t_s.size)
    tau = np.linspace(-0.5, 0.5, 17) * params.exposure_s
    theta = motion.angle_rad((t_s[:, None] + tau[None, :]).ravel())[0].reshape(t_s.size, -1)
    return np.ptp(theta, axis=1) * HAND_TIP_M * intr.fx / float(arm.elbow_m[2])


def color_timestamps_us(params: SimulationParams, rng: np.random.Generator) -> np.ndarray:
    """Device RelativeTime of each color frame: nominal rate, 40 us jitter, random origin;
    every other frame missing after ``low_light_after_s`` (15 fps), and single frames
    missing at random with ``dropped_frame_fraction``. The first frame is always kept."""
    n = int(round(params.seconds * params.fps))
    t0 = int(rng.integers(50_000_000, 900_000_000))
    jitter = rng.normal(0.0, 40.0, n)
    jitter[0] = 0.0
    ts = t0 + np.round(np.arange(n) * 1e6 / params.fps + jitter).astype(np.int64)
    keep = np.ones(n, bool)
    if params.low_light_after_s is not None:
        k0 = int(np.ceil(params.low_light_after_s * params.fps))
        if k0 < n:
            keep[k0:] = (np.arange(n - k0) % 2) == 0
    if params.dropped_frame_fraction > 0:
        keep &= rng.random(n) >= params.dropped_frame_fraction
    keep[0] = True
    ts = ts[keep]
    if np.any(np.diff(ts) <= 0):  # pragma: no cover - jitter is far below a frame
        raise RuntimeError("non-increasing frame timestamps")
    return ts


def _manifest(params: SimulationParams, video_rel: str) -> dict:
    m = {
        "format": "tremor-session",
        "format_version": 1,
        "patient": {"external_id": params.patient_external_id},
        "acquired_at": params.acquired_at.isoformat().replace("+00:00", "Z"),
        "station_id": params.station_id,
        "limb": params.limb,
        "pose": params.pose,
        "clothing": params.clothing,
        "kinect": {"video": video_rel, "frames": FRAMES_PATH, "body": BODY_PATH,
                   "body_format": params.body_format, "body_id": None,
                   "calibration": CALIBRATION_PATH,
                   "depth": DEPTH_DIR if params.depth_frames else None},
        "accelerometer": None,
        "files": {},
    }
    if params.accelerometer:
        part: dict[str, object] = {
            "file": ACCEL_PATH, "format": "csv", "channel": None, "units": "g",
            "time_unit": "s", "device": "phantom (simulated Slam Stick X)",
            "placement": "dorsal forearm near wrist"}
        if params.gyroscope:
            part.update(gyroscope_units="rad/s",
                        device="phantom (simulated wrist IMU with gyroscope)")
        m["accelerometer"] = part
    if params.marker:
        m["marker"] = {"color": "green"}
    if params.state_exposure and params.exposure_s > 0:
        m["color_exposure_us"] = round(params.exposure_s * 1e6, 1)
    return m


def _gyro(params: SimulationParams) -> SimulatedGyro | None:
    if not params.gyroscope:
        return None
    return SimulatedGyro(bias_rad_s=params.gyro_bias_rad_s, noise_rad_s=params.gyro_noise_rad_s,
                         roll_deg=params.posture_roll_deg, roll_freq_hz=ROLL_FREQ_HZ)


def _marker_truth(renderer: ArmRenderer, motion: WristMotion, t_s: np.ndarray) -> dict | None:
    """The marker's placement on the forearm and its centre's image track."""
    mk = renderer.marker
    if mk is None:
        return None
    centre_px = renderer.marker_centre_px(motion.angle_rad(t_s)[0])
    return {"color": "green", "size_mm": mk.size_m * 1e3, "along_m": mk.along_m,
            "off_axis_m": mk.off_m, "angle_deg": float(np.rad2deg(mk.angle_rad)),
            "along_fraction": mk.along_m / FOREARM_LENGTH_M,
            "thumb_occluder": renderer.params.pose == "limb_touching",
            "centre_px": [_round_list(p, 4) for p in centre_px]}


def _modulation_truth(motion: WristMotion, t_s: np.ndarray) -> dict | None:
    """The tremor's frequency and amplitude wander (None for a steady tremor): its
    parameters and the instantaneous frequency and peak-to-peak at the color frames."""
    tone = next(t.sines for t in motion.terms if t.name == "tremor")
    if not isinstance(tone, ModulatedTone):
        return None
    return {"fm_depth_hz": tone.fm_depth_hz, "fm_period_s": tone.fm.period_s,
            "am_ratio": float(np.exp(2.0 * tone.am_log_half)), "am_period_s": tone.am.period_s,
            "peak_to_peak_definition": "peak_to_peak_mm is the geometric mean of the "
                                       "envelope's extremes; frames.* give it over time",
            "frames": {"frequency_hz": _round_list(tone.instantaneous_frequency_hz(t_s), 4),
                       "peak_to_peak_mm": _round_list(2e3 * tone.envelope_m(t_s), 4)}}


def _round_list(a: np.ndarray, digits: int) -> list:
    return [round(float(v), digits) for v in np.asarray(a).ravel()]


def simulate_bundle(out_dir: Path, params: SimulationParams | None = None,
                    progress: Progress | None = None, *,
                    archive: ArchiveFormat | None = None) -> SimulationResult:
    """Simulate one session: ``out_dir/bundle/`` (a valid bundle) and ``out_dir/truth.json``.

    Parameters
    ----------
    out_dir : created if needed; ``out_dir/bundle`` must not exist or be empty.
    params : the phantom; default :class:`SimulationParams` ().
    progress : ``progress("render", fraction)`` while frames are rendered.
    archive : also pack the bundle as ``out_dir/bundle.<fmt>``.

    Returns
    -------
    :class:`SimulationResult` with the manifest, the truth document and the speeds.
    """
    params = params or SimulationParams()
    out_dir = Path(out_dir)
    bundle = out_dir / BUNDLE_DIR
    if bundle.exists() and any(bundle.iterdir()):
        raise FileExistsError(f"{bundle} already holds files; choose an empty output folder")
    (bundle / "kinect").mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    scene = build_scene(params)
    rng, intr, arm, motion = scene.rng, scene.intr, scene.arm, scene.motion
    renderer = scene.renderer
    ts_us = color_timestamps_us(params, rng["frames"])
    t_s = (ts_us - ts_us[0]) * 1e-6
    n = ts_us.size

    # --- calibration and frames
    depth_to_color = NOMINAL_DEPTH_TO_COLOR if params.depth_frames else _SAME_ORIGIN
    calib = {"color": {"width": intr.width, "height": intr.height, "fx": round(intr.fx, 6),
                       "fy": round(intr.fy, 6), "cx": round(intr.cx, 6), "cy": round(intr.cy, 6),
                       "distortion": [0, 0, 0, 0, 0]},
             "depth": _DEPTH_INTRINSICS,
             # without depth frames the phantom's depth sensor and color camera coincide;
             # with them the depth camera sits the Kinect v2's 52 mm beside the color one
             "depth_to_color": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                "translation_m": list(depth_to_color.translation_m)}}
    (bundle / CALIBRATION_PATH).write_text(json.dumps(calib, indent=2) + "\n", encoding="utf-8")
    (bundle / FRAMES_PATH).write_text(
        "frame,timestamp_us\n" + "".join(f"{i},{t}\n" for i, t in enumerate(ts_us)),
        encoding="utf-8")

    # --- video
    video_rel = VIDEO_PATH + params.video_suffix
    noise_rng = rng["noise"]
    travel_px = hand_travel_px(params, arm, intr, motion, t_s)
    render_s = 0.0
    step = max(1, n // 100)
    with VideoSink(bundle / video_rel, params.codec, intr.width, intr.height, params.fps,
                   restart_markers=params.mjpeg_restart_markers, crf=params.h264_crf,
                   mp4v_qscale=params.mp4v_qscale, chroma=params.chroma_sampling,
                   mjpeg_quality=params.mjpeg_quality) as sink:
        for i in range(n):
            r0 = time.perf_counter()
            offsets = exposure_offsets_s(params.exposure_s, travel_px[i], params.blur_subframes)
            theta = motion.angle_rad(t_s[i] + offsets)[0]
            frame = renderer.frame(theta, noise_rng)
            render_s += time.perf_counter() - r0
            sink.write(frame)
            if progress is not None and (i % step == 0 or i == n - 1):
                progress("render", (i + 1) / n)

    # --- skeleton
    body_us = body_frame_times_us(int(ts_us[0]), params.seconds, rng["skeleton"])
    body_t_s = (body_us - ts_us[0]) * 1e-6
    body_theta = motion.angle_rad(body_t_s - params.skeleton_lag_s)[0]  # tracking latency
    truth_joints = body_joints_m(arm, params.side, body_theta)
    touching = params.pose == "limb_touching"
    inferred = (max(params.inferred_fraction, TOUCHING_INFERRED_FRACTION) if touching
                else params.inferred_fraction)
    sk = simulate_skeleton(body_us, truth_joints, params.side, params.joint_noise_mm,
                           params.joint_noise_tau_s, inferred, rng["skeleton"])
    if params.skeleton_noise == "depth_pixel":
        sk = add_depth_pixel_jitter(sk, params.side, rng["jitter"], touching=touching)
    others: tuple[SimulatedSkeleton, ...] = ()
    if params.passer_by_s > 0:
        others = (passer_by(body_us, sk, arm.elbow_m, params.passer_by_s, rng["passer_by"]),)
    sk_file = in_depth_frame(sk, depth_to_color)
    others = tuple(in_depth_frame(o, depth_to_color) for o in others)
    if params.body_format == "long":
        write_body_long(bundle / BODY_PATH, sk_file, intr, others, depth_to_color)
    else:
        write_body_wide(bundle / BODY_PATH, sk_file)

    # --- depth frames
    depth_s = 0.0
    if params.depth_frames:
        (bundle / DEPTH_DIR).mkdir(parents=True, exist_ok=True)
        depth_intr = IntrinsicsModel.model_validate(_DEPTH_INTRINSICS).to_intrinsics()
        depth_renderer = DepthRenderer(arm, params.side, params.clothing, depth_intr,
                                       depth_to_color)
        thetas = motion.angle_rad(t_s)[0]
        for i in range(n):
            d0 = time.perf_counter()
            img = depth_renderer.frame_mm(float(thetas[i]), rng["depth"])
            depth_s += time.perf_counter() - d0
            write_depth_png(bundle / DEPTH_DIR / f"{i}.png", img)

    # --- accelerometer
    accel_truth = None
    if params.accelerometer:
        (bundle / "accel").mkdir(exist_ok=True)
        acc = simulate_accel(motion, arm, duration_s=params.seconds, rate_hz=params.accel_rate_hz,
                             offset_s=params.accel_offset_s, drift_ppm=params.accel_drift_ppm,
                             bias_g=params.accel_bias_g, noise_g=params.accel_noise_g,
                             rng=rng["accel"], gyro=_gyro(params), gyro_rng=rng["gyro"],
                             bias_drift_g_per_min=params.accel_bias_drift_g_per_min)
        write_accel_csv(bundle / ACCEL_PATH, acc)
        accel_truth = {
            "offset_s": params.accel_offset_s, "drift_ppm": params.accel_drift_ppm,
            "rate_hz": params.accel_rate_hz, "n_samples": int(acc.times_s.size),
            "first_sample_s": float(acc.times_s[0]),
            "clock": "t_acc = offset_s + t_kinect * (1 + drift_ppm * 1e-6)",
            "bias_g": _round_list(acc.bias_g, 6), "noise_g": params.accel_noise_g,
            "bias_drift_g_per_min": params.accel_bias_drift_g_per_min,
            "orientation_in_forearm_frame": [_round_list(row, 9) for row in acc.orientation],
            "position_along_forearm_m": SENSOR_ALONG_M, "position_off_axis_m": SENSOR_OFF_M,
            "perpendicular_amplitude_ratio": SENSOR_ALONG_M / FOREARM_LENGTH_M,
            "total_amplitude_ratio": float(np.hypot(SENSOR_ALONG_M, SENSOR_OFF_M)
                                           / FOREARM_LENGTH_M),
            "gyroscope": None if acc.gyro_bias_rad_s is None else {
                "bias_rad_s": _round_list(acc.gyro_bias_rad_s, 6),
                "noise_rad_s": params.gyro_noise_rad_s,
                "posture_roll_deg": params.posture_roll_deg,
                "posture_roll_freq_hz": ROLL_FREQ_HZ},
        }

    manifest = write_manifest_hashes(bundle, _manifest(params, video_rel))

    # --- truth
    wrist_m = arm.point_m(motion.angle_rad(t_s)[0], FOREARM_LENGTH_M)
    wrist_px = camera_to_color_px(wrist_m, intr)
    d_mm = motion.displacement_m(t_s) * 1e3
    shake = None
    if params.shake_s > 0 and params.shake_range_mm > 0:
        in_shake = (t_s >= params.shake_start_s) & (t_s <= params.shake_start_s + params.shake_s)
        shake = {"start_s": params.shake_start_s, "end_s": params.shake_start_s + params.shake_s,
                 "range_5_95_mm": params.shake_range_mm, "band_hz": [2.0, 8.0],
                 "excursion_mm": float(np.ptp(d_mm[in_shake])) if in_shake.any() else None,
                 "peak_acceleration_g": float(np.abs(motion.displacement_m(
                     np.linspace(params.shake_start_s, params.shake_start_s + params.shake_s, 4000),
                     2)).max() / 9.80665)}
    truth = {
        "kind": "tremor-phantom",
        "tremor_modulation": _modulation_truth(motion, t_s),
        "frequency_hz": params.freq_hz,
        "peak_to_peak_mm": params.peak_to_peak_mm,
        "peak_to_peak_definition": "peak-to-peak excursion (twice the peak amplitude) of the "
                                   "fundamental of the wrist displacement perpendicular to "
                                   "the forearm (in the image plane)",
        "harmonic_ratio": params.harmonic,
        "drift_mm": params.drift_mm,
        "tremor_onset_s": params.tremor_onset_s,
        "distance_m": float(arm.elbow_m[2]),
        "side": params.side,
        "clothing": params.clothing,
        "codec": params.codec,
        "pose": params.pose,
        "video_encoder": ({"h264": f"libx264 crf {params.h264_crf} preset {H264_PRESET} "
                                   f"{params.chroma_sampling}",
                           "ffv1": f"ffv1 lossless {params.chroma_sampling}",
                           "mjpg": f"MJPEG (libjpeg) quality {params.mjpeg_quality} "
                                   f"{params.chroma_sampling} in AVI"
                                   + (", a restart interval per MCU row"
                                      if params.mjpeg_restart_markers else ""),
                           "mp4v": ("OpenCV mp4v default quality" if params.mp4v_qscale is None
                                    else f"FFmpeg mpeg4 qscale {params.mp4v_qscale} yuv420p")
                           }[params.codec]),
        "exposure_s": params.exposure_s,
        "camera": {
            "exposure_s": params.exposure_s,
            "exposure_response": float(exposure_response(params.freq_hz, params.exposure_s)),
            "exposure_response_definition": "sin(pi f T) / (pi f T): the share of the "
                                            "tremor's instantaneous amplitude that a frame "
                                            "integrating over the exposure T shows",
            "defocus_px": params.defocus_px, "read_noise_dn": params.read_noise_dn,
            "shot_noise_gain": params.shot_noise_gain,
            "texture_contrast": params.texture_contrast,
            "chroma": params.chroma_sampling},
        "intrinsics": calib["color"],
        "px_per_mm_at_elbow": intr.fx / (arm.elbow_m[2] * 1e3),
        "forearm": {"length_m": FOREARM_LENGTH_M, "hand_length_m": HAND_LENGTH_M,
                    "tilt_deg": arm.tilt_deg, "elbow_m": _round_list(arm.elbow_m, 6),
                    "direction": _round_list(arm.direction, 9),
                    "perpendicular": _round_list(arm.perpendicular, 9),
                    "elbow_px": _round_list(camera_to_color_px(arm.elbow_m[None], intr)[0], 4)},
        "shake": shake,
        "accelerometer": accel_truth,
        "marker": _marker_truth(renderer, motion, t_s),
        "depth_frames": None if not params.depth_frames else {
            "folder": DEPTH_DIR, "depth_to_color_translation_m": list(
                depth_to_color.translation_m),
            "noise_mm_at_2m": NOISE_MM_AT_2M, "noise_growth": "std proportional to depth^2",
            "edge_jump_mm": EDGE_JUMP_MM, "edge_dropout": EDGE_DROPOUT,
            "wall_behind_elbow_m": WALL_BEHIND_M,
            "frames": "kinect/depth/<color frame>.png at the color frame's time; truth "
                      "positions are in the color camera's frame, body.csv's in the depth "
                      "camera's"},
        "skeleton": {"body_id": str(sk.body_id), "noise_mm": params.joint_noise_mm,
                     "noise_model": params.skeleton_noise,
                     "wrist_jitter_mm": (float(1e3 * np.median(jitter_std_m(
                         truth_joints[f"Wrist{params.joint_side}"][:, 2],
                         f"Wrist{params.joint_side}", touching)))
                         if params.skeleton_noise == "depth_pixel" else 0.0),
                     "noise_tau_s": params.joint_noise_tau_s, "lag_s": params.skeleton_lag_s,
                     "inferred_fraction": sk.inferred_fraction[f"Wrist{params.joint_side}"],
                     "first_body_frame_s": float(body_t_s[0]), "n_body_frames": int(body_us.size)},
        "frames": {
            "n": int(n),
            "time_s": _round_list(t_s, 6),
            "wrist_perp_mm": _round_list(d_mm, 5),
            "tremor_mm": _round_list(motion.displacement_m(t_s, only="tremor") * 1e3, 5),
            "wrist_px": [_round_list(p, 4) for p in wrist_px],
        },
        "params": json.loads(params.model_dump_json()),
        "reference_fx_px": REF_FX_PX,
    }
    truth_path = out_dir / TRUTH_FILE
    truth_path.write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")

    archive_path = None
    if archive is not None:
        archive_path = pack_bundle(bundle, out_dir / f"{BUNDLE_DIR}.{archive}", archive)
    total_s = time.perf_counter() - t_start
    return SimulationResult(out_dir=out_dir, bundle_dir=bundle, truth_path=truth_path,
                            manifest=manifest, truth=truth, n_frames=int(n),
                            render_fps=n / render_s if render_s > 0 else float("inf"),
                            total_fps=n / total_s, archive_path=archive_path,
                            depth_ms_per_frame=(1e3 * depth_s / n) if params.depth_frames
                            else None)
