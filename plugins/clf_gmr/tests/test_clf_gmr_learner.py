"""CLF-GMR: conformance, the certificate (V, its gradient, the decrease margin), the closed-form
GMR, and convergence from many random starts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from dsbench import lasa, rollout
from dsbench.data import demo_set
from dsbench.stability import sample_box
from dsbench.testing import check_learner, toy_demos
from dsbench_clf_gmr.learner import CLFGMR

torch.set_num_threads(1)
FAST = dict(n_restarts=2, max_iter=200)


def gshape_subsampled():
    """GShape at every 4th sample (250 per demo): the same shape, a quarter of the work."""
    full = lasa.load_shape("GShape")
    raw = [(d.t[::4], d.x[::4], d.xd[::4]) for d in full]
    return demo_set("lasa/GShape-sub4", raw, goal=[0.0, 0.0], units=("mm", "s"), source="lasa GShape, every 4th sample")


@pytest.fixture(scope="module")
def toy():
    demos = toy_demos()
    return demos, CLFGMR(**FAST).fit(demos)


@pytest.fixture(scope="module")
def gshape():
    demos = gshape_subsampled()
    return demos, CLFGMR(**FAST).fit(demos)


def test_check_learner_toy():
    check_learner(CLFGMR, **FAST)


def test_check_learner_lasa_shape():
    check_learner(CLFGMR, gshape_subsampled(), n_components=6, n_asym=2, **FAST)


@pytest.mark.parametrize("case", ["toy", "gshape"])
def test_lyapunov_zero_at_goal_and_positive_elsewhere(case, request):
    demos, model = request.getfixturevalue(case)
    assert model.lyapunov(np.zeros((1, 2)))[0] == 0.0
    x = sample_box(demos, 10_000, scale=3.0, seed=1)
    assert np.all(model.lyapunov(x) > 0)


@pytest.mark.parametrize("case", ["toy", "gshape"])
def test_goal_is_an_exact_equilibrium(case, request):
    _, model = request.getfixturevalue(case)
    zero = np.zeros((1, 2))
    assert np.array_equal(model.predict(zero), zero)
    assert np.array_equal(model.predict(np.zeros((5, 2))), np.zeros((5, 2)))
    assert np.array_equal(model.nominal(zero), zero)


def test_lyapunov_gradient_matches_finite_differences(gshape):
    demos, model = gshape
    x = sample_box(demos, 200, scale=2.0, seed=2)
    h = 1e-5 * demos.workspace_size
    fd = np.stack([(model.lyapunov(x + h * e) - model.lyapunov(x - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(model.lyapunov_grad(x), fd, rtol=1e-5, atol=1e-8 * np.abs(fd).max())


@pytest.mark.parametrize("restore_speed", [True, False])
def test_decrease_margin_holds_at_10000_states(gshape, restore_speed):
    demos, model = gshape
    model = CLFGMR(**{**model.get_params(), "restore_speed": restore_speed})
    model.load_state_dict(gshape[1].state_dict())
    model.dim_ = 2
    x = sample_box(demos, 10_000, scale=3.0, seed=3)
    grad, f, rho = model.lyapunov_grad(x), model.predict(x), model.decrease_margin(x)
    vdot = np.einsum("ij,ij->i", grad, f)
    tol = 1e-9 * np.linalg.norm(grad, axis=1) * np.linalg.norm(f, axis=1)
    assert np.all(rho > 0)
    assert np.all(vdot <= -rho + tol), f"worst excess {np.max(vdot + rho):.3g}"
    # the GMR alone violates it somewhere, so the test exercises the correction
    assert np.any(np.einsum("ij,ij->i", grad, model.nominal(x)) > -rho)


def test_correction_is_the_papers_min_norm_command_without_speed_restoration(gshape):
    demos, fitted = gshape
    model = CLFGMR(**{**fitted.get_params(), "restore_speed": False})
    model.load_state_dict(fitted.state_dict())
    model.dim_ = 2
    x = sample_box(demos, 2000, scale=2.0, seed=4)
    grad, fhat, rho = model.lyapunov_grad(x), model.nominal(x), model.decrease_margin(x)
    lam = np.maximum(np.einsum("ij,ij->i", grad, fhat) + rho, 0) / np.einsum("ij,ij->i", grad, grad)
    np.testing.assert_allclose(model.correction(x), -lam[:, None] * grad, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(model.predict(x), fhat + model.correction(x), rtol=1e-12, atol=1e-12)


def test_speed_restoration_scales_only_where_the_correction_acts(gshape):
    demos, model = gshape
    x = sample_box(demos, 2000, scale=2.0, seed=5)
    fhat, f, u = model.nominal(x), model.predict(x), model.correction(x)
    np.testing.assert_allclose(f, fhat + u, rtol=1e-12, atol=1e-12)
    acted = np.linalg.norm(u, axis=1) > 0
    assert 0 < acted.sum() < len(x)
    speed, nominal_speed = np.linalg.norm(f, axis=1), np.linalg.norm(fhat, axis=1)
    assert np.all(speed[acted] >= nominal_speed[acted] * (1 - 1e-12))


def test_single_state_path_matches_batch(gshape):
    demos, model = gshape
    x = sample_box(demos, 300, scale=3.0, seed=6)
    single = np.concatenate([model.predict(x[i : i + 1]) for i in range(len(x))])
    np.testing.assert_allclose(single, model.predict(x), rtol=1e-10, atol=1e-10)


def test_nominal_is_the_gaussian_mixture_regression_away_from_the_goal(gshape):
    demos, model = gshape
    x = sample_box(demos, 50, scale=1.0, seed=7)
    x = x[np.linalg.norm(x, axis=1) > 0.5 * model.scale_]  # where the goal blend weight is < e^-25
    d = 2
    mx, my = model.gmm_means_[:, :d], model.gmm_means_[:, d:]
    covs = model.gmm_covariances_
    xs = x / model.scale_
    pdf = np.stack([w * multivariate_normal(m, c[:d, :d]).pdf(xs) for w, m, c in zip(model.gmm_weights_, mx, covs)], 1)
    h = pdf / pdf.sum(1, keepdims=True)
    cond = np.stack([my[k] + (xs - mx[k]) @ np.linalg.solve(covs[k, :d, :d], covs[k, :d, d:]) for k in range(len(h[0]))], 1)
    expected = model.vscale_ * np.einsum("nk,nkd->nd", h, cond)
    np.testing.assert_allclose(model.nominal(x), expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())


@pytest.mark.parametrize("case", ["toy", "gshape"])
def test_converges_from_1000_random_starts(case, request):
    demos, model = request.getfixturevalue(case)
    x0 = sample_box(demos, 1000, scale=1.5, seed=8)
    dt = np.mean([(d.t[-1] - d.t[0]) / (len(d) - 1) for d in demos])
    steps = 5 * max(len(d) for d in demos)
    final = rollout.extended(model.predict, x0, np.full(len(x0), dt), steps)
    dist = np.linalg.norm(final, axis=1)
    assert np.all(dist <= 0.01 * demos.workspace_size), f"{np.sum(dist > 0.01 * demos.workspace_size)} starts did not converge"


def test_registered_through_the_entry_point():
    from dsbench import registry

    assert registry.learners().get("clf_gmr") is CLFGMR
