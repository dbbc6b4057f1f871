"""The training set: augmented copies of the training sequences, their samples and groups.

``assemble(sequences, cfg, geometric=None)`` returns a :class:`TrainingSet`: every copy
(original, mirrored, time-reversed, frame-skipped, as ``cfg.augment`` asks) with its
sample frames, and per sample its motion target, turn label, source sequence and
validation group.

Decisions (docs/decisions.md, "Validation by sequence"):

- A sample at frame i is the stack of frames i-K1+1..i of a copy; its target is the motion
  from frame i-1 to i (``PreparedSequence.targets``); samples with a non-finite target are
  dropped.
- **Groups.** With two or more training sequences, a sample's group is its original
  sequence: validation leaves one training sequence out. With one sequence, the groups
  are ``elm.cv`` contiguous blocks of its frames (by source frame number, so a mirrored or
  skipped copy of a frame is in that frame's block). Never random frames.
- **Copies.** Mirroring applies to the original (and time reversal to both); frame
  skipping (k in ``augment.skip``) to the original and the mirrored copy, so a skipped
  copy exists for both headings.
- **Geometric input of a corrector** (``geometric``: per original sequence the unit motions
  of its partner, frame-aligned): mirrored copies negate dx and yaw; reversed copies take
  the inverse step, re-aligned; frame-skipped copies have no matching stream from a
  full-resolution partner and are left out (noted), unless the partner is the flow
  odometry, whose motions each copy measures on its own frames (``need_partner``).
- **Heights.** Every sample carries the camera height at the start of its motion
  (``PreparedSequence.step_heights``): the read-out learns the motion in units of camera
  height (``targets_h``). A sequence without heights is taken at the median height of those
  that have them (``reference_height``; 1 m when none has), with a note.
- **Label file** (``labels.label_file``): its frame numbers are those of the first
  training sequence; it overrides that sequence's labels (and, class-mirrored, those of
  its mirrored copy); the other copies keep the ground-truth labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sparsenav.errors import DataError

__all__ = ["Copy", "TrainingSet", "assemble", "invert_planar", "per_height", "metric", "reference_height"]


def per_height(motions: np.ndarray, heights: np.ndarray | None) -> np.ndarray:
    """Planar motions ``(n,3)`` with dx and dz divided by ``heights`` ``(n,)`` (None: unchanged)."""
    m = np.asarray(motions, float)
    if heights is None:
        return m
    out = m.copy()
    out[:, :2] /= np.asarray(heights, float)[:, None]
    return out


def metric(motions_h: np.ndarray, heights: np.ndarray | None) -> np.ndarray:
    """Planar motions in units of height ``(n,3)`` times the heights ``(n,)`` (dx, dz; yaw as it is)."""
    m = np.asarray(motions_h, float)
    if heights is None:
        return m
    out = m.copy()
    out[:, :2] *= np.asarray(heights, float)[:, None]
    return out


def reference_height(sequences: list) -> tuple[float, str]:
    """The height a model's unit stands for: the median camera height of the training sequences that
    give one, or 1 m when none does; and a note saying which."""
    known = [np.asarray(s.heights, float) for s in sequences if getattr(s, "heights", None) is not None]
    if not known:
        return 1.0, "no training sequence gives a camera height: the model's unit is the training camera's height, taken as 1 m"
    h = float(np.median(np.concatenate(known)))
    if len(known) < len(sequences):
        return h, f"sequences without a camera height are taken at the median height of the others, {h:.3g} m"
    return h, ""


def invert_planar(m: np.ndarray) -> np.ndarray:
    """The inverse of planar motions ``(N,3)`` (dx, dz, yaw) (NaN rows read as zero motion)."""
    from sparsenav.geometry import inv_se3, planar_from_se3, se3_from_planar

    return planar_from_se3(inv_se3(se3_from_planar(np.nan_to_num(m))))


@dataclass
class Copy:
    """One copy of a training sequence and its sample frames."""

    seq: Any  #: the (augmented) PreparedSequence
    origin: int  #: index of its original training sequence
    kind: str  #: original, mirror, reverse, skip2, mirror+skip2, ...
    indices: np.ndarray  #: its sample frames (valid stacks with a finite target)
    g_unit: np.ndarray | None = None  #: (N,3) the partner's unit motions of this copy (corrector), or None
    skip: int = 1  #: its frame-skip factor


@dataclass
class TrainingSet:
    copies: list[Copy]
    targets: np.ndarray  #: (n,3) metric motion of every sample
    labels: np.ndarray  #: (n,) turn class
    origin: np.ndarray  #: (n,) original sequence
    groups: np.ndarray  #: (n,) validation group (see module docstring)
    notes: list[str] = field(default_factory=list)
    #: (n,) camera height at the start of each sample's motion (metres; the reference height where unknown)
    heights: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.targets)

    @property
    def targets_h(self) -> np.ndarray:
        """``targets`` in units of camera height: dx and dz over the height, yaw as it is."""
        return per_height(self.targets, self.heights)

    def slices(self) -> list[slice]:
        """The rows of each copy, in order."""
        out, a = [], 0
        for c in self.copies:
            out.append(slice(a, a + len(c.indices)))
            a += len(c.indices)
        return out

    @property
    def n_groups(self) -> int:
        return int(len(np.unique(self.groups)))


def _copies(sequences: list, cfg: Any, geometric: list | None, need_partner: str | None, notes: list[str]) -> list[Copy]:
    aug = cfg.augment
    out: list[Copy] = []
    own_partner = need_partner == "flow"  # measured on each copy's own frames later
    for o, seq in enumerate(sequences):
        g = None if (geometric is None or own_partner) else np.asarray(geometric[o], float)
        bases = [Copy(seq, o, "original", np.zeros(0, int), g)]
        if aug.mirror:
            bases.append(Copy(seq.mirrored(), o, "mirror", np.zeros(0, int),
                              None if g is None else g * np.array([-1.0, 1.0, -1.0])))
        out += bases
        if aug.reverse:
            for b in bases:
                gr = None
                if b.g_unit is not None:
                    # reversed row j moves original frame N-j to N-1-j: the inverse of original row N-j
                    inv = invert_planar(b.g_unit)
                    gr = np.full_like(b.g_unit, np.nan)
                    gr[1:] = inv[::-1][:-1]
                kind = "reverse" if b.kind == "original" else f"{b.kind}+reverse"
                out.append(Copy(b.seq.reversed(), o, kind, np.zeros(0, int), gr))
        for k in aug.skip:
            if k <= 1:
                continue
            if need_partner == "orb":
                notes.append(f"frame skipping x{k} not applied in corrector mode with the ORB partner "
                             "(no geometric stream for skipped frames)")
                continue
            for b in bases:
                kind = f"skip{k}" if b.kind == "original" else f"{b.kind}+skip{k}"
                out.append(Copy(b.seq.skipped(k), o, kind, np.zeros(0, int), None, skip=int(k)))
    return out


def assemble(sequences: list, cfg: Any, geometric: list | None = None, need_partner: str | None = None) -> TrainingSet:
    """The training set of ``sequences`` (``PreparedSequence`` list) under ``cfg`` (a ``RootConfig``).

    ``need_partner``: None (standalone), ``"orb"`` (``geometric`` holds the ORB unit motions of
    every original sequence) or ``"flow"`` (each copy's partner motions are measured later on
    its own flow, ``Copy.g_unit`` stays None here).
    """
    from sparsenav.models.labels import MIRROR_CLASS, apply_label_file, turn_labels
    from sparsenav.models.validation import contiguous_blocks

    k1 = cfg.extractor.k1
    lab = cfg.labels
    notes: list[str] = []
    copies = _copies(sequences, cfg, geometric, need_partner, notes)
    multi = len(sequences) >= 2
    block_of = None
    if not multi:
        src0 = np.asarray(sequences[0].source_index)
        lo, hi = int(src0.min()), int(src0.max()) + 1
        blocks = contiguous_blocks(hi - lo, cfg.elm.cv)
        block_of = lambda s: blocks[np.clip(np.asarray(s) - lo, 0, hi - lo - 1)]  # noqa: E731
    ref_h, h_note = reference_height(sequences)
    if h_note:
        notes.append(h_note)
    T, L, Orig, G, H = [], [], [], [], []
    kept: list[Copy] = []
    for c in copies:
        seq = c.seq
        if seq.poses is None:
            raise DataError(f"Sequence {seq.name} has no ground truth; training needs poses.")
        v = np.asarray(seq.valid_indices(k1))
        if len(v) == 0:
            if c.kind == "original":
                raise DataError(f"Sequence {seq.name} has {len(seq.images)} frames; training needs at least K1 + 1 = {k1 + 1}.")
            notes.append(f"copy {seq.name} is shorter than K1 = {k1} frames and was left out")
            continue
        tg = np.asarray(seq.targets(), float)[v]
        lb_all = np.asarray(turn_labels(seq.poses, lab.lookahead, lab.thresholds_deg))
        if lab.label_file and c.origin == 0 and c.kind in ("original", "mirror"):
            base = np.asarray(turn_labels(sequences[0].poses, lab.lookahead, lab.thresholds_deg))
            manual = apply_label_file(base, lab.label_file, np.asarray(sequences[0].source_index))
            lb_all = manual if c.kind == "original" else MIRROR_CLASS[manual]
        keep = np.all(np.isfinite(tg), axis=1)
        c.indices = v[keep]
        kept.append(c)
        T.append(tg[keep])
        H.append(seq.step_heights(default=ref_h)[c.indices])
        L.append(lb_all[v][keep])
        Orig.append(np.full(int(keep.sum()), c.origin))
        if multi:
            G.append(np.full(int(keep.sum()), c.origin))
        else:
            G.append(block_of(np.asarray(seq.source_index)[c.indices]))
    if not kept:
        raise DataError("No training samples.")
    heights = np.concatenate(H)
    if not np.all(np.isfinite(heights) & (heights > 0)):
        raise DataError("The camera heights of the training samples must be positive and finite.")
    return TrainingSet(copies=kept, targets=np.concatenate(T), labels=np.concatenate(L).astype(int),
                       origin=np.concatenate(Orig), groups=np.concatenate(G).astype(int), notes=sorted(set(notes)),
                       heights=heights)
