"""Metric values against hand computations, to 1e-9."""

import numpy as np
import pytest

from dsbench import metrics


def line(n=11, shift=0.0):
    x = np.linspace(0.0, 10.0, n)
    return np.column_stack([x, np.full(n, shift)])


def test_rmse_of_shifted_line_is_the_shift():
    assert metrics.rmse(line(shift=3.0), line()) == pytest.approx(3.0, abs=1e-12)


def test_rmse_mixed_errors():
    pred = np.array([[0.0, 0.0], [1.0, 1.0]])
    ref = np.array([[3.0, 4.0], [1.0, 1.0]])  # errors 5 and 0
    assert metrics.rmse(pred, ref) == pytest.approx(np.sqrt(25 / 2), abs=1e-12)


def test_dtw_of_shifted_line():
    # the diagonal path is optimal: sqrt(sum of squared distances) = sqrt(11 * 9)
    assert metrics.dtw(line(shift=3.0), line()) == pytest.approx(np.sqrt(11 * 9.0), abs=1e-9)


def test_dtw_known_warping_path():
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [0.0], [1.0], [2.0], [2.0]])
    assert metrics.dtw(a, b) == pytest.approx(0.0, abs=1e-12)  # a repeats its ends at zero cost
    c = np.array([[0.0], [2.0], [2.0]])
    # path (0,0),(1,1),(1,2),(2,3)... by hand: cost matrix of a vs c: |0-0|,|1-2|,|2-2| diagonal = 1
    assert metrics.dtw(a, c) == pytest.approx(1.0, abs=1e-12)
    d = np.array([[1.0], [3.0]])
    # a vs d: best path (0,0)=1,(1,0)=0,(2,1)=1 → sqrt(2)
    assert metrics.dtw(a, d) == pytest.approx(np.sqrt(2.0), abs=1e-12)


def test_frechet_shifted_line_and_known_case():
    assert metrics.frechet(line(shift=3.0), line()) == pytest.approx(3.0, abs=1e-12)
    a = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    b = np.array([[0.0, 1.0], [2.0, 1.0]])
    # couplings must visit a[1] while on b[0] or b[1]: distance sqrt(1 + 1)
    assert metrics.frechet(a, b) == pytest.approx(np.sqrt(2.0), abs=1e-12)


def test_sea_between_parallel_lines_is_the_rectangle():
    assert metrics.sea(line(shift=3.0), line()) == pytest.approx(30.0, abs=1e-9)
    # resampling by arc length makes the sampling density irrelevant
    assert metrics.sea(line(n=7, shift=3.0), line(n=51)) == pytest.approx(30.0, abs=1e-9)


def test_sea_triangle():
    ref = np.array([[0.0, 0.0], [4.0, 0.0]])
    pred = np.array([[0.0, 0.0], [4.0, 2.0]])
    # the quadrilateral degenerates to the triangle (0,0),(4,2),(4,0): area 4
    assert metrics.sea(pred, ref) == pytest.approx(4.0, abs=1e-12)


def test_sea_is_not_defined_outside_2d():
    assert np.isnan(metrics.sea(np.zeros((3, 3)), np.zeros((3, 3))))


def test_diverged_reproduction_scores_inf():
    bad = line()
    bad[5, 0] = np.nan
    assert metrics.dtw(bad, line()) == np.inf
    assert metrics.frechet(bad, line()) == np.inf
