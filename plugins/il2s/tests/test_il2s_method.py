"""The IL2S method: convex g, positive definite V, C¹ smooth ReLU, exact equilibrium, V̇ ≤ −αV."""

import numpy as np
import pytest
import torch

from dsbench.lasa import load_shape
from dsbench.stability import sample_box
from dsbench_il2s.learner import IL2S
from dsbench_il2s.networks import ICNN, StableDynamics, activation

FAST = dict(epochs=60, subsample=10, batch_size=256, far_field="free")  # 0.4 behaviour: about the method, not the far field
ONE = dict(candidates=1, checkpoints=1)  # one model, scored once: for tests that are not about the selection


@pytest.fixture(scope="module")
def gshape():
    return load_shape("GShape")


@pytest.fixture(scope="module")
def trained(gshape):
    return IL2S(**FAST).fit(gshape)


def test_smooth_relu_is_c1_at_0_and_d():
    d = 0.3
    z = torch.tensor([-1e-9, 0.0, 1e-9, d - 1e-9, d, d + 1e-9, -1.0, 0.5 * d, 2.0], dtype=torch.float64)
    s, ds = activation(z, "smooth_relu", d)
    # the three pieces meet with equal values and slopes
    torch.testing.assert_close(s[:3], torch.zeros(3, dtype=torch.float64), atol=1e-15, rtol=0)
    torch.testing.assert_close(ds[:3], torch.zeros(3, dtype=torch.float64), atol=1e-8, rtol=0)
    torch.testing.assert_close(s[3:6], torch.full((3,), d / 2, dtype=torch.float64), atol=1e-8, rtol=0)
    torch.testing.assert_close(ds[3:6], torch.ones(3, dtype=torch.float64), atol=1e-8, rtol=0)
    np.testing.assert_allclose(s[6:].numpy(), [0.0, (0.5 * d) ** 2 / (2 * d), 2.0 - d / 2], rtol=1e-15)
    # the derivative it reports is the derivative of the value it returns
    grid = torch.linspace(-0.5, 1.0, 3001, dtype=torch.float64, requires_grad=True)
    value, slope = activation(grid, "smooth_relu", d)
    (auto,) = torch.autograd.grad(value.sum(), grid)
    torch.testing.assert_close(auto, slope, atol=1e-12, rtol=0)
    assert torch.all(slope[1:] >= slope[:-1]), "σ' must be non-decreasing (σ convex)"
    # ReLU, the ablation, is not C¹: its slope jumps at 0
    _, relu_slope = activation(torch.tensor([-1e-9, 1e-9], dtype=torch.float64), "relu", d)
    assert relu_slope[1] - relu_slope[0] == 1.0


def test_icnn_is_convex_by_jensen_and_projection_matters():
    torch.manual_seed(0)
    net = ICNN(2, (16, 16, 16)).double()
    with torch.no_grad():
        for u in net.U:
            u.normal_()  # negative entries would break convexity ...
    rng = np.random.default_rng(0)
    a = torch.from_numpy(rng.uniform(-2, 2, (4000, 2)))
    b = torch.from_numpy(rng.uniform(-2, 2, (4000, 2)))
    lam = torch.from_numpy(rng.uniform(0, 1, (4000, 1)))

    def jensen_gap():
        g = lambda x: net(x, "smooth_relu", 0.1)[0][0]
        with torch.no_grad():
            return (lam[:, 0] * g(a) + (1 - lam[:, 0]) * g(b) - g(lam * a + (1 - lam) * b)).min().item()

    assert jensen_gap() < -1e-6, "an ICNN with negative U should be able to violate Jensen's inequality"
    net.project()  # ... which the projection after each optimiser step removes
    assert jensen_gap() >= -1e-12


def test_hand_written_icnn_gradient_matches_autograd():
    torch.manual_seed(1)
    net = ICNN(3, (8, 5)).double()
    x = torch.randn(50, 3, dtype=torch.float64, requires_grad=True)
    for kind in ("smooth_relu", "relu"):
        g, grad = net(x, kind, 0.2)
        (auto,) = torch.autograd.grad(g.sum(), x)
        torch.testing.assert_close(grad[0], auto, atol=1e-12, rtol=1e-10)


def test_batched_copies_compute_what_each_would_alone():
    """Copies side by side in one module are independent networks: copy k = a one-copy net with copy k's weights."""
    torch.manual_seed(2)
    many = StableDynamics(2, (8, 8), (6, 5), alpha=0.5, eps=0.01, d=0.1, kind="smooth_relu", damping=0.3,
                          anchors=("tangent", "value", "tangent")).double()
    x = torch.randn(40, 2, dtype=torch.float64)
    f = many(x)
    (f[1] ** 2).sum().backward()  # only copy 1's weights see copy 1's loss
    for k in range(3):
        one = StableDynamics(2, (8, 8), (6, 5), alpha=0.5, eps=0.01, d=0.1, kind="smooth_relu", damping=0.3,
                             anchors=(many.anchors[k],)).double()
        with torch.no_grad():
            for mine, theirs in zip(one.parameters(), many.parameters(), strict=True):
                mine[0] = theirs[k]
        torch.testing.assert_close(one(x)[0], f[k], atol=1e-13, rtol=1e-12)
        for p in many.parameters():
            assert (p.grad[k].abs().max() > 0) == (k == 1)


def test_trained_lyapunov_is_convex(trained, gshape):
    rng = np.random.default_rng(2)
    a, b = sample_box(gshape, 5000, seed=3), sample_box(gshape, 5000, seed=4)
    lam = rng.uniform(0, 1, (5000, 1))
    gap = lam[:, 0] * trained.lyapunov(a) + (1 - lam[:, 0]) * trained.lyapunov(b) - trained.lyapunov(lam * a + (1 - lam) * b)
    assert gap.min() >= -1e-9


