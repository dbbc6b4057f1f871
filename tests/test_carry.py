"""Scale carried through the scene (``sparsenav.motion.carry``): depths triangulated from a trusted motion
give the next translation at its own length; the chain breaks without a known motion; the ground prior
takes the carried translation where the ground is not trusted."""

from __future__ import annotations

import numpy as np
import pytest
from tests.test_ground import HD, KD, WD, _scene_flow

from sparsenav.errors import DataError
from sparsenav.motion.carry import SceneDepthCarrier

N_LEVEL = np.array([0.0, 1.0, 0.0])


def _flows(h=12.0, speeds=(0.5, 0.35, 0.6), side=0.0):
    """Exact backward flows of a camera h m up moving forward over the ground beside a wall (sideways too: over
    the ground alone), at the given speeds (m a frame), the sky's flow random: planes the motion leaves where
    they are, so one static scene throughout."""
    return [(_scene_flow(KD, (WD, HD), np.eye(3), np.array([side, 0.0, s]), N_LEVEL, h, car=False, wall=side == 0.0),
             np.array([side, 0.0, s]) / h) for s in speeds]


@pytest.mark.parametrize("side", [0.0, 0.05], ids=["forward-wall", "sideways-ground"])
def test_carried_translation_has_the_next_motions_length(side):
    carrier = SceneDepthCarrier(KD, (WD, HD))
    (f1, t1), (f2, t2), (f3, t3) = _flows(side=side)
    assert carrier.step(f1, np.zeros(3), t1, True, N_LEVEL) is None  # trusted: nothing carried, depths kept
    assert carrier.has_depths
    c2 = carrier.step(f2, np.zeros(3), None, False, N_LEVEL)
    assert c2 is not None and c2.n_points >= 50 and c2.residual < 0.2
    np.testing.assert_allclose(c2.t_over_h, t2, atol=0.005 * np.linalg.norm(t2))
    c3 = carrier.step(f3, np.zeros(3), None, False, N_LEVEL)  # the chain goes on from the carried motion
    np.testing.assert_allclose(c3.t_over_h, t3, atol=0.01 * np.linalg.norm(t3))


def test_a_wrong_start_does_not_bias_the_carried_translation():
    carrier = SceneDepthCarrier(KD, (WD, HD))
    (f1, t1), (f2, t2), _ = _flows(h=3.0, speeds=(0.4, 0.7, 0.5), side=0.0)
    carrier.step(f1, np.zeros(3), t1, True, N_LEVEL)
    c2 = carrier.step(f2, np.zeros(3), 3.0 * t2, False, N_LEVEL)  # the untrusted ground read three times the truth
    np.testing.assert_allclose(c2.t_over_h, t2, atol=0.005 * np.linalg.norm(t2))


def test_an_ambiguous_ground_fit_is_trusted_only_where_the_scene_confirms_it():
    """A confident ground fit that a wall explains as well (``ambiguous``): the carried translation replaces it
    where they disagree (it read 2.5 times the truth) and it is trusted where they agree, but the chain goes on
    at its own scale, not the fit's: a fit 10 % fast, confirmed, does not make the next carried translation 10 %
    fast (a fit that drifts a few per cent a frame would confirm itself frame after frame); a fit trusted
    outright (not ambiguous) renews the chain's scale."""
    (f1, t1), (f2, t2), (f3, t3) = _flows()
    carrier = SceneDepthCarrier(KD, (WD, HD))
    carrier.step(f1, np.zeros(3), t1, True, N_LEVEL)
    c2 = carrier.step(f2, np.zeros(3), 2.5 * t2, True, N_LEVEL, ambiguous=True)
    assert c2 is not None
    np.testing.assert_allclose(c2.t_over_h, t2, atol=0.005 * np.linalg.norm(t2))
    assert carrier.step(f3, np.zeros(3), 1.05 * t3, True, N_LEVEL, ambiguous=True) is None  # within carry_agree
    assert carrier.has_depths

    def next_carried(ambiguous: bool) -> np.ndarray:
        c = SceneDepthCarrier(KD, (WD, HD))
        c.step(f1, np.zeros(3), t1, True, N_LEVEL)
        assert c.step(f2, np.zeros(3), 1.1 * t2, True, N_LEVEL, ambiguous=ambiguous) is None  # trusted either way
        return c.step(f3, np.zeros(3), None, False, N_LEVEL).t_over_h  # the ground lost: carried from f2's depths

    np.testing.assert_allclose(next_carried(ambiguous=True), t3, atol=0.005 * np.linalg.norm(t3))  # the chain's scale
    np.testing.assert_allclose(next_carried(ambiguous=False), 1.1 * t3, atol=0.006 * np.linalg.norm(t3))  # the fit's


