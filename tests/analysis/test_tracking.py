"""Point tracking and the rigid-limb fit on exactly known sub-pixel rotation."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.flow import DenseFlow
from app.analysis.tracking import (PointTracker, fit_rigid_limb, forearm_normal,
                                   place_forearm_points, resample_uniform)
from tests.analysis.synthetic_images import CosineTexture


def test_points_lie_on_the_forearm_band():
    pts = place_forearm_points(np.array([100.0, 50.0]), np.array([200.0, 50.0]), n_along=11,
                               n_across=3, start_fraction=0.2, band_fraction=0.1)
    assert pts.points_px.shape == (33, 2)
    np.testing.assert_allclose(sorted(set(np.round(pts.points_px[:, 0], 6))),
                               np.linspace(120, 200, 11))
    np.testing.assert_allclose(sorted(set(np.round(pts.points_px[:, 1], 6))), [40, 50, 60])
    np.testing.assert_allclose(np.abs(pts.normal), [0, 1])
    with pytest.raises(ValueError, match="px apart"):
        forearm_normal(np.array([1.0, 1.0]), np.array([1.2, 1.0]))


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
    tracker = PointTracker(place_forearm_points(elbow, wrist, n_along=12, n_across=3))
    flow = DenseFlow("dis")
    for prev, nxt in zip(frames, frames[1:]):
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
    tracker = PointTracker(place_forearm_points(np.array([50.0, 50.0]), np.array([130.0, 50.0])))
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