def test_v_is_zero_at_the_goal_and_positive_elsewhere(trained, gshape):
    assert trained.lyapunov(np.zeros((1, 2)))[0] == 0.0
    far = sample_box(gshape, 10_000, seed=5)
    near = np.random.default_rng(6).standard_normal((1000, 2)) * 1e-6
    for x in (far, near):
        x = x[np.linalg.norm(x, axis=1) > 0]
        assert np.all(trained.lyapunov(x) > 0)


def test_goal_is_an_exact_equilibrium(trained):
    zero = np.zeros((1, 2))
    assert np.array_equal(trained.predict(zero), zero)
    assert np.array_equal(trained.predict(np.zeros((5, 2))), np.zeros((5, 2)))
    batch = np.zeros((7, 2))
    batch[3] = [1.0, -2.0]
    f = trained.predict(batch)
    assert np.array_equal(np.delete(f, 3, axis=0), np.zeros((6, 2))) and np.linalg.norm(f[3]) > 0
    np.testing.assert_allclose(trained.nominal(np.zeros((5, 2))), 0.0, atol=1e-12)
    assert np.all(np.isfinite(trained.lyapunov_gradient(zero)))


def test_goal_terms_are_computed_once_from_the_final_weights_and_survive_a_file(trained, tmp_path):
    from dsbench_il2s.inference import QueryPath, _goal

    path = trained._path
    theta = path.theta.copy()
    theta[path.params.size: path.params.size + path.goal.size] = np.nan
    _goal(theta, path.layout, np.empty_like(path.work))
    assert np.array_equal(theta, path.theta)  # h(0), ∇g(0), g(0) of the weights the model holds
    loaded = IL2S.load(trained.save(tmp_path / "m.npz"))
    assert np.array_equal(loaded._path.goal, path.goal)
    zero = np.zeros((1, 2))
    assert np.array_equal(loaded.predict(zero), zero) and loaded.lyapunov(zero)[0] == 0.0
    # other weights, other goal terms: nothing is left from a path built before
    state = dict(trained.state_dict())
    state["fc0_b"] = state["fc0_b"] + 0.1
    other = QueryPath(state, alpha=trained.alpha, eps=trained.eps, d=trained.d, kind=trained.activation,
                      damping=trained.damping, anchor=trained.anchor_)
    assert not np.array_equal(other.goal[:2], path.goal[:2])
    assert np.array_equal(other.predict(zero), zero) and other.lyapunov(zero)[0] == 0.0


