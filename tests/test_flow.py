"""Dense optical flow (sparsenav.motion.flow.DenseFlow): a known translation, both sign conventions,
shape and dtype errors."""

import cv2
import numpy as np
import pytest

from sparsenav.config.motion import MotionConfig
from sparsenav.errors import DataError
from sparsenav.motion.flow import PRESETS, DenseFlow

H, W = 64, 96


def _texture(seed=0, margin=10):
    """A smooth random texture, larger than the frames by ``margin`` on every side."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 255, (H + 2 * margin, W + 2 * margin)).astype(np.float32)
    t = cv2.GaussianBlur(t, (0, 0), 2.0)
    t = (t - t.min()) / (t.max() - t.min()) * 255
    return t.astype(np.uint8)


def _pair(dx: int, dy: int):
    """Two frames in which the scene moved by (dx, dy) pixels: cur(x, y) = prev(x - dx, y - dy)."""
    t, m = _texture(), 10
    prev = t[m:m + H, m:m + W]
    cur = t[m - dy:m - dy + H, m - dx:m - dx + W]
    return np.ascontiguousarray(prev), np.ascontiguousarray(cur)


def _interior(f):
    return f[12:-12, 12:-12]


@pytest.mark.parametrize("backward", [True, False])
@pytest.mark.parametrize("dx,dy", [(3, 0), (0, -2), (-2, 1)])
def test_a_translation_gives_that_flow_in_both_conventions(backward, dx, dy):
    prev, cur = _pair(dx, dy)
    assert np.array_equal(cur[5:-5, 5:-5], prev[5 - dy:H - 5 - dy, 5 - dx:W - 5 - dx])  # the scene moved by (dx, dy)
    f = DenseFlow(MotionConfig(backward=backward))(prev, cur)
    assert f.shape == (H, W, 2) and f.dtype == np.float32
    u, v = np.median(_interior(f)[..., 0]), np.median(_interior(f)[..., 1])
    # backward: the current pixel (x, y) came from (x - u, y - v); forward: prev(x, y) went to (x + u, y + v).
    # Either way a scene that moved by (dx, dy) gives (u, v) = (dx, dy): the sign is the motion's
    assert u == pytest.approx(dx, abs=0.25) and v == pytest.approx(dy, abs=0.25), (u, v)


def test_no_motion_gives_no_flow():
    prev, _ = _pair(0, 0)
    f = DenseFlow()(prev, prev.copy())
    assert np.abs(_interior(f)).max() < 0.05


def test_the_backward_flow_is_the_negated_flow_from_the_current_frame_back():
    prev, cur = _pair(2, 1)
    cfg = MotionConfig()
    assert cfg.backward
    f = DenseFlow(cfg)(prev, cur)
    dis = cv2.DISOpticalFlow_create(PRESETS[cfg.preset])  # the preset with the default's own settings
    dis.setFinestScale(0)
    dis.setPatchStride(8)
    dis.setGradientDescentIterations(16)
    dis.setVariationalRefinementIterations(1)
    raw = dis.calc(cur, prev, None)
    np.testing.assert_array_equal(f, -raw)


def test_configured_dis_settings_are_accepted():
    prev, cur = _pair(1, 0)
    cfg = MotionConfig(preset="fast", finest_scale=0, descent_iterations=5, refinement_iterations=1)
    f = DenseFlow(cfg)(prev, cur)
    assert f.shape == (H, W, 2) and np.median(_interior(f)[..., 0]) == pytest.approx(1.0, abs=0.3)


def test_patch_size_and_stride_reach_dis_and_change_the_flow():
    prev, cur = _pair(1, 0)
    cfg = MotionConfig(finest_scale=0, patch_size=12, patch_stride=8, descent_iterations=16, refinement_iterations=0)
    df = DenseFlow(cfg)
    assert (df._dis.getPatchSize(), df._dis.getPatchStride(), df._dis.getFinestScale()) == (12, 8, 0)
    f = df(prev, cur)
    assert np.median(_interior(f)[..., 0]) == pytest.approx(1.0, abs=0.3)
    assert not np.array_equal(f, DenseFlow(MotionConfig(finest_scale=0))(prev, cur))
    # the preset's values where none is given
    plain = DenseFlow(MotionConfig(finest_scale=None, patch_stride=None, descent_iterations=None,
                                   refinement_iterations=None))._dis
    assert (plain.getPatchSize(), plain.getPatchStride(), plain.getFinestScale()) == (8, 3, 1)
    # the default's: the full working size, patches side by side, 16 descent and 1 refinement iterations
    d = DenseFlow(MotionConfig())._dis
    assert (d.getPatchSize(), d.getPatchStride(), d.getFinestScale(), d.getGradientDescentIterations(),
            d.getVariationalRefinementIterations()) == (8, 8, 0, 16, 1)


def test_a_patch_stride_beyond_the_patch_is_refused():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="patch_stride 12 is larger than the patch size 8"):
        MotionConfig(patch_stride=12)
    assert MotionConfig(patch_size=16, patch_stride=12).patch_stride == 12


@pytest.mark.parametrize("a,b,msg", [
    (np.zeros((8, 8), np.uint8), np.zeros((8, 9), np.uint8), "two gray frames of one size"),
    (np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.uint8), "two gray frames of one size"),
    (np.zeros(8, np.uint8), np.zeros(8, np.uint8), "two gray frames of one size"),
    (np.zeros((8, 8), np.float32), np.zeros((8, 8), np.float32), "uint8 frames, got float32 and float32"),
    (np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint16), "uint8 frames, got uint8 and uint16"),
])
def test_shape_and_dtype_errors(a, b, msg):
    with pytest.raises(DataError, match=msg):
        DenseFlow()(a, b)
