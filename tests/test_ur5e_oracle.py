"""The oracle proves each UR5e task solvable as posed, is scored like a learner and never goes on an arm."""

import math

import numpy as np
import pytest

from dsbench import registry
from dsbench.errors import DataError, DsbenchError
from dsbench.evaluation import Evaluation
from dsbench.pose import PosePolicy
from dsbench.ur5e import task_metrics, tasks
from dsbench.ur5e.oracle import Oracle


@pytest.mark.parametrize("dataset", ["ur5e/grasp", "ur5e/docking"])
def test_the_oracle_succeeds_in_every_start_and_condition(dataset):
    oracle = registry.learners().get("oracle")().fit(registry.datasets().get(dataset)())
    results = tasks.sweep(dataset, PosePolicy(oracle))
    assert len(results) == 16
    for r in results:
        assert r.success and r.outcome == "success", r.line()
        assert r.joint_violations == 0 and r.speed_violations == 0, r.line()
    if dataset == "ur5e/grasp":  # the push was really made in every perturbed run
        assert all(r.perturbation.startswith("pushed") for r in results if r.condition == "perturbed")


def test_the_oracle_drives_the_pose_sets_too_and_round_trips_a_model_file(tmp_path):
    from dsbench.learner import load_model

    demos = registry.datasets().get("ur5e/docking-pose")()
    oracle = Oracle().fit(demos)
    again = load_model(oracle.save(tmp_path / "oracle.npz"))
    x = np.random.default_rng(0).normal(scale=0.2, size=(50, 6))
    np.testing.assert_array_equal(again.predict(x), oracle.predict(x))
    assert again.task == "ur5e/docking"
    assert np.all(np.einsum("ij,ij->i", x, oracle.predict(x)) < 0)  # V = ½‖x‖² decreases
    for start in (0, 5):
        r = tasks.run("ur5e/docking", PosePolicy(again), start, condition=tasks.CONDITIONS["ur5e/docking"][1])
        assert r.success, r.line()


def test_the_oracle_is_scored_by_the_task_evaluators(monkeypatch):
    demos = registry.datasets().get("ur5e/grasp-pose")()
    monkeypatch.setattr(task_metrics, "SWEEP_STARTS", [3])
    ev = Evaluation(Oracle().fit(demos), demos)
    out = ev.run({n: registry.evaluators().get(n) for n in task_metrics.NAMES})
    assert out["task_success"]["values"] == [1.0, 1.0]
    # the per-run outcomes of the same (cached) runs, for result rows
    assert task_metrics.runs(ev) is task_metrics.runs(ev)
    assert [(o["start"], o["condition"], o["outcome"]) for o in task_metrics.outcomes(ev)] == [
        (3, "clean", "success"), (3, "perturbed", "success")]
    assert task_metrics.outcome_counts(ev)["success"] == 2 and task_metrics.outcome_counts(ev)["collision"] == 0


def test_the_oracle_refuses_other_data_and_stays_out_of_default_learner_lists():
    from dsbench.cli import _learner_names

    with pytest.raises(DataError, match="knows only the UR5e scenes"):
        Oracle().fit(registry.datasets().get("lasa/GShape")())
    assert "oracle" in registry.learners()
    assert "oracle" not in _learner_names(None, ["lasa/six"])
    assert "oracle" not in _learner_names(None, ["lasa/GShape", "ur5e/grasp"])
    assert "oracle" in _learner_names(None, ["ur5e/grasp", "ur5e/docking-pose"])
    assert "linear" in _learner_names(None, ["lasa/six"])
    assert _learner_names(["oracle"], ["lasa/six"]) == ["oracle"]  # asked for by name: given


def test_the_default_run_sweep_takes_the_oracle_on_ur5e_data_only():
    from dsbench import sweep as sweeps
    from dsbench.cli import _learner_names

    lasa = sweeps.build(None, ["lasa/six"], None, None, None, default_learners=lambda d: _learner_names(None, d))
    ur5e = sweeps.build(None, ["ur5e/grasp"], None, None, None, default_learners=lambda d: _learner_names(None, d))
    assert "oracle" not in lasa.learners and "linear" in lasa.learners
    assert "oracle" in ur5e.learners and "linear" in ur5e.learners