def test_lyapunov_gradient_matches_finite_differences(trained, gshape):
    x = sample_box(gshape, 500, seed=7)
    h = 1e-5
    fd = np.stack([(trained.lyapunov(x + h * e) - trained.lyapunov(x - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(trained.lyapunov_gradient(x), fd, rtol=1e-5, atol=1e-9)


def test_decrease_condition_holds_over_three_times_the_demo_box(trained, gshape):
    x = sample_box(gshape, 10_000, scale=3.0, seed=8)
    v = trained.lyapunov(x)
    vdot = np.einsum("ij,ij->i", trained.lyapunov_gradient(x), trained.predict(x))
    tol = 1e-9 * (1 + v)
    # V̇ ≤ −αV − βε‖x‖² (x normalised): near the goal, where V ≈ ε‖x‖², the rate is α + β
    bound = -trained.alpha * v - trained.beta * trained.eps * ((x / trained._path.scale) ** 2).sum(1)
    assert trained.beta > 0 and np.all(vdot <= bound + tol), f"worst excess {np.max(vdot - bound):.3g}"
    # the projection, not luck: the nominal dynamics alone break the condition somewhere, and the
    # correction acts exactly where they do
    term, norm = trained.correction(x)
    nominal_vdot = np.einsum("ij,ij->i", trained.lyapunov_gradient(x), trained.nominal(x))
    assert np.any(norm > 0)
    assert np.all(norm[nominal_vdot < bound - tol] == 0) and np.all(norm[nominal_vdot > bound + tol] > 0)
    np.testing.assert_allclose(trained.nominal(x) - term, trained.predict(x), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("variant", ["trained", dict(anchor="value"), dict(anchor="tangent"),
                                     dict(activation="relu", damping=0.5, damping_radius=0.5)])
def test_compiled_query_path_matches_an_autograd_reimplementation(trained, gshape, variant):
    a = trained if variant == "trained" else IL2S(epochs=3, subsample=20, **ONE, **variant).fit(gshape)
    s = {k: torch.from_numpy(np.asarray(v, dtype=float)) for k, v in a.state_dict().items()}
    scale = s["scale"]  # one length per coordinate (both LASA axes share theirs)
    assert scale.shape == (2,) and scale[0] == scale[1]
    x = torch.from_numpy(sample_box(gshape, 300, seed=9) / scale.numpy()).requires_grad_(True)

    def h(x):
        n = int(s["fc_layers"])
        for i in range(n):
            x = x @ s[f"fc{i}_w"].T + s[f"fc{i}_b"]
            x = torch.tanh(x) if i < n - 1 else x
        return x

    def g(x):
        sp = lambda z: activation(z, a.activation, a.d)[0]
        widths = [int(w) for w in s["icnn_widths"]]
        Ws, bs = torch.split(s["icnn_W"], [*widths, 1]), torch.split(s["icnn_b"], [*widths, 1])
        z = sp(x @ Ws[0].T + bs[0])
        for i in range(1, len(widths)):
            z = sp(z @ s[f"icnn_U{i - 1}"].T + x @ Ws[i].T + bs[i])
        return (z @ s[f"icnn_U{len(widths) - 1}"].T + x @ Ws[-1].T + bs[-1])[:, 0]

    zero = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    g0 = g(x) - g(zero)
    if a.anchor_ == "tangent":  # minus the tangent plane at the goal
        (grad_zero,) = torch.autograd.grad(g(zero).sum(), zero, create_graph=True)
        g0 = g0 - x @ grad_zero[0]
    V = activation(g0, a.activation, a.d)[0] + a.eps * (x * x).sum(1)
    (grad_v,) = torch.autograd.grad(V.sum(), x)
    r = (x * x).sum(1).sqrt().detach()
    t = ((r - s["damping_start"]) / (0.25 * s["damping_start"])).clamp(0, 1) if s["damping_start"] > 0 else 1 + 0 * r
    fhat = h(x) - h(zero) - (a.damping * t * t * (3 - 2 * t))[:, None] * x
    coef = torch.relu((grad_v * fhat).sum(1) + a.alpha_ * V + a.beta * a.eps * (x * x).sum(1)) / (grad_v * grad_v).sum(1)
    f = (fhat - coef[:, None] * grad_v).detach().numpy()
    xs = x.detach().numpy() * scale.numpy()
    f = f * scale.numpy()
    np.testing.assert_allclose(a.predict(xs), f, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.lyapunov(xs), V.detach().numpy(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.lyapunov_gradient(xs), grad_v.numpy() / scale.numpy(), rtol=1e-9, atol=1e-12)


def test_training_reduces_the_loss_and_keeps_its_history(trained):
    hist = trained.loss_history_
    mark, _ = trained.selection_["kept"]
    assert hist.shape == (trained.selection_["epochs"][mark],) and len(hist) >= FAST["epochs"] // 2
    assert np.all(np.isfinite(hist))
    assert hist[-5:].mean() < 0.5 * hist[:5].mean()


def test_relu_ablation_runs_the_same_path_and_is_not_c1(gshape, monkeypatch):
    from dsbench_il2s import learner

    # the 60-epoch ReLU fit strands probe starts at every rate: the faster-decay search would roll all 500-odd
    # of them out for the whole horizon at each of its rates (about 90 of this test's 100 s), which is not what
    # it is about
    monkeypatch.setattr(learner, "DECAY_STEPS", 0)
    grads = {}
    line = np.linspace([-3.0, -2.0], [3.0, 2.5], 20_001)  # a segment through the goal region
    for kind in ("smooth_relu", "relu"):
        model = IL2S(activation=kind, **FAST, **ONE).fit(gshape)
        assert np.array_equal(model.predict(np.zeros((1, 2))), np.zeros((1, 2)))
        gv = model.lyapunov_gradient(line)
        # largest change of ∇V between neighbours 3e-4 mm apart, relative to its typical size
        grads[kind] = np.linalg.norm(np.diff(gv, axis=0), axis=1).max() / np.linalg.norm(gv, axis=1).mean()
    assert grads["smooth_relu"] < 0.01
    assert grads["relu"] > 10 * grads["smooth_relu"]


def test_unknown_activation_is_refused(gshape):
    with pytest.raises(ValueError, match="activation"):
        IL2S(activation="tanh", epochs=1).fit(gshape)


@pytest.mark.parametrize("params", [
    dict(),
    dict(activation="relu"),
    dict(fcnn_widths=(16, 16, 16), icnn_widths=(8, 8, 8)),
    dict(fcnn_widths=(16, 16), icnn_widths=(8,)),  # unequal depths
    dict(damping=1.0, damping_radius=1.0),
])
def test_single_state_path_matches_the_batch_path(gshape, params):
    model = IL2S(epochs=2, subsample=20, **ONE, **params).fit(gshape)
    x = sample_box(gshape, 200, scale=2.0, seed=10)
    one = np.concatenate([model.predict(row[None]) for row in x])
    np.testing.assert_allclose(one, model.predict(x), rtol=1e-10, atol=1e-12 * np.abs(x).max())
    assert np.array_equal(model.predict(np.zeros((1, 2))), np.zeros((1, 2)))
    # other inputs of one state still go through the general check
    np.testing.assert_allclose(model.predict(x[0].tolist()), one[:1], rtol=1e-10)
    with pytest.raises(ValueError):
        model.predict(np.zeros((1, 3)))


def test_the_kernels_tanh_is_within_3_ulp_of_libm_over_every_scale_and_keeps_the_special_values():
    import math

    from dsbench_il2s.inference import _tanh_layer

    rng = np.random.default_rng(0)
    for scale in (1e-300, 1e-9, 1e-4, 0.1, 1.0, 3.0, 10.0, 30.0, 1e6):
        u = rng.standard_normal(20_000) * scale
        out = np.full_like(u, np.nan)
        _tanh_layer(u, out, len(u))
        exact = np.array([math.tanh(v) for v in u])
        assert np.max(np.abs(out - exact) / np.spacing(np.abs(exact))) <= 3.0, scale
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 19.0, -19.0, 1e-320])
    out = np.empty_like(special)
    _tanh_layer(special, out, len(special))
    assert out[0] == 0.0 and not np.signbit(out[0]) and out[1] == 0.0 and np.signbit(out[1])
    assert list(out[2:4]) == [1.0, -1.0] and np.isnan(out[4])
    assert abs(out[5] - math.tanh(19.0)) <= 2.3e-16 and out[6] == -out[5] and out[7] == 1e-320  # subnormal kept
    # only the first n are written
    out = np.full(4, 7.0)
    _tanh_layer(np.ones(4), out, 2)
    assert list(out[2:]) == [7.0, 7.0]


def test_far_field_pull_acts_only_outside_the_damping_radius(gshape):
    from dsbench_il2s.inference import QueryPath

    model = IL2S(epochs=2, subsample=20, damping=0.7, damping_radius=1.0, **ONE).fit(gshape)
    x_all, _ = gshape.stacked()
    reach = np.linalg.norm(x_all, axis=1).max()
    state = model.state_dict()
    assert float(state["damping_start"]) * float(state["scale"][0]) == pytest.approx(reach)
    undamped = QueryPath(state, alpha=model.alpha, eps=model.eps, d=model.d, kind=model.activation, damping=0.0)
    rng = np.random.default_rng(11)
    direction = rng.standard_normal((300, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = rng.uniform(0.0, 2.0, 300) * reach
    x = direction * radius[:, None]
    pull = undamped.parts(x)["nominal"] - model.nominal(x)
    inside, outside = radius <= reach, radius >= 1.25 * reach
    np.testing.assert_allclose(pull[inside], 0.0, atol=1e-12 * reach)
    np.testing.assert_allclose(pull[outside], 0.7 * x[outside], rtol=1e-10)
    ramp = ~inside & ~outside
    share = np.einsum("ij,ij->i", pull[ramp], x[ramp]) / (0.7 * radius[ramp] ** 2)
    assert np.all((share > 0) & (share < 1)) and np.all(np.diff(share[np.argsort(radius[ramp])]) >= -1e-12)


def test_fit_keeps_the_candidate_that_reproduces_the_demos_best(gshape):
    from dsbench_il2s.learner import _reproduction_error

    common = dict(epochs=20, subsample=20, seed=3, far_field="free")
    auto = IL2S(anchor="auto", candidates=2, checkpoints=3, survivors=0, **common).fit(gshape)
    sel = auto.selection_
    scores = sel["reproduction_error"]
    assert list(sel["anchor"]) == ["tangent", "value", "tangent", "value"]
    assert list(sel["epochs"]) == [13, 17, 20] and scores.shape == (3, 4)
    assert len(set(np.round(scores[-1], 9))) == 4, "the candidates should differ"
    mark, kept = sel["kept"]
    # each copy at its best checkpoint, scored again at the faster rates; the copy best at its best rate is kept
    # (0.16: a copy's best checkpoint is the one ranked best, at the better of α and 2α)
    best = np.argmin(sel["rank"], axis=0)
    np.testing.assert_array_equal(sel["rank"], np.minimum(scores, sel["rank"]))  # never worse than at α
    np.testing.assert_array_equal(sel["rate_error"][:, 0], scores[best, np.arange(4)])
    assert kept == np.argmin(sel["rate_error"].min(axis=1)) and mark == best[kept]
    assert auto.alpha_ == sel["rates"][np.argmin(sel["rate_error"][kept])]
    assert auto.anchor_ == sel["anchor"][kept]
    # the kept model is the scored one, as it was at that checkpoint, with the loss history up to there
    assert _reproduction_error(auto._path, gshape) == pytest.approx(sel["rate_error"][kept].min(), rel=1e-12)
    assert len(auto.loss_history_) == sel["epochs"][mark]
    # initialisation 0 does not depend on the candidates beside it: one candidate trains the same first model
    alone = IL2S(anchor="tangent", candidates=1, checkpoints=3, **common).fit(gshape)
    np.testing.assert_allclose(alone.selection_["reproduction_error"][:, 0], scores[:, 0], rtol=1e-4)
    with pytest.raises(ValueError, match="anchor"):
        IL2S(anchor="median", epochs=1).fit(gshape)
    for bad in (dict(candidates=0), dict(checkpoints=0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            IL2S(epochs=1, **bad).fit(gshape)


def test_only_the_copies_best_at_the_halving_train_on_and_train_as_they_would_beside_all(gshape):
    common = dict(candidates=2, checkpoints=3, epochs=20, subsample=20, seed=3, far_field="free", decay_rates=0)
    every = IL2S(survivors=0, **common).fit(gshape).selection_["reproduction_error"]  # checkpoints 13, 17, 20
    assert np.all(np.isfinite(every))
    # halved at the first checkpoint (0.9's): up to it both fits are one; then the two best there go on
    at_mark = IL2S(survivors=2, halving=0.65, **common).fit(gshape)
    scores = at_mark.selection_["reproduction_error"]
    np.testing.assert_array_equal(scores[0], every[0])
    survivors = np.sort(np.argsort(every[0], kind="stable")[:2])
    stopped = np.setdiff1d(np.arange(4), survivors)
    assert np.all(np.isnan(scores[1:, stopped])) and np.all(np.isfinite(scores[1:, survivors]))
    # each survivor trains on as it would beside all four (the Adam moments were cut with the weights)
    np.testing.assert_allclose(scores[1:, survivors], every[1:, survivors], rtol=1e-6)
    mark, kept = at_mark.selection_["kept"]
    assert mark == 0 or kept in survivors
    # halved before the first checkpoint (the default, 0.5: epoch 10 of 20): the copies are scored there and the
    # two best go on; the others reached no checkpoint, so they are no candidates
    early = IL2S(survivors=2, **common).fit(gshape).selection_
    assert early["halving_epoch"] == 10 and np.all(np.isfinite(early["halving_error"]))
    survivors = np.sort(np.argsort(early["halving_error"], kind="stable")[:2])
    stopped = np.setdiff1d(np.arange(4), survivors)
    assert np.all(np.isnan(early["reproduction_error"][:, stopped]))
    np.testing.assert_allclose(early["reproduction_error"][:, survivors], every[:, survivors], rtol=1e-3)
    assert early["kept"][1] in survivors
    assert np.isnan(IL2S(survivors=0, **common).fit(gshape).selection_["halving_epoch"])  # no halving
    # survivors=0 trains every copy to the end even where the halving's epoch is a checkpoint's
    on_mark = IL2S(survivors=0, halving=0.65, **common).fit(gshape).selection_
    assert np.isnan(on_mark["halving_epoch"]) and np.all(np.isfinite(on_mark["reproduction_error"]))
    with pytest.raises(ValueError, match="survivors"):
        IL2S(survivors=-1, epochs=1).fit(gshape)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="halving"):
            IL2S(halving=bad, epochs=1).fit(gshape)


def _copies_best_first(errors: np.ndarray) -> list[tuple[int, int]]:
    """(checkpoint, copy) of each copy's best checkpoint, best copy first."""
    best = np.argmin(errors, axis=0)
    return sorted(((int(best[k]), k) for k in range(errors.shape[1])), key=lambda mk: errors[mk])


def test_fit_passes_over_a_candidate_that_strands_a_probe_start(gshape, monkeypatch):
    import dsbench_il2s.learner as module

    monkeypatch.setattr(module.IL2S, "__init__", _with_slack(1e9))  # every copy within reach: the order alone
    monkeypatch.setattr(module.IL2S, "_faster_decay", _selection_only)
    calls = []

    def first_fails(path, demos):
        calls.append(path)
        return float(len(calls) > 1)

    monkeypatch.setattr(module, "_returns_home", first_fails)
    model = IL2S(candidates=2, checkpoints=2, epochs=12, subsample=20, seed=4, far_field="free", survivors=0).fit(gshape)
    sel = model.selection_
    ranked = _copies_best_first(sel["reproduction_error"])
    assert len(calls) == 2 and sel["kept"] == ranked[1]
    assert sel["home"][ranked[0]] == 0 and sel["home"][ranked[1]] == 1 and np.sum(sel["home"] >= 0) == 2

    calls.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: float(bool(calls.append(path))))
    model = IL2S(candidates=2, checkpoints=2, epochs=12, subsample=20, seed=4, far_field="free", survivors=0).fit(gshape)
    # none brings a probe home: the best is kept, after one check per copy (its best checkpoint) and then (0.16)
    # one of each copy's other checkpoint (2 checkpoints, 4 copies)
    assert model.selection_["kept"] == ranked[0] and len(calls) == 8

    # none brings every probe home: the one that brings most home is kept, however it scored
    fractions = iter([0.5, 0.9, 0.7, 0.2, 0.0, 0.0, 0.0, 0.0])
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: next(fractions))
    model = IL2S(candidates=2, checkpoints=2, epochs=12, subsample=20, seed=4, far_field="free", survivors=0).fit(gshape)
    assert model.selection_["kept"] == ranked[1] and model.selection_["home"][ranked[1]] == 0.9


def _selection_only(self, state, demos):
    """``IL2S._faster_decay`` left out: these tests count the selection's own probe checks."""
    return state


def test_a_fit_still_stranding_probes_answers_with_the_smallest_faster_decay_that_brings_them_home(gshape, monkeypatch):
    import dsbench_il2s.learner as module
    from dsbench_il2s.inference import _ALPHA

    rates, strides = [], []

    def home(path, demos, stride=module.PROBE_STRIDE):  # probes come home once the rate reaches 0.6 (0.25 x 1.25^4)
        rates.append(float(path.params[_ALPHA]))
        strides.append(stride)
        return 1.0 if rates[-1] >= 0.6 else 0.5

    monkeypatch.setattr(module, "_returns_home", home)
    alone = dict(candidates=1, checkpoints=1, epochs=8, subsample=20, seed=4, far_field="free", decay_rates=0)
    model = IL2S(**alone).fit(gshape)
    # the selection's check, the same rate again at the protocol's step, then k = 1 ... 4 at that step
    assert rates == pytest.approx([0.25, 0.25] + [0.25 * 1.25 ** k for k in range(1, 5)])
    assert strides == [module.PROBE_STRIDE] + [1] * 5
    assert model.alpha == 0.25 and model.alpha_ == pytest.approx(0.25 * 1.25 ** 4)
    assert float(model._path.params[_ALPHA]) == model.alpha_  # the rate the model answers with
    x = gshape.stacked()[0][::40]
    v, grad = model.lyapunov(x), model.lyapunov_gradient(x)
    # the stricter certificate holds at the training points: V̇ ≤ −α'V (the β term only adds)
    assert np.all(np.einsum("ij,ij->i", grad, model.predict(x)) <= -model.alpha_ * v + 1e-9)

    rates.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos, stride=4: rates.append(1) or 0.5)
    model = IL2S(**alone).fit(gshape)
    # no rate brings more home: the parameter stays, after DECAY_STEPS tries (and one check of the other anchor's
    # copy, past the slack, which strands them too)
    assert len(rates) == 2 + module.DECAY_STEPS + 1 and model.alpha_ == model.alpha
    # the long steps strand a probe that the protocol's step brings home: the rate stays, after one check
    rates.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos, stride=4: rates.append(stride) or float(stride == 1))
    model = IL2S(**alone).fit(gshape)
    assert rates == [module.PROBE_STRIDE, 1] and model.alpha_ == model.alpha


def test_each_copy_answers_with_the_decay_rate_whose_reproductions_stray_least(gshape, monkeypatch):
    """The rates tried are α·√2ᵏ (k ≤ decay_rates) at each copy's best checkpoint; the kept model answers
    with the rate that scored best (here by a stand-in score, least at 0.7), and the stricter certificate
    V̇ ≤ −α'V holds for it; decay_rates = 0 scores the checkpoints at α alone."""
    import dsbench_il2s.learner as module
    from dsbench_il2s.inference import _ALPHA

    monkeypatch.setattr(module.IL2S, "_faster_decay", _selection_only)
    scored = []

    def by_rate(path, demos):
        scored.append(float(path.params[_ALPHA]))
        return 1.0 + abs(scored[-1] - 0.7)

    monkeypatch.setattr(module, "_reproduction_error", by_rate)
    common = dict(candidates=1, checkpoints=2, epochs=8, subsample=20, seed=4, far_field="free")
    model = IL2S(decay_rates=4, **common).fit(gshape)
    grid = 0.25 * np.sqrt(2.0) ** np.arange(5)
    np.testing.assert_allclose(model.selection_["rates"], grid)
    # 2 checkpoints x 2 anchors, each at α and (0.16) at 2α, then each copy's rates
    assert scored == pytest.approx(([0.25] * 2 + [0.5] * 2) * 2 + list(grid[1:]) * 2)
    np.testing.assert_allclose(model.selection_["rate_error"][model.selection_["kept"][1]], 1.0 + abs(grid - 0.7))
    assert model.alpha_ == pytest.approx(0.25 * np.sqrt(2.0) ** 3) and model.alpha == 0.25
    x = gshape.stacked()[0][::40]
    v, grad = model.lyapunov(x), model.lyapunov_gradient(x)
    assert np.all(np.einsum("ij,ij->i", grad, model.predict(x)) <= -model.alpha_ * v + 1e-9)

    scored.clear()
    model = IL2S(decay_rates=0, **common).fit(gshape)
    assert scored == [0.25] * 4 and model.alpha_ == 0.25 and model.selection_["rate_error"].shape == (2, 1)
    with pytest.raises(ValueError, match="decay_rates"):
        IL2S(decay_rates=-1, **common).fit(gshape)


def _with_slack(slack):
    init = IL2S.__init__

    def __init__(self, **kw):
        init(self, **{"slack": slack, **kw})

    return __init__


def test_a_copy_far_worse_than_the_best_is_not_kept_for_bringing_more_probes_home(gshape, monkeypatch):
    """The probe check goes down the ranking only while a copy scores within (1 + slack) of the best:
    with slack 0 the best copy is checked alone and kept, whatever it strands."""
    import dsbench_il2s.learner as module

    monkeypatch.setattr(module.IL2S, "_faster_decay", _selection_only)
    monkeypatch.setattr(module.IL2S, "_past_the_slack", lambda self, state, history, reserve, demos: (state, history))
    calls = []
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: 0.5 if not calls.append(path) else 0)
    common = dict(candidates=2, checkpoints=2, epochs=12, subsample=20, seed=4, far_field="free", survivors=0)
    model = IL2S(slack=0.0, **common).fit(gshape)
    ranked = _copies_best_first(model.selection_["reproduction_error"])
    assert len(calls) == 1 and model.selection_["kept"] == ranked[0] and model.selection_["home"][ranked[0]] == 0.5
    errors = model.selection_["reproduction_error"]
    # a slack that reaches the second copy's score, not the third's: two checks, the second copy all home
    ratio = [errors[mk] / errors[ranked[0]] - 1 for mk in ranked[1:3]]
    calls.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: float(len(calls.append(path) or calls) == 2))
    model = IL2S(slack=(ratio[0] + ratio[1]) / 2, **common).fit(gshape)
    assert len(calls) == 2 and model.selection_["kept"] == ranked[1]
    calls.clear()
    model = IL2S(slack=ratio[0] / 2, **common).fit(gshape)  # the second copy is out of reach: the best stays
    assert len(calls) == 1 and model.selection_["kept"] == ranked[0]
    with pytest.raises(ValueError, match="slack"):
        IL2S(slack=-1.0, **common).fit(gshape)


def test_a_fit_stranding_probes_at_every_rate_keeps_the_best_copy_past_the_slack_that_brings_all_home(gshape,
                                                                                                      monkeypatch):
    """When the copies within the slack strand probes and no faster rate brings them home, convergence comes
    first: the best-scoring copy that no check reached and that brings every probe home is kept."""
    import dsbench_il2s.learner as module

    common = dict(candidates=2, checkpoints=2, epochs=12, subsample=20, seed=4, far_field="free", survivors=0,
                  slack=0.0, decay_rates=0)
    reference = IL2S(**common)
    monkeypatch.setattr(module, "_returns_home", lambda path, demos, stride=4: 1.0)
    reference.fit(gshape)
    ranked = _copies_best_first(reference.selection_["reproduction_error"])
    assert not reference.selection_["past_slack"]

    # the best copy strands probes at every rate; of the others, only the third best brings every probe home
    third = reference.selection_["reproduction_error"][ranked[2]]
    checks = []

    def home(path, demos, stride=4):
        checks.append(stride)
        error = module._reproduction_error(path, demos)
        return 1.0 if np.isclose(error, third) else 0.5

    monkeypatch.setattr(module, "_returns_home", home)
    model = IL2S(**common).fit(gshape)
    sel = model.selection_
    assert sel["kept"] == ranked[2] and sel["past_slack"] and sel["home"][ranked[2]] == 1.0
    assert sel["home"][ranked[0]] == 0.5 and model.alpha_ == model.alpha  # the kept copy answers at its own rate
    # one selection check, the faster rates at the protocol's step, then the next copies best first at the selection's
    assert checks == [module.PROBE_STRIDE] + [1] * (1 + module.DECAY_STEPS) + [module.PROBE_STRIDE] * 2
    assert module._reproduction_error(model._path, gshape) == pytest.approx(third)  # it answers as that copy
    assert len(model.loss_history_) == sel["epochs"][ranked[2][0]]  # the kept copy's own history

    # no copy brings every probe home: the best stays, at the rate that brought most home
    monkeypatch.setattr(module, "_returns_home", lambda path, demos, stride=4: 0.5)
    model = IL2S(**common).fit(gshape)
    assert model.selection_["kept"] == ranked[0] and not model.selection_["past_slack"]


def test_the_near_goal_rate_brings_a_sluggish_flow_home_within_the_protocol_horizon(trained, gshape):
    """With h and g switched off (zero weights), V = ε‖x‖² and f̂ = 0: all the motion is the
    projection's, f = −(α + β)/2 · x. At α alone (β = 0, the 0.5 behaviour) starts 1.5 boxes out
    close in at 0.125 / s and stop short of the tolerance after 5x the demo duration (lasa/Sharpc's
    stranded starts); the near-goal rate β brings every one home."""
    from dsbench_il2s.inference import QueryPath
    from dsbench_il2s.learner import _returns_home

    state = {k: (np.zeros_like(v) if k.startswith(("fc", "icnn_W", "icnn_b", "icnn_U")) and k != "fc_layers" else v)
             for k, v in trained.state_dict().items()}
    x = sample_box(gshape, 100, scale=2.0, seed=11)
    for beta, home in ((0.0, False), (IL2S().beta, True)):  # the default brings them home
        flow = QueryPath({**state, "beta": np.array(beta)}, alpha=0.25, eps=0.01, d=0.1, kind="smooth_relu",
                         damping=0.0, anchor="tangent")
        np.testing.assert_allclose(flow.predict(x), -(0.25 + beta) / 2 * x, rtol=1e-12)  # batch path
        np.testing.assert_allclose(flow.predict(x[:3]), -(0.25 + beta) / 2 * x[:3], rtol=1e-12)  # compiled path
        assert (_returns_home(flow, gshape) == 1.0) is home


def test_returns_home_needs_every_probe_start_within_the_protocol_tolerance(gshape):
    from dsbench_il2s.learner import _returns_home

    class Flow:
        def __init__(self, rate):
            self.rate = rate

        def predict(self, x):
            return self.rate * x

    assert _returns_home(Flow(-1.0), gshape) == 1.0
    assert _returns_home(Flow(-0.05), gshape) < 1.0  # converging, but too slowly for 5x the demo duration
    assert _returns_home(Flow(0.0), gshape) == 0.0
    assert _returns_home(Flow(1.0), gshape) == 0.0

    class StallsAtTheFirstDemoStart(Flow):  # home from everywhere but a small disc round the first demo's start
        def predict(self, x):
            stuck = np.linalg.norm(x - next(iter(gshape)).x[0], axis=1) < 1e-3
            return np.where(stuck[:, None], 0.0, self.rate * x)

    from dsbench_il2s.learner import PROBES

    assert _returns_home(StallsAtTheFirstDemoStart(-1.0), gshape) == pytest.approx(1 - 1 / (2 * PROBES + len(gshape)))


def test_reproduction_error_is_the_mean_dtw_of_the_reproductions(gshape):
    from dsbench_il2s.learner import _reproduction_error

    class Still:  # a "model" that never moves: every reproduction stays at its demo's start
        @staticmethod
        def predict(x):
            return np.zeros_like(x)

    # the cheapest warping path matches every demo sample to the start: DTW = sqrt(Σ |x_i − x_0|²);
    # a timing-free score would call this stall half as bad as the demo is long
    expected = [np.sqrt(np.sum((demo.x - demo.x[0]) ** 2)) for demo in gshape]
    assert _reproduction_error(Still, gshape) == pytest.approx(np.mean(expected), rel=1e-9)

    class Away:
        @staticmethod
        def predict(x):
            return np.full_like(x, np.inf)

    assert _reproduction_error(Away, gshape) == float("inf")


def test_bad_values_are_refused_before_training():
    import pytest

    from dsbench.errors import DsbenchError
    from dsbench_il2s.learner import IL2S

    for bad in ({"anchor": "bogus"}, {"candidates": 0}, {"checkpoints": 0}, {"subsample": 0}):
        with pytest.raises(DsbenchError, match=next(iter(bad))):
            IL2S.validate_params(bad)
    IL2S.validate_params({"anchor": "value", "candidates": 2})


def test_warm_up_loads_the_query_kernels_that_a_fit_then_calls_without_compiling_again():
    import subprocess
    import sys

    script = (
        "import numpy as np\n"
        "from dsbench.lasa import load_shape\n"
        "from dsbench_il2s import inference\n"
        "from dsbench_il2s.learner import IL2S\n"
        "assert not inference._predict.signatures and not inference._euler.signatures\n"
        "IL2S.warm_up()\n"
        "after = len(inference._predict.signatures), len(inference._euler.signatures)\n"
        "model = IL2S(candidates=1, checkpoints=1, epochs=2, subsample=20, far_field='free').fit(load_shape('GShape'))\n"
        "model.predict(np.ones((1, 2)))\n"
        "print(*after, len(inference._predict.signatures), len(inference._euler.signatures))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    # one signature each, the warm-up's: the fit's selection rollouts (0.17: ``_euler``) and the query reuse them
    assert done.stdout.split() == ["1", "1", "1", "1"]


def test_a_checkpoint_is_ranked_at_the_better_of_alpha_and_two_alpha(gshape, monkeypatch):
    """0.16: a copy's best checkpoint is the one whose better score at α and 2α is lowest, not its best at α alone
    (lasa/NShape's tangent copies stray at α and trace the N at 2α)."""
    import dsbench_il2s.learner as module
    from dsbench_il2s.inference import _ALPHA

    monkeypatch.setattr(module.IL2S, "_faster_decay", _selection_only)
    # per checkpoint (2) and rate (α, then 2α) for the 2 copies: the first checkpoint is worse at α, better at 2α
    planned = iter([1.0, 1.0, 0.5, 0.5, 0.9, 0.9, 2.0, 2.0])
    rates = []

    def score(path, demos):
        rates.append(float(path.params[_ALPHA]))
        return next(planned, 3.0)  # the rate search's faster rates: all worse

    monkeypatch.setattr(module, "_reproduction_error", score)
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: 1.0)
    model = IL2S(anchor="auto", candidates=1, checkpoints=2, epochs=8, subsample=20, seed=4, far_field="free",
                 decay_rates=2).fit(gshape)
    sel = model.selection_
    assert rates[:8] == pytest.approx([0.25, 0.25, 0.5, 0.5] * 2)
    np.testing.assert_array_equal(sel["reproduction_error"], [[1.0, 1.0], [0.9, 0.9]])
    np.testing.assert_array_equal(sel["rank"], [[0.5, 0.5], [0.9, 0.9]])
    mark, kept = sel["kept"]
    assert mark == 0 and list(sel["epochs"]) == [6, 8]  # the first checkpoint, though the second is better at α
    assert len(model.loss_history_) == 6


def test_other_checkpoints_are_probed_when_every_best_one_strands_a_probe_start(gshape, monkeypatch):
    """0.16: when no copy's best checkpoint within the slack brings every probe start home, the copies' other
    checkpoints that score within it are probed, best first at α (at most PROBE_RETRIES), and the first that brings
    every probe home is kept, at α (lasa/BendedLine seed 0: 162 mm through the faster decay, 30.5 so)."""
    import dsbench_il2s.learner as module

    monkeypatch.setattr(module.IL2S, "__init__", _with_slack(1e9))  # every copy within reach
    monkeypatch.setattr(module.IL2S, "_faster_decay", _selection_only)
    checked = []

    def home(path, demos):  # the 4 best checkpoints strand probes, and so does the first other one
        checked.append(path)
        return 1.0 if len(checked) == 6 else 0.5

    monkeypatch.setattr(module, "_returns_home", home)
    common = dict(candidates=2, checkpoints=2, epochs=12, subsample=20, seed=4, far_field="free", survivors=0)
    model = IL2S(**common).fit(gshape)
    sel = model.selection_
    best = np.argmin(sel["rank"], axis=0)
    others = sorted((sel["reproduction_error"][m, k], m, k) for k in range(4) for m in range(2) if m != best[k])
    mark, kept = sel["kept"]
    assert len(checked) == 6 and (mark, kept) == others[1][1:] and sel["home"][mark, kept] == 1.0
    assert sel["home"][others[0][1:]] == 0.5 and sel["home"][others[2][1:]] == -1 and model.alpha_ == model.alpha

    checked.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: checked.append(path) or 0.5)
    IL2S(**common).fit(gshape)
    assert len(checked) == 4 + min(4, module.PROBE_RETRIES)  # every best checkpoint, then the other four


