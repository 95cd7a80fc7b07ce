"""The warped Lyapunov function (``IL2S(warp_layers=...)``): V on learned coordinates φ(x) is a Lyapunov
function with the gradient it claims, both query paths compute the trained module, a warped model survives
its file, and a plain model is what it was before warps."""

import numpy as np
import pytest
import torch

from dsbench.lasa import load_shape
from dsbench_il2s.inference import QueryPath
from dsbench_il2s.learner import IL2S, _export, _initialise
from dsbench_il2s.networks import StableDynamics

WARP = dict(warp_layers=3, warp_width=8, warp_bound=1.0)


def _bent(dim, anchor, seed=0, damping=0.1):
    """A warped model in float64 whose coupling layers are far from the identity."""
    torch.manual_seed(seed)
    model = StableDynamics(dim, (16, 16), (8, 8), alpha=0.25, eps=0.01, d=0.1, kind="smooth_relu",
                           anchors=(anchor,), beta=0.5, damping=damping, **WARP).double()
    with torch.no_grad():
        for p in [*model.warp.W2, *model.warp.b2]:
            p.normal_(0.0, 0.5)
    return model


@pytest.mark.parametrize("dim, anchor", [(1, "tangent"), (2, "tangent"), (2, "value"), (3, "tangent"), (6, "value")])
def test_warped_v_is_a_lyapunov_function_with_its_gradient(dim, anchor):
    model = _bent(dim, anchor)
    x = (torch.randn(300, dim, dtype=torch.float64) * 2).requires_grad_(True)
    V, grad_v = model.lyapunov(x)
    assert torch.allclose(grad_v[0], torch.autograd.grad(V.sum(), x)[0], atol=1e-12)  # the vjp is J_φᵀ
    assert (V > 0).all()
    zero = torch.zeros(1, dim, dtype=torch.float64)
    assert model.lyapunov(zero)[0].item() == 0.0 and model(zero).abs().max().item() == 0.0
    f = model(x.detach())
    V, grad_v = model.lyapunov(x.detach())
    assert ((grad_v * f).sum(-1) + 0.25 * V).max().item() <= 1e-12  # the certificate V̇ ≤ −αV


@pytest.mark.parametrize("dim, anchor, damping", [(2, "tangent", 0.1), (2, "value", 0.0), (3, "tangent", 0.1),
                                                  (6, "value", 0.1)])
