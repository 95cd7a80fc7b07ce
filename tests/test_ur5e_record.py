import argparse
from pathlib import Path

import numpy as np
import pytest

from dsbench.errors import DsbenchError
from dsbench.ur5e import model, plugin, recording
from dsbench.ur5e.demonstrator import Style, teleop_demo
from dsbench.ur5e.scenes import GraspScene
from dsbench.ur5e.sim import HOME_Q, UR5eSim, pose_error

ROOT = Path(__file__).resolve().parent.parent


def _parser():
    parser = argparse.ArgumentParser(prog="dsbench")
    plugin.register_commands(cli=parser.add_subparsers(dest="command"))
    return parser


def test_record_command_regenerates_the_shipped_demo(tmp_path):
    args = _parser().parse_args(["record", "--task", "ur5e/grasp", "--n", "1", "--seed", "0", "--out", str(tmp_path)])
    assert args.func(args) == 0
    written = sorted(tmp_path.iterdir())
    assert [p.name for p in written] == ["demo_000.csv"], "no temporary files left behind"
    assert written[0].read_bytes() == (ROOT / "datasets/ur5e/grasp/demo_000.csv").read_bytes()


@pytest.mark.parametrize("argv,match", [
    (["--task", "ur5e/nope"], "unknown task 'ur5e/nope'"),
    (["--task", "ur5e/grasp", "--n", "0"], "--n must be at least 1"),
    (["--task", "ur5e/grasp", "--mode", "dream"], "unknown --mode 'dream'"),
    (["--task", "ur5e/grasp", "--tcp-offset", "3"], "--tcp-offset"),
])
def test_record_command_refuses_bad_input_in_one_line(argv, match, tmp_path):
    args = _parser().parse_args(["record", *argv, "--out", str(tmp_path / "out")])
    with pytest.raises(DsbenchError, match=match):
        args.func(args)
    assert not (tmp_path / "out").exists()


def test_dsbench_cli_exits_2_on_a_bad_task(cli):
    result = cli("record", "--task", "ur5e/nope")
    assert result.returncode == 2
    assert "unknown task" in result.stderr and "Traceback" not in result.stderr


class FakeControls:
    """A person who starts recording, pushes the TCP towards the goal for a while, then presses finish."""

    def __init__(self, robot, scene, push_steps):
        self.robot, self.scene, self.calls, self.push_steps = robot, scene, 0, push_steps

    def events(self):
        self.calls += 1
        if self.calls == 1:
            return {"start"}
        return {"finish"} if self.calls == self.push_steps else set()

    def twist(self):
        err = pose_error(self.scene.goal(0.0), self.robot.tcp_transform())
        return np.concatenate([0.05 * err[:3] / np.linalg.norm(err[:3]), np.zeros(3)])


def test_teleop_demo_is_recorded_and_finished_at_the_goal():
    with UR5eSim() as robot:
        scene = GraspScene(robot)
        goal = scene.goal(0.0)
        start = goal.copy()
        start[:3, 3] -= 0.06 * goal[:3, 2]  # 6 cm back along the approach
        robot.reset_joints(model.inverse_kinematics(start, model.inverse_kinematics(goal, HOME_Q, 0.14), 0.14))
        rec = recording.Recorder(robot, scene)
        done = teleop_demo(robot, scene, FakeControls(robot, scene, 300), Style(), rec.clear, rec.sample)
        assert done is True
        table = rec.table()
        assert len(table) > 300
        assert np.linalg.norm(pose_error(goal, robot.tcp_transform())[:3]) < 2e-4
        np.testing.assert_allclose(np.diff(table[:, 0]), robot.period, atol=1e-12)


def test_teleop_quit_returns_none():
    class Quit:
        def events(self):
            return {"quit"}

    with UR5eSim() as robot:
        scene = GraspScene(robot)
        assert teleop_demo(robot, scene, Quit(), Style(), lambda: None, lambda: None) is None
