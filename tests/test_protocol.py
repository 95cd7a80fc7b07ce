"""Protocol v1 and the conformance suite, on learners whose answers are known."""

import numpy as np
import pytest

from dsbench import Learner
from dsbench.baseline import LinearDS
from dsbench.data import demo_set
from dsbench.evaluation import EVALUATORS, Evaluation
from dsbench.rollout import euler
from dsbench.stability import check_certificate
from dsbench.testing import check_learner, toy_demos

A = np.array([[-1.0, -2.0], [2.0, -1.0]])  # a stable spiral


class Exact(Learner):
    """Knows the true system: ẋ = A x."""

    name = "exact"
    certified = True

    def __init__(self, *, gain: float = 1.0):
        self.gain = gain

    def fit(self, demos):
        self.dim_ = demos.dim
        return self

    def predict(self, x):
        return self.gain * self.check_input(x) @ A.T

    def lyapunov(self, x):
        x = self.check_input(x)
        return (x * x).sum(1)

    def state_dict(self):
        return {"gain": np.array(self.gain)}

    def load_state_dict(self, state):
        self.gain = float(state["gain"])


def spiral_demos():
    dt = np.full(400, 0.01)
    starts = np.array([[10.0, 0.0], [0.0, 8.0], [-6.0, -6.0]])
    traj = euler(lambda x: x @ A.T, starts, dt)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return demo_set("spiral", [(t, tr, tr @ A.T) for tr in traj], goal=[0.0, 0.0], units=("mm", "s"))


def test_exact_model_scores_zero_error_and_full_convergence():
    demos = spiral_demos()
    res = Evaluation(Exact().fit(demos), demos).run(EVALUATORS)
    for m in ("rmse", "dtw", "frechet", "vrmse"):
        assert res[m]["mean"] == pytest.approx(0.0, abs=1e-9), m
    assert res["sea"]["mean"] < 1e-6
    assert res["convergence"]["mean"] == 1.0 and res["final"]["mean"] < 1e-6
    assert res["dtw"]["unit"] == "mm" and res["vrmse"]["unit"] == "mm/s" and res["sea"]["unit"] == "mm²"
    assert len(res["rmse"]["values"]) == 3


def test_a_slower_model_is_scored_worse_and_divergence_is_caught():
    demos = spiral_demos()
    slow = Evaluation(Exact(gain=0.5).fit(demos), demos).run({k: EVALUATORS[k] for k in ("rmse", "convergence")})
    assert slow["rmse"]["mean"] > 0.5
    unstable = Evaluation(Exact(gain=-1.0).fit(demos), demos).run({k: EVALUATORS[k] for k in ("convergence", "final")})
    assert unstable["convergence"]["mean"] == 0.0
    assert not unstable["final"]["mean"] < 1e3  # far away, or inf once it overflows


def test_random_starts_are_seeded_in_the_scaled_box():
    demos = spiral_demos()
    a = Evaluation(Exact().fit(demos), demos, seed=3).random_starts
    b = Evaluation(Exact().fit(demos), demos, seed=3).random_starts
    np.testing.assert_array_equal(a, b)
    lo, hi = demos.bounds
    c, h = (lo + hi) / 2, (hi - lo) / 2 * 1.5
    assert np.all(np.abs(a - c) <= h) and len(a) == 100


def test_linear_baseline_conforms_and_is_certified_on_lasa():
    check_learner(LinearDS)
    from dsbench import lasa

    demos = lasa.load_shape("Angle")
    model = LinearDS().fit(demos)
    assert np.linalg.eigvalsh(model.A_ + model.A_.T).max() < 0
    assert check_certificate(model, demos).ok


def test_check_learner_catches_broken_learners():
    class NotSelf(Exact):
        def fit(self, demos):
            super().fit(demos)

    class Offset(Exact):
        def predict(self, x):
            return super().predict(x) + 1.0

    class Forgetful(Exact):
        def load_state_dict(self, state):
            self.gain = 2.0

    for broken, message in ((NotSelf, "must return self"), (Offset, "equilibrium"), (Forgetful, "bit-identically")):
        with pytest.raises(AssertionError, match=message):
            check_learner(broken, spiral_demos())


def test_certificate_check_catches_a_false_certificate():
    demos = toy_demos()

    class Liar(Exact):
        def lyapunov(self, x):
            x = self.check_input(x)
            return (x * x).sum(1) * (2 + np.sin(x[:, 0]))  # positive but not decreasing along f

    assert check_certificate(Exact().fit(demos), demos).ok
    assert not check_certificate(Liar().fit(demos), demos).ok
    report = check_certificate(Exact(gain=-1.0).fit(demos), demos)
    assert not report.ok and "increases" in report.reason
