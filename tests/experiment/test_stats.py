"""Welch's test, the bootstrap CI and the verdict rule."""

import math

import numpy as np
from scipy import stats as sps

from ocm_experiment import stats as st


def test_mean_std():
    assert st.mean_std([1, 2, 3]) == (2.0, 1.0)
    assert st.mean_std([4]) == (4.0, 0.0)
    assert all(math.isnan(x) for x in st.mean_std([]))


def test_welch_matches_scipy_and_degenerate():
    a, b = [10, 12, 11, 13, 9], [20, 25, 22, 19, 24]
    t, p = st.welch(a, b)
    ref = sps.ttest_ind(a, b, equal_var=False)
    assert math.isclose(t, ref.statistic) and math.isclose(p, ref.pvalue)
    assert st.welch([1, 1], [1, 1]) == (0.0, 1.0)
    assert st.welch([1, 1], [2, 2])[1] == 0.0
    assert all(math.isnan(x) for x in st.welch([1], [2, 3]))


def test_bootstrap_ci_contains_true_difference_and_deterministic():
    a, b = np.array([10.0, 11, 12, 13, 14]), np.array([20.0, 21, 22, 23, 24])
    (lo, hi), (rlo, rhi) = st.bootstrap_ci(a, b, seed=1)
    assert lo <= 10.0 <= hi and lo > 0
    assert rlo <= 10 / 22 <= rhi
    assert st.bootstrap_ci(a, b, seed=1) == st.bootstrap_ci(a, b, seed=1)


def test_compare_smaller_verdicts():
    fast, slow = [88, 90, 85, 92, 87], [260, 270, 255, 265, 262]
    c = st.compare_smaller(fast, slow)
    assert c.verdict == 'reproduces' and c.direction_agrees and c.p < 0.05
    assert math.isclose(c.rel, (c.mean_b - c.mean_a) / c.mean_b)
    rev = st.compare_smaller(slow, fast)
    assert rev.verdict == 'does not reproduce' and not rev.direction_agrees
    assert 'opposite' in rev.note
    noisy = st.compare_smaller([100, 300, 50, 250, 200], [110, 290, 60, 260, 230])
    assert noisy.verdict == 'does not reproduce' and noisy.direction_agrees
    assert 'not significant' in noisy.note
    one = st.compare_smaller([1], [2])
    assert one.verdict == 'cannot test'
    few = st.compare_smaller([1, 1.1, 0.9], [5, 5.1, 4.9])
    assert few.verdict == 'reproduces' and 'Only 3 seed' in few.note


def test_equal_means_is_no_difference():
    c = st.compare_smaller([40, 45], [45, 40])
    assert c.direction == 'none' and c.verdict == 'does not reproduce'
    assert c.note.startswith('No difference')
