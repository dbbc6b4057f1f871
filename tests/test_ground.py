"""The ground-plane motion estimate and standstill (sparsenav.motion.ground): exact plane-induced flows
with walls, cars and sky as outliers, rendered pitched and rolled flights through the real front-end,
the real KITTI and EuRoC frames."""

from __future__ import annotations

import numpy as np
import pytest

from sparsenav.config.motion import GroundConfig, MotionConfig
from sparsenav.errors import DataError
from sparsenav.evaluation.ground import attitude_flight, ground_bias, ground_bias_run, truth_t_over_h
from sparsenav.geometry import gravity_in_camera, level_from_camera, log_so3, rodrigues
from sparsenav.motion.features import GROUND_NAMES, feature_names
from sparsenav.motion.frontend import MotionFrontEnd, track_sequence
from sparsenav.motion.ground import GroundPlaneEstimator, GroundRecorder, StandstillDetector, plane_homography

#: KITTI-like intrinsics at the working size 320 x 97 (fx ~ 185 px)
W, H = 320, 97
K = np.array([[185.0, 0.0, 159.5], [0.0, 185.0, 48.0], [0.0, 0.0, 1.0]])
#: a drone camera at 320 x 240
WD, HD = 320, 240
KD = np.array([[240.0, 0.0, 159.5], [0.0, 240.0, 119.5], [0.0, 0.0, 1.0]])
#: the front-end as the ground estimate is meant to run: its own estimate compensates the next flow below the
#: horizon (the default since 2026-12-21's default flow; spelled out so that the tests keep it if that changes)
GROUND = MotionConfig(ground={"compensate": "ground"})


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _scene_flow(K, size, R, t, n, h, *, wall=True, car=True, sky=True, seed=0) -> np.ndarray:
    """The exact backward flow of a scene seen by a camera moving by (R, t) (``X_prev = R X + t``): the
    ground ``n.X = h``, a wall ``X = -3`` on the left, a fronto-parallel car at 7 m in the lower right
    that moves by its own 0.4 m a frame, and above the horizon random flow (sky: no texture to match)."""
    w, hh = size
    vv, uu = np.mgrid[0:hh, 0:w].astype(float)
    x = np.stack([uu.ravel(), vv.ravel(), np.ones(w * hh)])
    r = np.linalg.inv(K) @ x
    s = n @ r
    inf = np.full(w * hh, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(s > 1e-6, h / s, inf)  # depth along the optical axis (r has r_z = 1)
        surf = np.zeros(w * hh, int)  # 0 ground, 1 wall, 2 car, 3 sky
        if wall:
            zw = np.where(r[0] < -1e-6, -3.0 / r[0], inf)
            surf = np.where(zw < z, 1, surf)
            z = np.minimum(z, zw)
    if car:
        box = (uu.ravel() > 0.72 * w) & (uu.ravel() < 0.9 * w) & (vv.ravel() > 0.55 * hh) & (vv.ravel() < 0.9 * hh)
        box &= 7.0 < z
        surf = np.where(box, 2, surf)
        z = np.where(box, 7.0, z)
    sky_px = ~np.isfinite(z)
    surf[sky_px] = 3
    X = r * np.where(sky_px, 1.0, z)
    tt = np.where(surf == 2, 1.0, 0.0)[None] * np.array([[0.0], [0.0], [0.4]]) + t[:, None]
    Xp = R @ X + np.where(sky_px, 0.0, 1.0)[None] * tt  # sky: pure rotation (at infinity)
    p = K @ Xp
    flow = (x[:2] - p[:2] / p[2]).T
    if sky:
        rng = np.random.default_rng(seed)
        flow[sky_px] = rng.uniform(-3.0, 3.0, (int(sky_px.sum()), 2))
    return flow.reshape(hh, w, 2).astype(np.float32)


def _t_prev(R, t, n, h):
    """The truth of eq. 2: t / h_{i-1} with h_{i-1} = h + (R n).t."""
    return t / (h + (R @ n) @ t)


# -- exact flows ------------------------------------------------------------------------------------
LEVEL = dict(K=K, size=(W, H), rot=(0.002, 0.03, -0.001), t=(0.03, 0.0, 0.65), att=(0.0, 0.0), h=1.65)
PITCHED = dict(K=KD, size=(WD, HD), rot=(0.004, -0.02, 0.006), t=None, att=(np.radians(3.0), np.radians(-12.0)), h=5.0)
ROLLED = dict(K=KD, size=(WD, HD), rot=(-0.003, 0.01, 0.0), t=None, att=(np.radians(-8.0), np.radians(-4.0)), h=2.0)


def _case(c):
    L = level_from_camera(np.array([c["att"][0], c["att"][1], 0.0]))
    n = gravity_in_camera(L)
    R = rodrigues(np.array(c["rot"]))
    if c["t"] is None:  # forward and a little sideways in the level frame, parallel to the ground
        t = L.T @ np.array([0.15, 0.0, 1.2])
        t -= (R @ n) @ t * (R @ n)  # keep the height: (R n).t = 0
    else:
        t = np.array(c["t"], float)
    return c["K"], c["size"], R, t, n, c["h"]


@pytest.mark.parametrize("case", [LEVEL, PITCHED, ROLLED], ids=["level", "pitched", "rolled"])
def test_exact_plane_flow_with_walls_cars_and_sky(case):
    """The exact homography (not a first-order model) is recovered through a wall, a moving car block and
    random sky flow: t/h_{i-1} within 0.5 %, the normal within 0.1 degree, the rotation within 1e-4 rad."""
    Kc, size, R, t, n, h = _case(case)
    flow = _scene_flow(Kc, size, R, t, n, h)
    g = GroundPlaneEstimator(Kc, size).estimate(flow, prior_normal=n)
    assert g.measured, g.reason
    truth = _t_prev(R, t, n, h)
    assert np.linalg.norm(g.t_over_h - truth) < 0.005 * np.linalg.norm(truth)
    assert _angle_deg(g.normal, n) < 0.1
    assert np.abs(g.rotation - log_so3(R[None])[0]).max() < 1e-4
    assert 0.3 < g.inlier_share < 1.0  # the wall, the car and the sky are not inliers
    assert g.confidence > 0.3
    assert g.wall_overlap < 0.5  # the wall's plane does not explain the ground's flow


def test_a_wall_ahead_that_a_ground_plane_also_explains_has_no_confidence():
    """A drone camera 14 m up facing a facade that fills the frame, 20-40 m ahead, moving 0.33-1 m towards
    it, flow noise 0.1 px: a plane within the normal cone fits 40-75 % of the lower half's flow (small
    parallax: a wall's expansion and a ground plane's are alike within the noise), so the fit is 'measured'
    with a good share and residual, and its translation is nothing like the truth. The best hypothesis
    outside the cone (the facade) explains the same inliers and more of the candidates: a wall ahead, the
    confidence is 0 with ``wall_share_margin`` set (the prior holds there outside the read-out's domain). At
    60 m the ground plane explains 98 % of the flow, as much as the facade: the flow cannot tell them apart
    and the rule keeps the confidence (the overlap says so); by default (the rule off) the confidence is the
    share's and residual's, and the overlap and the wall's share are reported."""
    vv, uu = np.mgrid[0:HD, 0:WD].astype(float)
    x = np.stack([uu.ravel(), vv.ravel(), np.ones(WD * HD)])
    rng = np.random.default_rng(5)
    est = GroundPlaneEstimator(KD, (WD, HD), GroundConfig(wall_share_margin=0.05))
    off = GroundPlaneEstimator(KD, (WD, HD))  # the default: reported, the confidence untouched
    for d, step, ahead in ((20.0, 0.33, True), (30.0, 0.33, True), (30.0, 1.0, True), (40.0, 0.6, True), (60.0, 0.33, False)):
        X = np.linalg.inv(KD) @ x * d
        p = KD @ (X + np.array([[0.0], [0.0], [step]]))
        flow = (x[:2] - p[:2] / p[2]).T.reshape(HD, WD, 2)
        flow = (flow + rng.normal(0.0, 0.1, flow.shape)).astype(np.float32)
        g = est.estimate(flow)
        assert g.measured and g.wall_overlap > 0.95, (d, step, g.wall_overlap)
        assert (g.confidence == 0.0) == ahead, (d, step, g.confidence, g.wall_share, g.inlier_share)
        if ahead:
            assert g.wall_share > g.inlier_share + 0.2
            o = off.estimate(flow)
            assert o.confidence > 0.1 and np.allclose(o.t_over_h, g.t_over_h) and o.wall_share == g.wall_share


def test_the_normal_prior_gives_way_to_the_data():
    """A prior normal 1.5 degrees off: the fitted normal comes back to within 0.5 degree of the truth, and
    the translation over height within 2 %; with a very tight prior it stays near the prior."""
    Kc, size, R, t, n, h = _case(PITCHED)
    flow = _scene_flow(Kc, size, R, t, n, h)
    off = rodrigues(np.array([np.radians(1.5), 0.0, 0.0])) @ n
    g = GroundPlaneEstimator(Kc, size).estimate(flow, prior_normal=off)
    assert g.measured, g.reason
    assert _angle_deg(g.normal, n) < 0.5
    truth = _t_prev(R, t, n, h)
    assert np.linalg.norm(g.t_over_h - truth) < 0.02 * np.linalg.norm(truth)
    tight = GroundPlaneEstimator(Kc, size, GroundConfig(prior_sigma_deg=0.001)).estimate(flow, prior_normal=off)
    assert _angle_deg(tight.normal, off) < 0.1


def test_climbing_camera_without_the_height_prior():
    """A camera that climbs 5 % of its height in a frame: with the height-change prior off (``climb_sigma``
    null) t/h_{i-1} of eq. 2 is exact, and h_{i-1} differs from h_i."""
    Kc, size, R, t, n, h = _case(PITCHED)
    t = t - 0.25 * (R @ n)  # up by 0.25 m of 5 m
    flow = _scene_flow(Kc, size, R, t, n, h)
    g = GroundPlaneEstimator(Kc, size, GroundConfig(climb_sigma=None)).estimate(flow, prior_normal=n)
    truth = _t_prev(R, t, n, h)
    assert g.measured and np.linalg.norm(g.t_over_h - truth) < 0.005 * np.linalg.norm(truth)
    assert not np.allclose(truth, t / h, rtol=0.02)  # the previous height is what scales it
    H = g.homography()
    assert np.allclose(H, plane_homography(R, t / h, n), atol=2e-4)


def test_a_measured_climb_centres_the_height_prior():
    """A rendered drone climbing at 0.2 m a frame (3-6 % of its height, pitching as it accelerates): with the
    rangefinder's heights (``climbs_from_heights``: h_{i-1}/h_i - 1) the vertical step over height is within
    0.002 of the truth on every frame; with the prior centred on no climb it reads level flight on some. The flow
    is the preset's, compensated by the features' prior, on which the fit measures every frame of this clip; the
    default flow (full size, patches side by side, the ground's own prior) measures 7 of its 11 flows (not the
    first, uncompensated, inlier share 0.01, nor three whose shares fall to 0-0.17; docs/decisions.md, "The default
    flow")."""
    from sparsenav.config import load_config
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.motion.frontend import climbs_from_heights, track_sequence
    from sparsenav.motion.ground import GroundRecorder

    cfg = load_config(None, ["motion.finest_scale=null", "motion.patch_stride=null", "motion.descent_iterations=null",
                             "motion.refinement_iterations=null", "motion.ground.compensate=none"])
    prep = prepare(SyntheticFlight(130, seed=26, flight="drone", scene="street").select(46, 58), cfg.preprocess,
                   progress=False, motion=cfg.motion)
    mo = prep.motion
    normals = gravity_in_camera(mo.level_rotations())
    P, h = np.asarray(prep.poses), np.asarray(prep.heights)
    truth = np.array([normals[i] @ (np.linalg.inv(P[i - 1]) @ P[i])[:3, 3] / h[i - 1] for i in range(1, len(P))])
    assert truth.max() < -0.025  # climbing on every frame (y is down)

    def vertical(climbs):
        rec = GroundRecorder(len(P))
        track_sequence(np.asarray(mo.images), mo.camera.K, cfg.motion, consumers=(rec,), prior_normals=normals,
                       climbs=climbs)
        g = rec.result()
        assert g.measured[1:].all()
        return np.array([normals[i] @ g.t_over_h[i] for i in range(1, len(P))])

    c = climbs_from_heights(h)
    np.testing.assert_allclose(c[1:], h[:-1] / h[1:] - 1.0)
    assert np.isnan(c[0]) and climbs_from_heights(None) is None
    assert np.isnan(climbs_from_heights(np.array([2.0, 2.0, 2.5, -1.0, 1.0]))[[1, 3, 4]]).all()  # unchanged, invalid
    assert np.abs(vertical(c) - truth).max() < 0.002
    assert np.abs(vertical(None) - truth).max() > 0.02


def test_no_ground_is_not_measured():
    """Sky or untextured flow only, a far wall ahead, a camera looking up: not measured, with a reason."""
    est = GroundPlaneEstimator(K, (W, H))
    rng = np.random.default_rng(3)
    noise = rng.uniform(-3.0, 3.0, (H, W, 2)).astype(np.float32)
    g = est.estimate(noise)
    assert not g.measured and g.t_over_h is None and "fit a ground plane" in g.reason
    assert g.confidence == 0.0 and np.allclose(g.normal, [0.0, 1.0, 0.0])
    # a textured wall 12 m ahead fills the frame; the camera moves 1 m towards it
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    x = np.stack([uu.ravel(), vv.ravel(), np.ones(W * H)])
    X = np.linalg.inv(K) @ x * 12.0
    p = K @ (X + np.array([[0.0], [0.0], [1.0]]))
    wall = (x[:2] - p[:2] / p[2]).T.reshape(H, W, 2).astype(np.float32)
    g = est.estimate(wall)
    assert not g.measured, (g.t_over_h, g.normal)
    # looking 50 degrees up: the prior ground (from the attitude) is not in view at all
    up = gravity_in_camera(level_from_camera(np.array([0.0, np.radians(50.0), 0.0])))
    g = est.estimate(noise, prior_normal=up)
    assert not g.measured and g.n_points == 0 and "below its horizon" in g.reason


def test_the_attitudes_rotation_keeps_a_high_camera_from_reading_a_descent_as_a_sideways_step():
    """A level camera 12 m up (the KITTI-like 320 x 97 view: the ground only from 46 m on, over a band of 48
    rows) descending 0.15 m a frame with a small yaw, a wall on the left, flow noise 0.2 px: without the
    rotation the fit trades the yaw for a sideways and forward step of the ground (a yaw and a sideways step
    move a narrow far band alike), with the camera's rotation from the attitudes as its prior the translation
    is the descent (within 0.3 % of the height, 4 cm a frame) and the rotation the attitude's. A prior given
    as NaN (no attitude) is no prior, and with ``attitude_rotation_sigma_deg`` null the attitude is not used."""
    n = np.array([0.0, 1.0, 0.0])
    R = rodrigues(np.array([0.0, 0.004, 0.0]))
    t = np.array([0.0, 0.15, 0.0])
    truth = _t_prev(R, t, n, 12.0)
    est = GroundPlaneEstimator(K, (W, H))
    err_free, err_prior = [], []
    for seed in range(3):
        flow = _scene_flow(K, (W, H), R, t, n, 12.0, car=False, seed=seed)
        flow += np.random.default_rng(10 + seed).normal(0.0, 0.2, flow.shape).astype(np.float32)
        free = est.estimate(flow, prior_normal=n)
        nan = est.estimate(flow, prior_normal=n, prior_rotation=np.full((3, 3), np.nan))
        assert nan.measured == free.measured and np.array_equal(nan.t_over_h, free.t_over_h)
        held = est.estimate(flow, prior_normal=n, prior_rotation=R)
        assert held.measured, held.reason
        off = GroundPlaneEstimator(K, (W, H), GroundConfig(attitude_rotation_sigma_deg=None))
        ignored = off.estimate(flow, prior_normal=n, prior_rotation=R)  # turned off: the attitude is not used
        assert ignored.measured == free.measured and np.array_equal(ignored.t_over_h, free.t_over_h)
        err_free.append(np.linalg.norm(free.t_over_h - truth) if free.measured else np.inf)
        err_prior.append(np.linalg.norm(held.t_over_h - truth))
        assert err_prior[-1] < 0.003
        assert np.degrees(np.linalg.norm(held.rotation - log_so3(R[None])[0])) < 0.05
    assert max(err_free) > 0.02  # without it the fit goes sideways on some noise draws
    assert np.mean(err_free) > 5 * np.mean(err_prior)


def test_bad_input_says_what_is_wrong():
    est = GroundPlaneEstimator(K, (W, H))
    with pytest.raises(DataError, match="does not match"):
        est.estimate(np.zeros((H, W + 1, 2), np.float32))
    with pytest.raises(DataError, match="prior ground normal"):
        est.estimate(np.zeros((H, W, 2), np.float32), prior_normal=[0.0, 0.0, 0.0])
    with pytest.raises(DataError, match="camera matrix"):
        GroundPlaneEstimator(np.eye(3) * 0, (W, H))
    with pytest.raises(DataError, match="prior rotation"):
        est.estimate(np.zeros((H, W, 2), np.float32), prior_rotation=np.eye(4))
    with pytest.raises(DataError, match="ground estimates"):
        ground_bias(np.ones(3), np.ones(4))


# -- rendered flights through the real front-end --------------------------------------------------------
@pytest.fixture(scope="module")
def tilted_flight():
    from sparsenav.data.synthetic import SyntheticFlight

    fl = SyntheticFlight(length=24, seed=2, width=240, height=180, camera_height=2.5)
    return attitude_flight(fl, pitch_deg=(-8.0, 3.0, 11.0), roll_deg=(2.0, 4.0, 7.0))


def test_rendered_pitched_and_rolled_flight(tilted_flight):
    """DIS flow of a rendered flight whose camera pitches (-5..-11 degrees) and rolls (-2..6) over textured
    ground between walls: with the attitude's gravity as the prior, |t|/h within 4 % of the truth on the
    median frame and every frame within 12 %; the normal within 1 degree of gravity."""
    f = tilted_flight
    rec = GroundRecorder(len(f.images))
    track_sequence(f.images, f.K, GROUND, consumers=(rec,), prior_normals=f.gravity)
    tr = rec.result()
    truth = truth_t_over_h(f.poses, f.heights)
    ratio = np.linalg.norm(tr.t_over_h[1:], axis=1) / truth[1:]
    assert tr.measured[1:].all()
    assert abs(np.median(ratio) - 1.0) < 0.04 and np.all(np.abs(ratio - 1.0) < 0.12), ratio
    ang = [_angle_deg(a, b) for a, b in zip(tr.normal[1:], f.gravity[1:])]
    assert max(ang) < 1.0, ang
    assert not tr.standstill.any()


def test_attitude_flight_geometry(tilted_flight):
    """The rendered camera's ground normal (world down in camera axes) is the attitude's gravity direction."""
    f = tilted_flight
    down = np.einsum("nji,j->ni", f.poses[:, :3, :3], np.array([0.0, 1.0, 0.0]))
    assert np.allclose(down, f.gravity, atol=1e-12)
    assert f.gravity[:, 2].min() > 0.05  # nose down: the camera looks down, the ground normal leans forward


# -- the front-end ---------------------------------------------------------------------------------
def test_front_end_step_record_and_features(tilted_flight):
    """step() returns the estimate and the standstill flag; reset() forgets the prior; the recorder sees the
    same estimates as stepping by hand; the opt-in feature group holds them, and the default groups don't."""
    f = tilted_flight
    cfg = MotionConfig(groups=["geometric", "ground"])
    fe = MotionFrontEnd(cfg, f.K, (f.images.shape[2], f.images.shape[1]))
    assert fe.step(f.images[0]) is None
    steps = [fe.step(f.images[i], prior_normal=f.gravity[i]) for i in range(1, 6)]
    assert all(st.ground is not None and st.ground.measured for st in steps)
    names = fe.names
    assert names[-len(GROUND_NAMES):] == GROUND_NAMES and "gp_tz_h" not in feature_names(MotionConfig())
    st = steps[-1]
    j = names.index("gp_tx_h")
    assert np.allclose(st.features[j:j + 3], st.ground.t_over_h, atol=1e-6)
    assert st.features[names.index("gp_measured")] == 1.0
    rec = GroundRecorder(6)
    F, ms = track_sequence(f.images[:6], f.K, cfg, consumers=(rec,), prior_normals=f.gravity[:6])
    assert F.shape == (6, len(names)) and ms.shape == (6,)
    assert np.allclose(rec.result().t_over_h[5], st.ground.t_over_h, atol=1e-9)
    fe.reset()
    assert fe.step(f.images[3]) is None and fe._ground_prev is None


def test_the_grounds_own_flow_changes_the_ground_estimate_alone(tilted_flight):
    """``ground.flow: own``: the ground fit reads a second flow (the own DIS settings) over the rows from its topmost
    candidate less the margin; the rows above are the shared flow's, the features (the read-out's inputs) are the
    same numbers as with the shared flow, the ground estimates are not; the margin null measures the whole frame.
    (With the shared flow compensated by the features' prior, ``ground.compensate: none``: with the default's ground
    compensation the own flow's estimate is the shared flow's prior too, and the features follow it.)"""
    from sparsenav.motion.frontend import GROUND_FLOW_SETTINGS

    f = tilted_flight
    size = (f.images.shape[2], f.images.shape[1])
    shared = MotionFrontEnd(MotionConfig(ground={"compensate": "none"}), f.K, size)
    own_cfg = MotionConfig(ground={"flow": "own", "flow_margin_px": 6, "compensate": "none"})
    own = MotionFrontEnd(own_cfg, f.K, size)
    assert shared._ground_flow is None and own._ground_flow is not None
    dis = own._ground_flow._dis
    assert (dis.getFinestScale(), dis.getPatchSize(), dis.getPatchStride(), dis.getGradientDescentIterations(),
            dis.getVariationalRefinementIterations()) == (0, 8, 8, 16, 0)
    assert {k: GROUND_FLOW_SETTINGS[k] for k in ("finest_scale", "patch_stride", "descent_iterations", "refinement_iterations")} \
        == {"finest_scale": 0, "patch_stride": 8, "descent_iterations": 16, "refinement_iterations": 0}
    # whatever the shared flow's settings: the own flow's are these, backward
    other = MotionFrontEnd(MotionConfig(preset="fast", patch_size=12, descent_iterations=5, ground={"flow": "own"}), f.K, size)
    d2 = other._ground_flow._dis
    assert (d2.getFinestScale(), d2.getPatchSize(), d2.getPatchStride(), d2.getGradientDescentIterations()) == (0, 8, 8, 16)
    assert other._ground_flow.cfg.backward
    a = [shared.step(f.images[i], prior_normal=f.gravity[i]) for i in range(8)][1:]
    b = [own.step(f.images[i], prior_normal=f.gravity[i]) for i in range(8)][1:]
    assert all(np.array_equal(x.features, y.features) and np.array_equal(x.flow, y.flow) for x, y in zip(a, b))
    assert all(y.ground.measured for y in b)
    assert max(float(np.max(np.abs(x.ground.t_over_h - y.ground.t_over_h))) for x, y in zip(a, b)) > 1e-4
    # the rows: above the topmost candidate less the margin the shared flow, below it the own one
    row = own.ground.first_candidate_row(f.gravity[7])
    assert row is not None and 6 < row < size[1] - 16
    flow = shared._compensated(f.images[6], f.images[7])
    own._own_prior = None
    g, comp = own._own_ground_flow(f.images[6], f.images[7], flow, f.gravity[7])
    assert comp and np.array_equal(g[: row - 6], flow[: row - 6]) and not np.allclose(g[row:], flow[row:], atol=1e-3)
    whole = MotionFrontEnd(MotionConfig(ground={"flow": "own", "flow_margin_px": None, "compensate": "none"}), f.K, size)
    g0, _ = whole._own_ground_flow(f.images[6], f.images[7], flow, f.gravity[7])
    assert not np.allclose(g0[: row - 6], flow[: row - 6], atol=1e-3)
    # a camera looking straight up (the ground behind it) has no candidate row: the shared flow is the ground's
    assert own.ground.first_candidate_row(np.array([0.0, 0.0, -1.0])) is None
    assert own._own_ground_flow(f.images[6], f.images[7], flow, np.array([0.0, 0.0, -1.0]))[0] is flow


def test_ground_bias_statistics():
    truth = np.array([np.nan, 0.4, 0.4, 0.4, 0.4, 0.01])
    est = np.array([np.nan, 0.41, 0.5, np.nan, 0.38, 0.3])
    b = ground_bias(est, truth)
    assert b["frames"] == 4  # row 0 and the frame below min_truth do not count
    assert b["measured"] == pytest.approx(0.75)
    assert b["median_ratio"] == pytest.approx(1.025)
    assert b["within"] == pytest.approx(0.5)  # 1.025 and 0.95 in, 1.25 out, the unmeasured one out


# -- real frames ---------------------------------------------------------------------------------
@pytest.mark.realdata
def test_kitti_07_median_bias_below_ten_percent(kitti_root):
    """KITTI 07[0:160] through the real front-end (``ground.compensate: ground``): the median of |t|/h over the
    truth (1.65 m camera) within 10 % of 1, at least 90 % of the frames measured and 70 % within 15 %; no moving
    frame is standstill."""
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare

    seq = KittiSequence(kitti_root, "07")
    p = prepare(seq, PreprocessConfig(), progress=False, motion=GROUND)
    res = ground_bias_run(p.motion.images, p.motion.camera.K, truth_t_over_h(p.poses, seq.heights), GROUND)
    assert abs(res["median_ratio"] - 1.0) < 0.10, res
    assert res["measured"] >= 0.9 and res["within"] >= 0.7, res
    assert res["standstill_frames"] == 0


@pytest.mark.realdata
def test_kitti_07_own_ground_flow_on_the_default_front_end(kitti_root):
    """KITTI 07[0:160] on the default front-end with the ground's own flow as well (a second DIS pass; with the
    preset's flow and the features' compensation prior it was what took the shared flow's 21 % fast ground to 5 %):
    the median of |t|/h over the truth within 10 % of 1, at least 90 % of the frames measured and 80 % within 15 %."""
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare

    cfg = MotionConfig(ground={"flow": "own"})
    seq = KittiSequence(kitti_root, "07")
    p = prepare(seq, PreprocessConfig(), progress=False, motion=cfg)
    res = ground_bias_run(p.motion.images, p.motion.camera.K, truth_t_over_h(p.poses, seq.heights), cfg)
    assert abs(res["median_ratio"] - 1.0) < 0.10, res
    assert res["measured"] >= 0.9 and res["within"] >= 0.8, res


def _kitti_frames(kitti_root, sid: str, n: int):
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare

    cfg = MotionConfig()
    p = prepare(KittiSequence(kitti_root, sid).select(0, n), PreprocessConfig(), progress=False, motion=cfg)
    return p.motion.images, p.motion.camera.K


@pytest.mark.realdata
def test_standstill_on_a_repeated_kitti_frame(kitti_root):
    """A real KITTI frame against itself and against a copy with sensor-like noise (Gaussian, 2 grey levels,
    and a 1-level brightness change) is standstill; the moving frames of 00 and 03 never are."""
    imgs, Kk = _kitti_frames(kitti_root, "00", 40)
    size = (imgs.shape[2], imgs.shape[1])
    rng = np.random.default_rng(0)
    for frame in (imgs[5], imgs[30]):
        noisy = np.clip(frame.astype(float) + 1.0 + rng.normal(0.0, 2.0, frame.shape), 0, 255).astype(np.uint8)
        for second in (frame, noisy):
            fe = MotionFrontEnd(MotionConfig(), Kk, size)
            fe.step(frame)
            st = fe.step(second)
            assert st.standstill, st.flow_median_px
            assert st.ground is None or not st.ground.measured or np.linalg.norm(st.ground.t_over_h) < 0.02
    for sid, n in (("00", 200), ("03", 400)):
        imgs, Kk = _kitti_frames(kitti_root, sid, n)
        rec = GroundRecorder(len(imgs))
        track_sequence(imgs, Kk, MotionConfig(), consumers=(rec,))
        tr = rec.result()
        assert not tr.standstill.any(), np.flatnonzero(tr.standstill)
        assert np.nanmin(tr.flow_median_px[1:]) > 2 * MotionConfig().ground.standstill_px


@pytest.mark.realdata
def test_standstill_on_the_stationary_euroc_frames(euroc_dir):
    """The EuRoC clip's drone moves less than 1 mm a frame: every frame (undistorted and resized as prepare
    does) is standstill."""
    from sparsenav.config import RootConfig
    from sparsenav.data.asl import AslSequence
    from sparsenav.data.preprocess import prepare

    cfg = RootConfig()
    seq = AslSequence(euroc_dir)
    steps = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 1e-3  # the premise: real stationary frames
    p = prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)
    m = p.motion
    rec = GroundRecorder(len(m.images))
    track_sequence(m.images, m.camera.K, cfg.motion, consumers=(rec,))
    tr = rec.result()
    assert tr.standstill[1:].all(), tr.flow_median_px
    det = StandstillDetector(m.camera.K, (m.images.shape[2], m.images.shape[1]))
    assert det.cfg.standstill_px > np.nanmax(tr.flow_median_px[1:])
