"""Uncertainty of a leaderboard: bootstrap intervals over datasets, tie groups, a paired test.

The unit of resampling is the dataset (a LASA shape), never the demo: the demos of one shape are
not independent draws, the shapes are. A shape's value is its mean over demos and seeds, so seeds
average out within a shape and the interval is over shapes × seeds (docs/protocol.md).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
N_RESAMPLES = 10_000
RNG_SEED = 0  # the same table from the same rows, every time
#: fewer datasets than this get no interval: a bootstrap over 4 values has 35 distinct resamples
MIN_DATASETS = 5


def bootstrap_ci(values, *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                 seed: int = RNG_SEED) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (one per dataset; NaN ones dropped),
    or (nan, nan) with fewer than ``MIN_DATASETS`` values. An infinite value (a diverged shape) makes
    the upper end inf, as it does the mean."""
    vals = np.asarray(values, dtype=float)
    vals = vals[~np.isnan(vals)]
    if vals.size < MIN_DATASETS:
        return float("nan"), float("nan")
    if np.all(vals == vals[0]):  # every resample has the same mean
        return float(vals[0]), float(vals[0])
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # inf - inf inside the percentile interpolation
        res = stats.bootstrap((vals,), np.mean, confidence_level=confidence, n_resamples=n_resamples,
                              method="percentile", vectorized=True, rng=np.random.default_rng(seed))
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if np.isposinf(vals).any():
        high = float("inf")
    return low, high


def tie_ranks(means, lows, highs, *, higher_is_better: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Ranks (1 = best) with ties by interval overlap: ``(rank, tied)`` per entry.

    Walk the entries from best mean to worst. The first opens a group; each next entry whose
    interval [low, high] overlaps the interval of its group's first entry (the group's best) joins
    it and shares its rank; the first that does not opens the next group, whose rank is its
    position (competition ranking: two tied at 1, the next is 3). An entry without an interval
    (NaN ends) counts as the point [mean, mean]; a NaN mean is not ranked (rank NaN)."""
    means, lows, highs = (np.asarray(a, dtype=float) for a in (means, lows, highs))
    lows = np.where(np.isnan(lows), means, lows)
    highs = np.where(np.isnan(highs), means, highs)
    ranks = np.full(means.shape, np.nan)
    tied = np.zeros(means.shape, dtype=bool)
    valid = np.flatnonzero(~np.isnan(means))
    order = valid[np.argsort(-means[valid] if higher_is_better else means[valid], kind="stable")]
    group: list[int] = []
    for pos, i in enumerate(order):
        lead = group[0] if group else None
        if lead is not None and lows[i] <= highs[lead] and lows[lead] <= highs[i]:
            group.append(i)
        else:
            group = [i]
        ranks[i] = ranks[group[0]] if len(group) > 1 else pos + 1
        if len(group) > 1:
            tied[group] = True
    return ranks, tied


def paired_test(a, b) -> dict:
    """Two-sided Wilcoxon signed-rank test of paired values (one per dataset, NaN pairs dropped):
    {"n", "p", "statistic", "a_lower", "a_higher"} (datasets where a < b, a > b). Equal values (both
    diverged included) are zero differences, which the test drops (Wilcoxon's own rule)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore"):
        diff = np.where(a == b, 0.0, a - b)
    keep = ~np.isnan(diff)
    diff = diff[keep]
    out = {"n": int(diff.size), "a_lower": int(np.sum(diff < 0)), "a_higher": int(np.sum(diff > 0)),
           "p": float("nan"), "statistic": float("nan")}
    if diff.size == 0:
        return out
    if np.all(diff == 0):
        out["p"] = 1.0
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.wilcoxon(diff, alternative="two-sided")
    out["p"], out["statistic"] = float(res.pvalue), float(res.statistic)
    return out
