"""The training recipe of ``NavigationModel.fit`` (paper Fig. 1, section 3), one function a step.

``fit_model(model, sequences, ...)`` runs, in order (the decisions behind each step are in
docs/decisions.md):

1. :func:`training_set` — the augmented copies of the training sequences, their samples,
   targets, turn labels and validation groups (``training.samples``), and the mean
   training motion (the warm-up motion, the constant-motion floor, the corrector's speed).
2. :func:`front_ends` — per sample, by ``training.features``: the motion front-end's
   dense-flow features (``motion``), the corrector's geometric input g (ORB-100 given, or
   the flow odometry on the front-end's own flows), and/or the paper's sparse codes of the
   4-layer network pre-trained by GSCNG (``codes``, stage 1 of section 3).
3. :func:`turn_classifier` — the boosted information-extreme classifier (eq. 5, 13-15) on
   the selected, unskipped samples; its trees stay fixed during the annealing.
4. :func:`readout_weights` — the block weights of the read-out's input [motion, codes, g]
   (the code share chosen by validation by sequence when both feature blocks are read).
5. :func:`anneal_filters` — the simulated-annealing fine-tuning of the filters (Fig. 3,
   eq. 19) maximising J of eq. 6, ε by validation by sequence, then the frozen extractor
   and the classifier re-trained on its codes.
6. :func:`fit_readout_step` — the OI-ELM of eq. 16-18 with its penalty and node counts per
   output chosen by validation by sequence; in corrector mode the correction of g, shrunk
   so that no validation fold gets worse than g (``training.readout``).
7. :func:`summarise` — the model's ``summary_`` (criterion J, choices, counts, timings).

Each step reads and writes a :class:`FitState`; ``fit_model`` sets the trained attributes
of the model at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sparsenav.errors import DataError, UsageError
from sparsenav.models.labels import N_CLASSES
from sparsenav.training.criterion import complex_criterion
from sparsenav.training.geometric import fill_geometric
from sparsenav.training.inputs import classifier_matrix, readout_matrix

if TYPE_CHECKING:
    from sparsenav.training.model import NavigationModel

__all__ = ["FitState", "fit_model", "training_set", "front_ends", "turn_classifier", "readout_weights",
           "anneal_filters", "fit_readout_step", "summarise", "column_weights"]


def _log(progress: bool, msg: str) -> None:
    if progress:
        import sys

        print(msg, file=sys.stderr, flush=True)


@dataclass
class FitState:
    """What the steps of the recipe hand on (rows: the training samples of ``ts``)."""

    model: NavigationModel
    sequences: list  #: the prepared training sequences
    geometric: list | None  #: per sequence the ORB unit motions (corrector with the ORB partner)
    init: NavigationModel | None
    anneal: bool
    progress: bool
    ts: Any = None  #: the ``training.samples.TrainingSet``
    M_r: np.ndarray | None = None  #: motion block of the read-out
    M_c: np.ndarray | None = None  #: motion block of the classifier
    G: np.ndarray | None = None  #: the corrector's geometric input g
    tilt: np.ndarray | None = None  #: the camera's tilt from level per sample (a ground prior's gate)
    C: np.ndarray | None = None  #: code features
    ext: Any = None  #: the extractor being trained (codes)
    cache: Any = None  #: lower-layer maps kept for the annealing
    sel: np.ndarray | None = None  #: rows that train the classifier
    pool: np.ndarray | None = None  #: unskipped rows (the classifier's candidates)
    trees: Any = None  #: the classifier whose trees stay fixed during the annealing
    sizes: dict = field(default_factory=dict)
    cw: np.ndarray | None = None  #: column weights of the read-out input
    c_now: float = 1.0  #: complexity C of the network (eq. 6)
    c_min: float = 1.0
    history: dict | None = None
    ann_info: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    t0: float = 0.0

    @property
    def tag(self) -> str:
        return f"[{self.model.name}]"

    @property
    def cfg(self) -> Any:
        return self.model.config

    @property
    def g_block(self) -> np.ndarray | None:
        """The g columns of the read-out's input: a corrector's g; a prior's g gates the read-out instead."""
        return self.G if self.model.prior is None else None

    @property
    def target(self) -> np.ndarray:
        """What the read-out learns: the motion in units of camera height, or in corrector mode its
        correction of g."""
        Y = self.ts.targets_h
        return Y if (self.G is None or self.model.prior is not None) else Y - self.G


