"""The ur_rtde translation, against a recording stand-in for RTDEControlInterface and RTDEReceiveInterface."""

import signal
import sys

import numpy as np
import pytest
from ur_rtde_fakes import GOAL, START, FakeController, fake_rtde, policy

from dsbench.errors import DsbenchError
from dsbench.robot import SafetyStatus, rotations
from dsbench_ur_rtde.envelope import Envelope
from dsbench_ur_rtde.record import record_demos
from dsbench_ur_rtde.robot import RTDERobot, import_rtde
from dsbench_ur_rtde.session import run_session
from dsbench_ur_rtde.targets import StaticTarget

ENV = Envelope(cycle_budget=0.05)


def names(c):
    return [call[0] for call in c.calls]


def test_connect_sets_the_watchdog_and_values_pass_through_in_ur_units():
    c = FakeController()
    robot = RTDERobot("10.0.0.2", modules=fake_rtde(c))
    with robot:
        assert c.calls[:4] == [("RTDEReceiveInterface", "10.0.0.2", 500.0), ("RTDEControlInterface", "10.0.0.2", 500.0),
                               ("setWatchdog", 20.0), ("initPeriod",)]
        pose = robot.tcp_pose()
        assert pose.tolist() == START.tolist()  # m and rotation vector, no conversion
        # the UR rotation vector is the one the loop's rotations use: the tool z of START points down
        assert np.allclose(rotations.rotvec_to_matrix(pose[3:])[:, 2], [0, 0, -1], atol=1e-4)
        assert robot.time() == 100.0
        robot.speed_l([0.01, -0.02, 0.03, 0.1, 0.0, -0.1], acceleration=0.7)
        robot.wait_period()
        assert c.calls[-4:] == [("speedL", [0.01, -0.02, 0.03, 0.1, 0.0, -0.1], 0.7, 0.0), ("kickWatchdog",),
                                ("waitPeriod", 100.0), ("initPeriod",)]
        assert robot.time() == pytest.approx(100.002)
    assert names(c)[-4:] == ["speedStop", "stopScript", "control.disconnect", "receive.disconnect"]
    assert c.calls[-4] == ("speedStop", 2.0)


def test_servo_l_clamps_the_lookahead_and_stops_with_servo_stop():
    c = FakeController()
    robot = RTDERobot("h", modules=fake_rtde(c))
    with robot:
        robot.servo_l(START, lookahead_time=0.5)
        assert c.calls[-1] == ("servoL", START.tolist(), 0.0, 0.0, 0.002, 0.2, 300.0)
    assert "servoStop" in names(c) and "speedStop" not in names(c)


def test_safety_modes_and_refusals():
    c = FakeController()
    robot = RTDERobot("h", modules=fake_rtde(c))
    with robot:
        robot.check_ready()
        for mode, status in [(1, SafetyStatus.NORMAL), (2, SafetyStatus.NORMAL), (3, SafetyStatus.PROTECTIVE_STOP),
                             (5, SafetyStatus.PROTECTIVE_STOP), (7, SafetyStatus.EMERGENCY_STOP), (9, SafetyStatus.FAULT)]:
            c.safety_mode = mode
            assert robot.safety_status() is status
        with pytest.raises(DsbenchError, match="safety mode 9 FAULT"):
            robot.check_ready()
        c.safety_mode, c.robot_mode = 1, 5
        with pytest.raises(DsbenchError, match="not running"):
            robot.check_ready()
        with pytest.raises(ValueError):
            robot.speed_l([np.nan, 0, 0, 0, 0, 0])
        with pytest.raises(DsbenchError, match="teach pendant"):
            robot.unlock_protective_stop()


def test_disconnect_still_stops_the_script_when_speed_stop_fails():
    c = FakeController()
    c.fail["speedStop"] = RuntimeError("socket closed")
    robot = RTDERobot("h", modules=fake_rtde(c))
    robot.connect()
    robot.disconnect()
    robot.disconnect()
    assert names(c)[-4:] == ["speedStop", "stopScript", "control.disconnect", "receive.disconnect"]
    assert not robot.connected


def test_missing_ur_rtde_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)
    with pytest.raises(DsbenchError, match=r"pip install -e plugins/ur_rtde .*ur_rtde==1\.6\.5"):
        import_rtde()
    with pytest.raises(DsbenchError, match="pip install -e plugins/ur_rtde"):
        RTDERobot("h").connect()


def _session(c, **kw):
    robot = RTDERobot("h", modules=fake_rtde(c), read_only=kw.pop("read_only", False))
    with robot:
        return run_session(robot, policy(), StaticTarget(GOAL), ENV, duration=kw.pop("duration", 0.3), **kw)


def test_a_run_on_the_stand_in_commands_speedl_every_period_and_stops():
    c = FakeController()
    report = _session(c)
    assert report.status == 0 and report.outcome == "time_limit", report.line()
    n = [x for x in names(c) if not x.startswith("get")]
    first = n.index("speedL")
    # one cycle: (read the state) speedL, kick, waitPeriod, initPeriod
    assert n[first:first + 8] == ["speedL", "kickWatchdog", "waitPeriod", "initPeriod"] * 2
    assert n.count("speedL") == report.sent == 150
    assert n[-4:] == ["speedStop", "stopScript", "control.disconnect", "receive.disconnect"]
    assert np.linalg.norm(c.pose[:3] - START[:3]) > 0.005  # it moved towards the goal


