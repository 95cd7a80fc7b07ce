import math

import numpy as np
import pytest

from dsbench.control import ControlLoop, FilterConfig, Limits, SafetyHook, SafetyStop, TargetEstimator
from dsbench.control.loop import COLUMNS
from dsbench.pose import PosePolicy
from dsbench.robot import rotations
from dsbench.testing import KinematicArm, LinearPolicy


class Moving:
    """A goal drifting at v and turning at w, sampled at 100 Hz (optionally jumping once)."""

    def __init__(self, v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), jump_at=None, jump=(0.0, 0.0, 0.0)):
        self.v, self.w = np.asarray(v, float), np.asarray(w, float)
        self.jump_at, self.jump = jump_at, np.asarray(jump, float)
        self.R0 = rotations.rotvec_to_matrix(np.array([math.pi * 0.9, 0.1, 0.0]))

    def pose(self, t):
        m = np.eye(4)
        m[:3, :3] = rotations.rotvec_to_matrix(self.w * t) @ self.R0
        m[:3, 3] = np.array([0.5, 0.0, 0.3]) + self.v * t
        if self.jump_at is not None and t >= self.jump_at:
            m[:3, 3] += self.jump
        return m

    def poll(self, t):
        k = math.floor(t * 100 + 1e-9)
        return k / 100, self.pose(k / 100)


def start_near(goal, offset=(0.15, -0.1, 0.05), turn=(0.0, 0.3, 0.2)):
    m = goal.copy()
    m[:3, 3] += offset
    m[:3, :3] = rotations.rotvec_to_matrix(np.asarray(turn)) @ m[:3, :3]
    return rotations.matrix_to_pose(m)


def test_loop_tracks_a_moving_goal_with_the_filtered_feedforward():
    target = Moving(v=(0.02, -0.01, 0.005), w=(0.0, 0.0, 0.05))
    errors = {}
    for ff in (True, False):
        arm = KinematicArm(start_near(target.pose(0)))
        policy = PosePolicy(LinearPolicy(-2.0 * np.eye(6)))
        if not ff:
            policy.feedforward = lambda p, pg, v, w: np.zeros(6)
        with arm:
            trace = ControlLoop(arm, policy, target).run(6.0)
        goal = target.pose(trace.t[-1])
        errors[ff] = np.linalg.norm(trace.tcp_pose[-1, :3] - goal[:3, 3])
        assert trace.outcome == "time_limit" and len(trace) == 3001
    assert errors[True] < 2e-4, errors  # a 0.02 m/s drift, followed without lag
    assert errors[False] > 5e-3, errors  # without ẋ*(t) the DS lags by v / rate


def test_commands_respect_the_speed_and_acceleration_limits():
    limits = Limits(speed=0.1, angular_speed=0.3, acceleration=0.5, angular_acceleration=1.0)
    target = Moving()
    arm = KinematicArm(start_near(target.pose(0), offset=(0.4, 0.2, 0.0), turn=(0.0, 1.2, 0.0)))
    with arm:
        trace = ControlLoop(arm, PosePolicy(LinearPolicy(-3.0 * np.eye(6))), target, limits=limits).run(3.0)
    cmd = trace.command
    assert np.max(np.linalg.norm(cmd[:, :3], axis=1)) == pytest.approx(0.1, rel=1e-9)
    assert np.max(np.linalg.norm(cmd[:, 3:], axis=1)) == pytest.approx(0.3, rel=1e-9)
    acc = np.diff(cmd, axis=0) / 0.002
    assert np.max(np.linalg.norm(acc[:, :3], axis=1)) <= 0.5 + 1e-9
    assert np.max(np.linalg.norm(acc[:, 3:], axis=1)) <= 1.0 + 1e-9


