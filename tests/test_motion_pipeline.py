"""The default model (motion features): training set and groups, read-out choices, corrector shrinkage,
and generalisation to unseen frames and speeds on the real KITTI frames."""

from __future__ import annotations

import numpy as np
import pytest

from sparsenav.config import load_config
from sparsenav.data.preprocess import prepare
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.errors import ModelFileError
from sparsenav.training.model import NavigationModel

SMALL = ["preprocess.width=48", "preprocess.height=48", "motion.width=96", "elm.max_hidden=60",
         "classifier.n_estimators=3", "extractor.k1=3", "labels.lookahead=5"]


def _prep(seq, cfg):
    return prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)


def test_groups_never_put_one_sequence_on_both_sides():
    from sparsenav.models.validation import validation_folds
    from sparsenav.training.samples import assemble

    cfg = load_config(None, SMALL)  # mirror and skip 2, 3 by default
    a = _prep(SyntheticFlight(length=40, seed=1, width=96, height=72), cfg)
    b = _prep(SyntheticFlight(length=30, seed=2, width=96, height=72), cfg)
    ts = assemble([a, b], cfg)
    assert {c.kind for c in ts.copies} == {"original", "mirror", "skip2", "skip3", "mirror+skip2", "mirror+skip3"}
    np.testing.assert_array_equal(ts.groups, ts.origin)  # one group per training sequence, copies included
    for tr, va in validation_folds(ts.n, ts.groups):
        assert set(ts.origin[tr]).isdisjoint(ts.origin[va])
    # one sequence: contiguous blocks of its frames; a copy's frame is in its original frame's block
    one = assemble([a], cfg)
    assert one.n_groups == cfg.elm.cv
    block = {}
    for c, sl in zip(one.copies, one.slices()):
        src = np.asarray(c.seq.source_index)[c.indices]
        for s_, g in zip(src, one.groups[sl]):
            block.setdefault(int(s_), set()).add(int(g))
    assert all(len(g) == 1 for g in block.values())  # no frame in two blocks
    firsts = [min(f for f, g in block.items() if k in g) for k in range(cfg.elm.cv)]
    assert firsts == sorted(firsts)  # the blocks follow the frames in order


def test_shrinkage_never_makes_a_fold_worse():
    from sparsenav.training.readout import shrinkage

    rng = np.random.default_rng(0)
    r = rng.normal(size=(200, 3))  # residuals y - g
    c = r.copy()
    c[:, 1] = -r[:, 1]  # a correction pointing the wrong way
    c[:100, 2] = 2.0 * r[:100, 2]  # right direction, twice too long, on the first fold
    c[100:, 2] = 0.5 * r[100:, 2]  # half of it on the second
    folds = [np.arange(100), np.arange(100, 200)]
    s = shrinkage(c, r, folds)
    assert s[0] == pytest.approx(1.0)  # exact correction
    assert s[1] == 0.0  # g passes unchanged
    assert s[2] == pytest.approx(0.5, rel=1e-9)  # the smallest fold optimum
    for ix in folds:
        for k in range(3):
            assert np.mean((r[ix, k] - s[k] * c[ix, k]) ** 2) <= np.mean(r[ix, k] ** 2) + 1e-12


def test_motion_model_summary_and_round_trip(tmp_path):
    cfg = load_config(None, SMALL)
    a = _prep(SyntheticFlight(length=50, seed=3, width=96, height=72), cfg)
    b = _prep(SyntheticFlight(length=40, seed=4, width=96, height=72), cfg)
    m = NavigationModel(cfg).fit([a, b], progress=False)
    s = m.summary_
    assert s["features"] == "motion" and s["validation"] == "leave one training sequence out" and s["n_groups"] == 2
    assert s["k2"] == [] and s["n_code_features"] == 0 and s["n_motion_features"] > 100
    assert s["readout"]["n_folds"] == 2 and len(s["readout"]["nodes_per_output"]) == 3
    assert 0.0 <= s["criterion"]["eps"] and s["criterion"]["c_ratio"] == 1.0
    path = tmp_path / "m.npz"
    m.save(path)
    got = NavigationModel.load(path).predict_sequence(a)
    for x, y in zip(m.predict_sequence(a), got):
        np.testing.assert_array_equal(x, y)
    # a model file of the previous format is refused with one sentence
    from sparsenav.training.modelfile import MODEL_FORMAT, MODEL_VERSION, load_container, save_container

    arrays, meta = load_container(path, MODEL_FORMAT, MODEL_VERSION)
    # a file written before ``motion.resize`` existed was trained on one-step area shrinks, the default, and is read so
    before = {**meta, "config": {**meta["config"], "motion": {k: v for k, v in meta["config"]["motion"].items() if k != "resize"}}}
    save_container(tmp_path / "before.npz", arrays, before, MODEL_FORMAT, MODEL_VERSION)
    assert NavigationModel.load(tmp_path / "before.npz").config.motion.resize == "area" == m.config.motion.resize
    old = tmp_path / "v2.npz"
    save_container(old, arrays, meta, MODEL_FORMAT, 2)
    with pytest.raises(ModelFileError, match="format version 2"):
        NavigationModel.load(old)