def test_both_query_paths_compute_the_module(dim, anchor, damping):
    model = _bent(dim, anchor, seed=1, damping=damping)
    scale = np.linspace(1.0, 3.0, dim)
    state = {**_export(model, 0, scale), "damping_start": np.array(0.0), "beta": np.array(0.5),
             "anchor_tangent": np.array(anchor == "tangent")}
    path = QueryPath(state, alpha=0.25, eps=0.01, d=0.1, kind="smooth_relu", damping=damping, anchor=anchor)
    rng = np.random.default_rng(0)
    for n in (9, 200):  # the compiled loop, then the vectorised batch
        x = rng.normal(size=(n, dim)) * 3
        x[4] = 0.0
        xt = torch.from_numpy(x / scale).requires_grad_(True)
        V, grad_v = model.lyapunov(xt)
        with torch.no_grad():
            f = model(xt.detach())[0].numpy() * scale
        parts = path.parts(x)
        tol = 1e-12 * max(1.0, np.abs(f).max())
        assert np.abs(parts["f"] - f).max() <= tol and np.abs(path.predict(x) - f).max() <= tol
        np.testing.assert_allclose(parts["V"], V[0].detach().numpy(), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(parts["grad_V"], grad_v[0].detach().numpy() / scale, rtol=1e-10, atol=1e-13)
        assert not parts["f"][4].any() and parts["V"][4] == 0.0  # the goal stays an exact equilibrium


@pytest.fixture(scope="module")
def warped():
    demos = load_shape("GShape")
    return demos, IL2S(epochs=30, subsample=10, far_field="free", candidates=1, checkpoints=1, seed=0,
                       **WARP).fit(demos)


def test_a_warped_fit_trains_phi_converges_and_survives_its_file(warped, tmp_path):
    demos, model = warped
    state = model.state_dict()
    assert int(state["warp_layers"]) == 3
    assert max(np.abs(state[f"warp{k}_W2"]).max() for k in range(3)) > 0  # φ left the identity
    assert not model.predict(np.zeros((1, 2))).any() and model.lyapunov(np.zeros((1, 2)))[0] == 0.0
    starts = np.stack([d.x[0] for d in demos])
    x = starts.copy()
    for _ in range(4000):  # certified: every demo start comes home
        x = x + 0.02 * model.predict(x)
    assert np.linalg.norm(x, axis=1).max() < 0.01 * np.linalg.norm(starts, axis=1).min()
    loaded = IL2S.load(model.save(tmp_path / "warped.npz"))  # the file alone rebuilds φ, whatever the params
    probe = np.random.default_rng(3).normal(size=(100, 2)) * 30
    assert np.array_equal(loaded.predict(probe), model.predict(probe))
    assert np.array_equal(loaded.lyapunov(probe[:5]), model.lyapunov(probe[:5]))


def test_the_warp_shapes_v_and_a_plain_fit_holds_none(warped):
    demos, model = warped
    plain = IL2S(epochs=30, subsample=10, far_field="free", candidates=1, checkpoints=1, seed=0).fit(demos)
    assert not any(k.startswith("warp") for k in plain.state_dict())
    # the warp changed what was learned
    probe = np.random.default_rng(4).normal(size=(50, 2)) * 30
    assert not np.allclose(plain.lyapunov(probe), model.lyapunov(probe))


def test_phi_is_drawn_after_the_networks_so_their_initial_weights_do_not_move():
    common = dict(alpha=0.25, eps=0.01, d=0.1, kind="smooth_relu", anchors=("tangent", "value") * 2)
    plain = StableDynamics(2, (16, 16), (8, 8), **common)
    warped = StableDynamics(2, (16, 16), (8, 8), **common, **WARP)
    for model in (plain, warped):
        _initialise(model, [0, 0, 1, 1], seed=3)
    for mine, theirs in zip([*plain.nominal.parameters(), *plain.icnn.parameters()],
                            [*warped.nominal.parameters(), *warped.icnn.parameters()], strict=True):
        assert torch.equal(mine, theirs)
    # φ itself per initialisation: copies of one initialisation share it, the two initialisations differ
    W1 = warped.warp.W1[0]
    assert torch.equal(W1[0], W1[1]) and not torch.equal(W1[0], W1[2])
    assert all(not p.any() for p in [*warped.warp.W2, *warped.warp.b2])  # the identity at the start


def test_an_unwarped_copy_trains_beside_warped_ones_as_a_plain_model_would():
    """warp_plain's mixed batch: a copy flagged unwarped computes a plain model's f and V, and after Adam steps
    its φ is still the identity (no gradient reached it) while the warped copy's has moved."""
    torch.manual_seed(0)
    common = dict(alpha=0.25, eps=0.01, d=0.1, kind="smooth_relu", anchors=("tangent", "tangent"), beta=0.5)
    mixed = StableDynamics(2, (16, 16), (8, 8), **common, **WARP, warped=(True, False)).double()
    plain = StableDynamics(2, (16, 16), (8, 8), **{**common, "anchors": ("tangent",)}).double()
    _initialise(mixed, [0, 0], seed=5)
    _initialise(plain, [0], seed=5)
    x, y = torch.randn(64, 2, dtype=torch.float64), torch.randn(64, 2, dtype=torch.float64)
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in (mixed, plain)]
    for _ in range(20):
        for m, opt in zip((mixed, plain), opts):
            opt.zero_grad()
            ((m(x) - y) ** 2).sum().backward()
            opt.step()
            m.icnn.project()
    probe = torch.randn(50, 2, dtype=torch.float64) * 2
    with torch.no_grad():
        assert torch.allclose(mixed(probe)[1], plain(probe)[0], atol=1e-10)
        assert torch.allclose(mixed.lyapunov(probe)[0][1], plain.lyapunov(probe)[0][0], atol=1e-10)
        assert all(not p[1].any() for p in [*mixed.warp.W2, *mixed.warp.b2])  # copy 1: φ still the identity
        assert any(p[0].any() for p in mixed.warp.W2)  # copy 0 learned a warp
    mixed.keep([1])  # cutting the copies keeps each one's flag
    assert mixed.warped == (False,) and mixed.warp_on.flatten().tolist() == [0.0]
    # copies all warped need no mask: their step is a warp-only fit's, without the multiplications by 1
    assert StableDynamics(2, (16, 16), (8, 8), **common, **WARP, warped=(True, True)).warped is None


def test_warp_plain_trains_both_and_a_kept_unwarped_copy_answers_as_a_plain_model(tmp_path):
    demos = load_shape("Worm")
    model = IL2S(epochs=30, subsample=10, far_field="free", candidates=1, checkpoints=1, seed=0, survivors=0,
                 warp_plain=True, **WARP).fit(demos)
    sel = model.selection_
    assert sel["warped"].tolist() == [True, True, False, False]  # per anchor, with and without the warp
    assert sel["anchor"].tolist() == ["tangent", "value"] * 2
    kept = sel["kept"][1]
    assert model.warped_ == bool(sel["warped"][kept])
    assert model.warped_ == any(k.startswith("warp") for k in model.state_dict())
    loaded = IL2S.load(model.save(tmp_path / "mixed.npz"))
    probe = np.random.default_rng(3).normal(size=(20, 2)) * 30
    assert np.array_equal(loaded.predict(probe), model.predict(probe)) and loaded.warped_ == model.warped_
    # the kept copy is the one that reproduced the demos best, whichever kind it was
    scores = np.nanmin(sel["rate_error"], axis=1)
    assert scores[kept] == np.nanmin(scores) or sel["home"].max() < 1


@pytest.mark.parametrize("params", [dict(warp_layers=-1), dict(warp_layers=2, warp_width=0),
                                    dict(warp_layers=2, warp_bound=0.0), dict(warp_plain="yes")])
def test_bad_warp_settings_are_refused_before_training(params):
    with pytest.raises(ValueError, match="warp_"):
        IL2S(**params)._check_params()
