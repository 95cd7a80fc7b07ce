"""`dsbench hardware run` end to end on the PyBullet UR5e, model selection from a results store, refusals,
the UDP stream, and the run log."""

import json
import socket
from argparse import Namespace

import numpy as np
import pandas as pd
import pytest
from ur_rtde_fakes import GOAL, check_envelope, record_sim_commands

from dsbench.baseline import LinearDS
from dsbench.cli import main
from dsbench.errors import DsbenchError
from dsbench.pose import PosePolicy
from dsbench.results import ResultsStore
from dsbench.robot import rotations
from dsbench.runner import make_jobs
from dsbench_ur_rtde.envelope import Box, Envelope
from dsbench_ur_rtde.selection import pick_best, results_folder
from dsbench_ur_rtde.session import run_session
from dsbench_ur_rtde.targets import GuardedTarget, UDPTarget, packet
from dsbench_ur_rtde.envelope import EventSink, TargetHealth


@pytest.fixture(scope="module")
def docking_model(tmp_path_factory):
    from dsbench.runner import load_dataset

    folder = tmp_path_factory.mktemp("models")
    demos = load_dataset("ur5e/docking-pose")
    good = LinearDS().fit(demos)
    bad = LinearDS().fit(demos)
    bad.A_ = np.eye(6)  # unstable: V = ½‖x‖² grows along f
    position = LinearDS().fit(load_dataset("ur5e/docking"))
    return good.save(folder / "good.npz"), bad.save(folder / "bad.npz"), position.save(folder / "position.npz")


@pytest.fixture
def store(tmp_path, docking_model):
    """results/ur5e with four rows (models content-hashed) and leaderboards/ur5e.csv beside it."""
    rs = ResultsStore(tmp_path / "results" / "ur5e")
    pose_model = str(rs.store_model(docking_model[0].read_bytes()).relative_to(rs.root))
    position_model = str(rs.store_model(docking_model[2].read_bytes()).relative_to(rs.root))
    rows = [("a", "linear", "{}", "ur5e/docking-pose", 0.75, 3.0), ("b", "linear", '{"margin": 0.01}', "ur5e/docking", 1.0, 4.0),
            ("c", "linear", "{}", "ur5e/docking", 1.0, 3.5), ("d", "linear", "{}", "ur5e/grasp", 1.0, 1.0)]
    for key, learner, params, dataset, success, tt in rows:
        job = make_jobs([learner], [dataset], [0])[0]  # the code, versions and data hash a run here records
        rs.write_row({"key": key, "learner": learner, "params": params, "dataset": dataset, "seed": 0, "status": "ok",
                      "code": json.dumps(job.code), "versions": json.dumps(job.versions), "data_hash": job.data_hash,
                      "model": pose_model if dataset.endswith("-pose") else position_model, "task_success": success, "task_success_std": 0.0, "task_time": tt,
                      "task_time_std": 0.0, "task_pos_err": 0.001, "task_pos_err_std": 0.0})
    board = tmp_path / "leaderboards" / "ur5e.csv"
    board.parent.mkdir()
    board.write_text("entry,jobs\nlinear,4\n")
    return rs.root, board


def test_pick_best_from_a_store_or_a_leaderboard_file_beside_it(store):
    root, board = store
    assert results_folder(board) == root
    best = pick_best(board, "ur5e/docking")
    assert (best.dataset, best.value, best.params) == ("ur5e/docking", 1.0, {})  # tie on success: faster wins
    assert best.model_path.parent.name == "models" and best.model_path.is_file()
    assert pick_best(root, "ur5e/docking", "task_time").dataset == "ur5e/docking-pose"  # lower is better
    assert pick_best(root, "ur5e/docking-pose").dataset == "ur5e/docking-pose"
    with pytest.raises(DsbenchError, match="no successful results for task 'ur5e/nope'"):
        pick_best(root, "ur5e/nope")
    with pytest.raises(DsbenchError, match="metric 'dtw' is not in the results"):
        pick_best(root, "ur5e/docking", "dtw")
    with pytest.raises(DsbenchError, match="found no results store beside it"):
        other = board.parent.parent / "elsewhere.csv"
        other.write_text("x\n")
        results_folder(other)


