"""The line reader (sparsenav.io.lines): data lines, comments, fields, numbers, messages."""

import numpy as np
import pytest

from sparsenav.errors import DataError
from sparsenav.io.lines import DataLines, read_lines


def _write(tmp_path, text, name="f.txt", binary=False):
    p = tmp_path / name
    if binary:
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def test_blank_and_comment_lines_are_skipped_and_numbers_are_the_file_lines(tmp_path):
    p = _write(tmp_path, "# header\n\n  1 2  \n\t\n   # indented comment\n3 4 # kept: not a line comment\n5,6\n")
    lines = read_lines(p, "Test file")
    assert isinstance(lines, DataLines) and lines.path == p
    assert list(lines) == [(3, "1 2"), (6, "3 4 # kept: not a line comment"), (7, "5,6")]
    assert len(lines) == 3 and bool(lines)


def test_comment_none_keeps_hash_lines_and_another_marker_works(tmp_path):
    p = _write(tmp_path, "#a\n\n%b\nc\n")
    assert list(read_lines(p, comment=None)) == [(1, "#a"), (3, "%b"), (4, "c")]
    assert list(read_lines(p, comment="%")) == [(1, "#a"), (4, "c")]


def test_line_endings_and_an_empty_file(tmp_path):
    p = _write(tmp_path, b"a\r\nb\rc\n", binary=True)
    assert list(read_lines(p)) == [(1, "a"), (2, "b"), (3, "c")]
    empty = read_lines(_write(tmp_path, "# only a comment\n\n", name="e.txt"))
    assert list(empty) == [] and len(empty) == 0 and not empty


def test_fields_by_whitespace_or_by_a_separator(tmp_path):
    p = _write(tmp_path, "1  a\tb\n# c\n 2 , x ,, \n")
    lines = read_lines(p)
    assert list(lines.fields()) == [(1, ["1", "a", "b"]), (3, ["2", ",", "x", ",,"])]
    assert list(lines.fields(",")) == [(1, ["1  a\tb"]), (3, ["2", "x", "", ""])]


def test_errors_name_the_file_and_the_line(tmp_path):
    p = _write(tmp_path, "x\n")
    err = read_lines(p).error(7, "something is wrong.")
    assert isinstance(err, DataError) and str(err) == f"{p}:7: something is wrong."


def test_numbers_of_a_line(tmp_path):
    p = _write(tmp_path, "0 1.5\n1, 2e-1\n2 3 4\n3 abc\n4 nan\n")
    lines = read_lines(p, "Heights file")
    rows = list(lines)
    np.testing.assert_array_equal(lines.numbers(*rows[0], 2, "frame height_m"), [0.0, 1.5])
    np.testing.assert_array_equal(lines.numbers(*rows[1], 2, "frame height_m"), [1.0, 0.2])
    with pytest.raises(DataError, match=rf"^{p}:3: expected 2 numbers \(frame height_m\), found 3\.$"):
        lines.numbers(*rows[2], 2, "frame height_m")
    with pytest.raises(DataError, match=rf"^{p}:4: not a number in '3 abc'\.$"):
        lines.numbers(*rows[3], 2, "frame height_m")
    with pytest.raises(DataError, match=rf"^{p}:5: non-finite value \(nan or inf\)\.$"):
        lines.numbers(*rows[4], 2, "frame height_m")


def test_a_missing_file_is_named_with_what_it_is(tmp_path):
    with pytest.raises(DataError, match=rf"^Pose file {tmp_path / 'nope.txt'} does not exist\.$"):
        read_lines(tmp_path / "nope.txt", "Pose file")
    with pytest.raises(DataError, match="^The label file .* does not exist"):
        read_lines(tmp_path, "The label file")  # a folder is not a file


def test_undecodable_bytes_are_replaced_unless_text_is_checked(tmp_path):
    p = _write(tmp_path, b"1 2\n\xff\xfe 3\n", binary=True)
    assert list(read_lines(p)) == [(1, "1 2"), (2, "\ufffd\ufffd 3")]
    with pytest.raises(UnicodeDecodeError):
        read_lines(p, errors="strict")
    with pytest.raises(DataError, match=rf"^Pose file {p} is not a text file\.$"):
        read_lines(p, "Pose file", check_text=True)


def test_a_byte_order_mark_is_dropped_with_utf8_sig(tmp_path):
    p = _write(tmp_path, "\ufeff# frame,class\n3,left\n")
    assert list(read_lines(p, encoding="utf-8-sig")) == [(2, "3,left")]
    assert list(read_lines(p))[0] == (1, "\ufeff# frame,class")  # plain utf-8 keeps it: not a comment
