"""NavigationModel with the paper's sparse codes (preset 'paper'): tiny end-to-end train -> save ->
load -> predict/step on synthetic frames. The motion features: tests/test_motion_pipeline.py."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from sparsenav.config import load_config
from sparsenav.errors import DataError, ModelFileError, UsageError

TINY = [
    "preprocess.width=48", "preprocess.height=48",
    "extractor.k1=3", "extractor.gscng.n_patches=400", "extractor.gscng.max_epochs=2",
    "extractor.gscng.max_nodes=12", "extractor.gscng.nu=0.6",
    "training.annealing.epochs_max=4", "training.annealing.elm_hidden=20",
    "elm.max_hidden=40", "classifier.n_estimators=3", "labels.n_per_class=8", "labels.lookahead=5",
]


def tiny_cfg(*extra):
    return load_config(None, TINY + list(extra), preset="paper")


@pytest.fixture(scope="module")
def raw_flight():
    from sparsenav.data.synthetic import SyntheticFlight

    return SyntheticFlight(length=70, seed=3, width=96, height=72)


@pytest.fixture(scope="module")
def flight(raw_flight):
    from sparsenav.data.preprocess import prepare

    return prepare(raw_flight, tiny_cfg().preprocess, progress=False)


def stream(model, raw, n, geometric=None):
    """The first ``n`` frames of ``raw`` through a fresh Navigator (the runtime's stream owner)."""
    from sparsenav.config.runtime import RuntimeConfig
    from sparsenav.runtime.stream import Navigator

    with Navigator(model, raw.camera, RuntimeConfig(orb_thread=False)) as nav:
        return [nav.process(raw.frame(i), float(raw.timestamps[i]), i,
                            geometric=None if geometric is None else geometric[i]) for i in range(n)]


@pytest.fixture(scope="module")
def trained(flight):
    from sparsenav.training.model import NavigationModel

    return NavigationModel(tiny_cfg("augment.mirror=true")).fit([flight], progress=False)


def test_summary_and_history(trained, flight):
    s = trained.summary_
    assert s["mode"] == "standalone" and s["k1"] == 3 and len(s["k2"]) >= 1
    c = s["criterion"]
    assert c["j"] == pytest.approx(c["e_ratio"] * c["eps_ratio"] * c["c_ratio"])
    assert 0 < c["c_ratio"] <= 1 and 0 <= c["eps_ratio"] <= 1
    assert s["augmentation"] == ["mirror", "original"]
    n_valid = len(flight.valid_indices(3))
    assert s["n_samples"] <= 2 * n_valid and s["features"] == "codes"
    assert s["validation"] == "5 contiguous blocks" and s["n_groups"] == 5
    h = trained.annealing_history_
    assert len(h["iteration"]) == 5 and {"j", "e_ratio", "eps_ratio", "c_ratio"} <= set(h)
    assert s["annealing"]["iterations"] == 4


def test_round_trip_identical_predictions(trained, flight, raw_flight, tmp_path):
    from sparsenav.training.model import NavigationModel

    path = tmp_path / "m.npz"
    trained.save(path)
    loaded = NavigationModel.load(path)
    assert loaded.k1 == trained.k1 and loaded.mode == trained.mode
    assert loaded.config == trained.config
    a = trained.predict_sequence(flight)
    b = loaded.predict_sequence(flight)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    motions, turns, mem = a
    assert motions.shape == (len(flight), 3) and np.all(np.isnan(motions[0]))
    np.testing.assert_array_equal(motions[1], trained.mean_motion_)  # before K1-1: the warm-up motion
    assert turns[1] == -1 and np.all(np.isnan(mem[1]))
    assert mem.shape == (len(flight), 5) and np.allclose(mem[2:].sum(axis=1), 1.0)
    stacks = flight.stacks(3, np.arange(2, 12))
    p1, p2 = trained.predict(stacks), loaded.predict(stacks)
    np.testing.assert_array_equal(p1.motions, p2.motions)
    np.testing.assert_allclose(p1.motions, motions[2:12], rtol=1e-9, atol=1e-12)  # other batch, same numbers
    np.testing.assert_array_equal(p1.turn, turns[2:12])
    # streaming: warming up until K1 frames, then the same numbers as the batch path
    outs = stream(loaded, raw_flight, 12)
    assert [o.ready for o in outs[:3]] == [False, False, True]
    np.testing.assert_array_equal(outs[1].motion, motions[1])  # the warm-up motion
    got = np.array([o.motion for o in outs[2:]])
    np.testing.assert_allclose(got, motions[2:12], rtol=1e-6, atol=1e-9)
    assert [o.turn for o in outs[2:]] == list(turns[2:12])
    assert outs[2].turn_name in ("forward", "left45", "left90", "right45", "right90")


def test_damaged_and_foreign_files_refused(trained, tmp_path):
    from sparsenav.training.model import NavigationModel
    from sparsenav.training.modelfile import MODEL_FORMAT, MODEL_VERSION, load_container, save_container

    good = tmp_path / "good.npz"
    trained.save(good)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(ModelFileError, match="damaged"):
        NavigationModel.load(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(ModelFileError, match="not a sparsenav model"):
        NavigationModel.load(foreign)
    arrays, meta = load_container(good, MODEL_FORMAT, MODEL_VERSION)
    other = tmp_path / "v99.npz"
    save_container(other, arrays, meta, MODEL_FORMAT, 99)
    with pytest.raises(ModelFileError, match="format version 99"):
        NavigationModel.load(other)
    with pytest.raises(ModelFileError, match="does not exist"):
        NavigationModel.load(tmp_path / "none.npz")
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __meta__=np.array([{"format": MODEL_FORMAT}], dtype=object))
    with pytest.raises(ModelFileError):
        NavigationModel.load(pickled)
    assert zipfile.is_zipfile(good)


def test_a_model_file_without_a_later_key_reads_the_value_it_was_trained_with(trained, tmp_path):
    """``LEGACY_DEFAULTS``: a model file written before ``motion.patch_size`` and ``motion.patch_stride`` existed
    loads with the preset's (null), not today's default stride of 8; a file that has the keys keeps its own."""
    from sparsenav.config import MotionConfig
    from sparsenav.training.model import NavigationModel
    from sparsenav.training.modelfile import MODEL_FORMAT, MODEL_VERSION, load_container, save_container

    assert MotionConfig().patch_stride == 8 and MotionConfig().finest_scale == 0
    good = tmp_path / "good.npz"
    trained.save(good)
    arrays, meta = load_container(good, MODEL_FORMAT, MODEL_VERSION)
    assert NavigationModel.load(good).config.motion.patch_stride == trained.config.motion.patch_stride
    for k in ("patch_size", "patch_stride"):
        del meta["config"]["motion"][k]
    old = tmp_path / "old.npz"
    save_container(old, arrays, meta, MODEL_FORMAT, MODEL_VERSION)
    m = NavigationModel.load(old).config.motion
    assert m.patch_size is None and m.patch_stride is None


def test_corrector_mode(flight, raw_flight, tmp_path):
    from sparsenav.training.model import NavigationModel

    rng = np.random.default_rng(0)
    t = flight.targets()
    unit = t / np.maximum(np.hypot(t[:, :1], t[:, 1:2]), 1e-9)
    unit[:, 2] = t[:, 2] + rng.normal(0, 0.01, len(t))
    unit[0] = 0.0
    unit[10] = 0.0  # an ORB failure: held from the previous frame
    m = NavigationModel(tiny_cfg("training.mode=corrector", "training.annealing.epochs_max=0")).fit(
        [flight], geometric=[unit], progress=False)
    assert m.mode == "corrector"
    with pytest.raises(UsageError, match="geometric"):
        m.predict_sequence(flight)
    a = m.predict_sequence(flight, geometric=unit)
    m.save(tmp_path / "c.npz")
    b = NavigationModel.load(tmp_path / "c.npz").predict_sequence(flight, geometric=unit)
    np.testing.assert_array_equal(a[0], b[0])
    # the stream with the same per-frame geometric motions gives the batch numbers
    outs = stream(m, raw_flight, 14, geometric=unit)
    np.testing.assert_allclose(np.array([o.motion for o in outs[2:]]), a[0][2:14], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(outs[10].geometric, outs[9].geometric)  # an ORB failure holds the previous g
    np.testing.assert_array_equal(outs[1].motion, outs[1].geometric)  # warming up: g itself
    with pytest.raises(UsageError, match="Corrector mode with the ORB partner needs"):
        NavigationModel(tiny_cfg("training.mode=corrector")).fit([flight], progress=False)


def test_init_keeps_dictionaries(trained, flight):
    from sparsenav.training.model import NavigationModel

    m = NavigationModel(tiny_cfg()).fit([flight], progress=False, init=trained)
    assert m.summary_["init"] and not m.summary_["annealing"]["enabled"]
    for a, b in zip(m.extractor_.get_filters(), trained.extractor_.get_filters()):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(UsageError, match="K1"):
        NavigationModel(tiny_cfg("extractor.k1=4")).fit([flight], progress=False, init=trained)


def test_bad_inputs(trained, raw_flight):
    from sparsenav.training.model import NavigationModel

    with pytest.raises(UsageError):
        NavigationModel(tiny_cfg()).fit([], progress=False)
    with pytest.raises(UsageError, match="not trained"):
        NavigationModel(tiny_cfg()).predict(np.zeros((1, 3, 48, 48), np.float32))
    with pytest.raises(DataError, match="shape"):
        trained.predict(np.zeros((1, 5, 48, 48), np.float32))
    from sparsenav.runtime.stream import Navigator

    with pytest.raises(DataError), Navigator(trained, raw_flight.camera) as nav:
        nav.process(np.zeros((2, 48, 48), np.uint8), 0.0)


def test_run_protocol_writes_results_folder(tmp_path):
    from sparsenav.experiments.protocols import DataSpec, results_markdown, run_protocol

    cfg = tiny_cfg("training.annealing.epochs_max=2")
    train = [DataSpec("synthetic", length=50, seed=4, frames=(0, 40))]
    ev = DataSpec("synthetic", length=50, seed=4, frames=(30, 50))
    s = run_protocol("tiny", train, ev, cfg, tmp_path, lengths=[2.0, 4.0], progress=False)
    methods = [r["method"] for r in s["rows"]]
    assert methods == ["model", "corrector", "orb100", "orb100_const", "floor", "planar_truth"]
    for m in methods:
        assert (tmp_path / m / "poses_kitti.txt").is_file() and (tmp_path / m / "metrics.json").is_file()
        assert np.loadtxt(tmp_path / m / "poses_kitti.txt").shape == (20, 12)
    for f in ("summary.json", "gt_poses_kitti.txt", "model.npz", "corrector_model.npz", "trajectories.png"):
        assert (tmp_path / f).is_file(), f
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["protocol"] == "tiny" and saved["eval"] == ev.label and saved["train"] == [train[0].label]
    rows = {r["method"]: r for r in saved["rows"]}
    assert rows["orb100"]["turn_acc"] is None and 0.0 <= rows["model"]["turn_acc"] <= 1.0
    assert all(np.isfinite(rows[m]["t_err_pct"]) for m in methods)
    assert all(np.isfinite(rows[m]["t_err_planar_pct"]) for m in methods)
    assert rows["planar_truth"]["t_err_planar_pct"] < 1e-9
    assert "| floor |" in results_markdown([saved])


def test_run_protocol_planar_truth_of_a_drone_is_its_level_frame_truth(tmp_path):
    """A source with the body's attitude (a drone that climbs, pitches and rolls): the planar truth of the planar
    metric is its planar level-frame truth (``geometry.planar_ground_truth``, what ``run`` and ``flights`` judge it
    against), not its 3-D poses: the planar-truth row scores on the devkit metric and is exact on the planar one."""
    from sparsenav.data.sources import open_sequences
    from sparsenav.experiments.protocols import DataSpec, run_protocol
    from sparsenav.geometry import planar_ground_truth

    ev = DataSpec("synthetic", flight="drone", length=80, seed=5, frames=(0, 80))
    s = run_protocol("drone", [DataSpec("synthetic", length=50, seed=4, frames=(0, 40))], ev,
                     tiny_cfg("training.annealing.epochs_max=2"), tmp_path, lengths=[2.0, 4.0], progress=False,
                     methods=("model",))
    rows = {r["method"]: r for r in s["rows"]}
    assert rows["planar_truth"]["t_err_pct"] > 1.0 and rows["planar_truth"]["t_err_planar_pct"] < 1e-9
    (seq,) = open_sequences([ev])
    want = planar_ground_truth(np.asarray(seq.poses, float), seq.attitudes, seq.camera_tilt)
    got = np.loadtxt(tmp_path / "planar_truth" / "poses_kitti.txt").reshape(-1, 3, 4)
    np.testing.assert_allclose(got, (np.linalg.inv(want[0]) @ want)[:, :3], atol=1e-6)
