"""UR5e data (metres and radians, demos starting at rest): every protocol start must reach the goal.

Regression tests of 0.2.0. On ur5e/grasp-pose the 0.1 learner left 15 of 100 random starts and
demo 0 ~8 cm / 0.055 rad from the goal, orbiting: the GMR extrapolates past the goal at 1.06 m/s
(the demos' top speed is 0.57 m/s), the correction projects that onto V's level set, speed
restoration scales it back to 1 m/s, and explicit Euler's outward drift (‖f‖²dt² per step) beats
the paper's decrease margin ρ, which is tiny on normalised coordinates (1 − e^{−κ₀‖x̃‖²} ≤ 0.095).
``min_cos`` makes the decrease proportional to the speed. With another seed (3) the GMR is ≈ 0
off the demos (the Gaussian at the starts, where the demos are at rest) and the flow crawls at ρ;
``min_rate`` (off by default: on UR5e it costs DTW, 0.062 → 0.366 m on ur5e/grasp) gives V an
exponential decrease rate per demo duration.
"""

import numpy as np
import pytest
import torch

from dsbench import registry
from dsbench.evaluation import Evaluation
from dsbench_clf_gmr.learner import CLFGMR

torch.set_num_threads(1)


def _random_ok(seed, **params):
    demos = registry.datasets().get("ur5e/grasp-pose")()
    model = CLFGMR(seed=seed, **params).fit(demos)
    ev = Evaluation(model, demos, seed=0)
    return ev.converged(ev.extended_finals).all() and ev.converged(ev.random_finals).all()


@pytest.mark.parametrize("seed, params", [(0, {}), (3, dict(min_rate=0.5))])
def test_every_protocol_start_converges_on_grasp_pose(seed, params):
    assert _random_ok(seed, **params)


def test_without_min_cos_starts_stall():
    """The addition is needed: without it some start ends outside the tolerance. (Seed 3's crawl,
    which ``min_rate`` fixes, was seen on the grasp demos recorded before they started round the
    task's start axis; on today's demos the defaults converge there too.)"""
    assert not _random_ok(0, min_cos=0.0)
    assert _random_ok(3)


def test_decrease_margin_holds_with_the_new_terms():
    demos = registry.datasets().get("ur5e/grasp-pose")()
    model = CLFGMR(seed=3, min_rate=0.5).fit(demos)
    lo, hi = demos.bounds
    x = np.random.default_rng(0).uniform(lo - (hi - lo), hi + (hi - lo), size=(5000, demos.dim))
    f, g, rho = model.predict(x), model.lyapunov_grad(x), model.decrease_margin(x)
    vdot = np.einsum("ij,ij->i", g, f)
    assert np.all(vdot <= -rho + 1e-9 * np.linalg.norm(g, axis=1) * np.linalg.norm(f, axis=1))
    assert np.all(rho >= 2 * model.decay_rate_ * model.lyapunov(x) * (1 - 1e-12))
    one = np.vstack([model.predict(x[i : i + 1]) for i in range(50)])
    np.testing.assert_allclose(one, f[:50], rtol=1e-9, atol=1e-12)
