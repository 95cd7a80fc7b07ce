"""The leaderboard's statistics: a bootstrap interval that covers as it should, ties by overlap,
and the paired test."""

import numpy as np
import pytest
from scipy import stats as scipy_stats

from dsbench import stats


def test_bootstrap_interval_of_normal_samples_has_the_right_width_and_coverage():
    rng = np.random.default_rng(7)
    x = rng.normal(10.0, 2.0, 400)
    low, high = stats.bootstrap_ci(x)
    assert low < x.mean() < high and abs((low + high) / 2 - x.mean()) < 0.05
    assert high - low == pytest.approx(2 * 1.96 * 2.0 / np.sqrt(400), rel=0.15)  # the normal theory width
    assert stats.bootstrap_ci(x) == (low, high)  # fixed seed: the same table every time
    # coverage of the true mean over many samples of 30 (a leaderboard has 24 shapes): about 95%
    covered = 0
    for _ in range(200):
        lo, hi = stats.bootstrap_ci(rng.normal(10.0, 2.0, 30), n_resamples=1000)
        covered += lo <= 10.0 <= hi
    assert 0.88 <= covered / 200 <= 0.99


def test_bootstrap_needs_enough_datasets_and_handles_degenerate_values():
    assert np.isnan(stats.bootstrap_ci([1.0, 2.0, 3.0, 4.0])).all()  # below MIN_DATASETS: no interval
    assert np.isnan(stats.bootstrap_ci([1.0, 2.0, 3.0, 4.0, np.nan])).all()  # NaN datasets do not count
    assert stats.bootstrap_ci([3.0] * 6) == (3.0, 3.0)
    low, high = stats.bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0, np.inf])  # a diverged shape
    assert np.isfinite(low) and high == np.inf


def test_ties_share_the_rank_of_their_group_and_the_next_group_ranks_by_position():
    means = [1.0, 2.0, 5.0, 5.5, 10.0, np.nan]
    lows = [0.5, 1.4, 4.0, 5.2, 9.0, np.nan]
    highs = [1.5, 2.6, 6.0, 5.8, 11.0, np.nan]
    ranks, tied = stats.tie_ranks(means, lows, highs)
    # 2 overlaps 1; 5 does not overlap 1 and opens a group that 5.5 joins; 10 stands alone; NaN is not ranked
    assert ranks[:5].tolist() == [1, 1, 3, 3, 5] and np.isnan(ranks[5])
    assert tied.tolist() == [True, True, True, True, False, False]
    # overlap with the group's best, not a chain: c overlaps b but not a, so it is not tied with a
    ranks, tied = stats.tie_ranks([1.0, 2.0, 3.0], [0.0, 1.0, 2.05], [2.0, 3.0, 4.0])
    assert ranks.tolist() == [1, 1, 3] and tied.tolist() == [True, True, False]
    # higher is better: the largest mean first
    ranks, tied = stats.tie_ranks([0.2, 0.9, 0.85], [0.1, 0.8, 0.7], [0.3, 1.0, 0.95], higher_is_better=True)
    assert ranks.tolist() == [3, 1, 1] and tied.tolist() == [False, True, True]
    # without intervals only the points count
    ranks, tied = stats.tie_ranks([2.0, 1.0], [np.nan, np.nan], [np.nan, np.nan])
    assert ranks.tolist() == [2, 1] and not tied.any()


def test_paired_test_on_constructed_pairs():
    a = np.arange(10.0)
    res = stats.paired_test(a, a + 1.0 + 0.01 * np.arange(10))  # a lower on every one of 10 pairs
    assert res["n"] == 10 and res["a_lower"] == 10 and res["a_higher"] == 0
    assert res["p"] == pytest.approx(2 / 2**10)  # the exact two-sided p of 10 differences of one sign
    rng = np.random.default_rng(3)
    b, c = rng.normal(size=24), rng.normal(size=24)
    assert stats.paired_test(b, c)["p"] == pytest.approx(scipy_stats.wilcoxon(b, c).pvalue)
    assert stats.paired_test(a, a)["p"] == 1.0  # identical learners
    both_diverged = stats.paired_test([np.inf, 1.0, 2.0], [np.inf, 2.0, np.nan])
    assert both_diverged["n"] == 2 and both_diverged["a_lower"] == 1  # inf vs inf is a zero difference; NaN dropped