def test_the_selections_rollouts_are_the_protocols_bit_for_bit(trained, gshape):
    """0.17: the fit reproduces the demos through the query path's compiled Euler loop (``QueryPath.euler``, without the
    GIL); its states are ``dsbench.rollout``'s, bit for bit, padding of a shorter demo and a diverging start included."""
    from dsbench import rollout
    from dsbench_il2s.inference import BATCH
    from dsbench_il2s.learner import _reproductions

    path = trained._path
    ours, theirs = _reproductions(path, gshape), rollout.reproduce(path.predict, gshape)
    assert len(ours) == len(theirs) and all(np.array_equal(a, b) for a, b in zip(ours, theirs))
    rng = np.random.default_rng(0)
    x0 = np.vstack([rng.uniform(-60, 60, (5, 2)), [[1e308, -1e308]]])  # the last one overflows at once
    dt = rng.uniform(0.0, 0.05, (6, 40))
    dt[2, 25:] = 0.0  # a shorter demo's padding holds it still
    ours, theirs = path.euler(x0, dt), rollout.euler(path.predict, x0, dt)
    assert not np.isfinite(ours[-1, -1]).all()
    np.testing.assert_array_equal(ours, theirs)
    many = rng.uniform(-60, 60, (BATCH, 2))  # from BATCH starts on, predict's own (vectorised) path
    np.testing.assert_array_equal(path.euler(many, dt[:1].repeat(BATCH, 0)),
                                  rollout.euler(path.predict, many, dt[:1].repeat(BATCH, 0)))


