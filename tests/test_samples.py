"""The training set (sparsenav.training.samples): copies, targets, labels and validation groups."""

import numpy as np
import pytest

from sparsenav.errors import DataError
from sparsenav.geometry import planar_from_se3, se3_from_planar
from sparsenav.models.labels import MIRROR_CLASS
from sparsenav.training.samples import assemble, invert_planar

K1 = 3  # tiny_config's K1


def _cfg(tiny_config, **over):
    base = {"labels.lookahead": 4, "augment.mirror": True, "augment.reverse": False, "augment.skip": [2]}
    base.update(over)
    return tiny_config(**base)


def test_two_sequences_group_by_sequence_with_every_copy(tiny_config, prepared_sequence):
    a, b = prepared_sequence("a", 20, speed=1.0, yaw=0.15), prepared_sequence("b", 15, speed=0.5, seed=1)
    ts = assemble([a, b], _cfg(tiny_config))
    assert [(c.origin, c.kind) for c in ts.copies] == [(0, "original"), (0, "mirror"), (0, "skip2"), (0, "mirror+skip2"),
                                                         (1, "original"), (1, "mirror"), (1, "skip2"), (1, "mirror+skip2")]
    assert [c.skip for c in ts.copies] == [1, 1, 2, 2] * 2
    # every copy's samples: its valid stacks (frames K1-1 .. end of the copy)
    assert [len(c.indices) for c in ts.copies] == [18, 18, 8, 8, 13, 13, 6, 6]
    np.testing.assert_array_equal(ts.copies[2].indices, np.arange(K1 - 1, 10))
    assert ts.n == sum(len(c.indices) for c in ts.copies) and ts.n_groups == 2
    for c, sl in zip(ts.copies, ts.slices()):
        # rows of a copy: its targets, its origin, and the group of its original sequence only
        np.testing.assert_array_equal(ts.targets[sl], np.asarray(c.seq.targets())[c.indices])
        assert set(ts.origin[sl]) == {c.origin} and set(ts.groups[sl]) == {c.origin}
    assert ts.notes == []


def test_copies_have_the_known_targets_and_labels(tiny_config, prepared_sequence):
    a = prepared_sequence("a", 20, speed=1.0, yaw=0.15)
    ts = assemble([a, prepared_sequence("b", 10)], _cfg(tiny_config))
    orig, mirror, skip2, mskip2 = (ts.targets[sl] for sl in ts.slices()[:4])
    np.testing.assert_allclose(orig, np.tile([0.0, 1.0, 0.15], (18, 1)), atol=1e-12)
    np.testing.assert_allclose(mirror, orig * [-1, 1, -1], atol=1e-12)  # mirrored: dx and yaw negated
    two = planar_from_se3(se3_from_planar(np.array([[0.0, 1.0, 0.15]])) @ se3_from_planar(np.array([[0.0, 1.0, 0.15]])))
    np.testing.assert_allclose(skip2, np.tile(two, (8, 1)), atol=1e-12)  # skip 2: two steps composed
    assert skip2[0, 2] == pytest.approx(0.3)
    np.testing.assert_allclose(mskip2, skip2 * [-1, 1, -1], atol=1e-12)
    lab = [ts.labels[sl] for sl in ts.slices()[:2]]
    assert set(lab[0]) - {0}  # the turning sequence has turn labels
    np.testing.assert_array_equal(lab[1], MIRROR_CLASS[lab[0]])  # and its mirror the mirrored classes
    assert set(ts.labels[ts.slices()[4]]) == {0}  # the straight one is all forward


def test_one_sequence_groups_are_contiguous_blocks_of_source_frames(tiny_config, prepared_sequence):
    a = prepared_sequence("a", 40, first=100)
    ts = assemble([a], _cfg(tiny_config, **{"elm.cv": 4}))
    assert ts.n_groups == 4
    orig_sl = ts.slices()[0]
    g = ts.groups[orig_sl]
    assert np.all(np.diff(g) >= 0) and set(g) == {0, 1, 2, 3}  # contiguous, in frame order
    src_group = dict(zip(a.source_index[ts.copies[0].indices], g))
    for c, sl in zip(ts.copies, ts.slices()):
        src = np.asarray(c.seq.source_index)[c.indices]
        # a mirrored or skipped copy of a frame is in that frame's block
        assert [src_group.get(s, ts.groups[sl][i]) for i, s in enumerate(src)] == ts.groups[sl].tolist(), c.kind
    assert ts.copies[2].kind == "skip2"
    assert ts.groups[ts.slices()[2]].tolist() == [0 if s < 110 else 1 if s < 120 else 2 if s < 130 else 3
                                                  for s in np.asarray(ts.copies[2].seq.source_index)[ts.copies[2].indices]]


def test_orb_partner_copies_carry_g_and_skipped_copies_are_left_out(tiny_config, prepared_sequence):
    a, b = prepared_sequence("a", 12), prepared_sequence("b", 10)
    g = [np.tile([0.1, 0.9, 0.02], (12, 1)), np.tile([0.0, 1.0, -0.01], (10, 1))]
    ts = assemble([a, b], _cfg(tiny_config), geometric=g, need_partner="orb")
    assert [c.kind for c in ts.copies] == ["original", "mirror"] * 2
    assert ts.notes == ["frame skipping x2 not applied in corrector mode with the ORB partner "
                        "(no geometric stream for skipped frames)"]
    np.testing.assert_array_equal(ts.copies[0].g_unit, g[0])
    np.testing.assert_array_equal(ts.copies[1].g_unit, g[0] * [-1, 1, -1])
    np.testing.assert_array_equal(ts.copies[3].g_unit, g[1] * [-1, 1, -1])