def test_pick_best_never_picks_a_row_of_code_that_has_since_changed(store):
    root, _ = store
    rs = ResultsStore(root)
    fresh = rs.load().set_index("key").loc["c"].to_dict()
    assert pick_best(root, "ur5e/docking", "task_time").value == 3.0  # docking-pose's row
    # the same job made by other code, faster than every current row: an old policy, not today's linear
    rs.write_row({**fresh, "key": "old", "code": json.dumps({"dsbench": "0123456789abcdef"}), "task_time": 1.0})
    rs.write_row({**fresh, "key": "old-data", "data_hash": "0" * 16, "task_time": 0.5})  # the data changed since
    assert pick_best(root, "ur5e/docking", "task_time").value == 3.0
    for key in ("a", "b", "c"):
        (root / "rows" / f"{key}.parquet").unlink()
    with pytest.raises(DsbenchError, match="every result for task 'ur5e/docking' .* since changed"):
        pick_best(root, "ur5e/docking")


def test_hardware_run_on_the_sim_backend_from_a_leaderboard(store, tmp_path, capsys):
    from dsbench.ur5e.datasets import read_recording

    _, board = store
    log = tmp_path / "run.csv"
    code = main(["hardware", "run", "--backend", "sim", "--leaderboard", str(board), "--task", "ur5e/docking",
                 "--duration", "0.3", "--log", str(log)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "best on ur5e/docking by task_success = 1" in out and "stability certificate ok on ur5e/docking-pose" not in out
    assert "stability certificate ok on ur5e/docking" in out and "hardware run: time_limit" in out
    table = pd.read_csv(log)
    assert list(table.columns[-4:]) == ["target_age", "hold", "sent", "events"] and table["sent"].sum() == 150
    t, tcp, goal = read_recording(log)  # the run log reads as a recording: it plots and replays like one
    assert len(t) == 151 and goal is not None
    err = np.linalg.norm(tcp[:, :3] - goal[:, :3], axis=1)
    assert err[-1] < err[0]


def _fails(capsys, *argv, match):
    code = main(["hardware", "run", *argv])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and match in err, err
    return err


def test_refusals_are_one_line_exit_2(docking_model, capsys, tmp_path):
    good, bad, _ = docking_model
    target = "static:-0.5,-0.15,0.3,2.2214,2.2214,0"
    _fails(capsys, "--robot-ip", "10.0.0.2", "-m", str(good), "--target", target, match="--workspace")
    _fails(capsys, "--backend", "sim", "-m", str(bad), "--target", target, "--log", str(tmp_path / "x.csv"),
           match="stability certificate fails")
    _fails(capsys, "--backend", "sim", "-m", str(good), "--target", target, "--workspace", "0,1,0,1,0,1",
           match="outside the workspace box")
    _fails(capsys, "--backend", "sim", "-m", str(good), "--target", "static:5,5,5,0,0,0", "--log",
           str(tmp_path / "y.csv"), match="no usable target")
    _fails(capsys, "--backend", "sim", "-m", str(good), "--leaderboard", "x", match="either -m MODEL or")
    _fails(capsys, "--backend", "sim", "-m", str(good), "--target", "tcp:1", match="use static:POSE, udp:PORT")
    assert not (tmp_path / "x.csv").exists() or pd.read_csv(tmp_path / "x.csv")["sent"].sum() == 0


def test_full_loop_docks_with_the_moving_satellite_on_pybullet(docking_model):
    from dsbench.learner import load_model
    from dsbench_ur_rtde.commands import _sim_setup

    robot, source = _sim_setup(Namespace(gui=False, target="sim:docking", sim_start=2, seed=3, sim_noise=0.0005,
                                         sim_dropout=0.1))
    calls = record_sim_commands(robot)
    env = Envelope(max_overruns=0)
    learner = load_model(docking_model[0])
    with robot:
        report = run_session(robot, PosePolicy(learner), source, env, duration=3.0, learner=learner, say=lambda s: None)
    rows = report.runlog.data[: report.cycles]
    check_envelope(report, rows, calls, env, robot.period)
    err = np.linalg.norm(rows[:, 13:16] - rows[:, 25:28], axis=1)
    # the linear baseline closes in slowly (time constant ~2 s); it must close in, inside the envelope
    assert report.status == 0 and err[0] > 0.15 and err[-1] < 0.35 * err[0], (err[0], err[-1], report.line())
    assert rows[:, 38].sum() == 0  # 10% dropouts are not a stale stream


def test_udp_stream_loopback_format_freeze_and_stats():
    target = UDPTarget(0)
    assert target.sock.getsockname()[0] == "127.0.0.1"
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert target.poll(0.0) is None
        pose = np.array([-0.5, -0.1, 0.3, 0.1, 2.0, 0.0])
        for frame in range(1, 11):
            tx.sendto(packet(frame, 1000.0 + frame * 0.01, pose + [0.001 * frame, 0, 0, 0, 0, 0]),
                      ("127.0.0.1", target.port))
        tx.sendto(packet(11, 1000.11, pose + [0.010, 0, 0, 0, 0, 0]), ("127.0.0.1", target.port))  # same as frame 10
        tx.sendto(json.dumps({"frame": 12, "t": 1000.12, "pose": [1, 2, 3]}).encode(), ("127.0.0.1", target.port))
        import time

        time.sleep(0.05)
        stamp, m = target.poll(50.0)
        assert np.allclose(m, rotations.pose_to_matrix(pose + [0.010, 0, 0, 0, 0, 0]))
        assert stamp == pytest.approx(50.0)  # the capture time mapped onto the robot clock
        stats = target.stats()
        assert stats["accepted"] == 10 and stats["rate_hz"] == pytest.approx(100.0)
        assert stats["rejected"] == {"pose repeated exactly (frozen tracker)": 1, "pose is not a list of 6 numbers": 1}
        env = Envelope()
        health, events = TargetHealth(env), EventSink()
        guarded = GuardedTarget(target, env, health, events)
        guarded.poll(50.01)
        assert [e[1] for e in events.events] == ["bad_packet", "bad_packet"] and health.fault(50.01) is not None
    finally:
        tx.close()
        target.close()


def test_goal_beyond_the_box_is_braked_at_its_face():
    """A target inside the box next to its face: the TCP stops at the face (inside), never beyond it."""
    from ur_rtde_fakes import START, policy, stream

    from dsbench.testing import KinematicArm

    env = Envelope(cycle_budget=0.05)
    goal = GOAL.copy()
    goal[2] = env.workspace.lo[2] + env.margin + 1e-4  # at the soft boundary
    arm = KinematicArm(START)
    with arm:
        report = run_session(arm, policy(8.0), stream(goal), env, duration=1.5, stop_at_goal=False)
    rows = report.runlog.data[: report.cycles]
    check_envelope(report, rows, arm.calls, env, arm.period)
    assert rows[:, 15].min() >= env.workspace.lo[2]


class Outward:
    """Not a DS: a constant velocity away from the goal, as a policy gone wrong far from its data."""

    dim_ = 3
    certified = False

    def predict(self, x):
        return np.tile([0.0, -0.3, 0.0], (len(x), 1))


def test_the_envelope_stops_a_run_heading_into_a_singularity():
    from dsbench_ur_rtde.commands import _sim_setup

    robot, source = _sim_setup(Namespace(gui=False, target="sim:docking", sim_start=0, seed=3, sim_noise=0.0,
                                         sim_dropout=0.0))
    # a box large enough that the singularity comes first
    env = Envelope(max_overruns=0, speed=0.3, workspace=Box((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0)))
    with robot:
        report = run_session(robot, PosePolicy(Outward()), source, env, duration=10.0, learner=None, say=lambda s: None)
    assert report.outcome.startswith("safety_stop: heading into a singularity"), report.line()
    assert report.status != 0 and report.cycles < 10.0 / robot.period
