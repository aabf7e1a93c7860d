"""Point tracking and the rigid-limb fit on exactly known sub-pixel rotation."""
from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from app.analysis.flow import DenseFlow
from app.analysis.geometry import forearm_normal_px
from app.analysis.tracking import (
    PointTracker,
    fit_rigid_limb,
    place_forearm_points,
    resample_uniform,
)
from tests.analysis.synthetic_images import CosineTexture


def test_points_lie_on_the_forearm_band():
    pts = place_forearm_points(np.array([100.0, 50.0]), np.array([200.0, 50.0]), "right",
                               n_along=11,
                               n_across=3, start_fraction=0.2, band_fraction=0.1)
    assert pts.points_px.shape == (33, 2)
    np.testing.assert_allclose(sorted(set(np.round(pts.points_px[:, 0], 6))),
                               np.linspace(120, 200, 11))
    np.testing.assert_allclose(sorted(set(np.round(pts.points_px[:, 1], 6))), [40, 50, 60])
    np.testing.assert_allclose(np.abs(pts.normal), [0, 1])
    with pytest.raises(ValueError, match="px apart"):
        forearm_normal_px(np.array([1.0, 1.0]), np.array([1.2, 1.0]), "right")


def test_tracker_recovers_subpixel_rotation_at_the_wrist():
    tex = CosineTexture(seed=11)
    shape = (110, 220)
    elbow = np.array([15.0, 55.0])
    wrist = np.array([195.0, 55.0])
    length = float(wrist[0] - elbow[0])
    fps, f_hz = 30.0, 5.0
    t = np.arange(24) / fps
    angle = 0.0015 * np.sin(2 * np.pi * f_hz * t + 0.4)  # ±0.27 px at the wrist
    rng = np.random.default_rng(2)
    frames = [tex.frame(shape, a, tuple(elbow), noise=1.0, rng=rng) for a in angle]
    tracker = PointTracker(place_forearm_points(elbow, wrist, "right", n_along=12, n_across=3))
    flow = DenseFlow("dis")
    for prev, nxt in pairwise(frames):
        tracker.advance(flow(prev, nxt))
    fit = fit_rigid_limb(tracker.perpendicular_px(), tracker.points.along)
    truth = length * (np.sin(angle) - np.sin(angle[0]))
    # the normal points to +y or -y depending on the convention: compare with its sign
    truth = truth * np.sign(tracker.points.normal[1])
    err = fit.wrist_px - truth
    assert np.sqrt(np.mean(err ** 2)) < 0.03, err
    assert fit.r2 > 0.9
    assert fit.n_kept >= 30


def test_tracker_samples_flow_of_a_crop_at_its_origin():
    tex = CosineTexture(seed=4)
    full_a = tex.frame((100, 160))
    full_b = tex.frame((100, 160), shift_px=(0.0, 0.3))
    x0, y0 = 40, 20
    crop_flow = DenseFlow("dis")(full_a[y0:y0 + 60, x0:x0 + 100], full_b[y0:y0 + 60, x0:x0 + 100])
    tracker = PointTracker(place_forearm_points(np.array([50.0, 50.0]), np.array([130.0, 50.0]),
                                                "right"))
    tracker.advance(crop_flow, origin_px=(x0, y0))
    moved = tracker.positions_px[1] - tracker.positions_px[0]
    np.testing.assert_allclose(np.median(moved, axis=0), [0.0, 0.3], atol=0.03)


def test_rigid_fit_rejects_points_that_do_not_follow_the_limb():
    rng = np.random.default_rng(0)
    along = np.tile(np.linspace(0.2, 1.0, 10), 3)
    t = np.arange(90) / 30.0
    wrist = 0.5 * np.sin(2 * np.pi * 4.0 * t)
    d = np.outer(wrist, along) + rng.normal(0, 0.01, (t.size, along.size))
    bad = [3, 17]
    d[:, bad] = rng.normal(0, 0.5, (t.size, 2))  # slid onto the background
    fit = fit_rigid_limb(d, along)
    assert not fit.kept[bad].any()
    assert fit.n_kept == along.size - 2
    np.testing.assert_allclose(fit.wrist_px, wrist, atol=0.02)
    assert fit.r2 > 0.99


def test_rigid_fit_needs_points():
    with pytest.raises(ValueError, match="rigid fit needs"):
        fit_rigid_limb(np.zeros((5, 2)), np.array([0.5, 1.0]))


def test_resample_uniform_keeps_a_tone_on_uneven_frames():
    rng = np.random.default_rng(1)
    steps = np.where(rng.random(200) < 0.1, 2 / 30, 1 / 30)  # dropped frames
    t = np.concatenate([[0.0], np.cumsum(steps)])
    grid, v = resample_uniform(t, np.sin(2 * np.pi * 5.0 * t), 30.0)
    assert np.allclose(np.diff(grid), 1 / 30)
    assert np.max(np.abs(v - np.sin(2 * np.pi * 5.0 * grid))) < 0.08
    with pytest.raises(ValueError, match="increase strictly"):
        resample_uniform(np.array([0, 1, 1, 2.0]), np.zeros(4), 30.0)


def test_tracker_does_not_slide_along_the_forearm_with_a_biased_along_flow():
    """A flow that is the exact rotation about the elbow plus an along-axis error on the
    distal half of the forearm (towards the elbow, growing with the frame's motion, as
    DIS's flow on a plain sleeve): points that followed it would slide up to 23 px towards
    the elbow in 4 s and the rigid fit, reading them where they were laid, would
    under-read the wrist by 10 %. The tracker keeps them in place along the forearm."""
    from app.analysis.filters import bandpass

    h, w = 120, 220
    elbow, wrist = np.array([20.0, 60.0]), np.array([180.0, 60.0])
    length = 160.0
    fps = 30.0
    t = np.arange(120) / fps
    theta = 0.01 * np.sin(2 * np.pi * 6.0 * t + 0.3)  # ±1.6 px at the wrist
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dx, dy = xx - elbow[0], yy - elbow[1]
    distal = ((dx / length > 0.5) & (dx / length < 0.97)).astype(np.float32)
    step_max = np.max(np.abs(np.diff(theta)))
    tracker = PointTracker(place_forearm_points(elbow, wrist, "right"))
    for k in range(t.size - 1):
        d = theta[k + 1] - theta[k]
        fx = np.cos(d) * dx - np.sin(d) * dy - dx - 0.3 * abs(d) / step_max * distal
        fy = np.sin(d) * dx + np.cos(d) * dy - dy
        tracker.advance(np.dstack([fx, fy]).astype(np.float32))
    along_px = (tracker.positions_px[-1] - tracker.positions_px[0]) @ (wrist - elbow) / length
    assert np.max(np.abs(along_px)) < 0.05
    fit = fit_rigid_limb(tracker.perpendicular_px(), tracker.points.along, fs_hz=fps)
    truth = length * (np.sin(theta) - np.sin(theta[0])) * np.sign(tracker.points.normal[1])
    measured, true = bandpass(fit.wrist_px, fps)[30:-30], bandpass(truth, fps)[30:-30]
    assert np.sum(measured * true) / np.sum(true * true) == pytest.approx(1.0, abs=0.01)
