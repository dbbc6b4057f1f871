"""Complex criterion J (eq. 6) on hand cases."""

import math

import pytest

from sparsenav.errors import UsageError
from sparsenav.training.criterion import complex_criterion


def test_hand_case():
    # E_bar = 0.29, E_max = 1; eps = 0.04 with eps_min = 0.01 -> 0.25; C = 4e8, C_min = 1e8 -> 0.25
    v = complex_criterion(0.29, 0.04, 4e8, e_max=1.0, eps_min=0.01, c_min=1e8)
    assert v.e_ratio == pytest.approx(0.29)
    assert v.eps_ratio == pytest.approx(0.25)
    assert v.c_ratio == pytest.approx(0.25)
    assert v.j == pytest.approx(0.29 * 0.25 * 0.25)
    assert v.as_dict()["j"] == v.j


def test_table1_row_reproduced():
    # paper Table 1, nu=0.7 K1=5: 0.29 * 0.756 * 0.264 = 0.057879
    v = complex_criterion(0.29, 1.0 / 0.756, 1.0 / 0.264, e_max=1.0, eps_min=1.0, c_min=1.0)
    assert v.j == pytest.approx(0.057879, rel=1e-3)


def test_eps_ratio_capped_and_edge_cases():
    assert complex_criterion(0.5, 0.001, 10, eps_min=0.01).eps_ratio == 1.0
    assert complex_criterion(0.5, 0.0, 10, eps_min=0.01).eps_ratio == 1.0
    assert complex_criterion(0.5, math.inf, 10).j == 0.0
    assert complex_criterion(0.5, 0.02, 10).c_ratio == 1.0  # c_min defaults to c
    assert complex_criterion(0.5, 0.02, 10, e_max=2.0).e_ratio == 0.25


@pytest.mark.parametrize("kw", [dict(c=0), dict(e_max=0), dict(eps_min=-1), dict(c_min=0)])
def test_bad_arguments(kw):
    args = dict(e_bar=0.5, eps=0.1, c=10, e_max=1.0, eps_min=0.01, c_min=5)
    args.update(kw)
    with pytest.raises(UsageError):
        complex_criterion(**args)
