"""Turn labels: 5 classes from poses, manual label files, balanced n_z selection."""

from __future__ import annotations

import numpy as np
import pytest

from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import integrate_motions, mirror_poses
from sparsenav.models.labels import (
    MIRROR_CLASS,
    TURN_CLASSES,
    apply_label_file,
    balanced_selection,
    class_counts,
    heading_change,
    read_label_file,
    turn_labels,
)


def _trajectory():
    """90 frames at 1 m/frame: left 90 over frames 21-30, right 45 over 51-55, right 90 over 66-75."""
    yaw = np.zeros(90)
    yaw[21:31] = -np.radians(9)
    yaw[51:56] = np.radians(9)
    yaw[66:76] = np.radians(9)
    m = np.c_[np.zeros(90), np.ones(90), yaw]
    m[0] = np.nan
    return integrate_motions(m), yaw


def test_heading_change_is_the_yaw_sum_over_the_window():
    poses, yaw = _trajectory()
    for la in (1, 5, 10):
        ch = heading_change(poses, la)
        ref = np.array([yaw[i + 1:min(i + la, 89) + 1].sum() for i in range(90)])
        np.testing.assert_allclose(ch, ref, atol=1e-12)
    assert heading_change(poses, 10)[-1] == 0.0


def test_synthetic_trajectory_gets_the_right_classes():
    poses, yaw = _trajectory()
    lab = turn_labels(poses, lookahead=10)
    assert lab[10] == 0  # straight ahead
    assert lab[15] == TURN_CLASSES.index("left45")  # frames 16-25: -45 deg
    assert lab[20] == TURN_CLASSES.index("left90")  # frames 21-30: -90 deg
    assert lab[50] == TURN_CLASSES.index("right45")  # frames 51-60: +45 deg
    assert lab[65] == TURN_CLASSES.index("right90")  # frames 66-75: +90 deg
    assert lab[85] == 0
    deg = np.degrees([yaw[i + 1:min(i + 10, 89) + 1].sum() for i in range(90)])
    ref = np.select([deg <= -67.5, deg <= -22.5, deg < 22.5, deg < 67.5], [2, 1, 0, 3], 4)
    np.testing.assert_array_equal(lab, ref)
    # configurable thresholds
    lab2 = turn_labels(poses, lookahead=10, thresholds_deg=(50.0, 80.0))
    assert lab2[15] == 0 and lab2[20] == 2 and lab2[50] == 0


def test_mirrored_trajectory_mirrors_the_classes():
    poses, _ = _trajectory()
    np.testing.assert_array_equal(turn_labels(mirror_poses(poses)), MIRROR_CLASS[turn_labels(poses)])


def test_bad_arguments():
    poses, _ = _trajectory()
    with pytest.raises(UsageError):
        turn_labels(poses, lookahead=0)
    with pytest.raises(UsageError):
        turn_labels(poses, thresholds_deg=(60.0, 30.0))
    with pytest.raises(DataError):
        turn_labels(poses[:, :3])


def test_manual_label_file_overrides(tmp_path):
    poses, _ = _trajectory()
    lab = turn_labels(poses)
    f = tmp_path / "labels.csv"
    f.write_text("frame,class\n# comment\n10, left90\n11,4\n\n12;Right 45\n200,forward\n")
    assert read_label_file(f) == {10: 2, 11: 4, 12: 3, 200: 0}
    out = apply_label_file(lab, f)
    assert out[10] == 2 and out[11] == 4 and out[12] == 3
    np.testing.assert_array_equal(np.delete(out, [10, 11, 12]), np.delete(lab, [10, 11, 12]))
    assert lab[10] == 0  # input untouched
    # labels of a frame range: the file speaks of source frame numbers
    sub = apply_label_file(lab[5:15], f, source_index=np.arange(5, 15))
    assert sub[5] == 2 and sub[6] == 4 and sub[7] == 3
    # no header is fine too
    g = tmp_path / "plain.csv"
    g.write_text("3,1\n4,right90\n")
    assert read_label_file(g) == {3: 1, 4: 4}


@pytest.mark.parametrize(
    "text, line",
    [("frame,class\n1,0\n2\n", 3), ("1,0\n2,sideways\n", 2), ("1,0\n1,2\n", 2), ("1,0\nx,2\n", 2), ("1,7\n", 1)],
)
def test_bad_label_file_names_file_and_line(tmp_path, text, line):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(DataError, match=rf"bad\.csv:{line}:"):
        read_label_file(f)


def test_missing_label_file(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_label_file(tmp_path / "nope.csv")


def test_balanced_selection_and_counts():
    y = np.r_[np.zeros(100, int), np.full(40, 1), np.full(10, 3), np.full(31, 4)]
    sel = balanced_selection(y, n_per_class=30, seed=0)
    assert class_counts(y[sel]) == {"forward": 30, "left45": 30, "left90": 0, "right45": 10, "right90": 30}
    assert len(np.unique(sel)) == len(sel) and np.all(np.diff(sel) > 0)
    np.testing.assert_array_equal(sel, balanced_selection(y, 30, seed=0))
    assert not np.array_equal(sel, balanced_selection(y, 30, seed=1))
    assert class_counts(y) == {"forward": 100, "left45": 40, "left90": 0, "right45": 10, "right90": 31}
    with pytest.raises(DataError):
        class_counts(np.array([0, 5]))


def _kitti_poses(root, seq, n):
    a = np.loadtxt(root / "poses" / f"{seq}.txt", max_rows=n).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3] = a
    return T


@pytest.mark.realdata
def test_kitti_07_turn_directions(kitti_root):
    """07 starts with a ~90 deg left turn (frames 0-45) and has a ~90 deg right turn (~115-150)."""
    poses = _kitti_poses(kitti_root, "07", 160)
    step = np.degrees(heading_change(poses, 1))
    assert -100 < step[:46].sum() < -80
    assert 70 < step[110:150].sum() < 100
    lab = turn_labels(poses, lookahead=30)
    assert set(lab[:40]) & {1, 2} and not set(lab[:40]) & {3, 4}
    assert set(lab[105:140]) & {3, 4} and not set(lab[105:140]) & {1, 2}
