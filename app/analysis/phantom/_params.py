"""Parameters of a phantom session, validated with explicit bounds."""
from __future__ import annotations

from datetime import UTC, datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.analysis.io.defaults import DEFAULT_STATION_ID

Codec = Literal["mjpg", "mp4v", "ffv1", "h264"]
Pose = Literal["outstretched", "vertical", "limb_touching"]
Clothing = Literal["t-shirt", "sleeve", "jacket"]
SkeletonNoiseModel = Literal["depth_pixel", "ar1"]
Chroma = Literal["4:4:4", "4:2:2", "4:2:0"]

# Reference color intrinsics of RECORDING_FORMAT.md (Kinect v2, 1920 x 1080).
REF_WIDTH_PX, REF_HEIGHT_PX = 1920, 1080
REF_FX_PX = REF_FY_PX = 1081.37
REF_CX_PX, REF_CY_PX = 959.5, 539.5

# Anatomy (metres): elbow to wrist, wrist to hand tip, shoulder to elbow.
FOREARM_LENGTH_M = 0.26
HAND_LENGTH_M = 0.18
UPPER_ARM_LENGTH_M = 0.29

# Body tracking latency of the simulated skeleton (default two 30 Hz frames). A body
# frame is computed from a depth frame and its joints are filtered over time, so the
# skeleton lags the color frame of the same timestamp; where a recorder stamps body
# frames on arrival, the tracker's processing time adds to it. Magnitudes reported for
# the devices: the Azure Kinect Body Tracking SDK needs about 28 ms per frame on its
# minimum hardware (microsoft/Azure-Kinect-Sensor-SDK issue #816, maintainer's
# measurement), and end-to-end body-tracking latencies of about 0.12 s (Kinect v2, half
# of it for its color and depth data, so ~60 ms of it is the tracker) and 0.25 s (Azure
# Kinect) were measured with a camera filming the screen (issue #514). So 30-250 ms
# spans the trackers; the phantom's default, two frames (67 ms), sits in it, and the
# benchmarks run 0, 67, 150 and 250 ms (bench/alignment.py).
SKELETON_LAG_S = 2 / 30
MAX_SKELETON_LAG_S = 0.5

# Non-stationary tremor (SimulationParams.tremor_fm_* / tremor_am_*). Real tremor is not
# a steady tone: its instantaneous frequency wanders by several tenths of a hertz within
# a recording (O'Suilleabhain & Matsumoto, Brain 1998, 121:2127, time-frequency analysis
# of PD, ET and psychogenic tremor; Gresty & Buckwell, JNNP 1990, 53:976, on the
# sidebands that frequency and amplitude fluctuation put in a tremor's spectrum) and its
# amplitude changes by a factor of about two over tens of seconds (Malling et al.,
# J NeuroEng Rehabil 2019, 16:61: Parkinsonian rest-tremor intensity rose by 65 % from
# the first to the third 10 s of a 30 s hold). The modulation-on values the benchmarks
# use: +-0.5 Hz over a 20 s period, an amplitude ratio of 2 over 15 s.
TREMOR_FM_DEPTH_HZ = 0.5
TREMOR_FM_PERIOD_S = 20.0
TREMOR_AM_RATIO = 2.0
TREMOR_AM_PERIOD_S = 15.0

VIDEO_SUFFIX = {"mjpg": ".avi", "mp4v": ".mp4", "ffv1": ".mkv", "h264": ".mp4"}


