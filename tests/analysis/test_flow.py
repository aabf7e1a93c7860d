"""Dense flow on exactly known sub-pixel motion."""
from __future__ import annotations

import numpy as np
import pytest

from app.analysis.flow import DenseFlow, sample_flow_px
from tests.analysis.synthetic_images import CosineTexture

SHAPE = (120, 200)


@pytest.mark.parametrize("method", ["dis", "farneback"])
@pytest.mark.parametrize("shift", [(0.25, 0.0), (0.0, -0.4), (0.15, 0.1)])
def test_subpixel_translation_is_recovered(method, shift):
    tex = CosineTexture(seed=3)
    a = tex.frame(SHAPE)
    b = tex.frame(SHAPE, shift_px=shift)
    flow = DenseFlow(method)(a, b)
    assert flow.shape == SHAPE + (2,)
    inner = flow[20:-20, 20:-20].reshape(-1, 2)
    np.testing.assert_allclose(np.median(inner, axis=0), shift, atol=0.02)


def test_rotation_flow_sampled_at_points_matches_arc():
    tex = CosineTexture(seed=5)
    center = (10.0, 60.0)
    angle = 0.002  # 0.36 px at 180 px from the centre
    flow = DenseFlow("dis")(tex.frame(SHAPE, 0.0, center), tex.frame(SHAPE, angle, center))
    pts = np.column_stack([np.linspace(50, 180, 12), np.full(12, 60.0)])
    v = sample_flow_px(flow, pts)
    expected_dy = angle * (pts[:, 0] - center[0])
    assert np.max(np.abs(v[:, 1] - expected_dy)) < 0.03
    assert np.max(np.abs(v[:, 0])) < 0.03


def test_sample_flow_is_bilinear():
    flow = np.zeros((4, 4, 2), np.float32)
    flow[..., 0] = np.arange(4)[None, :]   # dx = x
    flow[..., 1] = np.arange(4)[:, None]   # dy = y
    v = sample_flow_px(flow, np.array([[1.25, 2.5], [0.0, 0.0]]))
    np.testing.assert_allclose(v, [[1.25, 2.5], [0.0, 0.0]], atol=1e-5)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="flow method"):
        DenseFlow("lucas")
    f = DenseFlow("dis")
    with pytest.raises(ValueError, match="one shape"):
        f(np.zeros((40, 40), np.uint8), np.zeros((40, 41), np.uint8))
    with pytest.raises(ValueError, match="smaller than two flow patches"):
        f(np.zeros((8, 40), np.uint8), np.zeros((8, 40), np.uint8))