def test_gripper_closes_once_inside_the_grasp_tolerance_and_events_are_reported():
    target = Moving()
    arm = KinematicArm(start_near(target.pose(0)))
    heard = []
    with arm:
        loop = ControlLoop(arm, PosePolicy(LinearPolicy(-2.0 * np.eye(3))), target, close_gripper=True,
                           grasp_tolerance=(0.004, math.radians(2.5)), on_event=lambda n, c: heard.append((n, c.t)))
        trace = loop.run(5.0, stop=lambda c: c.gripper_closed)
    assert arm.gripper == "closed" and trace.outcome == "stopped"
    t_close = trace.events["gripper_close"]
    assert heard == [("gripper_close", t_close)]
    k = int(round(t_close / 0.002))
    dist = np.linalg.norm(trace.tcp_pose[:, :3] - target.pose(0)[:3, 3], axis=1)
    assert dist[k] < 0.004 and dist[k - 1] >= 0.004


def test_a_safety_hook_can_stop_the_run_and_the_reason_is_recorded():
    class Box(SafetyHook):
        def __call__(self, cycle, command):
            if cycle.pose[0] > 0.6:
                raise SafetyStop("left the workspace box")
            return command

    target = Moving(v=(0.1, 0.0, 0.0))
    arm = KinematicArm(start_near(target.pose(0), offset=(0.0, 0.0, 0.0), turn=(0, 0, 0)))
    with arm:
        loop = ControlLoop(arm, PosePolicy(LinearPolicy(-2.0 * np.eye(3))), target,
                           hooks=[*Limits().hooks(arm.period), Box()])
        trace = loop.run(5.0)
    assert trace.outcome == "safety_stop: left the workspace box"
    assert trace.tcp_pose[-1, 0] <= 0.6 + 1e-3 and trace.t[-1] < 2.0
    # the cycle that tripped the hook is the last row, with nothing commanded
    assert trace.tcp_pose[-1, 0] > 0.6 and trace.tcp_pose[-2, 0] <= 0.6
    assert np.array_equal(trace.command[-1], np.zeros(6)) and np.any(trace.command[-2] != 0)
    assert np.array_equal(arm.target, np.zeros(6)), "the arm is stopped after the run"