def column_weights(cfg: Any, sizes: dict[str, int], code_share: float) -> tuple[np.ndarray, dict[str, float]]:
    """Per-column factors of the read-out input [motion, codes, g] (``frontends.block_weights``), and
    each block's share of the input variance."""
    from sparsenav.training.frontends import block_weights

    names = [n for n in ("motion", "codes", "g") if sizes.get(n)]
    feat = {"motion": 1.0 - code_share if "codes" in names else 1.0, "codes": code_share if "motion" in names else 1.0}
    g_share = cfg.training.geometric_share if "g" in names else 0.0
    shares = [feat[n] * (1.0 - g_share) if n != "g" else g_share for n in names]
    return block_weights([sizes[n] for n in names], shares), {n: float(s) for n, s in zip(names, shares)}


def _checked_inputs(model: NavigationModel, sequences: list, geometric: list | None, init: NavigationModel | None,
                    anneal: bool | None, progress: bool) -> FitState:
    """The prepared sequences and the options, checked before any work."""
    from sparsenav.training.model import prepared_for

    cfg = model.config
    model.check_config()
    if not sequences:
        raise UsageError("Training needs at least one sequence.")
    sequences = [prepared_for(s, cfg, progress) for s in sequences]
    if model.partner == "orb":
        if geometric is None or len(geometric) != len(sequences):
            raise UsageError("Corrector mode with the ORB partner needs the ORB unit motions of every training "
                             "sequence (geometric=...).")
        for seq, g in zip(sequences, geometric):
            if len(g) != len(seq.images):
                raise DataError(f"The geometric motions of {seq.name} have {len(g)} rows for {len(seq.images)} frames.")
    else:
        geometric = None
    if init is not None:
        init.check_fitted()
        if init.k1 != model.k1:
            raise UsageError(f"--init model has K1 = {init.k1} but the configuration asks for K1 = {model.k1}.")
        if model.uses_codes and init.uses_codes:
            cfg.extractor = init.config.extractor.model_copy(deep=True)
    do_anneal = (cfg.training.annealing.enabled if init is None else False) if anneal is None else bool(anneal)
    do_anneal = do_anneal and model.uses_codes and cfg.training.annealing.epochs_max > 0
    return FitState(model=model, sequences=sequences, geometric=geometric, init=init, anneal=do_anneal, progress=progress,
                    t0=time.perf_counter())


# ---- 1. training set ----------------------------------------------------------------------------
def training_set(st: FitState) -> None:
    """Step 1: the training samples (``training.samples.assemble``) and the mean training motion."""
    from sparsenav.training.samples import assemble, per_height, reference_height

    model = st.model
    # mean training speed and motion of the original sequences, in metres (the floor, the summary) and in
    # units of camera height (the warm-up motion and the corrector's speed prior the model scales at run time)
    model.reference_height_, _ = reference_height(st.sequences)
    steps = np.concatenate([np.asarray(s.targets(), float)[1:] for s in st.sequences])
    steps_h = np.concatenate([per_height(np.asarray(s.targets(), float)[1:], s.step_heights(model.reference_height_)[1:])
                              for s in st.sequences])
    model.mean_speed_ = float(np.nanmean(np.hypot(steps[:, 0], steps[:, 1])))
    model.mean_motion_ = np.nanmean(steps, axis=0)
    model.mean_speed_h_ = float(np.nanmean(np.hypot(steps_h[:, 0], steps_h[:, 1])))
    model.mean_motion_h_ = np.nanmean(steps_h, axis=0)
    heights = [np.asarray(s.heights, float) for s in st.sequences if s.heights is not None]
    model.training_heights_ = {
        "reference_m": model.reference_height_,
        "min_m": float(min(h.min() for h in heights)) if heights else None,
        "max_m": float(max(h.max() for h in heights)) if heights else None,
        "sources": sorted({s.height_source for s in st.sequences if s.heights is not None and s.height_source}),
        "sequences_without": [s.name for s in st.sequences if s.heights is None],
    }
    partner = model.partner
    _log(st.progress, f"{st.tag} training set: {len(st.sequences)} sequence(s), features {model.feature_set}, mode "
                      f"{model.mode}" + (f" (partner {partner})" if partner else ""))
    st.ts = assemble(st.sequences, st.cfg, st.geometric, need_partner=partner)
    st.notes = list(st.ts.notes)
    if st.ts.n < 4:
        raise DataError(f"Too few training samples ({st.ts.n}).")