class _Inline:
    """A stand-in for the scoring thread's pool: every task runs at once, in the caller's thread."""

    def __init__(self, *args, initializer=None, initargs=(), **kwargs):
        pass

    def submit(self, fn, *args):
        from concurrent.futures import Future

        done = Future()
        done.set_result(fn(*args))
        return done

    def shutdown(self, **kwargs):
        pass


def test_scoring_in_a_thread_beside_the_training_changes_no_bit(gshape, monkeypatch):
    """0.17: the checkpoints are scored in a thread while the copies train on; the fit is the one that scores them in
    the training's own thread, bit for bit (its selection, its kept weights, its answers)."""
    import dsbench_il2s.learner as module

    params = dict(candidates=2, checkpoints=3, epochs=16, subsample=20, seed=3, far_field="free", decay_rates=2)
    threaded = IL2S(**params).fit(gshape)
    monkeypatch.setattr(module, "ThreadPoolExecutor", _Inline)
    inline = IL2S(**params).fit(gshape)
    a, b = threaded.state_dict(), inline.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert np.isfinite(a["selection_scores"]).sum() > 0


def test_no_probe_check_when_no_copy_scores_finite(gshape, monkeypatch):
    """When every copy's reproductions diverge, the slack's bound is inf: no checkpoint is within it, so none is
    probed (0.16 probed up to PROBE_RETRIES checkpoints scoring inf); the fit still returns a model."""
    import dsbench_il2s.learner as module

    monkeypatch.setattr(module.IL2S, "_faster_decay", _selection_only)
    monkeypatch.setattr(module, "_reproduction_error", lambda path, demos: float("inf"))
    checked = []
    monkeypatch.setattr(module, "_returns_home", lambda path, demos, stride=4: checked.append(path) or 0.5)
    model = IL2S(candidates=1, checkpoints=2, epochs=8, subsample=20, seed=4, far_field="free").fit(gshape)
    assert checked == [] and (model.selection_["home"] == -1).all()
    assert np.isfinite(model.predict(gshape.stacked()[0][:3])).all()