def test_recording_is_a_ur_rtde_style_csv_that_loads_as_a_demo(tmp_path):
    from dsbench.ur5e.datasets import load_recordings

    target = Moving()
    arm = KinematicArm(start_near(target.pose(0)))
    with arm:
        trace = ControlLoop(arm, PosePolicy(LinearPolicy(-3.0 * np.eye(6))), target).run(4.0)
    path = trace.write_csv(tmp_path / "run.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == COLUMNS and header[:7] == ["timestamp", *[f"actual_q_{i}" for i in range(6)]]
    demos = load_recordings(path, pose=True)
    demo = next(iter(demos))
    assert len(demo) == pytest.approx(len(trace) / 5, abs=1)
    np.testing.assert_allclose(demo.x[-1], 0.0, atol=1e-4)


def test_estimator_filters_noise_restarts_on_jumps_and_holds_a_stale_stream():
    rng = np.random.default_rng(0)
    truth = Moving(v=(0.015, 0.0, -0.01), w=(0.0, 0.03, 0.0))
    est = TargetEstimator(FilterConfig())
    v_err, p_err = [], []
    for k in range(600):
        t = k / 100
        if rng.random() < 0.2:
            continue  # dropout
        m = truth.pose(t)
        m[:3, 3] += rng.normal(scale=0.001, size=3)
        est.update(t, m)
        if t > 2.0:
            R, p, v, w, age = est.at(t)
            v_err.append(np.linalg.norm(v - truth.v))
            p_err.append(np.linalg.norm(p - truth.pose(t)[:3, 3]))
    assert np.sqrt(np.mean(np.square(v_err))) < 0.004  # a raw finite difference: 0.17 m/s
    assert np.sqrt(np.mean(np.square(p_err))) < 0.0008
    assert est.jumps == 0
    last = est.stamp
    R, p, v, w, _ = est.at(last + 0.05)
    np.testing.assert_allclose(p, est.p + est.v * 0.05)
    R, p, v, w, age = est.at(last + 1.0)  # silent for 1 s: held, no feedforward
    assert age > 0.9 and not v.any() and not w.any()
    np.testing.assert_allclose(p, est.p + est.v * FilterConfig().hold_after)
    m = truth.pose(6.01)
    m[:3, 3] += [0.05, 0.0, 0.0]
    est.update(6.01, m)
    assert est.jumps == 1 and not est.v.any()
    np.testing.assert_array_equal(est.p, m[:3, 3])


def test_a_target_displacement_does_not_kick_the_command():
    target = Moving(jump_at=1.0, jump=(0.0, 0.08, 0.0))
    arm = KinematicArm(start_near(target.pose(0), offset=(0.1, 0.0, 0.0)))
    with arm:
        trace = ControlLoop(arm, PosePolicy(LinearPolicy(-2.0 * np.eye(6))), target).run(4.0)
    assert trace.target_jumps == 1
    speed = np.linalg.norm(trace.command[:, :3], axis=1)
    after = trace.t >= 1.0
    assert np.max(speed[after]) < 2.0 * 0.08 * 1.05  # the DS alone: rate × distance, no velocity spike
    assert np.linalg.norm(trace.tcp_pose[-1, :3] - target.pose(4.0)[:3, 3]) < 0.005


def test_kinematic_guard_stops_before_a_joint_limit_and_only_when_heading_into_a_singularity():
    from dsbench.control import KinematicGuard
    from dsbench.control.loop import Cycle

    # a fake arm whose "manipulability" is |q0| (Jacobian diag(q0, 1, ..., 1))
    guard = KinematicGuard(lambda q: np.diag([q[0], 1, 1, 1, 1, 1]), min_manipulability=0.1, joint_limit=6.0,
                           joint_margin=0.2, lookahead=0.5)
    cycle = Cycle(q=np.array([0.05, 0, 0, 0, 5.0, 0]), qd=np.array([0.2, 0, 0, 0, 0, 0]))
    command = np.ones(6)
    assert guard(cycle, command) is command  # low but rising: leaving the singularity is allowed
    cycle.qd = np.array([0.0, 0, 0, 0, 0, 0])
    assert guard(cycle, command) is command  # at rest near it: allowed too
    cycle.q[0], cycle.qd[0] = 0.3, -0.5  # fine now, but under 0.1 within the lookahead
    with pytest.raises(SafetyStop, match="singularity"):
        guard(cycle, command)
    cycle.q[0], cycle.qd[0] = 1.0, 0.0
    cycle.qd[4] = 2.0  # joint 4 at 5.0 rad would pass 5.8 within 0.5 s
    with pytest.raises(SafetyStop, match="joint 4"):
        guard(cycle, command)


def test_kinematic_guard_lets_a_run_that_starts_near_a_singularity_sink_only_a_little():
    from dsbench.control import KinematicGuard
    from dsbench.control.loop import Cycle

    guard = KinematicGuard(lambda q: np.diag([q[0], 1, 1, 1, 1, 1]), min_manipulability=0.1, joint_limit=6.0,
                           joint_margin=0.2, lookahead=0.5)
    start = Cycle(q=np.array([0.05, 0, 0, 0, 0, 0]), qd=np.zeros(6))
    guard.reset(None, start)
    assert guard.floor == pytest.approx(0.025)
    start.qd[0] = -0.04  # heading to 0.03: allowed
    guard(start, np.zeros(6))
    start.qd[0] = -0.06  # heading to 0.02: stopped
    with pytest.raises(SafetyStop, match="singularity"):
        guard(start, np.zeros(6))


def test_a_robot_clock_that_lags_the_loop_does_not_overrun_the_record():
    """The record is sized by duration / period, but a real controller's clock (its state's timestamp)
    can fall behind the loop on a loaded machine: every cycle must still be recorded, none crash it."""

    class LaggingClock(KinematicArm):
        def time(self):  # the controller's timestamp advances every other cycle only
            return (self.k // 2) * self.period

    target = Moving()
    arm = LaggingClock(start_near(target.pose(0)))
    with arm:
        trace = ControlLoop(arm, PosePolicy(LinearPolicy(-2.0 * np.eye(6))), target).run(0.5)
    assert trace.outcome == "time_limit" and len(trace) == 2 * 250 + 1
    assert np.all(np.diff(trace.t) >= 0) and trace.t[-1] >= 0.5 - arm.period