def test_the_hardware_runner_never_picks_nor_runs_the_oracle(tmp_path):
    pytest.importorskip("dsbench_ur_rtde")
    from dsbench.results import ResultsStore
    from dsbench_ur_rtde.selection import hardware_allowed, pick_best, refuse_reference

    from dsbench.baseline import LinearDS

    demos = registry.datasets().get("ur5e/grasp")()
    rs = ResultsStore(tmp_path / "results" / "ur5e")
    models = {}
    for name, learner in (("oracle", Oracle().fit(demos)), ("linear", LinearDS().fit(demos))):
        path = learner.save(tmp_path / f"{name}.npz")
        models[name] = path
        stored = str(rs.store_model(path.read_bytes()).relative_to(rs.root))
        rs.write_row({"key": name, "learner": name, "params": "{}", "dataset": "ur5e/grasp", "seed": 0, "status": "ok",
                      "model": stored, "task_success": 1.0 if name == "oracle" else 0.5, "task_success_std": 0.0,
                      "task_time": 2.0, "task_time_std": 0.0, "task_pos_err": 0.001, "task_pos_err_std": 0.0})
    assert not hardware_allowed("oracle") and hardware_allowed("linear")
    assert pick_best(rs.root, "ur5e/grasp").learner == "linear"  # the oracle scores higher, and is skipped
    from dsbench.learner import load_model

    with pytest.raises(DsbenchError, match="never runs on hardware"):
        refuse_reference(load_model(models["oracle"]), models["oracle"])
    refuse_reference(load_model(models["linear"]), models["linear"])


def test_dsbench_hardware_run_refuses_an_oracle_model_file(cli, tmp_path):
    pytest.importorskip("dsbench_ur_rtde")
    model = tmp_path / "oracle.npz"
    assert cli("fit", "-l", "oracle", "-d", "ur5e/docking-pose", "-o", model).returncode == 0
    done = cli("hardware", "run", "--backend", "sim", "-m", model, "--target", "sim:docking")
    assert done.returncode == 2 and "never runs on hardware" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_run_outcomes_are_classified():
    assert tasks.classify("stopped", True) == ("success", "stopped")
    assert tasks.classify("protective_stop", False) == ("collision", "contact: protective stop")
    assert tasks.classify("protective_stop", False, contact="finger_left touched satellite/handle_post: 0.4 mm deep") \
        == ("collision", "contact: finger_left touched satellite/handle_post: 0.4 mm deep")
    assert tasks.classify("protective_stop", False, at_joint_limit=True)[0] == "joint_limit"
    assert tasks.classify("safety_stop: heading into a singularity: manipulability ...", False) == (
        "guard_stop", "heading into a singularity: manipulability ...")
    assert tasks.classify("safety_stop: joint 2 heading to 6.2 rad", False) == ("joint_limit", "joint 2 heading to 6.2 rad")
    assert tasks.classify("time_limit", False)[0] == "timeout"
    assert tasks.classify("emergency_stop", False) == ("error", "emergency_stop")
    assert set(tasks.OUTCOMES) >= {"success", "collision", "guard_stop", "joint_limit", "timeout"}


def test_a_collision_is_a_collision_outcome():
    class Down:
        """Straight into the satellite's bus, ignoring the handle."""

        dim_ = 3

        def predict(self, x):
            return np.tile([0.0, 0.0, 0.25], (len(x), 1))  # goal frame +z: into the face

    r = tasks.run("ur5e/grasp", PosePolicy(Down()), 2, time_limit=4.0)
    assert not r.success and r.outcome == "collision" and r.reason.startswith("contact"), r.line()
    assert math.isnan(r.time_to_success)


def test_dsbench_sim_json_reports_each_runs_outcome_and_reason(cli, tmp_path):
    import json

    model = tmp_path / "oracle.npz"
    assert cli("fit", "-l", "oracle", "-d", "ur5e/grasp", "-o", model).returncode == 0
    done = cli("sim", "-m", model, "--task", "ur5e/grasp", "--start", "1", "--perturb-at", "1.0", "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    (run,) = report["results"]
    assert (run["start"], run["success"], run["outcome"]) == (1, True, "success")
    assert run["reason"] and run["perturbation"].startswith("pushed") and run["time_to_success"] > 1.0