def test_flow_partner_keeps_the_skipped_copies_and_measures_g_later(tiny_config, prepared_sequence):
    ts = assemble([prepared_sequence("a", 12), prepared_sequence("b", 10)], _cfg(tiny_config), geometric=[np.ones((12, 3)), np.ones((10, 3))],
                  need_partner="flow")
    assert len(ts.copies) == 8 and all(c.g_unit is None for c in ts.copies) and ts.notes == []


def test_reversed_copies_take_the_inverse_step(tiny_config, prepared_sequence):
    a = prepared_sequence("a", 10, speed=1.0, yaw=0.1)
    g = np.tile([0.0, 1.0, 0.1], (10, 1))
    g[0] = np.nan
    ts = assemble([a], _cfg(tiny_config, **{"augment.mirror": False, "augment.reverse": True, "augment.skip": []}),
                  geometric=[g], need_partner="orb")
    assert [c.kind for c in ts.copies] == ["original", "reverse"]
    rev = ts.copies[1]
    assert np.all(np.isnan(rev.g_unit[0]))
    np.testing.assert_allclose(rev.g_unit[1:], invert_planar(g)[::-1][:-1])
    np.testing.assert_allclose(rev.g_unit[1:], np.tile(invert_planar(np.array([[0.0, 1.0, 0.1]])), (9, 1)))
    np.testing.assert_allclose(ts.targets[ts.slices()[1]], rev.g_unit[rev.indices], atol=1e-12)  # what the poses say


def test_invert_planar():
    m = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.3], [0.2, 0.7, -0.1], [np.nan, np.nan, np.nan]])
    inv = invert_planar(m)
    np.testing.assert_allclose(inv[0], [0.0, -1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(inv[1], [0.0, 0.0, -0.3], atol=1e-15)
    np.testing.assert_allclose(se3_from_planar(m[2:3]) @ se3_from_planar(inv[2:3]), np.eye(4)[None], atol=1e-12)
    np.testing.assert_array_equal(inv[3], [0.0, 0.0, 0.0])  # NaN reads as no motion


def test_a_label_file_overrides_the_first_sequence_and_its_mirror(tiny_config, prepared_sequence, tmp_path):
    f = tmp_path / "labels.csv"
    f.write_text("frame,class\n104,left90\n106,right45\n")
    a, b = prepared_sequence("a", 10, first=100), prepared_sequence("b", 10, first=100, seed=1)
    ts = assemble([a, b], _cfg(tiny_config, **{"labels.label_file": str(f)}))
    src = a.source_index[ts.copies[0].indices]
    orig, mirror, skip2 = (ts.labels[sl] for sl in ts.slices()[:3])
    assert orig[src == 104].tolist() == [2] and orig[src == 106].tolist() == [3]
    assert set(orig[(src != 104) & (src != 106)]) == {0}
    np.testing.assert_array_equal(mirror, MIRROR_CLASS[orig])
    assert set(skip2) == {0}  # other copies keep the ground-truth labels
    assert set(ts.labels[ts.origin == 1]) == {0}  # and so does the second sequence, frames 104/106 included


def test_errors_and_short_copies(tiny_config, prepared_sequence):
    with pytest.raises(DataError, match="no ground truth"):
        assemble([prepared_sequence("nogt", 10, poses=False)], _cfg(tiny_config))
    with pytest.raises(DataError, match=r"has 2 frames; training needs at least K1 \+ 1 = 4"):
        assemble([prepared_sequence("short", 2)], _cfg(tiny_config))
    ts = assemble([prepared_sequence("four", 4), prepared_sequence("b", 10)], _cfg(tiny_config))  # its skip-2 copy has 2 frames < K1
    assert "copy four+skip2 is shorter than K1 = 3 frames and was left out" in ts.notes
    assert [c.kind for c in ts.copies if c.origin == 0] == ["original", "mirror"]


def test_samples_carry_their_camera_height_and_targets_over_it(tiny_config, prepared_sequence):
    a, b = prepared_sequence("a", 12, speed=0.8, height=2.0), prepared_sequence("b", 10, speed=0.4, height=0.5)
    ts = assemble([a, b], _cfg(tiny_config, **{"augment.skip": []}))
    assert set(np.unique(ts.heights)) == {0.5, 2.0}
    np.testing.assert_allclose(ts.targets_h[:, 1], ts.targets[:, 1] / ts.heights)  # dz over h
    np.testing.assert_allclose(ts.targets_h[:, 2], ts.targets[:, 2])  # yaw as it is
    assert np.allclose(ts.targets_h[ts.origin == 0, 1], 0.4) and np.allclose(ts.targets_h[ts.origin == 1, 1], 0.8)
    # a sequence without heights is taken at the median height of the others, and the notes say so
    c = prepared_sequence("c", 10, height=None)
    ts = assemble([a, c], _cfg(tiny_config))
    assert np.allclose(ts.heights[ts.origin == 1], 2.0) and any("median height" in n for n in ts.notes)
    ts = assemble([prepared_sequence("d", 10, height=None)], _cfg(tiny_config))
    assert np.allclose(ts.heights, 1.0) and any("taken as 1 m" in n for n in ts.notes)
