"""The numpy GMR equals the model that was optimised, and the optimisation does its job."""

import numpy as np
import torch
from scipy.stats import multivariate_normal

from dsbench.testing import toy_demos
from dsbench_seds.gmr import GMR
from dsbench_seds.learner import SEDS
from dsbench_seds.stable_gmm import Parameterisation, regression


def test_gmr_is_the_textbook_formula():
    rng = np.random.default_rng(0)
    K, d = 3, 2
    priors = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, d)) * 20
    F = rng.normal(size=(K, d, d)) * 5
    covs = F @ F.transpose(0, 2, 1) + np.eye(d)
    A = rng.normal(size=(K, d, d))
    x = rng.normal(size=(50, d)) * 20
    dens = np.stack([p * multivariate_normal(m, c).pdf(x) for p, m, c in zip(priors, means, covs)], axis=1)
    h = dens / dens.sum(1, keepdims=True)
    expected = np.einsum("nk,kij,nj->ni", h, A, x)
    gmr = GMR(priors, means, covs, A)
    np.testing.assert_allclose(gmr.responsibilities(x), h, atol=1e-10)
    np.testing.assert_allclose(gmr(x), expected, rtol=1e-9, atol=1e-9)
    assert np.array_equal(gmr(np.zeros((1, d))), np.zeros((1, d)))


def test_numpy_predict_matches_the_torch_model():
    param = Parameterisation(4, 2, margin=1e-3, reg=1e-6)
    theta = np.random.default_rng(1).normal(size=param.size)
    m = param.mixture(theta)
    x = np.random.default_rng(2).normal(size=(200, 2)) * 2
    with torch.no_grad():
        expected = regression(param, torch.from_numpy(theta), torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(GMR(m.priors, m.means, m.covs, m.A)(x), expected, rtol=1e-9, atol=1e-12)


def test_far_states_give_finite_velocities():
    learner = SEDS(n_components=3, max_iter=30, verbose=False).fit(toy_demos())
    out = learner.predict(np.array([[1e6, -1e6], [-3e5, 2e5]]))
    assert np.all(np.isfinite(out))


def _mse(learner, demos):
    x, xd = demos.stacked()
    return float(np.mean(np.sum((learner.predict(x) - xd) ** 2, axis=1)))


def test_optimisation_lowers_the_velocity_error():
    demos = toy_demos()
    start = SEDS(n_components=3, max_iter=0, verbose=False).fit(demos)
    dyn = SEDS(n_components=3, max_iter=200, verbose=False).fit(demos)
    full = SEDS(n_components=3, max_iter=200, optimise="all", verbose=False).fit(demos)
    assert _mse(dyn, demos) < 0.5 * _mse(start, demos)
    assert _mse(full, demos) <= _mse(dyn, demos) * (1 + 1e-6)
    # "dynamics" keeps the EM Gaussians; "all" moves them
    np.testing.assert_array_equal(dyn.means_, start.means_)
    assert not np.allclose(full.means_, start.means_)


def test_likelihood_objective_raises_the_likelihood():
    demos = toy_demos()
    a = SEDS(n_components=3, objective="likelihood", max_iter=0, verbose=False).fit(demos)
    b = SEDS(n_components=3, objective="likelihood", max_iter=200, optimise="all", verbose=False).fit(demos)
    assert b.loss_ < a.loss_ - 0.1