@pytest.mark.parametrize("how,status", [("raise", 1), ("sigterm", 143), ("sigint", 130), ("protective", 1)])
def test_every_exit_path_stops_the_arm_and_the_script(how, status):
    c = FakeController()

    def fault(ctrl):
        if ctrl.waits == 60:
            if how == "raise":
                ctrl.fail["getActualTCPPose"] = RuntimeError("RTDE connection lost")
            elif how == "sigterm":
                signal.raise_signal(signal.SIGTERM)
            elif how == "sigint":
                signal.raise_signal(signal.SIGINT)
            else:
                ctrl.safety_mode = 3

    c.on_wait = fault
    before = signal.getsignal(signal.SIGTERM)
    report = _session(c)
    assert report.status == status, report.line()
    n = names(c)
    last_speed = len(n) - 1 - n[::-1].index("speedL")
    assert "speedStop" in n[last_speed:] and n[-3:] == ["stopScript", "control.disconnect", "receive.disconnect"]
    assert signal.getsignal(signal.SIGTERM) is before  # the session's handlers are gone again
    assert report.cycles >= 50


def test_dry_run_connects_read_only_and_sends_nothing():
    c = FakeController()
    c.free_running = True
    report = _session(c, read_only=True, dry_run=True, duration=0.05)
    n = names(c)
    assert "RTDEControlInterface" not in n and "speedL" not in n
    assert report.sent == 0 and report.cycles > 10
    assert np.any(report.runlog.data[: report.cycles, 31:37] != 0)  # commands were computed and logged


def test_refuses_a_robot_not_in_normal_mode_before_any_command():
    c = FakeController()
    c.safety_mode = 3
    with pytest.raises(DsbenchError, match="safety mode 3"):
        _session(c)
    assert "speedL" not in names(c) and names(c)[-3:] == ["stopScript", "control.disconnect", "receive.disconnect"]


def test_record_demos_in_teach_mode_and_leave_it_on_every_path(tmp_path):
    from dsbench.ur5e.datasets import load_recordings

    c = FakeController()
    answers = iter(["", "", "", "", "q"])
    files = record_demos("h", tmp_path, modules=fake_rtde(c), ask=lambda prompt: next(answers), say=lambda s: None)
    assert [f.name for f in files] == ["demo_000.csv", "demo_001.csv"]
    n = names(c)
    assert n.index("teachMode") < n.index("startFileRecording") and "endTeachMode" in n
    rec = [call for call in c.calls if call[0] == "startFileRecording"][0]
    assert rec[2] == ["timestamp", "actual_q", "actual_TCP_pose"]
    assert n[-3:] == ["stopScript", "control.disconnect", "receive.disconnect"]
    demos = load_recordings(tmp_path)
    assert len(demos) == 2 and demos.dim == 3

    c = FakeController()
    answers = iter(["", KeyboardInterrupt])

    def ask(prompt):
        a = next(answers)
        if a is KeyboardInterrupt:
            raise KeyboardInterrupt
        return a

    files = record_demos("h", tmp_path, modules=fake_rtde(c), ask=ask, say=lambda s: None)
    assert files == [] and not list(tmp_path.glob(".*partial"))  # the unfinished demo is gone
    assert "endTeachMode" in names(c) and names(c)[-3:] == ["stopScript", "control.disconnect", "receive.disconnect"]
    assert sorted(p.name for p in tmp_path.glob("demo_*.csv")) == ["demo_000.csv", "demo_001.csv"]


def test_the_watchdog_is_kicked_while_the_certificate_is_checked(monkeypatch):
    """A certificate check outlasts the controller's 50 ms watchdog: the period goes on meanwhile."""
    import time

    import dsbench_ur_rtde.session as session
    from dsbench.baseline import LinearDS

    def slow_certify(learner, demos):
        time.sleep(0.3)
        return "certificate ok"

    monkeypatch.setattr(session, "certify", slow_certify)
    c = FakeController()
    said = []
    report = _session(c, learner=LinearDS(), say=said.append)
    assert report.status == 0 and "certificate ok" in said
    n = [x for x in names(c) if not x.startswith("get")]
    before = n[:n.index("speedL")]
    assert before.count("kickWatchdog") >= 100  # 0.3 s at 500 Hz: never 50 ms without a kick

    def failing_certify(learner, demos):
        time.sleep(0.1)
        raise session.DsbenchError("refusing to start: the model's stability certificate fails")

    monkeypatch.setattr(session, "certify", failing_certify)
    c = FakeController()
    with pytest.raises(session.DsbenchError, match="certificate fails"):
        _session(c, learner=LinearDS(), say=said.append)
    assert "speedL" not in names(c)  # refused on the helper thread: nothing moved
