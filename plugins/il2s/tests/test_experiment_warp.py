"""The warped-V experiment (plugins/il2s/experiment_warp.py): its V is a Lyapunov function with the gradient
it claims, its compiled path computes the torch module's f, and a fit leaves the plugin as it found it."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from dsbench.lasa import load_shape
from dsbench_il2s import learner as il2s_learner, networks

SCRIPT = Path(__file__).resolve().parents[1] / "experiment_warp.py"


@pytest.fixture(scope="module")
def experiment():
    spec = importlib.util.spec_from_file_location("experiment_warp", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _bent(experiment, dim, anchor, seed=0):
    """A warped model in float64 with random (non-identity) coupling layers."""
    torch.manual_seed(seed)
    model = experiment.WarpedDynamics(
        dim, (16, 16), (8, 8), warp={"layers": 4, "width": 8, "bound": 1.0}, alpha=0.25, eps=0.01, d=0.1,
        kind="smooth_relu", anchors=(anchor,), beta=0.5, damping=0.1).double()
    with torch.no_grad():
        for p in [*model.warp.W2, *model.warp.b2]:
            p.normal_(0.0, 0.5)
    return model


@pytest.mark.parametrize("dim, anchor", [(2, "tangent"), (2, "value"), (3, "tangent")])
def test_warped_v_is_a_lyapunov_function_with_its_gradient(experiment, dim, anchor):
    model = _bent(experiment, dim, anchor)
    x = (torch.randn(300, dim, dtype=torch.float64) * 2).requires_grad_(True)
    V, grad_v = model.lyapunov(x)
    assert torch.allclose(grad_v[0], torch.autograd.grad(V.sum(), x)[0], atol=1e-12)  # the vjp is J_φᵀ
    assert (V > 0).all()
    zero = torch.zeros(1, dim, dtype=torch.float64)
    assert model.lyapunov(zero)[0].item() == 0.0 and model(zero).abs().max().item() == 0.0
    f = model(x.detach())
    V, grad_v = model.lyapunov(x.detach())
    assert ((grad_v * f).sum(-1) + 0.25 * V).max().item() <= 1e-12  # the certificate V̇ ≤ −αV


@pytest.mark.parametrize("dim, anchor", [(2, "tangent"), (2, "value"), (3, "tangent")])
def test_compiled_path_computes_the_module(experiment, dim, anchor):
    model = _bent(experiment, dim, anchor, seed=1)
    scale = np.full(dim, 2.0)
    state = {**experiment.export(model, 0, scale), "damping_start": np.array(0.0), "beta": np.array(0.5),
             "anchor_tangent": np.array(anchor == "tangent")}
    path = experiment.WarpedPath(state, {"layers": 4, "width": 8, "bound": 1.0}, alpha=0.25, eps=0.01, d=0.1,
                                 kind="smooth_relu", damping=0.1, anchor=anchor)
    x = np.random.default_rng(0).normal(size=(9, dim)) * 3
    x[4] = 0.0
    with torch.no_grad():
        expected = model(torch.from_numpy(x / scale))[0].numpy() * scale
    got = path.predict(x)
    assert np.abs(got - expected).max() <= 1e-12 * max(1.0, np.abs(expected).max())
    assert not got[4].any()  # the goal stays an exact equilibrium


def test_a_fit_trains_the_warp_and_restores_the_plugin(experiment):
    demos = load_shape("GShape")
    before = networks.StableDynamics, il2s_learner._export
    model = experiment.WarpedIL2S(epochs=20, subsample=10, far_field="free", candidates=1, checkpoints=1, seed=0,
                                  warp={"layers": 2, "width": 4}).fit(demos)
    assert (networks.StableDynamics, il2s_learner._export) == before
    state = model.state_dict()
    assert max(np.abs(state[f"warp_W2.{k}"]).max() for k in range(2)) > 0  # φ left the identity
    assert not model.predict(np.zeros((1, 2))).any()
    starts = np.stack([d.x[0] for d in demos])
    x = starts.copy()
    for _ in range(4000):  # certified: every demo start comes home
        x = x + 0.02 * model.predict(x)
    assert np.linalg.norm(x, axis=1).max() < 0.01 * np.linalg.norm(starts, axis=1).min()