# ---- 2. front-ends --------------------------------------------------------------------------------
def front_ends(st: FitState) -> None:
    """Step 2: the motion blocks, the geometric input g and the code features of every sample."""
    from sparsenav.training import codes as codes_stage
    from sparsenav.training.frontends import motion_track, stacked_flows

    model, cfg, ts = st.model, st.cfg, st.ts
    partner = model.partner
    t = time.perf_counter()
    tracks: list = []
    if model.inputs.motion_frames:
        _log(st.progress, f"{st.tag} motion front-end: dense flow of {len(ts.copies)} copies")
        tracks = [motion_track(c.seq, cfg, with_partner=partner == "flow", progress=st.progress) for c in ts.copies]
        if partner == "flow":
            for c, tr in zip(ts.copies, tracks):
                c.g_unit = tr.partner.unit_motions()
        if model.uses_motion:
            mc = cfg.motion
            ccols = list(model.inputs.classifier_columns)
            st.M_r = np.concatenate([stacked_flows(tr.features, c.indices, mc.readout_flows)
                                     for c, tr in zip(ts.copies, tracks)])
            st.M_c = np.concatenate([stacked_flows(tr.features, c.indices, mc.classifier_flows)[:, ccols]
                                     for c, tr in zip(ts.copies, tracks)])
    if partner is not None and model.inputs.ground_scaled:  # the partner's direction, the ground's speed
        st.G = np.concatenate([model.partner_input(c.g_unit, model.ground_speed_h(tr.ground, c.seq.motion.level_rotations())[0])[0]
                               [c.indices] for c, tr in zip(ts.copies, tracks)])
    elif partner is not None:
        st.G = np.concatenate([fill_geometric(c.g_unit, model.mean_speed_h_, model.max_geometric_yaw)[c.indices]
                               for c in ts.copies])
    elif model.prior == "ground":  # the ground estimate's own motion over height, levelled, the read-out corrects it
        st.G = np.concatenate([model.ground_input(tr.ground, c.seq.motion.level_rotations(),
                                                  yaw_fallback=model.yaw_fallback(tr.features),
                                                  heading=model.heading_change(c.seq.attitudes))[c.indices]
                               for c, tr in zip(ts.copies, tracks)])
        st.tilt = np.concatenate([model.camera_tilt(tr.ground, c.seq.motion.level_rotations())[c.indices]
                                  for c, tr in zip(ts.copies, tracks)])
    st.timings["motion_s"] = time.perf_counter() - t

    t = time.perf_counter()
    if model.uses_codes:
        from sparsenav.features.network import ConvSparseExtractor

        init = st.init
        if init is not None and init.uses_codes:
            st.ext = ConvSparseExtractor.from_arrays(cfg.extractor, init.extractor_arrays_, init.extractor_meta_)
            st.timings["stage1_gscng_s"] = 0.0
        else:
            _log(st.progress, f"{st.tag} stage 1/3: GSCNG pre-training of the extractor")
            st.ext = codes_stage.pretrain(ts, cfg, st.progress)
            st.timings["stage1_gscng_s"] = time.perf_counter() - t
        st.C, st.cache = codes_stage.code_features(st.ext, ts, cfg, keep_cache=st.anneal, progress=st.progress)
    st.timings["features_s"] = time.perf_counter() - t