def test_motion_plus_codes_chooses_the_code_share_by_validation():
    cfg = load_config(None, SMALL + ["training.features=motion+codes", "training.annealing.epochs_max=2",
                                     "training.annealing.elm_hidden=10", "extractor.gscng.n_patches=300",
                                     "extractor.gscng.max_epochs=2", "extractor.gscng.max_nodes=8",
                                     "training.code_shares=[0.0, 0.5]", "augment.skip=[]"])
    a = _prep(SyntheticFlight(length=40, seed=3, width=96, height=72), cfg)
    b = _prep(SyntheticFlight(length=40, seed=4, width=96, height=72), cfg)
    m = NavigationModel(cfg).fit([a, b], progress=False)
    assert set(m.code_share_scores_) == {0.0, 0.5}
    share = m.summary_["block_shares"]["codes"]
    assert share == min(m.code_share_scores_, key=m.code_share_scores_.get)
    assert m.summary_["annealing"]["iterations"] == 2 and m.summary_["n_code_features"] > 0


@pytest.mark.slow
@pytest.mark.realdata
def test_trained_on_two_sequences_beats_the_floor_on_the_third(kitti_root):
    """Leave one sequence out on the real frames (the loso fold of 07): trained on 00[0:200] and 03[0:400],
    evaluated on 07[0:160], which it never saw; a clear margin over the constant-motion floor in both
    errors (measured: 4.3 % / 6.7 deg/100 m against 69 % / 202), and below ORB-100's drift on these frames
    (11 % / 53 with the ground-truth step scale)."""
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.evaluation.metrics import evaluate_trajectory
    from sparsenav.geometry import integrate_motions

    cfg = load_config(None, ["elm.max_hidden=300"])
    train = [_prep(KittiSequence(kitti_root, s).select(0, n), cfg) for s, n in (("00", 200), ("03", 400))]
    test = _prep(KittiSequence(kitti_root, "07").select(0, 160), cfg)
    m = NavigationModel(cfg).fit(train, progress=False)
    mot = m.predict_sequence(test)[0]
    lengths = [10, 20, 30, 40, 50]
    e = evaluate_trajectory(test.poses, integrate_motions(mot), lengths=lengths)
    floor = np.tile(m.mean_motion_, (len(mot), 1))
    f = evaluate_trajectory(test.poses, integrate_motions(floor), lengths=lengths)
    assert e["t_err_pct"] < 0.2 * f["t_err_pct"] and e["r_err_deg_per_100m"] < 0.1 * f["r_err_deg_per_100m"], (e, f)
    assert e["t_err_pct"] < 8.0 and e["r_err_deg_per_100m"] < 10.0, e


@pytest.mark.realdata
def test_frame_skip_augmentation_works_at_two_and_three_times_the_training_speed(kitti_root):
    """Trained on 00[0:100] (frame skipping on by default), run on the same sequence's other frames with
    every second frame dropped (twice the training speed): the default model (the ground prior) is far
    better than the floor, which moves at the training speed; at twice and at three times the speed its
    translation error is lower than that of the same model trained without the augmentation (when written:
    8.5 against 9.9 % and 9.5 against 11.6 %). (A read-out alone, ``training.prior=none``, no longer under-reads
    three times the speed without the augmentation on this sequence since the default flow has no pull towards
    its prior: median ratio 0.94 without, 1.09 with; 0.81 and 1.05 with the preset's flow. On ``loso`` the
    augmentation lowers the default model's t_err at 2x and 3x from 6.4 and 11.1 % to 5.3 and 8.7: docs/results.md,
    section 3.)"""
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.evaluation.metrics import evaluate_trajectory
    from sparsenav.geometry import integrate_motions

    lengths = [10, 20, 30, 40]

    def fit_and_run(*sets, skip=2):
        cfg = load_config(None, ["elm.max_hidden=300", *sets])
        train = _prep(KittiSequence(kitti_root, "00").select(0, 100), cfg)
        fast = _prep(KittiSequence(kitti_root, "00").select(100, 200), cfg).skipped(skip)
        m = NavigationModel(cfg).fit([train], progress=False)
        mot = m.predict_sequence(fast)[0]
        lens = lengths if skip == 2 else lengths[:3]
        return m, fast, evaluate_trajectory(fast.poses, integrate_motions(mot), lengths=lens)

    m, fast, e = fit_and_run()
    floor = np.tile(m.mean_motion_, (len(fast), 1))
    f = evaluate_trajectory(fast.poses, integrate_motions(floor), lengths=lengths)
    assert e["t_err_pct"] < 0.4 * f["t_err_pct"] and e["r_err_deg_per_100m"] < 0.5 * f["r_err_deg_per_100m"], (e, f)
    _, _, e_plain = fit_and_run("augment.skip=[]")
    assert e["t_err_pct"] < e_plain["t_err_pct"], (e, e_plain)
    _, _, a = fit_and_run(skip=3)
    _, _, a_plain = fit_and_run("augment.skip=[]", skip=3)
    assert a["t_err_pct"] < a_plain["t_err_pct"], (a, a_plain)
