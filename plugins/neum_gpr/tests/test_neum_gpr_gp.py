"""The GP nominal DS: marginal-likelihood fit, the noise-free goal and the cached numpy solve."""

import numpy as np
import pytest
import torch

from dsbench.testing import toy_demos

from dsbench_neum_gpr import gp, kernel
from dsbench_neum_gpr.learner import NeumGPR, _subsample


@pytest.fixture(scope="module")
def data():
    demos = toy_demos()
    x, xd = _subsample(demos, 150)
    scale, vscale = np.abs(x).max(), np.abs(xd).max()
    gx = np.vstack([x, np.zeros((1, 2))]) / scale
    gy = np.vstack([xd, np.zeros((1, 2))]) / vscale
    noisy = np.r_[np.ones(len(x)), 0.0]
    hyper = gp.fit_hyperparameters(gx, gy, noisy, iters=30, lengthscale=0.2)
    return gx, gy, noisy, hyper


def test_subsample_respects_the_budget_and_keeps_the_ends():
    demos = toy_demos(n_demos=3, samples=150)
    x, _ = _subsample(demos, 100)
    assert len(x) <= 100
    for d in demos:
        assert any(np.array_equal(d.x[0], row) for row in x)
        assert any(np.array_equal(d.x[-1], row) for row in x)


def test_marginal_likelihood_fit_moves_the_hyperparameters(data):
    _, _, _, hyper = data
    assert hyper["lengthscale"].shape == (2, 2) and hyper["outputscale"].shape == (2,)
    assert not np.allclose(hyper["lengthscale"], 0.2)
    assert np.all(hyper["noise"] < 1e-2)  # smooth toy curves: far less noise than the start value


def test_cached_mean_equals_gpytorch_posterior(data):
    gx, gy, noisy, hyper = data
    alpha = gp.solve(gx, gy, noisy, hyper)
    mean = gp.PosteriorMean(gx, alpha, hyper["lengthscale"], hyper["outputscale"])
    q = np.random.default_rng(0).uniform(-1.2, 1.2, (300, 2))
    # the same posterior built by gpytorch from the same hyperparameters
    tx, ty = torch.as_tensor(gx), torch.as_tensor(gy.T.copy())
    likelihood = gp.gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([2]))
    likelihood.noise_covar = gp._GoalNoiseFree(torch.as_tensor(noisy), torch.Size([2]))
    model = gp._IndependentGP(tx, ty, likelihood).double()
    model.covar_module.base_kernel.lengthscale = torch.as_tensor(hyper["lengthscale"])[:, None, :]
    model.covar_module.outputscale = torch.as_tensor(hyper["outputscale"])
    likelihood.noise = torch.as_tensor(hyper["noise"])[:, None]
    model.eval()
    with torch.no_grad(), gp.gpytorch.settings.max_cholesky_size(10_000), gp.gpytorch.settings.fast_pred_var(False):
        ref = model(torch.as_tensor(q)).mean.numpy().T
    np.testing.assert_allclose(mean(q), ref, rtol=1e-6, atol=1e-8)


def test_goal_is_interpolated_exactly(data):
    gx, gy, noisy, hyper = data
    alpha = gp.solve(gx, gy, noisy, hyper)
    mean = gp.PosteriorMean(gx, alpha, hyper["lengthscale"], hyper["outputscale"])
    assert np.max(np.abs(mean(np.zeros((1, 2))))) < 1e-6


