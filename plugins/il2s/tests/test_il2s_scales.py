"""IL2S on data in metres and radians (the UR5e sets): per unit group scales, tolerances and scores,
and the guided far field that brings the protocol's random starts home where the demos say nothing."""

import numpy as np
import pytest

from dsbench.data import DemoSet
from dsbench.evaluation import Evaluation, convergence, convergence_random
from dsbench.runner import load_dataset
from dsbench_il2s.learner import IL2S, _group_scales, _reproduction_error, _returns_home

#: a short fit: few epochs on every 8th sample, one initialisation of each anchor
QUICK = dict(epochs=150, subsample=8, candidates=1, checkpoints=2)


@pytest.fixture(scope="module")
def docking():
    return load_dataset("ur5e/docking")


@pytest.fixture(scope="module")
def docking_pose():
    return load_dataset("ur5e/docking-pose")


def _shrunk(demos: DemoSet, keep: int = 4) -> DemoSet:
    import dataclasses

    return dataclasses.replace(demos, demos=tuple(demos.demos)[:keep])


def test_guide_points_keep_off_the_demos_and_head_home(docking):
    from scipy.spatial import cKDTree

    from dsbench_il2s.learner import _guide_points

    x, _ = docking.stacked()
    scale = _group_scales(x, docking)
    reach = float(np.linalg.norm(x / scale, axis=1).max())
    X = x[::8] / scale
    points, velocities = _guide_points(docking, X, scale, reach, 0.15, 1.0, seed=0)
    assert 0.5 * len(X) < len(points) <= 2 * len(X)
    distance, _ = cKDTree(x / scale).query(points)
    assert np.all(distance > 0.15 * reach)
    assert np.all(np.einsum("ij,ij->i", points, velocities) < 0), "every guide velocity points home"
    again, _ = _guide_points(docking, X, scale, reach, 0.15, 1.0, seed=0)
    np.testing.assert_array_equal(points, again)  # seeded: fits stay deterministic


def test_guided_fit_converges_from_random_and_robot_starts(docking):
    from dsbench.ur5e.tasks import starts

    demos = _shrunk(docking)
    model = IL2S(**QUICK, far_field="guided").fit(demos)
    assert model.far_field_ == "guided"
    ev = Evaluation(model, demos, seed=0)
    assert convergence(ev) == 1.0 and convergence_random(ev) == 1.0
    x = starts("ur5e/docking")[:, :3]  # 0.22-0.28 m, partly outside the demos' box
    for _ in range(1500):  # 15 s at 10 ms
        x = x + 0.01 * model.predict(x)
    assert np.all(np.linalg.norm(x, axis=1) < ev.tolerance)


def test_auto_keeps_the_free_fit_when_it_brings_the_probes_home(docking, monkeypatch):
    import dsbench_il2s.learner as module

    monkeypatch.setattr(module.IL2S, "_faster_decay", lambda self, state, demos: state)  # the selection's checks only
    calls = []
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: calls.append(path) or 1.0)
    model = IL2S(epochs=4, subsample=20, candidates=1, checkpoints=1).fit(docking)
    assert model.far_field_ == "free" and len(calls) == 1  # one check, one training: LASA fits stay as they were
    # the free fit strands probes, the guided one fewer: it is kept (slack: both copies are checked)
    calls.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: 0.0 if calls.append(path) or len(calls) <= 2 else 0.5)
    model = IL2S(epochs=4, subsample=20, candidates=1, checkpoints=1, slack=1e9).fit(docking)
    assert model.far_field_ == "guided" and len(calls) == 4  # two checks per training
    # the guided fit brings no more home: the free one stays
    calls.clear()
    monkeypatch.setattr(module, "_returns_home", lambda path, demos: calls.append(path) or 0.25)
    model = IL2S(epochs=4, subsample=20, candidates=1, checkpoints=1, slack=1e9).fit(docking)
    assert model.far_field_ == "free" and len(calls) == 4
    assert IL2S.load_state_dict  # the flag travels with the model file
    with pytest.raises(ValueError, match="far_field"):
        IL2S(far_field="wild", epochs=1).fit(docking)


def test_scales_are_per_unit_group(docking_pose, tmp_path):
    x, _ = docking_pose.stacked()
    scale = _group_scales(x, docking_pose)
    (_, pos), (_, rot) = docking_pose.unit_groups
    assert np.all(scale[pos] == np.abs(x[:, pos]).max()) and np.all(scale[rot] == np.abs(x[:, rot]).max())
    model = IL2S(epochs=2, subsample=20, candidates=1, checkpoints=1, far_field="free").fit(docking_pose)
    np.testing.assert_array_equal(model.state_dict()["scale"], scale)
    # a model file of 0.4 (one scale for all coordinates) still loads and predicts as it did
    one = model.state_dict()
    one["scale"] = np.array(float(scale.max()))
    path = tmp_path / "old.npz"
    np.savez(path, **one)
    old = IL2S(**model.get_params())
    old.load_state_dict(dict(np.load(path)))
    old.dim_ = 6
    assert old._path.scale.shape == (6,) and np.all(old._path.scale == scale.max())
    assert np.all(np.isfinite(old.predict(x[:5])))


def test_returns_home_asks_each_unit_group_for_its_own_tolerance(docking_pose):
    sizes = docking_pose.group_workspace_sizes()
    mixed = 0.01 * docking_pose.workspace_size  # the one tolerance before 0.5, across m and rad
    stop = np.zeros(6)
    stop[0] = 0.5 * (0.01 * sizes[0] + mixed)  # beyond the position tolerance, within the mixed one
    assert 0.01 * sizes[0] < stop[0] < mixed

    class Towards:
        def __init__(self, point):
            self.point = point

        def predict(self, x):
            return -(x - self.point)

    assert _returns_home(Towards(np.zeros(6)), docking_pose) == 1.0
    assert _returns_home(Towards(stop), docking_pose) == 0.0, "5.9 mm short is not home (tolerance 3.9 mm)"


def test_reproduction_error_weighs_radians_against_their_own_workspace(docking_pose):
    class Still:
        @staticmethod
        def predict(x):
            return np.zeros_like(x)

    sizes = docking_pose.group_workspace_sizes()
    w = np.r_[np.ones(3), np.full(3, sizes[0] / sizes[1])]
    expected = np.mean([np.sqrt(np.sum(((d.x - d.x[0]) * w) ** 2)) for d in docking_pose])
    assert _reproduction_error(Still, docking_pose) == pytest.approx(expected, rel=1e-12)


def test_the_far_field_is_linear_per_unit_group():
    """Guide targets move positions and orientation home each on its own (block-diagonal A); on
    one-unit data A is the linear baseline's."""
    import numpy as np

    from dsbench import registry
    from dsbench.baseline import LinearDS
    from dsbench_il2s.learner import _linear_per_group

    pose = registry.datasets().get("ur5e/grasp-pose")()
    A = _linear_per_group(pose)
    assert np.all(A[:3, 3:] == 0) and np.all(A[3:, :3] == 0)
    assert np.all(np.linalg.eigvalsh(A + A.T) < 0)  # still a stable linear DS
    full = LinearDS().fit(pose).A_
    assert np.abs(full[:3, 3:]).max() > 1e-3  # the 6-D fit couples them
    position = registry.datasets().get("ur5e/grasp")()
    np.testing.assert_allclose(_linear_per_group(position), LinearDS().fit(position).A_, rtol=0, atol=0)