# ---- 3. turn classifier ----------------------------------------------------------------------------
def turn_classifier(st: FitState) -> None:
    """Step 3: the classifier's samples and its trees (kept fixed while the filters are annealed).

    Frame-skipped copies teach the read-out speeds; a turn label covers a time window
    (``labels.lookahead`` frames) that a skipped copy does not keep, so they do not train the
    classifier."""
    from sparsenav.models.labels import balanced_selection

    cfg, ts = st.cfg, st.ts
    unskipped = np.concatenate([np.full(len(c.indices), c.skip == 1) for c in ts.copies])
    st.pool = np.flatnonzero(unskipped)
    if cfg.labels.selection == "balanced":
        st.sel = st.pool[np.asarray(balanced_selection(ts.labels[st.pool], cfg.labels.n_per_class,
                                                       cfg.classifier.random_state), int)]
    else:
        st.sel = st.pool
    if len(st.sel) == 0:
        raise DataError("No labelled samples to train the turn classifier.")
    st.trees = st.model.new_classifier().fit(classifier_matrix(st.M_c, st.C)[st.sel], ts.labels[st.sel])


# ---- 4. read-out weights ------------------------------------------------------------------------------
def readout_weights(st: FitState) -> None:
    """Step 4: the column weights of the read-out input (the code share by validation when both
    feature blocks are read) and the complexity terms of J."""
    from sparsenav.training import codes as codes_stage

    st.sizes = {"motion": 0 if st.M_r is None else st.M_r.shape[1], "codes": 0 if st.C is None else st.C.shape[1],
                "g": 0 if st.G is None or st.model.prior is not None else 3}  # a prior's g gates the read-out, not its input
    code_share = _choose_code_share(st) if (st.M_r is not None and st.C is not None) else 1.0
    st.cw, st.model.block_shares_ = column_weights(st.cfg, st.sizes, code_share)
    st.c_now = float(st.ext.complexity()) if st.ext is not None else 1.0
    st.c_min = float(codes_stage.reference_complexity(st.ext, st.cfg)) if st.ext is not None else 1.0


def _choose_code_share(st: FitState) -> float:
    """``motion+codes``: the code block's share of the read-out's input variance, chosen among
    ``training.code_shares`` by the read-out's own validation by sequence."""
    from sparsenav.training.readout import new_elm, validation_error

    X = readout_matrix(st.M_r, st.C, st.g_block)
    target = st.target
    scores = {}
    for s in st.cfg.training.code_shares:
        cw, _ = column_weights(st.cfg, st.sizes, float(s))
        e = new_elm(st.cfg.elm).fit(X, target, groups=st.ts.groups, column_weights=cw)
        scores[float(s)] = validation_error(e)
    best = min(scores, key=lambda k: np.inf if scores[k] is None else scores[k])
    st.notes.append("code share chosen by validation: " + ", ".join(f"{k:g}: {v:.4f}" for k, v in scores.items() if v is not None)
                    + f" -> {best:g}")
    st.model.code_share_scores_ = scores
    return best


