"""NEUM-GPR: the learner contract, the certificate and convergence, on small seeded data."""

import numpy as np
import pytest

from dsbench import rollout
from dsbench.data import demo_set
from dsbench.learner import load_model
from dsbench.stability import sample_box
from dsbench.testing import check_learner, toy_demos

from dsbench_neum_gpr import gp
from dsbench_neum_gpr.learner import N_CHECK_BOX, NeumGPR, _thinned, gp_training_set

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
    with pytest.raises(ValueError, match="gp_tol"):
        NeumGPR(gp_tol=-1.0).fit(demos)
    with pytest.raises(ValueError, match="gp_fit_points"):
        NeumGPR(gp_fit_points=-1).fit(demos)


def test_hyperparameters_are_fitted_on_an_evenly_thinned_set_with_the_goal(demos):
    gx, gy, noisy = gp_training_set(demos, 240, 1.0, 1.0)
    fx, fy, fnoisy = _thinned(gx, gy, noisy, 80)
    assert len(fx) == 80 and not fnoisy[-1] and fnoisy[:-1].all()  # the noise-free goal kept, last
    np.testing.assert_array_equal(fx[-1], gx[-1])
    rows = [-1]  # each kept point's row in the full set, in order (states may repeat: the next match)
    for r in fx:
        rows.append(int(next(i for i in np.flatnonzero((gx == r).all(1)) if i > rows[-1])))
    rows = rows[1:]
    assert rows[0] == 0 and max(np.diff(rows)) <= 4  # spread evenly over every demo, not a prefix
    np.testing.assert_array_equal(fy, gy[rows])
    for count in (0, len(gx), len(gx) + 5):  # 0 or no fewer than the set: all of it
        assert _thinned(gx, gy, noisy, count)[0] is gx
    # and fit uses it, gp_fit_points per state dimension: the model's hyperparameters are those of the
    # thinned set's marginal likelihood, 40 x 2 points here, and 40 x 3 for the same demos in 3-D
    model = NeumGPR(**{**FAST, "gp_fit_points": 40}).fit(demos)
    gx, gy, noisy = gp_training_set(demos, model.max_points, model.radius_, model.vscale_)
    hyper = gp.fit_hyperparameters(*_thinned(gx, gy, noisy, 80), iters=FAST["gp_iters"], lengthscale=0.2)
    np.testing.assert_allclose(model.lengthscale_, hyper["lengthscale"])
    full = gp.fit_hyperparameters(gx, gy, noisy, iters=FAST["gp_iters"], lengthscale=0.2)
    assert not np.allclose(model.lengthscale_, full["lengthscale"])
    lifted = demo_set("toy-3d", [(d.t, np.c_[d.x, 0.3 * d.x[:, 0] * d.x[:, 1]]) for d in demos], goal=np.zeros(3))
    model = NeumGPR(**{**FAST, "gp_fit_points": 40}).fit(lifted)
    gx, gy, noisy = gp_training_set(lifted, model.max_points, model.radius_, model.vscale_)
    hyper = gp.fit_hyperparameters(*_thinned(gx, gy, noisy, 120), iters=FAST["gp_iters"], lengthscale=0.2)
    np.testing.assert_allclose(model.lengthscale_, hyper["lengthscale"])


# -- the sparse GP mean and the compiled single-state path ------------------------------------------
@pytest.fixture(scope="module")
def exact_twin(model, demos):
    """The fitted model with its GP mean on every training point (what gp_tol=0 fits), written as a
    0.1 model file's state: one shared point set, α of shape (D, n)."""
    gx, gy, noisy = gp_training_set(demos, model.max_points, model.radius_, model.vscale_)
    hyper = {"lengthscale": model.lengthscale_, "outputscale": model.outputscale_, "noise": model.noise_}
    state = {k: v for k, v in model.state_dict().items() if k not in ("gp_sizes", "n_train")}
    twin = NeumGPR(**{**model.get_params(), "gp_tol": 0.0})
    twin.load_state_dict({**state, "X": gx, "gp_alpha": gp.solve(gx, gy, noisy, hyper)})
    twin.dim_ = model.dim_
    return twin


def _singles(model, x):
    return np.concatenate([model.predict(x[i : i + 1]) for i in range(len(x))])


def _states(demos):
    return np.vstack([sample_box(demos, 2000, scale=3.0, seed=11), np.concatenate([d.x for d in demos])[::5],
                      1e-6 * sample_box(demos, 50, seed=12), np.zeros((1, 2))])


def test_sparse_mean_keeps_the_fit(model, exact_twin, demos):
    assert model.n_train_ == exact_twin.n_train_ == len(exact_twin.X_) // 2
    assert np.all(model.gp_sizes_ < model.n_train_ / 2), model.gp_sizes_
    lo, hi = demos.bounds
    box = (lo + hi) / 2 + np.random.default_rng(7).uniform(-1, 1, (N_CHECK_BOX, 2)) * (hi - lo) * 0.75
    for x in (np.concatenate([d.x for d in demos]), box):
        dev = np.abs(model.nominal(x) - exact_twin.nominal(x))
        assert dev.max() <= 2 * model.gp_tol * model.vscale_, f"{dev.max() / model.vscale_:.3g} of the RMS speed"
    # and the velocities of the demos are fitted as well as by the exact GP
    x, xd = np.concatenate([d.x for d in demos]), np.concatenate([d.xd for d in demos])
    rms = [np.sqrt(np.mean(np.sum((m.nominal(x) - xd) ** 2, axis=1))) for m in (model, exact_twin)]
    assert rms[0] <= rms[1] + 2 * model.gp_tol * model.vscale_


@pytest.mark.parametrize("which", ["sparse", "exact"])
def test_single_state_kernel_equals_batch_to_rounding(which, model, exact_twin, demos):
    m = model if which == "sparse" else exact_twin
    x = _states(demos)
    batch, single = m.predict(x), _singles(m, x)
    # the sum Σ α_k k(x, X_k) cancels (|α| reaches 1e3), so rounding is judged against Σ |α_k| k(x, X_k)
    scale = gp.PosteriorMean(m.X_, np.abs(m._mean.alpha), m.lengthscale_, m.outputscale_, m.gp_sizes_)(x * m._in_scale)
    err = np.abs(single - batch)
    assert np.all(err <= 1e-12 * (scale * m.vscale_ + np.abs(batch))), f"worst {np.max(err):.3g}"
    assert np.array_equal(m.predict(np.zeros((1, 2))), np.zeros((1, 2)))  # the goal, exactly


def test_kernel_tables_come_back_with_a_model_file(model, exact_twin, demos, tmp_path):
    x = _states(demos)[::7]
    for m in (model, exact_twin):
        loaded = load_model(m.save(tmp_path / "m.npz"))
        assert np.array_equal(loaded.gp_sizes_, m.gp_sizes_)
        assert np.array_equal(_singles(loaded, x), _singles(m, x))
        assert np.array_equal(loaded.predict(x), m.predict(x))