class SimulationParams(BaseModel):
    """Everything that defines one phantom session (all lengths in the field names' units).

    The wrist of the ``side`` forearm oscillates perpendicular to the forearm, in the
    image plane, with peak-to-peak excursion ``peak_to_peak_mm`` at ``freq_hz``: the forearm and
    hand rotate rigidly about the elbow, which sits ``distance_m`` in front of the camera.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    freq_hz: float = Field(5.0, ge=1.0, le=12.0, description="tremor frequency")
    peak_to_peak_mm: float = Field(
        default=6.0, ge=0.0, le=120.0,
        description="peak-to-peak wrist excursion of the fundamental (twice its peak "
                    "amplitude), perpendicular to the forearm: the report's peak_to_peak_mm")
    harmonic_ratio: float | None = Field(
        None, ge=0.0, le=0.5,
        description="2nd harmonic amplitude relative to the fundamental; None: 0.1 when the "
                    "harmonic is below 0.9 x the video Nyquist frequency, else 0")
    tremor_fm_depth_hz: float = Field(
        0.0, ge=0.0, le=2.0,
        description="peak deviation of the tremor's instantaneous frequency from freq_hz "
                    "(a slow wander; 0: a steady frequency); real tremor wanders by several "
                    f"tenths of a hertz ({TREMOR_FM_DEPTH_HZ:g} Hz in the benchmarks)")
    tremor_fm_period_s: float = Field(
        TREMOR_FM_PERIOD_S, ge=2.0, le=600.0,
        description="period of the frequency wander's slower component (a second one runs "
                    "1.618 times faster)")
    tremor_am_ratio: float = Field(
        1.0, ge=1.0, le=4.0,
        description="largest over smallest tremor amplitude of a slow wander (1: a steady "
                    "amplitude; peak_to_peak_mm is then the geometric mean of the extremes); "
                    f"real tremor changes by about {TREMOR_AM_RATIO:g} over tens of seconds")
    tremor_am_period_s: float = Field(
        TREMOR_AM_PERIOD_S, ge=2.0, le=600.0,
        description="period of the amplitude wander's slower component")
    drift_mm: float = Field(0.5, ge=0.0, le=20.0,
                            description="peak of a slow (0.05-0.2 Hz) postural drift of the wrist")
    micro_motion_mm: float = Field(
        0.0, ge=0.0, le=1.0,
        description="RMS of a still arm's physiological micro-motion (broadband 1-12 Hz "
                    "jitter, no tone; about 0.01 mm at the wrist)")
    sway_mm: float = Field(0.0, ge=0.0, le=10.0,
                           description="peak of a still arm's 0.2-1.5 Hz postural sway "
                                       "(about 1 mm)")
    distance_m: float = Field(3.0, ge=2.0, le=4.5, description="elbow depth from the camera")
    seconds: float = Field(20.0, ge=2.0, le=600.0, description="video duration")
    side: Literal["right", "left"] = "right"
    clothing: Clothing = Field(
        "t-shirt", description="t-shirt (bare textured forearm), sleeve (woven shirt sleeve to "
                               "the wrist), jacket (thick plain fabric to the wrist, on the "
                               "body too)")
    pose: Pose = Field(
        "outstretched", description="outstretched (upper arm held out, forearm near "
                                    "horizontal), vertical (arm raised, forearm pointing up), "
                                    "limb_touching (forearm across the front of the torso, "
                                    "touching it)")
    codec: Codec = Field(
        "mjpg", description="mjpg (default: faithful to sub-pixel motion), h264 (CRF 18, "
                            "realistic, erases weak sub-pixel motion), ffv1 (lossless), mp4v")
    h264_crf: int = Field(18, ge=0, le=51,
                          description="h264: libx264 constant rate factor (lower: better)")
    mp4v_qscale: int | None = Field(
        None, ge=2, le=31, description="mp4v: FFmpeg MPEG-4 part 2 at this fixed quantiser "
                                       "(2 best); None: OpenCV's writer at its default quality")
    mjpeg_restart_markers: bool = Field(
        True, description="mjpg: one JPEG restart interval per MCU row (as the Azure Kinect's "
                          "MJPEG has restarts), which lets the ROI decode skip the rows above")
    seed: int = Field(0, ge=0, le=2**63 - 1)
    width: int = Field(REF_WIDTH_PX, ge=64, le=3840)
    height: int = Field(REF_HEIGHT_PX, ge=36, le=2160)
    fps: float = Field(30.0, ge=5.0, le=60.0)
    low_light_after_s: float | None = Field(
        None, ge=0.0, description="from here on the camera delivers every other frame "
                                  "(the Kinect v2 drops to 15 fps in low light)")
    dropped_frame_fraction: float = Field(0.0, ge=0.0, le=0.2,
                                          description="single frames missing at random")
    # --- camera: optics, exposure, sensor and texture (the render's degradations; each
    # magnitude and where it comes from is in docs/benchmarks.md, "POFF amplitude on
    # degraded video")
    exposure_s: float = Field(
        0.010, ge=0.0, le=0.07,
        description="shutter time: every frame integrates the moving arm over it (motion "
                    "blur). The Kinect v2's auto-exposure is about 10 ms in a lit room and "
                    "grows to 1/30 s in low light (then 1/15 s at 15 fps)")
    state_exposure: bool = Field(
        True, description="write exposure_s into the manifest (color_exposure_us), as a "
                          "Kinect v2 station reads it from the SDK; False: a recording "
                          "that does not say how long its frames were exposed")
    blur_subframes: int | None = Field(
        3, ge=1, le=64,
        description="sub-frame renders averaged over the exposure (midpoint rule); None: "
                    "as many as keep the hand tip within 0.25 px between sub-frames (at "
                    "least 3, at most 64: what a long exposure of a large motion needs, "
                    "at up to 20 times the render time)")
    supersample: int = Field(2, ge=1, le=4,
                             description="sprite rendering scale before area down-sampling")
    defocus_px: float = Field(
        0.0, ge=0.0, le=12.0,
        description="diameter of the defocus disk (point spread function) in image pixels at "
                    "the arm's distance, applied to the whole scene before the sensor noise; "
                    "a thin lens gives fx * aperture * |1/focus - 1/distance| "
                    "(see _render.defocus_diameter_px)")
    read_noise_dn: float = Field(1.5, ge=0.0, le=20.0,
                                 description="Gaussian sensor read noise, 8-bit DN")
    shot_noise_gain: float = Field(
        0.02, ge=0.0, le=1.0,
        description="shot noise variance per DN of signal: the sensor's DN per electron "
                    "(0.02: 12750 electrons at full scale, a lit room; 0.16: 1600, low light "
                    "at raised analogue gain)")
    texture_contrast: float = Field(
        1.0, ge=0.0, le=1.5,
        description="scale of the arm's (skin or cloth) texture modulation about its mean: "
                    "1 the phantom's texture, 0.5 half its contrast, 0 a plain surface with "
                    "only the cylinder's shading")
    chroma: Chroma | None = Field(
        None, description="chroma subsampling of the coded video: 4:4:4, 4:2:2 (the Kinect "
                          "v2's YUY2) or 4:2:0; None: the codec's usual one (4:2:0 for "
                          "mjpg, h264 and mp4v, 4:4:4 RGB for ffv1)")
    mjpeg_quality: int = Field(95, ge=10, le=100, description="mjpg: JPEG quality (libjpeg scale)")
    accelerometer: bool = True
    marker: bool = Field(False, description="a green marker taped on the dorsal forearm near "
                                            "the wrist (manifest 'marker')")
    marker_size_mm: float = Field(35.0, ge=20.0, le=50.0,
                                  description="side of the marker's (rounded) square")
    depth_frames: bool = Field(False, description="write kinect/depth/<frame>.png, one "
                                                  "depth frame per color frame (manifest "
                                                  "kinect.depth)")
    accel_rate_hz: float = Field(200.0, ge=50.0, le=5000.0)
    accel_offset_s: float = Field(2.37, ge=0.0, le=60.0,
                                  description="accelerometer-clock time of the first color frame")
    accel_drift_ppm: float = Field(40.0, ge=-500.0, le=500.0)
    accel_bias_g: float = Field(0.02, ge=0.0, le=0.5,
                                description="std of the per-axis constant bias")
    accel_noise_g: float = Field(0.005, ge=0.0, le=0.5, description="white noise rms per axis")
    gyroscope: bool = Field(True, description="the wrist IMU also records its angular rate")
    gyro_bias_rad_s: float = Field(0.01, ge=0.0, le=0.5,
                                   description="std of the gyroscope's per-axis constant bias")
    gyro_noise_rad_s: float = Field(0.002, ge=0.0, le=0.5,
                                    description="gyroscope white noise rms per axis")
    posture_roll_deg: float = Field(
        0.0, ge=0.0, le=60.0,
        description="peak of a slow (0.1 Hz) roll of the forearm about its long axis, which "
                    "turns the IMU (and gravity in its frame) without moving the wrist")
    accel_bias_drift_g_per_min: float = Field(
        0.0, ge=0.0, le=0.5,
        description="rate of a linear bias drift (a sensor warming up), g per minute, in a "
                    "random direction")
    shake_s: float = Field(3.0, ge=0.0, le=10.0,
                           description="voluntary shake duration at the start")
    shake_start_s: float = Field(0.5, ge=0.0, le=30.0)
    shake_range_mm: float = Field(
        150.0, ge=0.0, le=200.0,
        description="5-95 percentile range of the wrist displacement during the shake "
                    "(its peak-to-peak is about 1.3-1.6 times more)")
    tremor_onset_s: float | None = Field(
        None, ge=0.0, description="tremor ramps in here (None: present throughout)")
    joint_noise_mm: float = Field(4.0, ge=0.0, le=50.0,
                                  description="Kinect joint noise std (x, y; z 1.5x)")
    joint_noise_tau_s: float = Field(0.3, gt=0.0, le=5.0,
                                     description="joint noise correlation time")
    skeleton_lag_s: float = Field(
        SKELETON_LAG_S, ge=0.0, le=MAX_SKELETON_LAG_S,
        description="the skeleton shows the wrist this long after the color frame of the "
                    "same time (body tracking latency; 30-250 ms on real trackers)")
    skeleton_noise: SkeletonNoiseModel = Field(
        "depth_pixel", description="depth_pixel: per-frame jitter of a fraction of a depth "
                                   "pixel at the joint's distance (see _skeleton.py) on top of "
                                   "the slow AR(1) wander; ar1: the AR(1) wander alone")
    inferred_fraction: float = Field(0.03, ge=0.0, le=0.5,
                                     description="fraction of Inferred wrist frames")
    body_format: Literal["long", "labanotation_wide"] = "long"
    passer_by_s: float = Field(0.0, ge=0.0, le=600.0,
                               description="a second body tracked this long (long layout only)")
    patient_external_id: str = Field("PHANTOM-0001", min_length=1, max_length=128)
    station_id: str = Field(DEFAULT_STATION_ID, min_length=1, max_length=128)
    acquired_at: datetime = datetime(2026, 12, 1, 10, 0, 0, tzinfo=UTC)

    def _check_tremor_frequency(self) -> None:
        """The tremor, its wander and its harmonic below the video's Nyquist frequency."""
        nyquist = self.fps / 2
        top_hz = self.freq_hz + self.tremor_fm_depth_hz
        if top_hz >= nyquist:
            raise ValueError(f"freq_hz + tremor_fm_depth_hz must be < fps/2 = {nyquist:g} Hz")
        if self.tremor_fm_depth_hz >= self.freq_hz:
            raise ValueError("tremor_fm_depth_hz must be below freq_hz")
        if self.harmonic_ratio and 2 * top_hz >= nyquist:
            raise ValueError(f"the 2nd harmonic ({2 * self.freq_hz:g} Hz) must stay below the "
                             f"video Nyquist frequency fps/2 = {nyquist:g} Hz: lower freq_hz "
                             "or set harmonic_ratio=0")

    @model_validator(mode="after")
    def _consistent(self) -> SimulationParams:
        self._check_tremor_frequency()
        if self.chroma is not None and self.codec == "mp4v" and self.chroma != "4:2:0":
            raise ValueError("mp4v (MPEG-4 part 2) codes 4:2:0 only")
        if self.codec == "h264" and (self.width % 2 or self.height % 2):
            raise ValueError("h264 (yuv420p) needs an even width and height, got "
                             f"{self.width}x{self.height}")
        if self.codec == "ffv1" and self.chroma_sampling != "4:4:4" and (
                self.width % 2 or (self.chroma_sampling == "4:2:0" and self.height % 2)):
            raise ValueError(f"ffv1 at {self.chroma_sampling} needs an even width (and height "
                             f"at 4:2:0), got {self.width}x{self.height}")
        if self.exposure_s > 1.0 / self.fps + 1e-9:
            raise ValueError(f"exposure_s ({self.exposure_s:g} s) must not exceed the frame "
                             f"interval 1/fps = {1.0 / self.fps:.4g} s")
        if self.shake_s > 0 and self.shake_start_s + self.shake_s > self.seconds:
            raise ValueError(f"the shake ({self.shake_start_s:g} s + {self.shake_s:g} s) must "
                             f"end before the recording ends ({self.seconds:g} s)")
        if self.tremor_onset_s is not None and self.tremor_onset_s >= self.seconds:
            raise ValueError(f"tremor_onset_s ({self.tremor_onset_s:g}) must be < seconds "
                             f"({self.seconds:g})")
        if self.passer_by_s > 0 and self.body_format != "long":
            raise ValueError("passer_by_s needs body_format 'long' "
                             "(the wide layout holds one body)")
        if self.passer_by_s >= self.seconds:
            raise ValueError(f"passer_by_s ({self.passer_by_s:g}) must be < seconds "
                             f"({self.seconds:g}): the patient is the body tracked longest")
        if self.acquired_at.tzinfo is None:
            raise ValueError("acquired_at must carry a time zone")
        return self

    @property
    def harmonic(self) -> float:
        """The 2nd harmonic's relative amplitude actually simulated."""
        if self.harmonic_ratio is not None:
            return self.harmonic_ratio
        top_hz = self.freq_hz + self.tremor_fm_depth_hz
        return 0.1 if 2 * top_hz < 0.9 * self.fps / 2 else 0.0

    @property
    def tremor_modulated(self) -> bool:
        """Whether the tremor's frequency or amplitude wanders."""
        return self.tremor_fm_depth_hz > 0.0 or self.tremor_am_ratio > 1.0

    @property
    def chroma_sampling(self) -> Chroma:
        """The chroma subsampling actually coded."""
        if self.chroma is not None:
            return self.chroma
        return "4:4:4" if self.codec == "ffv1" else "4:2:0"

    @property
    def video_suffix(self) -> str:
        return VIDEO_SUFFIX[self.codec]

    @property
    def limb(self) -> str:
        return f"{self.side}_forearm"

    @property
    def joint_side(self) -> str:
        """Kinect joint-name suffix of the oscillating limb."""
        return "Right" if self.side == "right" else "Left"