# ---- 5. annealing of the filters ---------------------------------------------------------------------------
def anneal_filters(st: FitState, checkpoint: str | Path | None = None, resume: str | Path | None = None) -> None:
    """Step 5: simulated annealing of the filters maximising J (eq. 6; Ē of the fixed trees' rules,
    ε by validation by sequence), then the frozen extractor, its codes, and the classifier
    re-trained on them."""
    from sparsenav.training import codes as codes_stage

    model, cfg, ts = st.model, st.cfg, st.ts
    crit = cfg.training.criterion
    _log(st.progress, f"{st.tag} stage 2/3: classifier training" + (" and simulated-annealing fine-tuning" if st.anneal else ""))
    t = time.perf_counter()
    st.ann_info = {"enabled": bool(st.anneal)}
    if st.anneal:
        eps_of = _annealing_epsilon(st, readout_matrix(st.M_r, st.C, st.g_block))

        def evaluate(F: np.ndarray) -> tuple[float, dict]:
            e_bar = float(st.trees.refit_rules(classifier_matrix(st.M_c, F)[st.sel], ts.labels[st.sel]).mean_criterion_)
            eps = eps_of(readout_matrix(st.M_r, F, st.g_block))
            v = complex_criterion(e_bar, eps, st.c_now, crit.e_max, crit.eps_min, st.c_min)
            return v.j, {**v.as_dict(), "e_bar": e_bar, "eps": eps}

        j0, _ = evaluate(st.C)
        st.history, info, st.C = codes_stage.anneal(st.ext, st.cache, cfg, evaluate, st.progress, resume=resume,
                                                     checkpoint=checkpoint)
        st.ann_info.update(info, initial_j=j0, epsilon="validation by sequence (grouped folds)")
        if info["interrupted"]:
            st.notes.append(f"annealing interrupted at iteration {info['iterations']}; the best state so far was kept")
    if st.ext is not None:
        init = st.init
        if init is not None and init.uses_codes and st.history is None:  # the very same stored arrays
            from sparsenav.features.network import ConvSparseExtractor

            model.extractor_arrays_, model.extractor_meta_ = init.extractor_arrays_, init.extractor_meta_
            model.extractor_ = ConvSparseExtractor.from_arrays(cfg.extractor, model.extractor_arrays_, model.extractor_meta_)
        else:
            model.extractor_arrays_, model.extractor_meta_, model.extractor_ = codes_stage.freeze(st.ext, cfg)
        st.C = codes_stage.recompute(model.extractor_, ts, cfg, st.cache)
    st.cache = None
    st.timings["stage2_anneal_s"] = time.perf_counter() - t
    model.annealing_history_ = st.history
    model.classifier_ = model.new_classifier().fit(classifier_matrix(st.M_c, st.C)[st.sel], ts.labels[st.sel])


def _annealing_epsilon(st: FitState, X0: np.ndarray):
    """ε of eq. 6 during the annealing: the validation MSE (standardised targets) of a small
    ELM (``training.annealing.elm_hidden`` nodes) on the grouped folds, with its penalty and
    node counts chosen once on the pre-trained features."""
    from sparsenav.models.validation import validation_folds
    from sparsenav.training.readout import new_elm

    acfg = st.cfg.training.annealing
    ecfg = st.cfg.elm
    target, cw, ts = st.target, st.cw, st.ts
    probe = new_elm(ecfg, max_hidden=acfg.elm_hidden).fit(X0, target, groups=ts.groups, column_weights=cw)
    nodes, alphas = probe.n_nodes_, probe.alpha_
    folds = validation_folds(len(target), ts.groups, ecfg.cv)
    sd = np.maximum(target.std(axis=0), 1e-12)

    def eps_of(X: np.ndarray) -> float:
        sse = np.zeros(target.shape[1])
        n = 0
        for tr, va in folds:
            e = new_elm(ecfg, max_hidden=acfg.elm_hidden, alpha=0.0, n_nodes=None).fit(X[tr], target[tr], column_weights=cw)
            e.set_choices(nodes, alphas)
            sse += (((np.asarray(e.predict(X[va])).reshape(len(va), -1) - target[va]) / sd) ** 2).sum(axis=0)
            n += len(va)
        return float(np.mean(sse / max(n, 1)))

    return eps_of


# ---- 6. read-out -----------------------------------------------------------------------------------------------
def fit_readout_step(st: FitState) -> None:
    """Step 6: the OI-ELM read-out (and the corrector's shrinkage, by MSE then by drift)."""
    from sparsenav.training.readout import drift_shrinkage, fit_gated_readout, fit_readout

    cfg, ts = st.cfg, st.ts
    _log(st.progress, f"{st.tag} stage 3/3: ELM read-out (penalty and nodes by validation over {ts.n_groups} groups)")
    t = time.perf_counter()
    if st.model.prior is not None:  # the motion from the features, moving the prior within a validated gate
        X = readout_matrix(st.M_r, st.C, None)
        st.model.readout_ = fit_gated_readout(X, ts.targets_h, ts.groups, cfg.elm, st.G, ts, column_weights=st.cw,
                                              step=cfg.evaluation.step, heights=ts.heights, tilt=st.tilt)
        return
    X = readout_matrix(st.M_r, st.C, st.g_block)
    st.model.readout_ = fit_readout(X, ts.targets_h, ts.groups, cfg.elm, g=st.G, column_weights=st.cw)
    if st.G is not None:
        drift_shrinkage(st.model.readout_, ts, st.G, step=cfg.evaluation.step, heights=ts.heights)
    st.timings["stage3_elm_s"] = time.perf_counter() - t


