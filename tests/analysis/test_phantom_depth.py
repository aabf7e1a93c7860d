"""The phantom's depth frames: the scene's geometry seen from the depth camera, and the
Kinect-like noise (std growing with depth squared, dropouts at edges)."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.io.calibration import NOMINAL_DEPTH_TO_COLOR, camera_to_color_px
from app.analysis.phantom import SimulationParams
from app.analysis.phantom._depth import (
    EDGE_JUMP_MM,
    NOISE_MM_AT_2M,
    WALL_BEHIND_M,
    DepthRenderer,
    noise_std_mm,
)
from app.analysis.phantom._geometry import make_arm
from app.analysis.phantom._params import FOREARM_LENGTH_M
from app.analysis.phantom._render import _half_width_m
from app.analysis.recording import CameraIntrinsics

DEPTH = CameraIntrinsics(width=512, height=424, fx=365.46, fy=365.46, cx=257.0, cy=207.0,
                         distortion=(0.09, -0.27, 0.0, 0.0, 0.10))


def _renderer(distance_m: float = 3.0) -> DepthRenderer:
    params = SimulationParams(distance_m=distance_m, seed=3)
    arm = make_arm(params, np.random.default_rng(1))
    return DepthRenderer(arm, "right", "t-shirt", DEPTH, NOMINAL_DEPTH_TO_COLOR)


def _depth_px(r: DepthRenderer, point_color_m: np.ndarray) -> tuple[int, int]:
    p_depth = point_color_m - np.asarray(NOMINAL_DEPTH_TO_COLOR.translation_m)
    u, v = camera_to_color_px(p_depth[None], DEPTH)[0]
    return int(round(u)), int(round(v))


def test_forearm_front_and_wall_are_where_the_geometry_puts_them() -> None:
    r = _renderer(3.0)
    clean = r.clean_frame_mm(0.0)
    # the forearm's axis halfway along: its front is the half-width in front of the axis
    s = 0.5 * FOREARM_LENGTH_M
    axis = r.arm.point_m(np.zeros(1), s)[0]
    u, v = _depth_px(r, axis)
    front_mm = (axis[2] - _half_width_m(np.array([s]))[0]) * 1e3
    assert clean[v, u] == pytest.approx(front_mm, abs=1.0)
    # a corner of the image sees the wall
    assert clean[2, 2] == pytest.approx((3.0 + WALL_BEHIND_M) * 1e3, abs=1.0)
    # turning the forearm moves its image: the same pixel then sees what lies behind
    assert r.clean_frame_mm(0.3)[v, u] > front_mm + EDGE_JUMP_MM


def test_noise_grows_with_depth_squared_and_edges_drop_out() -> None:
    assert noise_std_mm(2000.0) == pytest.approx(NOISE_MM_AT_2M)
    assert noise_std_mm(4000.0) == pytest.approx(4 * NOISE_MM_AT_2M)
    r = _renderer(2.5)
    rng = np.random.default_rng(0)
    clean = r.clean_frame_mm(0.0)
    frames = np.stack([r.frame_mm(0.0, rng) for _ in range(20)]).astype(np.float64)
    wall = (slice(0, 40), slice(0, 40))
    wall_mm = clean[wall].mean()
    measured = (frames[:, wall[0], wall[1]] - clean[wall]).std()
    assert measured == pytest.approx(float(noise_std_mm(wall_mm)), rel=0.05)
    edge = np.zeros(clean.shape, bool)
    edge[:, 1:] |= np.abs(np.diff(clean, axis=1)) > EDGE_JUMP_MM
    assert edge.any()
    assert 0.3 < (frames[:, edge] == 0).mean() < 0.7
    assert (frames[:, ~edge] == 0).mean() < 0.05


@pytest.mark.slow  # 1.6 s on the idle machine (fast tier: under 1 s a test)
def test_cli_simulate_depth_writes_a_valid_bundle_with_depth_frames(tmp_path, capsys) -> None:
    import json

    from app.analysis.io.bundle import check_bundle
    from app.cli import main as tremor_main

    out = tmp_path / "ph"
    assert tremor_main(["simulate", str(out), "--seconds", "2", "--width", "192", "--height",
                        "108", "--shake-s", "0", "--no-accelerometer", "--depth"]) == 0
    assert "ms each" in capsys.readouterr().err
    manifest = json.loads((out / "bundle/manifest.json").read_text())
    truth = json.loads((out / "truth.json").read_text())
    assert manifest["kinect"]["depth"] == "kinect/depth"
    assert sum(f.startswith("kinect/depth/") for f in manifest["files"]) == truth["frames"]["n"]
    assert check_bundle(out / "bundle") == []
