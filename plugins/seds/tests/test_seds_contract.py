"""The dsbench learner contract, the plugin registration and parameter validation."""

import subprocess
import sys

import numpy as np
import pytest

from dsbench.testing import check_learner, toy_demos
from dsbench_seds.learner import SEDS


@pytest.mark.parametrize("params", [
    {"objective": "mse", "optimise": "dynamics"},
    {"objective": "likelihood", "optimise": "all"},
])
def test_check_learner(params):
    learner = check_learner(SEDS, n_components=3, max_iter=60, subsample=2, verbose=False, **params)
    assert learner.A_.shape == (3, 2, 2)


def test_registered_lazily():
    code = ("import sys; from dsbench import registry; assert 'seds' in registry.learners().names(); "
            "assert 'torch' not in sys.modules, 'plugin discovery imported torch'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("bad", [
    {"objective": "l2"}, {"optimise": "means"}, {"n_components": 0}, {"n_components": 2.5},
    {"subsample": 0}, {"max_iter": -1}, {"tol": 0.0}, {"margin": -1.0},
])
def test_bad_parameters_rejected(bad):
    with pytest.raises(ValueError, match="seds: " + next(iter(bad))):
        SEDS(verbose=False, **bad).fit(toy_demos())


def test_too_many_components_for_the_data():
    with pytest.raises(ValueError, match="too few"):
        SEDS(n_components=100, subsample=50, verbose=False).fit(toy_demos())


def test_quiet_when_not_verbose(capfd):
    SEDS(n_components=2, max_iter=20, subsample=3, verbose=False).fit(toy_demos())
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_subsample_uses_fewer_points():
    demos = toy_demos()
    a = SEDS(n_components=2, max_iter=30, subsample=1, verbose=False).fit(demos)
    b = SEDS(n_components=2, max_iter=30, subsample=5, verbose=False).fit(demos)
    assert not np.allclose(a.A_, b.A_)  # the subsampled fit saw other data


def test_seed_changes_the_initialisation():
    demos = toy_demos()
    a = SEDS(n_components=3, max_iter=0, seed=0, verbose=False).fit(demos)
    b = SEDS(n_components=3, max_iter=0, seed=1, verbose=False).fit(demos)
    assert not np.allclose(np.sort(a.means_, axis=0), np.sort(b.means_, axis=0))
