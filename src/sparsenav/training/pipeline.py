"""NavigationModel: front-ends + regularised OI-ELM + turn classifier (paper Fig. 1, section 3).

The recipe of ``fit`` (the decisions behind each step are in docs/decisions.md):

1. **Training set** (``training.samples``): the augmented copies of the training sequences,
   their samples, targets, turn labels and validation groups (one per training sequence,
   or contiguous blocks of a single sequence).
2. **Front-ends** (``training.frontends``, ``training.codes``), by ``training.features``:
   the motion front-end's dense-flow features (``motion``), and/or the paper's sparse codes
   of the 4-layer network, pre-trained by GSCNG (``codes``, stage 1 of section 3). In
   corrector mode the partner's geometric input g: ORB-100 (given) or the flow odometry on
   the front-end's own flows (``training.geometric``).
3. **Turn classifier**: the boosted information-extreme classifier (eq. 5, 13-15) on the
   balanced n_z selection, fed the motion of the last ``motion.classifier_flows`` flows
   and/or the codes.
4. **Fine-tuning of the filters by simulated annealing** (Fig. 3, eq. 19) when there are
   codes, maximising J of eq. 6 with ε measured by validation by sequence.
5. **Read-out** (``training.readout``): the OI-ELM of eq. 16-18 with the ridge penalty and
   node count per output chosen by validation by sequence; in corrector mode it learns
   the correction of g, shrunk so that no validation fold gets worse than g.

``predict_sequence`` (a whole ``PreparedSequence``) and ``step`` (one frame at a time) give
the same numbers. Before the first full stack (frames 1..K1-2) both report the **warm-up
motion**: the mean training motion (``warmup_motion``), or in corrector mode the partner's
scaled motion g of that frame (the corrector's output with no correction); one rule, here,
for the batch path, the streaming loop (``last_warmup_motion``) and the protocols.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.config import RootConfig
from sparsenav.errors import DataError, ModelFileError, UsageError
from sparsenav.training.criterion import complex_criterion
from sparsenav.training.geometric import fill_geometric, geometric_ok, max_yaw_rad
from sparsenav.training.modelfile import load_container, save_container

__all__ = ["NavigationModel", "Prediction", "StepResult", "TURN_NAMES", "MODEL_FORMAT", "MODEL_VERSION"]

MODEL_FORMAT = "sparsenav.navigation-model"
MODEL_VERSION = 3  # 3: feature sets (motion front-end), ridge read-out, corrector shrinkage, flow partner
TURN_NAMES = ("forward", "left45", "left90", "right45", "right90")
N_CLASSES = 5
_BATCH = 32


@dataclass
class Prediction:
    motions: np.ndarray  #: (n, 3) dx, dz (m), yaw (rad)
    turn: np.ndarray  #: (n,) int class index
    memberships: np.ndarray  #: (n, 5) eq. 5 memberships, normalised


@dataclass
class StepResult:
    index: int  #: number of frames given to ``step`` before this one
    motion: np.ndarray  #: (3,)
    turn: int
    turn_name: str
    memberships: np.ndarray  #: (5,)
    geometric: np.ndarray | None = None  #: the scaled geometric motion g used (corrector mode)


def _log(progress: bool, msg: str) -> None:
    if progress:
        import sys

        print(msg, file=sys.stderr, flush=True)


def _blas_limit(n: int | None):
    """Context limiting the BLAS / OpenMP thread pools to ``n`` threads (None: unchanged)."""
    import contextlib

    if n is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=int(n))


def _memberships5(clf: Any, X: np.ndarray) -> np.ndarray:
    """Normalised memberships over the 5 classes (absent training classes get 0)."""
    p = np.asarray(clf.predict_proba(X), float)
    classes = np.asarray(getattr(clf, "classes_", np.arange(p.shape[1]))).astype(int)
    out = np.zeros((len(X), N_CLASSES))
    out[:, classes] = p
    return out


def _prepared(seq: Any, cfg: RootConfig, progress: bool) -> Any:
    """A ``PreparedSequence`` as the model needs it (raw sequences are prepared here)."""
    if hasattr(seq, "images") and hasattr(seq, "valid_indices"):
        return seq
    from sparsenav.data.preprocess import prepare

    return prepare(seq, cfg.preprocess, progress=progress, motion=cfg.motion)


class NavigationModel:
    """The navigation system of Fig. 1 (see the module docstring for the recipe)."""

    def __init__(self, cfg: RootConfig | None = None) -> None:
        self.config = cfg if cfg is not None else RootConfig()
        self.name = "model"
        self._reset_buffers()

    # -- properties -------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.config.training.mode

    @property
    def k1(self) -> int:
        return self.config.extractor.k1

    @property
    def feature_set(self) -> str:
        return self.config.training.features

    @property
    def uses_motion(self) -> bool:
        return "motion" in self.feature_set

    @property
    def uses_codes(self) -> bool:
        return "codes" in self.feature_set

    @property
    def partner(self) -> str | None:
        """The corrector's geometric partner (``orb`` or ``flow``), None in standalone mode."""
        return self.config.training.partner if self.mode == "corrector" else None

    @property
    def needs_motion_frames(self) -> bool:
        """Whether ``step`` needs the working-size frame (motion features or the flow partner)."""
        return self.uses_motion or self.partner == "flow"

    @property
    def warmup_motion(self) -> np.ndarray:
        """The motion reported before the first full stack: the mean training motion."""
        self._check_fitted()
        return np.asarray(self.mean_motion_, float).copy()

    @property
    def _max_geo_yaw(self) -> float | None:
        return max_yaw_rad(self.config.training.geometric_max_yaw_deg)

    def _check_fitted(self) -> None:
        if not hasattr(self, "readout_"):
            raise UsageError("This NavigationModel is not trained yet: call fit() or load a model file.")

    def _check_config(self) -> None:
        m = self.config.motion
        if self.uses_motion and max(m.readout_flows, m.classifier_flows) > self.k1 - 1:
            raise UsageError(f"motion.readout_flows and motion.classifier_flows must be at most K1-1 = {self.k1 - 1} "
                             f"(the flows of a stack), got {m.readout_flows} and {m.classifier_flows}.")

    # -- input blocks ----------------------------------------------------------------------------
    def _readout_matrix(self, M: np.ndarray | None, C: np.ndarray | None, G: np.ndarray | None) -> np.ndarray:
        parts = [p for p in (M, C, G) if p is not None]
        return np.hstack([np.asarray(p, np.float32) for p in parts]) if len(parts) > 1 else np.asarray(parts[0], np.float32)

    def _classifier_matrix(self, M: np.ndarray | None, C: np.ndarray | None) -> np.ndarray:
        return self._readout_matrix(M, C, None)

    def _column_weights(self, sizes: dict[str, int], code_share: float) -> tuple[np.ndarray, dict[str, float]]:
        """Per-column factors of the read-out input [motion, codes, g] (``frontends.block_weights``), and
        each block's share of the input variance."""
        from sparsenav.training.frontends import block_weights

        names = [n for n in ("motion", "codes", "g") if sizes.get(n)]
        feat = {"motion": 1.0 - code_share if "codes" in names else 1.0, "codes": code_share if "motion" in names else 1.0}
        g_share = self.config.training.geometric_share if "g" in names else 0.0
        shares = [feat[n] * (1.0 - g_share) if n != "g" else g_share for n in names]
        return block_weights([sizes[n] for n in names], shares), {n: float(s) for n, s in zip(names, shares)}

    # -- fit ---------------------------------------------------------------------------------------
    def fit(self, sequences: list, geometric: list[np.ndarray] | None = None, progress: bool = True, *,
            init: NavigationModel | None = None, anneal: bool | None = None, checkpoint: str | Path | None = None,
            resume: str | Path | None = None) -> NavigationModel:
        """Train on ``sequences`` (``PreparedSequence`` list, prepared with ``motion=cfg.motion`` when
        the model reads motion; raw ``Sequence`` objects are prepared here).

        ``geometric``: per sequence the frame-aligned ORB unit motions ``(N,3)`` (corrector mode with
        the ``orb`` partner). ``init``: start from that model's dictionaries (GSCNG skipped; annealed
        again only when ``anneal`` is True). ``anneal`` defaults to ``training.annealing.enabled``
        (or False with ``init``). ``checkpoint``/``resume``: annealing checkpoint file to write /
        continue from.
        """
        with _blas_limit(self.config.training.blas_threads):
            return self._fit(sequences, geometric, progress, init=init, anneal=anneal, checkpoint=checkpoint,
                             resume=resume)

    def _fit(self, sequences, geometric, progress, *, init, anneal, checkpoint, resume) -> NavigationModel:
        from sparsenav.models.labels import balanced_selection
        from sparsenav.training import codes as codes_stage
        from sparsenav.training.frontends import motion_track, stacked_flows
        from sparsenav.training.readout import drift_shrinkage, fit_readout, validation_error
        from sparsenav.training.samples import assemble

        t0 = time.perf_counter()
        cfg = self.config
        self._check_config()
        if not sequences:
            raise UsageError("Training needs at least one sequence.")
        sequences = [_prepared(s, cfg, progress) for s in sequences]
        partner = self.partner
        if partner == "orb":
            if geometric is None or len(geometric) != len(sequences):
                raise UsageError("Corrector mode with the ORB partner needs the ORB unit motions of every training "
                                 "sequence (geometric=...).")
            for seq, g in zip(sequences, geometric):
                if len(g) != len(seq.images):
                    raise DataError(f"The geometric motions of {seq.name} have {len(g)} rows for {len(seq.images)} frames.")
        else:
            geometric = None
        if init is not None:
            init._check_fitted()
            if init.k1 != self.k1:
                raise UsageError(f"--init model has K1 = {init.k1} but the configuration asks for K1 = {self.k1}.")
            if self.uses_codes and init.uses_codes:
                cfg.extractor = init.config.extractor.model_copy(deep=True)
        do_anneal = (cfg.training.annealing.enabled if init is None else False) if anneal is None else bool(anneal)
        do_anneal = do_anneal and self.uses_codes and cfg.training.annealing.epochs_max > 0
        timings: dict[str, float] = {}
        tag = f"[{self.name}]"

        # mean training speed (metres per frame) and motion of the original sequences
        steps = np.concatenate([np.asarray(s.targets(), float)[1:] for s in sequences])
        self.mean_speed_ = float(np.nanmean(np.hypot(steps[:, 0], steps[:, 1])))
        self.mean_motion_ = np.nanmean(steps, axis=0)

        # ---- 1. training set
        _log(progress, f"{tag} training set: {len(sequences)} sequence(s), features {self.feature_set}, mode {self.mode}"
                       + (f" (partner {partner})" if partner else ""))
        ts = assemble(sequences, cfg, geometric, need_partner=partner)
        notes = list(ts.notes)
        if ts.n < 4:
            raise DataError(f"Too few training samples ({ts.n}).")

        # ---- 2. front-ends
        t = time.perf_counter()
        M_r = M_c = G = None
        if self.needs_motion_frames:
            _log(progress, f"{tag} motion front-end: dense flow of {len(ts.copies)} copies")
            tracks = [motion_track(c.seq, cfg, with_partner=partner == "flow", progress=progress) for c in ts.copies]
            if partner == "flow":
                for c, tr in zip(ts.copies, tracks):
                    c.g_unit = tr.partner.unit_motions()
            if self.uses_motion:
                mc = cfg.motion
                M_r = np.concatenate([stacked_flows(tr.features, c.indices, mc.readout_flows) for c, tr in zip(ts.copies, tracks)])
                ccols = self._classifier_cols()
                M_c = np.concatenate([stacked_flows(tr.features, c.indices, mc.classifier_flows)[:, ccols]
                                      for c, tr in zip(ts.copies, tracks)])
        if partner is not None:
            G = np.concatenate([fill_geometric(c.g_unit, self.mean_speed_, self._max_geo_yaw)[c.indices] for c in ts.copies])
        timings["motion_s"] = time.perf_counter() - t

        t = time.perf_counter()
        C = cache = None
        ext = None
        if self.uses_codes:
            from sparsenav.features.network import ConvSparseExtractor

            if init is not None and init.uses_codes:
                ext = ConvSparseExtractor.from_arrays(cfg.extractor, init._ext_arrays, init._ext_meta)
                timings["stage1_gscng_s"] = 0.0
            else:
                _log(progress, f"{tag} stage 1/3: GSCNG pre-training of the extractor")
                ext = codes_stage.pretrain(ts, cfg, progress)
                timings["stage1_gscng_s"] = time.perf_counter() - t
            C, cache = codes_stage.code_features(ext, ts, cfg, keep_cache=do_anneal, progress=progress)
        timings["features_s"] = time.perf_counter() - t

        # ---- 3. classifier (its trees fixed during the annealing)
        # frame-skipped copies teach the read-out speeds; a turn label covers a time window
        # (labels.lookahead frames) that a skipped copy does not keep, so they do not train the classifier
        unskipped = np.concatenate([np.full(len(c.indices), c.skip == 1) for c in ts.copies])
        pool = np.flatnonzero(unskipped)
        if cfg.labels.selection == "balanced":
            sel = pool[np.asarray(balanced_selection(ts.labels[pool], cfg.labels.n_per_class, cfg.classifier.random_state), int)]
        else:
            sel = pool
        if len(sel) == 0:
            raise DataError("No labelled samples to train the turn classifier.")
        clf_trees = self._new_classifier().fit(self._classifier_matrix(M_c, C)[sel], ts.labels[sel])

        # ---- block weights of the read-out input
        sizes = {"motion": 0 if M_r is None else M_r.shape[1], "codes": 0 if C is None else C.shape[1],
                 "g": 0 if G is None else 3}
        code_share = self._choose_code_share(M_r, C, G, ts, sizes, notes) if (M_r is not None and C is not None) else 1.0
        cw, self.block_shares_ = self._column_weights(sizes, code_share)
        Y = ts.targets
        target = Y if G is None else Y - G

        c_now = float(ext.complexity()) if ext is not None else 1.0
        c_min = float(codes_stage.reference_complexity(ext, cfg)) if ext is not None else 1.0
        crit = cfg.training.criterion

        # ---- 4. annealing of the filters (J of eq. 6, ε by validation by sequence)
        _log(progress, f"{tag} stage 2/3: classifier training" + (" and simulated-annealing fine-tuning" if do_anneal else ""))
        t = time.perf_counter()
        history = None
        ann_info: dict[str, Any] = {"enabled": bool(do_anneal)}
        if do_anneal:
            eps_of = self._annealing_epsilon(ts, target, cw, self._readout_matrix(M_r, C, G))

            def evaluate(F: np.ndarray) -> tuple[float, dict]:
                e_bar = float(clf_trees.refit_rules(self._classifier_matrix(M_c, F)[sel], ts.labels[sel]).mean_criterion_)
                eps = eps_of(self._readout_matrix(M_r, F, G))
                v = complex_criterion(e_bar, eps, c_now, crit.e_max, crit.eps_min, c_min)
                return v.j, {**v.as_dict(), "e_bar": e_bar, "eps": eps}

            j0, f0 = evaluate(C)
            history, info, C = codes_stage.anneal(ext, cache, cfg, evaluate, progress, resume=resume, checkpoint=checkpoint)
            ann_info.update(info, initial_j=j0, epsilon="validation by sequence (grouped folds)")
            if info["interrupted"]:
                notes.append(f"annealing interrupted at iteration {info['iterations']}; the best state so far was kept")
        if ext is not None:
            if init is not None and init.uses_codes and history is None:  # the very same stored arrays
                self._ext_arrays, self._ext_meta = init._ext_arrays, init._ext_meta
                self.extractor_ = ConvSparseExtractor.from_arrays(cfg.extractor, self._ext_arrays, self._ext_meta)
            else:
                self._ext_arrays, self._ext_meta, self.extractor_ = codes_stage.freeze(ext, cfg)
            C = codes_stage.recompute(self.extractor_, ts, cfg, cache)
        del cache
        timings["stage2_anneal_s"] = time.perf_counter() - t
        self.annealing_history_ = history
        self.classifier_ = self._new_classifier().fit(self._classifier_matrix(M_c, C)[sel], ts.labels[sel])

        # ---- 5. read-out
        _log(progress, f"{tag} stage 3/3: ELM read-out (penalty and nodes by validation over {ts.n_groups} groups)")
        t = time.perf_counter()
        X = self._readout_matrix(M_r, C, G)
        self.readout_ = fit_readout(X, Y, ts.groups, cfg.elm, g=G, column_weights=cw)
        if G is not None:
            drift_shrinkage(self.readout_, ts, G, step=cfg.evaluation.step)
        timings["stage3_elm_s"] = time.perf_counter() - t

        e_bar = float(self.classifier_.mean_criterion_)
        eps = validation_error(self.readout_.elm)
        final = complex_criterion(e_bar, float("nan") if eps is None else eps, c_now, crit.e_max, crit.eps_min, c_min)
        timings["total_s"] = time.perf_counter() - t0
        Xc = self._classifier_matrix(M_c, C)
        train_acc = float(np.mean(np.asarray(self.classifier_.predict(Xc[sel])) == ts.labels[sel]))
        self.summary_ = {
            "mode": self.mode,
            "features": self.feature_set,
            "partner": partner,
            "k1": self.k1,
            "k2": [int(k) for k in np.atleast_1d(self.extractor_.k2_)] if ext is not None else [],
            "filter_layers": [int(lay) + 1 for lay in self.extractor_.filter_layers] if ext is not None else [],
            "n_features": int(X.shape[1]),
            "n_motion_features": 0 if M_r is None else int(M_r.shape[1]),
            "n_code_features": 0 if C is None else int(C.shape[1]),
            "block_shares": self.block_shares_,
            "criterion": {**final.as_dict(), "e_bar": e_bar, "eps": eps, "C": c_now, "C_min": c_min,
                          "e_max": crit.e_max, "eps_min": crit.eps_min,
                          "epsilon": "validation MSE of the standardised targets, by sequence"},
            "annealing": ann_info,
            "readout": self.readout_.info,
            "classifier": {"train_accuracy": train_acc, "n_samples": int(len(sel)), "selection": cfg.labels.selection,
                           "class_counts": np.bincount(ts.labels[sel], minlength=N_CLASSES).tolist()},
            "turn_majority_class": int(np.bincount(ts.labels[pool], minlength=N_CLASSES).argmax()),
            "n_samples": int(ts.n), "n_groups": ts.n_groups,
            "validation": "leave one training sequence out" if len(sequences) >= 2 else f"{cfg.elm.cv} contiguous blocks",
            "mean_speed_m_per_frame": self.mean_speed_,
            "sources": [str(getattr(s, "name", f"seq{i}")) for i, s in enumerate(sequences)],
            "augmentation": sorted({c.kind for c in ts.copies}),
            "timings": timings,
            "init": init is not None,
            "notes": sorted(set(notes)),
        }
        self._reset_buffers()
        return self

    def _classifier_cols(self) -> np.ndarray:
        from sparsenav.motion.features import feature_names
        from sparsenav.training.frontends import classifier_columns

        m = self.config.motion
        return classifier_columns(list(feature_names(m)), m.classifier_inputs, m.classifier_flows)

    def _annealing_epsilon(self, ts: Any, target: np.ndarray, cw: np.ndarray, X0: np.ndarray):
        """ε of eq. 6 during the annealing: the validation MSE (standardised targets) of a small
        ELM (``training.annealing.elm_hidden`` nodes) on the grouped folds, with its penalty and
        node counts chosen once on the pre-trained features."""
        from sparsenav.models.validation import validation_folds
        from sparsenav.training.readout import new_elm

        acfg = self.config.training.annealing
        ecfg = self.config.elm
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

    def _choose_code_share(self, M: np.ndarray, C: np.ndarray, G: np.ndarray | None, ts: Any, sizes: dict, notes: list) -> float:
        """``motion+codes``: the code block's share of the read-out's input variance, chosen among
        ``training.code_shares`` by the read-out's own validation by sequence."""
        from sparsenav.training.readout import new_elm, validation_error

        X = self._readout_matrix(M, C, G)
        target = ts.targets if G is None else ts.targets - G
        scores = {}
        for s in self.config.training.code_shares:
            cw, _ = self._column_weights(sizes, float(s))
            e = new_elm(self.config.elm).fit(X, target, groups=ts.groups, column_weights=cw)
            scores[float(s)] = validation_error(e)
        best = min(scores, key=lambda k: np.inf if scores[k] is None else scores[k])
        notes.append("code share chosen by validation: " + ", ".join(f"{k:g}: {v:.4f}" for k, v in scores.items() if v is not None)
                     + f" -> {best:g}")
        self.code_share_scores_ = scores
        return best

    # -- components ---------------------------------------------------------------------------
    def _new_classifier(self):
        from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier

        c = self.config.classifier
        return BoostedInformationExtremeClassifier(n_estimators=c.n_estimators, max_depth=c.max_depth, tol=c.tol,
                                                   zeta=c.zeta, random_state=c.random_state)

    def reference_complexity(self) -> int:
        """C_min of a single training (codes models): this architecture at the smallest K1 of the sweep and K2."""
        from sparsenav.training.codes import reference_complexity

        if not hasattr(self, "extractor_"):
            raise UsageError("This model has no convolutional network (training.features is 'motion').")
        return reference_complexity(self.extractor_, self.config)

    # -- inference ------------------------------------------------------------------------------
    def _decide(self, M_r, M_c, C, G) -> Prediction:
        X = self._readout_matrix(M_r, C, G)
        y = self.readout_.predict(X, G)
        mem = _memberships5(self.classifier_, self._classifier_matrix(M_c, C))
        return Prediction(motions=np.asarray(y, float), turn=np.argmax(mem, axis=1).astype(int), memberships=mem)

    def _codes_of(self, stacks: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(self.extractor_.transform(stacks[b : b + _BATCH]), np.float32)
                               for b in range(0, len(stacks), _BATCH)])

    def predict(self, stacks: np.ndarray, geometric: np.ndarray | None = None) -> Prediction:
        """Per stack ``(n, K1, H, W)`` float32 in [0,1] (models reading codes only; a model with
        motion features needs the frames' flow: use ``predict_sequence`` or ``step``)."""
        self._check_fitted()
        if self.needs_motion_frames:
            raise UsageError("This model reads motion (optical flow between frames): use predict_sequence() or step().")
        stacks = np.asarray(stacks, np.float32)
        if stacks.ndim != 4 or stacks.shape[1] != self.k1:
            raise DataError(f"predict expects stacks of shape (n, {self.k1}, H, W), got {stacks.shape}.")
        G = None
        if self.mode == "corrector":
            if geometric is None:
                raise UsageError("A corrector-mode model needs the geometric (ORB) motion of every stack.")
            G = fill_geometric(np.asarray(geometric, float).reshape(-1, 3), self.mean_speed_, self._max_geo_yaw)
        return self._decide(None, None, self._codes_of(stacks), G)

    def predict_sequence(self, prepared: Any, geometric: np.ndarray | None = None, progress: bool = False):
        """Frame-aligned ``(motions (N,3), turns (N,), memberships (N,5))`` for a ``PreparedSequence``.

        Row 0 of motions is NaN (no previous frame); rows 1..K1-2 (no full stack yet) are the
        warm-up motion (``warmup_motion``), with turn -1 and NaN memberships. ``geometric``: the
        ORB unit motions ``(N,3)`` of a corrector with the ORB partner.
        """
        with _blas_limit(self.config.training.blas_threads):
            return self._predict_sequence(prepared, geometric, progress)

    def geometric_unit_motions(self, prepared: Any, geometric: np.ndarray | None = None) -> np.ndarray | None:
        """The partner's unit motions ``(N,3)`` for a sequence: ``geometric`` (ORB) or the flow odometry."""
        if self.mode != "corrector":
            return None
        if self.partner == "flow":
            from sparsenav.training.frontends import motion_track

            return motion_track(prepared, self.config, with_partner=True).partner.unit_motions()
        if geometric is None:
            raise UsageError("A corrector-mode model with the ORB partner needs the geometric (ORB) motions of the sequence.")
        return np.asarray(geometric, float)

    def _predict_sequence(self, prepared: Any, geometric: np.ndarray | None, progress: bool):
        from sparsenav.training.frontends import motion_track, stacked_flows

        self._check_fitted()
        prepared = _prepared(prepared, self.config, progress)
        N = len(prepared.images)
        v = np.asarray(prepared.valid_indices(self.k1))
        if len(v) == 0:
            raise DataError(f"Sequence {prepared.name} has {N} frames; the model needs at least K1 = {self.k1}.")
        G = G_all = None
        if self.mode == "corrector":
            unit = self.geometric_unit_motions(prepared, geometric)
            if len(unit) != N:
                raise DataError(f"The geometric motions have {len(unit)} rows for {N} frames of {prepared.name}.")
            G_all = fill_geometric(unit, self.mean_speed_, self._max_geo_yaw)
            G = G_all[v]
        M_r = M_c = C = None
        if self.uses_motion:
            tr = motion_track(prepared, self.config, with_partner=self.partner == "flow", progress=progress)
            M_r = stacked_flows(tr.features, v, self.config.motion.readout_flows)
            M_c = stacked_flows(tr.features, v, self.config.motion.classifier_flows)[:, self._classifier_cols()]
        if self.uses_codes:
            C = np.concatenate([np.asarray(self.extractor_.transform(prepared.stacks(self.k1, v[b : b + _BATCH])), np.float32)
                                for b in range(0, len(v), _BATCH)])
        pred = self._decide(M_r, M_c, C, G)
        motions = np.full((N, 3), np.nan)
        turns = np.full(N, -1, int)
        mem = np.full((N, N_CLASSES), np.nan)
        motions[v] = pred.motions
        turns[v] = pred.turn
        mem[v] = pred.memberships
        motions[1 : v[0]] = self.warmup_motion if G_all is None else G_all[1 : v[0]]
        return motions, turns, mem

    # -- streaming ----------------------------------------------------------------------------------
    def _reset_buffers(self) -> None:
        self._buf: deque = deque(maxlen=max(1, self.k1))
        self._count = 0
        self._last_g: np.ndarray | None = None
        fe = self.__dict__.get("_fe")
        if fe is not None:
            fe.reset()
        hist = self.__dict__.get("_hist")
        if hist is not None:
            hist.reset()
        odo = self.__dict__.get("_flow_odo")
        if odo is not None:
            odo.reset()

    def reset(self) -> None:
        """Forget the buffered frames (start of a new stream)."""
        self._reset_buffers()

    def motion_size(self, camera: Any) -> tuple[int, int]:
        """The ``(width, height)`` of the working-size frames ``step`` needs for a raw camera."""
        return self.config.motion.working_size(int(camera.width), int(camera.height))

    def stream_setup(self, camera: Any) -> None:
        """Prepare ``step`` for frames of ``camera`` (the raw calibration): the motion front-end
        and the flow odometry at the working size. Needed when ``needs_motion_frames``."""
        from sparsenav.motion.frontend import FeatureHistory, MotionFrontEnd

        self._check_fitted()
        if not self.needs_motion_frames:
            return
        w, h = self.motion_size(camera)
        K = np.asarray(camera.scaled(w, h).K, float)
        self._fe = MotionFrontEnd(self.config.motion, K, (w, h))
        m = self.config.motion
        self._hist = FeatureHistory(max(m.readout_flows, m.classifier_flows))
        self._ccols = self._classifier_cols()
        self._flow_odo = None
        if self.partner == "flow":
            from sparsenav.baseline.flow_odometry import FlowOdometry

            self._flow_odo = FlowOdometry(K, (w, h), self.config.baseline.flow)
        self._reset_buffers()

    def step(self, frame: np.ndarray | None = None, geometric_motion: Any = None, *,
             motion_frame: np.ndarray | None = None) -> StepResult | None:
        """Feed one frame; None until K1 frames are buffered (then the warm-up motion applies).

        ``frame``: the preprocessed uint8 frame (models reading codes); ``motion_frame``: the
        same frame at the motion working size (models reading motion or with the flow partner,
        after ``stream_setup``). ``geometric_motion``: this frame's ORB unit motion (3,) for a
        corrector with the ORB partner; None, non-finite or zero translation reuses the previous
        g. It may also be a callable returning it: it is called once the features are computed,
        so that a geometric odometry can run in another thread meanwhile.
        """
        self._check_fitted()
        index = self._count
        if self.uses_codes:
            if frame is None:
                raise UsageError("This model reads sparse codes: step() needs the preprocessed frame.")
            f = np.asarray(frame)
            if f.ndim != 2:
                raise DataError(f"step expects one gray (H, W) frame, got shape {f.shape}.")
            if self._buf and self._buf[-1].shape != f.shape:
                raise DataError(f"Frame of shape {f.shape} after frames of shape {self._buf[-1].shape}.")
        flow_unit = None
        if self.needs_motion_frames:
            if self.__dict__.get("_fe") is None:
                raise UsageError("This model reads motion: call stream_setup(camera) before step().")
            if motion_frame is None:
                raise UsageError("This model reads motion: step() needs motion_frame, the frame at the working size.")
            st = self._fe.step(np.asarray(motion_frame))
            if st is not None:
                self._hist.push(st.features)
                if self._flow_odo is not None:
                    flow_unit = self._flow_odo.step(st.flow).unit_motion()
        self._count += 1
        if self.uses_codes:
            f = np.asarray(frame)
            self._buf.append(f.astype(np.float32) / 255.0 if f.dtype == np.uint8 else f.astype(np.float32))
        ready = self._count >= self.k1
        C = None
        if ready and self.uses_codes:
            C = np.asarray(self.extractor_.transform(np.stack(self._buf)[None]), np.float32)
        g = None
        if self.mode == "corrector":
            gm = flow_unit
            if self.partner == "orb":
                if callable(geometric_motion):
                    geometric_motion = geometric_motion()
                gm = None if geometric_motion is None else np.asarray(geometric_motion, float).reshape(3)
            ok = gm is not None and bool(geometric_ok(gm[None], self._max_geo_yaw)[0])
            if ok:
                self._last_g = fill_geometric(gm[None], self.mean_speed_)[0]
            g = (self._last_g if self._last_g is not None else np.array([0.0, self.mean_speed_, 0.0]))[None]
        if not ready:
            self.last_warmup_motion = self.warmup_motion if g is None else g[0].copy()
            return None
        M_r = M_c = None
        if self.uses_motion:
            m = self.config.motion
            M_r = self._hist.stacked(m.readout_flows)[None]
            M_c = self._hist.stacked(m.classifier_flows)[self._ccols][None]
        p = self._decide(M_r, M_c, C, g)
        t = int(p.turn[0])
        return StepResult(index=index, motion=p.motions[0], turn=t, turn_name=TURN_NAMES[t],
                          memberships=p.memberships[0], geometric=None if g is None else g[0])

    def geometric_prior(self, unit_motions: np.ndarray) -> np.ndarray:
        """The corrector's geometric input g for frame-aligned unit motions ``(N,3)``: scaled by the
        mean training speed, failures and rotation outliers held (no ground truth)."""
        speed = getattr(self, "mean_speed_", None)
        if speed is None:
            raise UsageError("geometric_prior needs a fitted model (its mean training speed).")
        return fill_geometric(np.asarray(unit_motions, float), float(speed), self._max_geo_yaw)

    # -- persistence -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """One ``.npz`` (arrays) with JSON metadata (format version, config, summary); atomic."""
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {}
        meta: dict[str, Any] = {
            "config": self.config.model_dump(mode="json"),
            "mode": self.mode,
            "k1": self.k1,
            "features": self.feature_set,
            "partner": self.partner,
            "mean_speed": self.mean_speed_,
            "block_shares": self.block_shares_,
            "summary": self.summary_,
        }
        if self.uses_codes:
            arrays.update({f"extractor/{k}": v for k, v in self._ext_arrays.items()})
            meta["extractor"] = self._ext_meta
        elm = self.readout_.elm
        arrays.update({f"elm/{k}": v for k, v in elm.to_arrays().items()})
        meta["elm"] = elm.metadata()
        meta["readout_info"] = self.readout_.info
        if self.readout_.shrink is not None:
            arrays["readout/shrink"] = np.asarray(self.readout_.shrink, float)
        arrays.update({f"classifier/{k}": v for k, v in self.classifier_.to_arrays().items()})
        meta["classifier"] = self.classifier_.metadata()
        arrays["mean_motion"] = np.asarray(self.mean_motion_)
        if self.annealing_history_ is not None:
            arrays.update({f"history/{k}": np.asarray(v) for k, v in self.annealing_history_.items()})
        save_container(path, arrays, meta, MODEL_FORMAT, MODEL_VERSION)

    @classmethod
    def load(cls, path: str | Path) -> NavigationModel:
        """Load a model file (``allow_pickle=False``); other versions / damaged files raise ``ModelFileError``."""
        from pydantic import ValidationError

        from sparsenav.models.elm import OrthogonalIncrementalELM
        from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier
        from sparsenav.training.readout import ReadOut

        arrays, meta = load_container(path, MODEL_FORMAT, MODEL_VERSION, what="model")
        try:
            cfg = RootConfig.model_validate(meta["config"])
        except (ValidationError, KeyError):
            raise ModelFileError(f"The model file {path} holds an invalid configuration.") from None

        def sub(prefix: str) -> dict[str, np.ndarray]:
            return {k[len(prefix) + 1 :]: v for k, v in arrays.items() if k.startswith(prefix + "/")}

        m = cls(cfg)
        try:
            if m.uses_codes:
                from sparsenav.features.network import ConvSparseExtractor

                m._ext_arrays, m._ext_meta = sub("extractor"), meta["extractor"]
                m.extractor_ = ConvSparseExtractor.from_arrays(cfg.extractor, m._ext_arrays, m._ext_meta)
            elm = OrthogonalIncrementalELM.from_arrays(sub("elm"), meta["elm"])
            shrink = arrays.get("readout/shrink")
            if m.mode == "corrector" and shrink is None:
                raise KeyError("readout/shrink")
            m.readout_ = ReadOut(elm=elm, shrink=None if shrink is None else np.asarray(shrink, float),
                                 info=meta.get("readout_info", {}))
            m.classifier_ = BoostedInformationExtremeClassifier.from_arrays(sub("classifier"), meta["classifier"])
            m.mean_speed_ = float(meta["mean_speed"])
            m.mean_motion_ = np.asarray(arrays["mean_motion"], float)
            m.block_shares_ = dict(meta.get("block_shares", {}))
            m.summary_ = meta.get("summary", {})
        except KeyError as e:
            raise ModelFileError(f"The model file {path} is incomplete (missing {e}).") from None
        hist = sub("history")
        m.annealing_history_ = hist or None
        m._reset_buffers()
        return m