def test_the_chain_breaks_without_a_known_motion():
    carrier = SceneDepthCarrier(KD, (WD, HD))
    (f1, t1), (f2, _), _ = _flows()
    assert carrier.step(f2, np.zeros(3), None, False, N_LEVEL) is None  # no depths yet
    assert not carrier.has_depths
    carrier.step(f1, np.zeros(3), t1, True, N_LEVEL)
    assert carrier.has_depths
    assert carrier.step(f2, None, None, False, N_LEVEL) is None and not carrier.has_depths  # no rotation: broken
    carrier.step(f1, np.zeros(3), t1, True, N_LEVEL)
    carrier.reset()
    assert not carrier.has_depths
    with pytest.raises(DataError, match="working size"):
        carrier.step(np.zeros((10, 10, 2), np.float32), np.zeros(3), t1, True, N_LEVEL)


def test_the_ground_prior_takes_the_carried_translation_where_the_ground_is_not_trusted(tiny_config):
    from types import SimpleNamespace

    from sparsenav.training.model import NavigationModel

    nm = NavigationModel(tiny_config())
    nm.mean_motion_h_ = np.array([0.0, 0.3, 0.0])
    n = 6
    t = np.tile([0.0, 0.0, 0.3], (n, 1))
    t[0] = np.nan
    carried = np.full((n, 3), np.nan)
    # frame 2: the ground weak; 3: lost; 4: confident but contradicted by the scene's depths (an ambiguous fit);
    # 5: weak, nothing carried (no depths kept)
    carried[2:5] = [0.0, 0.0, 0.1]
    t[3] = np.nan
    g = SimpleNamespace(t_over_h=t, rotation=np.zeros((n, 3)), normal=np.tile(N_LEVEL, (n, 1)), standstill=np.zeros(n, bool),
                        confidence=np.array([0.0, 0.9, 0.1, 0.0, 0.9, 0.1]), carried=carried)
    # outside the read-out's domain: the carried translation wherever the ground is lost, weak or contradicted; a
    # weak frame with nothing carried holds the last speed (validated on the flights: docs/decisions.md)
    out = nm.ground_input(g, hold_weak=True)
    np.testing.assert_allclose(out[1:, 1], [0.3, 0.1, 0.1, 0.1, 0.1])
    inside = nm.ground_input(g)  # in the domain a lost frame holds too (the loso folds at 2x and 3x their speed)
    np.testing.assert_allclose(inside[1:, 1], [0.3, 0.3, 0.3, 0.3, 0.3])
    g.carried = None  # without it, the old rules: weak frames held outside the domain, lost frames held
    np.testing.assert_allclose(nm.ground_input(g, hold_weak=True)[1:, 1], [0.3, 0.3, 0.3, 0.3, 0.3])


@pytest.mark.parametrize("confidence,trusted", [(0.30, False), (0.34, False), (0.35, True), (0.6, True)])
def test_only_a_fit_from_the_carry_confidence_on_renews_the_chain(monkeypatch, confidence, trusted):
    """The front-end hands the carrier a fit as trusted (it renews the chain's scale) only from
    ``carry_min_confidence`` (0.35) on: a fit of confidence 0.36-0.46 that read 2.4 times the truth renewed it
    at 0.25 (docs/decisions.md, "Scale carried through the scene"); below it the chain goes on."""
    import dataclasses

    from sparsenav.config.motion import MotionConfig
    from sparsenav.motion.frontend import MotionFrontEnd
    from sparsenav.motion.ground import GroundMotion

    cfg = MotionConfig()
    assert cfg.ground.carry_min_confidence == 0.35
    w, h = 160, 64
    K = np.array([[120.0, 0.0, (w - 1) / 2], [0.0, 120.0, 20.0], [0.0, 0.0, 1.0]])
    fe = MotionFrontEnd(cfg, K, (w, h))
    fit = GroundMotion(measured=True, t_over_h=np.array([0.0, 0.0, 0.3]), normal=N_LEVEL.copy(), rotation=np.zeros(3),
                       inlier_share=0.5, residual=0.3, n_points=400, n_inliers=200, confidence=confidence)
    monkeypatch.setattr(fe.ground, "estimate", lambda *a, **k: dataclasses.replace(fit))
    seen = []
    monkeypatch.setattr(fe.carrier, "step", lambda flow, rot, t, confident, *a, **k: seen.append((confident, t)))
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (h, w), dtype=np.uint8)
    fe.step(frame)
    fe.step(np.roll(frame, 2, axis=0))  # a moving camera (no standstill)
    assert seen and seen[-1][0] is trusted
    np.testing.assert_allclose(seen[-1][1], fit.t_over_h)