def test_posterior_mean_reproduces_the_training_velocities():
    demos = toy_demos()
    model = NeumGPR(max_points=240, gp_iters=30, restarts=1, neum_iters=100).fit(demos)
    x, xd = _subsample(demos, 239)
    err = np.linalg.norm(model.nominal(x) - xd, axis=1)
    speed = np.linalg.norm(xd, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.02 * np.sqrt(np.mean(speed ** 2))


def test_batched_query_matches_single_and_chunks(data):
    gx, gy, noisy, hyper = data
    alpha = gp.solve(gx, gy, noisy, hyper)
    mean = gp.PosteriorMean(gx, alpha, hyper["lengthscale"], hyper["outputscale"])
    mean._CHUNK = 5 * mean.D * mean.n  # force several blocks
    q = np.random.default_rng(1).uniform(-1, 1, (23, 2))
    single = np.stack([mean(q[i : i + 1])[0] for i in range(len(q))])
    np.testing.assert_allclose(mean(q), single, rtol=1e-9, atol=1e-10)
    direct = np.stack([gp.rbf(q, gx, hyper["lengthscale"][j], hyper["outputscale"][j]) @ alpha[j] for j in range(2)], 1)
    np.testing.assert_allclose(mean(q), direct, rtol=1e-9, atol=1e-12)


# -- the sparse posterior mean (gp.sparse_mean) ---------------------------------------------------
def _exact_and_sparse(data, tol, check=None):
    gx, gy, noisy, hyper = data
    alpha = gp.solve(gx, gy, noisy, hyper)
    exact = gp.PosteriorMean(gx, alpha, hyper["lengthscale"], hyper["outputscale"])
    check = gx if check is None else check
    blocks = gp.sparse_mean(gx, gy, noisy, hyper, check, exact(check), tol=tol)
    sparse = gp.PosteriorMean(np.concatenate([gx[z] for z, _ in blocks]), np.concatenate([w for _, w in blocks]),
                              hyper["lengthscale"], hyper["outputscale"], [len(z) for z, _ in blocks])
    return exact, sparse, blocks


def test_sparse_mean_keeps_the_exact_mean_within_tol_on_fewer_points(data):
    gx = data[0]
    box = np.random.default_rng(2).uniform(-1.5, 1.5, (500, 2))
    check = np.vstack([gx, box])
    exact, sparse, blocks = _exact_and_sparse(data, 1e-3, check)
    assert all(len(z) < len(gx) / 2 for z, _ in blocks), [len(z) for z, _ in blocks]
    assert all(z[0] == len(gx) - 1 for z, _ in blocks)  # the goal is the first inducing point
    assert np.max(np.abs(sparse(check) - exact(check))) <= 1e-3
    fresh = np.random.default_rng(3).uniform(-1.5, 1.5, (2000, 2))  # states it was not checked on
    assert np.max(np.abs(sparse(fresh) - exact(fresh))) <= 1e-2
    assert np.max(np.abs(sparse(np.zeros((1, 2))))) < 1e-6  # the noise-free goal is still interpolated


def test_sparse_mean_tightens_to_the_exact_gp(data):
    gx = data[0]
    _, loose, b_loose = _exact_and_sparse(data, 1e-2)
    exact, tight, b_tight = _exact_and_sparse(data, 1e-7)
    assert sum(len(z) for z, _ in b_tight) > sum(len(z) for z, _ in b_loose)
    assert np.max(np.abs(tight(gx) - exact(gx))) <= 1e-7
    # the selection is greedy: the tight set extends the loose one
    for (z1, _), (z2, _) in zip(b_loose, b_tight):
        assert np.array_equal(z2[: len(z1)], z1)


def test_the_kernels_exp_is_numpys_to_one_ulp():
    a = np.concatenate([-np.geomspace(1e-300, 700, 20_000), -np.random.default_rng(4).uniform(0, 60, 20_000),
                        [0.0, -0.0, -700.0, -np.log(2) / 2, -np.log(2)]])
    got = kernel.exp_into(a.copy(), np.empty_like(a), np.empty_like(a))
    want = np.exp(a)
    assert np.all(np.abs(got - want) <= np.spacing(want))
    below = kernel.exp_into(np.array([-750.0, -1e6, -np.inf]), np.empty(3), np.empty(3))
    assert np.all(below == np.exp(-700.0))  # clamped: a tiny normal number, never garbage bits