# ---- 7. summary --------------------------------------------------------------------------------------------------
def summarise(st: FitState) -> None:
    """Step 7: ``model.summary_`` — the criterion J of the final model, the choices made, the counts."""
    from sparsenav.training.readout import validation_error

    model, cfg, ts = st.model, st.cfg, st.ts
    crit = cfg.training.criterion
    e_bar = float(model.classifier_.mean_criterion_)
    eps = validation_error(model.readout_.elm)
    final = complex_criterion(e_bar, float("nan") if eps is None else eps, st.c_now, crit.e_max, crit.eps_min, st.c_min)
    st.timings["total_s"] = time.perf_counter() - st.t0
    Xc = classifier_matrix(st.M_c, st.C)
    train_acc = float(np.mean(np.asarray(model.classifier_.predict(Xc[st.sel])) == ts.labels[st.sel]))
    ext = st.ext
    model.summary_ = {
        "mode": model.mode,
        "features": model.feature_set,
        "partner": model.partner,
        "k1": model.k1,
        "k2": [int(k) for k in np.atleast_1d(model.extractor_.k2_)] if ext is not None else [],
        "filter_layers": [int(lay) + 1 for lay in model.extractor_.filter_layers] if ext is not None else [],
        "n_features": int(sum(st.sizes.values())),
        "n_motion_features": 0 if st.M_r is None else int(st.M_r.shape[1]),
        "n_code_features": 0 if st.C is None else int(st.C.shape[1]),
        "block_shares": model.block_shares_,
        "criterion": {**final.as_dict(), "e_bar": e_bar, "eps": eps, "C": st.c_now, "C_min": st.c_min,
                      "e_max": crit.e_max, "eps_min": crit.eps_min,
                      "epsilon": "validation MSE of the standardised targets, by sequence"},
        "annealing": st.ann_info,
        "readout": model.readout_.info,
        "classifier": {"train_accuracy": train_acc, "n_samples": int(len(st.sel)), "selection": cfg.labels.selection,
                       "class_counts": np.bincount(ts.labels[st.sel], minlength=N_CLASSES).tolist()},
        "turn_majority_class": int(np.bincount(ts.labels[st.pool], minlength=N_CLASSES).argmax()),
        "n_samples": int(ts.n), "n_groups": ts.n_groups,
        "validation": "leave one training sequence out" if len(st.sequences) >= 2 else f"{cfg.elm.cv} contiguous blocks",
        "mean_speed_m_per_frame": model.mean_speed_,
        "mean_speed_per_height": model.mean_speed_h_,
        "heights": model.training_heights_,
        "sources": [str(getattr(s, "name", f"seq{i}")) for i, s in enumerate(st.sequences)],
        "augmentation": sorted({c.kind for c in ts.copies}),
        "timings": st.timings,
        "init": st.init is not None,
        "notes": sorted(set(st.notes)),
    }


def fit_model(model: NavigationModel, sequences: list, geometric: list | None = None, progress: bool = True, *,
              init: NavigationModel | None = None, anneal: bool | None = None, checkpoint: str | Path | None = None,
              resume: str | Path | None = None) -> NavigationModel:
    """Train ``model`` on ``sequences`` by the recipe of the module docstring; returns the model."""
    st = _checked_inputs(model, sequences, geometric, init, anneal, progress)
    training_set(st)
    front_ends(st)
    turn_classifier(st)
    readout_weights(st)
    anneal_filters(st, checkpoint=checkpoint, resume=resume)
    fit_readout_step(st)
    summarise(st)
    return model
