"""The linear baseline executed on both UR5e tasks in the simulator (headless)."""

import math

import numpy as np
import pytest

from dsbench import registry
from dsbench.baseline import LinearDS
from dsbench.evaluation import Evaluation
from dsbench.pose import PosePolicy
from dsbench.ur5e import task_metrics, tasks


@pytest.fixture(scope="module")
def policies():
    return {name: PosePolicy(LinearDS().fit(registry.datasets().get(name)())) for name in ("ur5e/grasp", "ur5e/docking")}


def assert_clean_success(r):
    assert r.success, r.line()
    assert r.joint_violations == 0 and r.speed_violations == 0, r.line()
    assert r.final_position_error < tasks.SUCCESS_POSITION and r.final_rotation_error < tasks.SUCCESS_ROTATION
    assert r.peak_speed <= tasks.Limits().speed * (1 + tasks.LIMIT_TOLERANCE)


def test_the_eight_starts_are_documented_reachable_and_spread():
    for task in tasks.TASKS:
        s = tasks.starts(task)
        assert s.shape == (8, 6)
        np.testing.assert_allclose(np.degrees(np.linalg.norm(s[:, 3:], axis=1)), 20.0)
        assert set(np.round(np.linalg.norm(s[:, :3], axis=1), 6)) == {0.22, 0.28}
        directions = s[:, :3] / np.linalg.norm(s[:, :3], axis=1, keepdims=True)
        assert np.min(np.linalg.norm(directions[:, None] - directions[None], axis=2)[~np.eye(8, dtype=bool)]) > 0.2
        for state in s:
            tasks.start_joints(tasks.GOALS[task], state, 0.14)  # raises when out of reach


@pytest.mark.parametrize("start", range(8))
def test_linear_grasps_from_every_start_after_the_displacement(policies, start):
    r = tasks.run("ur5e/grasp", policies["ur5e/grasp"], start, condition=tasks.CONDITIONS["ur5e/grasp"][1])
    assert_clean_success(r)
    # the push is continuous (never a jump for the goal filter) and was made, not withheld
    assert r.time_to_success > tasks.PERTURB_AT and r.trace.target_jumps == 0
    assert r.perturbation.startswith("pushed") and r.outcome == "success", r.perturbation
    assert r.trace.events["gripper_close"] < r.time_to_success


def test_linear_grasps_a_still_satellite_and_records_the_run(policies, tmp_path):
    from dsbench.ur5e.datasets import load_recordings

    r = tasks.run("ur5e/grasp", policies["ur5e/grasp"], 2, record=tmp_path / "run.csv")
    assert_clean_success(r)
    demo = next(iter(load_recordings(tmp_path / "run.csv", pose=True)))
    assert np.linalg.norm(demo.x[-1, :3]) < tasks.SUCCESS_POSITION


@pytest.mark.parametrize("start", [1, 4])
def test_linear_docks_on_the_drifting_target_through_a_noisy_dropping_stream(policies, start):
    noisy = tasks.CONDITIONS["ur5e/docking"][1]
    assert noisy.noise > 0 and noisy.dropout > 0
    r = tasks.run("ur5e/docking", policies["ur5e/docking"], start, condition=noisy)
    assert_clean_success(r)
    assert r.trace.target_jumps == 0
    goal = r.trace.goal_pose
    assert np.linalg.norm(goal[-1, :3] - goal[0, :3]) > 0.03, "the target really drifted"


def test_task_evaluators_score_ur5e_sets_and_give_nan_elsewhere(monkeypatch):
    demos = registry.datasets().get("ur5e/grasp")()
    learner = LinearDS().fit(demos)
    monkeypatch.setattr(task_metrics, "SWEEP_STARTS", [0])
    monkeypatch.setattr(task_metrics, "SWEEP_CONDITIONS", [tasks.Condition("clean")])
    evs = {n: registry.evaluators().get(n) for n in task_metrics.NAMES}
    out = Evaluation(learner, demos).run(evs)
    assert out["task_success"]["values"] == [1.0]
    assert 0 < out["task_time"]["mean"] < tasks.TIME_LIMIT
    assert out["task_pos_err"]["mean"] < 5.0 and out["task_pos_err"]["unit"] == "mm"
    assert out["task_joint_viol"]["mean"] == 0 and out["task_speed_viol"]["mean"] == 0
    assert out["task_path"]["mean"] > 0.2
    lasa = registry.datasets().get("lasa/GShape")()
    other = Evaluation(LinearDS().fit(lasa), lasa).run(evs)
    assert all(math.isnan(v["mean"]) for v in other.values())


def test_dsbench_sim_runs_a_model_file_and_reports_errors_in_one_line(cli, tmp_path):
    model = tmp_path / "m.npz"
    assert cli("fit", "-l", "linear", "-d", "ur5e/grasp-pose", "-o", model).returncode == 0
    done = cli("sim", "-m", model, "--task", "ur5e/grasp", "--start", "0", "--record", tmp_path / "r.csv")
    assert done.returncode == 0, done.stderr
    assert "1/1 runs succeeded" in done.stdout and "one DS over the pose" in done.stdout
    assert (tmp_path / "r.csv").is_file()
    bad = cli("sim", "-m", model, "--task", "ur5e/docking", "--start", "9")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        line for line in bad.stderr.strip().splitlines() if line.startswith(("dsbench: error:", "pybullet"))]
    assert "--start index must be 0 to 7" in bad.stderr
    wrong = cli("sim", "-m", model, "--task", "ur5e/stack")
    assert wrong.returncode == 2 and "unknown task" in wrong.stderr


class Outward:
    """Not a DS at all: a constant velocity away from the goal (goal frame), as a policy gone wrong far from its data."""

    dim_ = 3

    def predict(self, x):
        return np.tile([0.0, -0.3, 0.0], (len(x), 1))


def test_a_policy_that_drives_the_arm_into_a_singularity_is_stopped_before_any_violation():
    r = tasks.run("ur5e/docking", PosePolicy(Outward()), 0, time_limit=10.0)
    assert r.outcome == "guard_stop" and r.reason.startswith("heading into a singularity"), r.line()
    assert r.trace.outcome.startswith("safety_stop: heading into a singularity")
    assert r.joint_violations == 0 and r.speed_violations == 0, r.line()
    assert not r.success
    # the tripping cycle is recorded, with nothing commanded
    assert np.array_equal(r.trace.command[-1], np.zeros(6))
    assert r.trace.t[-1] - r.trace.t[0] < 9.0


def test_the_impact_of_a_collision_is_not_a_speed_violation():
    from dsbench.control.loop import Limits
    from dsbench.ur5e.tasks import count_speed_violations

    limits = Limits()
    v = np.full(10, 0.5 * limits.speed)
    v[-1] = 1.7 * limits.speed  # the contact launches the TCP in the cycle that trips the stop
    w = np.zeros(10)
    assert count_speed_violations(v, w, limits, "collision") == 0
    assert count_speed_violations(v, w, limits, "timeout") == 1  # any other run: the policy's speed
    v[3] = 1.1 * limits.speed
    assert count_speed_violations(v, w, limits, "collision") == 1  # commanded too fast before the contact
