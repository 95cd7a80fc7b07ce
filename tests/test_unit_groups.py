"""Protocol v2: sizes, tolerances and errors per unit group, so metres and radians never mix."""

import numpy as np
import pytest

from dsbench import Learner
from dsbench.data import demo_set
from dsbench.evaluation import EVALUATORS, Evaluation


class Scaled(Learner):
    """ẋ = -diag(rates) x: each coordinate decays at its own rate."""

    name = "scaled"

    def __init__(self, *, rates: tuple = (1.0, 1.0, 1.0, 1.0)):
        self.rates = rates

    def fit(self, demos):
        self.dim_ = demos.dim
        return self

    def predict(self, x):
        return -self.check_input(x) * np.asarray(self.rates)

    def state_dict(self):
        return {"rates": np.asarray(self.rates)}

    def load_state_dict(self, state):
        self.rates = tuple(state["rates"])


def pose_like(coord_units=("m", "m", "rad", "rad")):
    """Two position coordinates of about 0.3 m and two angles of about 1 rad, decaying at rate 1."""
    t = np.linspace(0.0, 6.0, 301)
    raw = []
    for start in ([0.3, -0.2, 1.0, 0.5], [-0.25, 0.3, -0.8, 1.2]):
        x = np.outer(np.exp(-t), start)
        raw.append((t, x, -x))
    return demo_set("pose-like", raw, goal=np.zeros(4), coord_units=coord_units)


def test_groups_and_their_workspace_sizes():
    demos = pose_like()
    (u0, i0), (u1, i1) = demos.unit_groups
    assert (u0, list(i0), u1, list(i1)) == ("m", [0, 1], "rad", [2, 3])
    sizes = demos.group_workspace_sizes()
    assert sizes[0] == pytest.approx(np.hypot(0.55, 0.5)) and sizes[1] == pytest.approx(np.hypot(1.8, 1.2))
    assert len(pose_like(()).unit_groups) == 1  # no coordinate units: one group of the length unit


def test_plain_metrics_score_positions_and_suffixed_ones_the_angles():
    demos = pose_like()
    metrics = {k: EVALUATORS[k] for k in ("rmse", "dtw", "final", "convergence")}
    same = Evaluation(Scaled().fit(demos), demos).run(metrics)
    # the same positions, angles decaying 3x too fast: the angular error must not leak into `dtw`
    res = Evaluation(Scaled(rates=(1.0, 1.0, 3.0, 3.0)).fit(demos), demos).run(metrics)
    assert res["dtw"]["mean"] == pytest.approx(same["dtw"]["mean"], rel=1e-12)
    assert res["rmse"]["mean"] == pytest.approx(same["rmse"]["mean"], rel=1e-12)
    assert res["dtw_rad"]["mean"] > 3 * same["dtw_rad"]["mean"] and res["rmse_rad"]["mean"] > 0.05
    assert res["dtw"]["unit"] == "m" and res["dtw_rad"]["unit"] == "rad"
    assert "convergence_rad" not in res  # convergence is one number over every group


def test_convergence_asks_every_group_to_reach_its_own_tolerance():
    demos = pose_like()
    fine = Evaluation(Scaled().fit(demos), demos).run({"convergence": EVALUATORS["convergence"]})
    assert fine["convergence"]["mean"] == 1.0
    # the angles barely move: positions converge, angles stay ~0.6 rad away (far above 1% of 2.2 rad,
    # but below 1% of a mixed m+rad workspace of v1 would have been hidden in the joint norm otherwise)
    stuck = Evaluation(Scaled(rates=(1.0, 1.0, 0.02, 0.02)).fit(demos), demos)
    assert stuck.run({"convergence": EVALUATORS["convergence"]})["convergence"]["mean"] < 0.2
    assert stuck.tolerances[0] == pytest.approx(0.01 * demos.group_workspace_sizes()[0])
    # the same numbers under one unit pass the joint-norm test only when everything converges
    one = pose_like(())
    assert Evaluation(Scaled(rates=(1.0, 1.0, 0.02, 0.02)).fit(one), one).run(
        {"convergence": EVALUATORS["convergence"]})["convergence"]["mean"] < 0.2


def test_ur5e_pose_datasets_carry_units_per_coordinate():
    from dsbench.runner import load_dataset

    demos = load_dataset("ur5e/grasp-pose")
    assert demos.coord_units == ("m",) * 3 + ("rad",) * 3
    assert load_dataset("ur5e/grasp").coord_units == ()
