"""NEUM-GPR: the learner contract, the certificate and convergence, on small seeded data."""

import numpy as np
import pytest

from dsbench import rollout
from dsbench.stability import sample_box
from dsbench.testing import check_learner, toy_demos

from dsbench_neum_gpr.learner import NeumGPR

# small budgets keep the folder fast; the method is the same as with the defaults
FAST = dict(max_points=240, gp_iters=30, restarts=1, neum_iters=300)


@pytest.fixture(scope="module")
def demos():
    return toy_demos()


@pytest.fixture(scope="module")
def model(demos):
    return NeumGPR(**FAST).fit(demos)


def test_check_learner(demos):
    check_learner(NeumGPR, demos, **FAST)


def test_registered_lazily():
    from dsbench import registry

    entry = registry.learners().entry("neum_gpr")
    assert entry.resolve() is NeumGPR
    assert NeumGPR.certified


def test_energy_is_zero_at_goal_and_positive_elsewhere(model, demos):
    assert model.lyapunov(np.zeros((1, 2)))[0] == 0.0
    x = sample_box(demos, 10_000, scale=3.0, seed=1)
    v = model.lyapunov(x)
    assert np.all(np.isfinite(v)) and np.all(v > 0)
    # unique minimum: V grows along every ray from the goal
    u = x / np.linalg.norm(x, axis=1, keepdims=True)
    assert np.all(model.lyapunov(1.5 * x) > v) and np.all(model.lyapunov(0.5 * x) < v)
    assert np.all(model.lyapunov(1e-6 * u) > 0)


def test_energy_constraints_hold(model):
    delta = model.delta
    assert np.all(model.w_ >= delta)
    assert np.all(model.A_[:, 0] >= delta)
    assert np.all(model.A_[:, 0] ** 2 - np.sum(model.A_[:, 1:] ** 2, axis=1) >= delta * (1 - 1e-9))


def test_lyapunov_gradient_matches_finite_differences(model, demos):
    x = sample_box(demos, 200, seed=2)
    h = 1e-5 * demos.workspace_size
    fd = np.stack([(model.lyapunov(x + h * e) - model.lyapunov(x - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(model.lyapunov_gradient(x), fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())


def test_decrease_condition_at_10000_states(model, demos):
    x = sample_box(demos, 10_000, scale=3.0, seed=3)
    f = model.predict(x)
    gv = model.lyapunov_gradient(x)
    rho = model.rho_speed_ * np.linalg.norm(gv, axis=1)
    assert np.all(rho > 0)
    # the closed-form correction meets ∇Vᵀf ≤ −ρ(x) everywhere (to rounding)
    assert np.all(np.einsum("ij,ij->i", gv, f) <= -rho * (1 - 1e-9))
    # and V falls along f, by central differences of V alone
    h = 1e-4 * demos.workspace_size / np.linalg.norm(f, axis=1, keepdims=True)
    rate = (model.lyapunov(x + h * f) - model.lyapunov(x - h * f)) / (2 * h[:, 0])
    assert np.all(rate < 0)


def test_correction_is_the_minimum_norm_one(model, demos):
    x = sample_box(demos, 2000, seed=4)
    fhat, u, gv = model.nominal(x), model.correction(x), model.lyapunov_gradient(x)
    np.testing.assert_allclose(model.predict(x), fhat + u, rtol=1e-12, atol=0)
    rho = model.rho_speed_ * np.linalg.norm(gv, axis=1)
    slack = np.einsum("ij,ij->i", gv, fhat) + rho
    inactive = slack <= 0
    assert inactive.any() and (~inactive).any()
    assert np.all(u[inactive] == 0)
    # where active: u is along −∇V and leaves the constraint exactly tight
    cross = u[~inactive, 0] * gv[~inactive, 1] - u[~inactive, 1] * gv[~inactive, 0]
    np.testing.assert_allclose(cross, 0, atol=1e-9 * np.abs(u).max() * np.abs(gv).max())
    assert np.all(np.einsum("ij,ij->i", u[~inactive], gv[~inactive]) < 0)
    tight = np.einsum("ij,ij->i", gv[~inactive], fhat[~inactive] + u[~inactive])
    np.testing.assert_allclose(tight, -rho[~inactive], rtol=1e-9)


def test_goal_is_an_exact_equilibrium(model):
    assert np.array_equal(model.predict(np.zeros((3, 2))), np.zeros((3, 2)))
    assert np.array_equal(model.correction(np.zeros((1, 2))), np.zeros((1, 2)))


def test_converges_from_1000_random_starts(model, demos):
    lo, hi = demos.bounds
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * 1.5
    starts = centre + np.random.default_rng(5).uniform(-1, 1, (1000, 2)) * half
    dt = np.mean([d.dt.mean() for d in demos])
    steps = 5 * max(len(d) for d in demos)
    finals = rollout.extended(model.predict, starts, np.full(len(starts), dt), steps)
    dist = np.linalg.norm(finals, axis=1)
    assert np.all(dist <= 0.01 * demos.workspace_size), f"worst start ends {dist.max():.3g} from the goal"


def test_reproductions_follow_the_demo_paths(model, demos):
    # the path, not the timing: the speed floor γ lets a reproduction leave the demo's rest start early
    reps = rollout.reproduce(model.predict, demos)
    for rep, d in zip(reps, demos):
        gap = np.linalg.norm(rep[:, None, :] - d.x[None, :, :], axis=2).min(axis=1)
        assert gap.max() < 0.03 * demos.workspace_size, f"{d.label}: strays {gap.max():.3g} from its demo"


def test_bad_parameters_are_refused(demos):
    with pytest.raises(ValueError, match="delta"):
        NeumGPR(delta=2.0).fit(demos)
    with pytest.raises(ValueError, match="gamma"):
        NeumGPR(gamma=0.0).fit(demos)
    with pytest.raises(ValueError, match="max_points"):
        NeumGPR(max_points=4).fit(demos)
