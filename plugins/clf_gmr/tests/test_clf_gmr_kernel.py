"""The compiled single-state path (dsbench_clf_gmr.kernel) against the batch formulas it replaces
for one state: equal to rounding at many states, every branch of the correction exercised, the
goal exactly an equilibrium, and its tables rebuilt at load and on set_params."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsbench.learner import load_model
from dsbench.stability import sample_box
from dsbench.testing import toy_demos
from dsbench_clf_gmr.learner import CLFGMR

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def fitted():
    demos = toy_demos()
    return demos, CLFGMR(n_restarts=1, max_iter=100).fit(demos)


def _states(demos):
    """The box (3× the demos' bounds), the demo states, states within 1e-6 of the goal, and the goal."""
    return np.vstack([sample_box(demos, 2000, scale=3.0, seed=11), np.concatenate([d.x for d in demos])[::5],
                      1e-6 * sample_box(demos, 50, seed=12), np.zeros((1, 2))])


def _variant(model, decay_rate=None, **params):
    """The same fitted state under other query-time settings (decay_rate_ > 0: the min_rate branch)."""
    state = model.state_dict()
    if decay_rate is not None:
        state = {**state, "decay_rate": np.array(decay_rate)}
    out = CLFGMR(**{**model.get_params(), **params})
    out.load_state_dict(state)
    out.dim_ = model.dim_
    return out


def _singles(model, x):
    return np.concatenate([model.predict(x[i : i + 1]) for i in range(len(x))])


@pytest.mark.parametrize("variant", [{}, {"restore_speed": False}, {"min_cos": 0.0}, {"decay_rate": 0.3}],
                         ids=["defaults", "no_speed_restoration", "no_min_cos", "min_rate"])
def test_single_state_kernel_equals_batch_to_rounding(fitted, variant):
    demos, model = fitted
    model = _variant(model, **variant)
    x = _states(demos)
    batch, single = model.predict(x), _singles(model, x)
    # 1e-12 of the speed: near the goal the blend f̂ = g + w(−r x − g) cancels g, the same in both paths
    err = np.abs(single - batch)
    assert np.all(err <= 1e-12 * (np.abs(batch) + model.vscale_)), f"worst {np.max(err / model.vscale_):.3g}"
    acted = np.linalg.norm(model.correction(x), axis=1) > 0
    assert 0 < acted.sum() < len(x)  # both sides of the correction's switch are compared


def test_goal_is_an_exact_equilibrium_of_the_kernel(fitted):
    _, model = fitted
    for m in (model, _variant(model, restore_speed=False), _variant(model, decay_rate=0.3)):
        out = m.predict(np.zeros((1, 2)))
        assert out.shape == (1, 2) and np.array_equal(out, np.zeros((1, 2)))


def test_kernel_tables_come_back_with_a_model_file(fitted, tmp_path):
    demos, model = fitted
    loaded = load_model(model.save(tmp_path / "m.npz"))
    x = _states(demos)[::7]
    assert np.array_equal(_singles(loaded, x), _singles(model, x))


def test_set_params_after_fit_reaches_the_kernel(fitted):
    demos, model = fitted
    m = _variant(model)
    m.set_params(restore_speed=False, min_cos=0.0)
    x = _states(demos)[::5]
    reference = _variant(model, restore_speed=False, min_cos=0.0).predict(x)
    np.testing.assert_allclose(_singles(m, x), reference, rtol=1e-12, atol=1e-12 * m.vscale_)
    assert not np.allclose(reference, model.predict(x))  # the settings do change the field
