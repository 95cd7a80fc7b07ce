"""One control loop for every arm: a pose DS tracking a possibly moving goal, one command per period.

Written against :class:`dsbench.robot.Robot` alone, so the PyBullet UR5e and the real one
(through ur_rtde) run the same code. Each period (2 ms at 500 Hz):

1. read the TCP pose and twist, the joints, and poll the target stream for its latest sample;
2. fold a new sample into the goal estimate (:mod:`dsbench.control.target`: alpha-beta filter,
   jumps restart it, stale streams are held);
3. command ẋ = f(x − x*(t)) + ẋ*(t): the policy's twist at the TCP's tangent state seen from the
   estimated goal, plus the goal's own motion (:meth:`dsbench.pose.PosePolicy.feedforward`);
4. pass it through the safety hooks (:mod:`dsbench.control.safety`; by default TCP speed, then
   acceleration, clipped to :class:`Limits`);
5. with ``close_gripper``, close the gripper once the TCP is within ``grasp_tolerance`` of the goal;
6. record the cycle, ask ``stop`` whether the task is done, send the command (speedL) and wait
   for the period to end. A protective or emergency stop ends the run.

The recording holds, per cycle, the ur_rtde columns (``timestamp``, ``actual_q_*``,
``actual_qd_*``, ``actual_TCP_pose_*``, ``actual_TCP_speed_*``) plus ``goal_TCP_pose_*`` (the goal
estimate the command used) and ``command_TCP_speed_*`` (the twist sent), so a recorded run loads
with :func:`dsbench.ur5e.datasets.load_recordings` like a demonstration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsbench.control.safety import AccelerationLimit, SafetyStop, SpeedLimit
from dsbench.control.target import FilterConfig, TargetEstimator
from dsbench.robot import rotations
from dsbench.robot.base import SafetyStatus
from dsbench.files import atomic_write_text


@dataclass(frozen=True)
class Limits:
    """TCP limits the default safety hooks enforce (well inside the UR5e's own: 1 m/s at the tool)."""

    speed: float = 0.35  # m/s, the demonstrations' peak speed
    angular_speed: float = 1.0  # rad/s
    acceleration: float = 1.5  # m/s^2
    angular_acceleration: float = 3.0  # rad/s^2

    def hooks(self, period: float) -> list:
        return [SpeedLimit(self.speed, self.angular_speed),
                AccelerationLimit(self.acceleration, self.angular_acceleration, period)]


def _names(prefix: str) -> list[str]:
    return [f"{prefix}_{i}" for i in range(6)]


COLUMNS = ["timestamp", *_names("actual_q"), *_names("actual_qd"), *_names("actual_TCP_pose"),
           *_names("actual_TCP_speed"), *_names("goal_TCP_pose"), *_names("command_TCP_speed")]
_Q, _QD, _POSE, _SPEED, _GOAL, _CMD = (slice(1 + 6 * i, 7 + 6 * i) for i in range(6))


@dataclass
class Cycle:
    """What the loop knows in the current period; hooks and ``stop`` read it (and must not keep it)."""

    k: int = 0  # cycle index from 0
    t: float = 0.0  # robot time (s)
    pose: np.ndarray = field(default_factory=lambda: np.zeros(6))  # TCP, UR pose
    R: np.ndarray = field(default_factory=lambda: np.eye(3))  # TCP orientation
    tcp_speed: np.ndarray = field(default_factory=lambda: np.zeros(6))
    q: np.ndarray = field(default_factory=lambda: np.zeros(6))
    qd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    goal_R: np.ndarray = field(default_factory=lambda: np.eye(3))  # estimated goal
    goal_p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    goal_v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    goal_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_age: float = math.inf  # s since the last target sample
    state: np.ndarray = field(default_factory=lambda: np.zeros(6))  # tangent state at the estimated goal
    command: np.ndarray = field(default_factory=lambda: np.zeros(6))  # after the hooks
    gripper_closed: bool = False


@dataclass
class Trace:
    """A run: one row per cycle (``COLUMNS``), the events (name -> robot time) and how it ended."""

    data: np.ndarray
    period: float
    events: dict = field(default_factory=dict)
    outcome: str = ""  # "stopped" (by ``stop``), "time_limit", "protective_stop", ..., "safety_stop: <reason>"
    target_jumps: int = 0

    def __len__(self) -> int:
        return len(self.data)

    @property
    def t(self) -> np.ndarray:
        return self.data[:, 0]

    @property
    def q(self) -> np.ndarray:
        return self.data[:, _Q]

    @property
    def qd(self) -> np.ndarray:
        return self.data[:, _QD]

    @property
    def tcp_pose(self) -> np.ndarray:
        return self.data[:, _POSE]

    @property
    def tcp_speed(self) -> np.ndarray:
        return self.data[:, _SPEED]

    @property
    def goal_pose(self) -> np.ndarray:
        return self.data[:, _GOAL]

    @property
    def command(self) -> np.ndarray:
        return self.data[:, _CMD]

    def write_csv(self, path) -> Path:
        """The recording as a CSV (timestamps from 0, values to 1e-6), written atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        lines = [",".join(COLUMNS)]
        t0 = self.data[0, 0] if len(self.data) else 0.0
        for row in self.data:
            values = ",".join(f"{v:.6f}" for v in row[1:]).replace("-0.000000", "0.000000")
            lines.append(f"{row[0] - t0:.3f},{values}")
        return atomic_write_text(path, "\n".join(lines) + "\n")


class ControlLoop:
    """Runs ``policy`` (a :class:`dsbench.pose.PosePolicy`) on ``robot`` towards the goal ``target`` streams.

    ``target.poll(t)`` returns the latest (stamp, 4x4 goal pose in the base frame) up to t, or
    None before the first (like :class:`dsbench.ur5e.scenes.PoseStream`). ``hooks`` replaces the
    default safety hooks (``limits.hooks(period)``); ``on_event(name, cycle)`` hears events
    ("gripper_close").
    """

    def __init__(self, robot, policy, target, *, limits: Limits = Limits(), filter: FilterConfig = FilterConfig(),
                 close_gripper: bool = False, grasp_tolerance: tuple = (0.004, math.radians(2.5)), hooks=None,
                 on_event=None):
        self.robot = robot
        self.policy = policy
        self.target = target
        self.limits = limits
        self.filter = filter
        self.close_gripper = close_gripper
        self.grasp_tolerance = (float(grasp_tolerance[0]), float(grasp_tolerance[1]))
        self.hooks = list(hooks) if hooks is not None else limits.hooks(robot.period)
        self.on_event = on_event

    def run(self, duration: float, *, stop=None) -> Trace:
        """Run for at most ``duration`` s of robot time, or until ``stop(cycle)`` is true; the arm is stopped after."""
        robot = self.robot
        period = robot.period
        rows = np.zeros((int(math.ceil(duration / period)) + 2, len(COLUMNS)))
        estimator = TargetEstimator(self.filter)
        policy = self.policy
        acceleration = max(self.limits.acceleration, self.limits.angular_acceleration)
        pos_tol, rot_tol = self.grasp_tolerance
        trace = Trace(rows, period)
        cycle = Cycle()
        t_end = robot.time() + duration - 0.5 * period
        last_stamp = self._last_goal_R = self._goal_rotvec = None
        k = 0
        try:
            while True:
                if k == len(rows):  # more cycles than the robot's clock allows: its state lags the loop (load)
                    rows = np.concatenate([rows, np.zeros_like(rows)])
                t = robot.time()
                sample = self.target.poll(t)
                if sample is not None and sample[0] != last_stamp:
                    last_stamp = sample[0]
                    estimator.update(sample[0], sample[1])
                pose = robot.tcp_pose()
                cycle.k, cycle.t, cycle.pose = k, t, pose
                cycle.R = R = rotations.rotvec_to_matrix(pose[3:])
                p = pose[:3]
                cycle.tcp_speed = robot.tcp_speed()
                cycle.q = robot.joint_positions()
                cycle.qd = robot.joint_velocities()
                if estimator.ready:
                    goal_R, goal_p, goal_v, goal_w, age = estimator.at(t)
                    state = policy.state(R, p, goal_R, goal_p)
                    command = policy.twist(R, p, goal_R, goal_p, state) + policy.feedforward(p, goal_p, goal_v, goal_w)
                else:  # no target yet: hold still
                    goal_R, goal_p, goal_v, goal_w, age = R, p, np.zeros(3), np.zeros(3), math.inf
                    state, command = np.zeros(6), np.zeros(6)
                cycle.goal_R, cycle.goal_p, cycle.goal_v, cycle.goal_w = goal_R, goal_p, goal_v, goal_w
                cycle.target_age, cycle.state = age, state
                if k == 0:
                    for hook in self.hooks:
                        getattr(hook, "reset", lambda *_: None)(robot, cycle)
                try:
                    for hook in self.hooks:
                        command = hook(cycle, command)
                except SafetyStop:
                    # the cycle that tripped a hook is part of the record (with no command sent)
                    self._record(rows[k], cycle, np.zeros(6))
                    k += 1
                    raise
                cycle.command = command
                if (self.close_gripper and not cycle.gripper_closed and estimator.ready
                        and state[0] ** 2 + state[1] ** 2 + state[2] ** 2 < pos_tol**2
                        and state[3] ** 2 + state[4] ** 2 + state[5] ** 2 < rot_tol**2):
                    robot.gripper_close()
                    cycle.gripper_closed = True
                    self._event(trace, "gripper_close", cycle)
                self._record(rows[k], cycle, command)
                k += 1
                if stop is not None and stop(cycle):
                    trace.outcome = "stopped"
                    break
                if t >= t_end:
                    trace.outcome = "time_limit"
                    break
                robot.speed_l(command, acceleration)
                robot.wait_period()
                status = robot.safety_status()
                if status is not SafetyStatus.NORMAL:
                    trace.outcome = status.value
                    break
        except SafetyStop as exc:
            trace.outcome = f"safety_stop: {exc}"
        finally:
            trace.data = rows[:k]
            trace.target_jumps = estimator.jumps
            # Every exit path commands a stop first, whatever the arm's state: asking a dead backend
            # for its safety status first could raise and skip the stop.
            try:
                robot.stop()
            except Exception as exc:  # a faulted or stopped arm may refuse; the run's own error wins
                trace.outcome = f"{trace.outcome}; stop refused: {type(exc).__name__}: {exc}".lstrip("; ")
        return trace

    def _record(self, row: np.ndarray, cycle: Cycle, command: np.ndarray) -> None:
        row[0] = cycle.t
        row[_Q], row[_QD], row[_POSE], row[_SPEED] = cycle.q, cycle.qd, cycle.pose, cycle.tcp_speed
        row[_GOAL.start:_GOAL.start + 3] = cycle.goal_p
        if cycle.goal_R is not self._last_goal_R:  # the goal's rotation vector only when it changed
            self._last_goal_R, self._goal_rotvec = cycle.goal_R, rotations.matrix_to_rotvec(cycle.goal_R)
        row[_GOAL.start + 3:_GOAL.stop] = self._goal_rotvec
        row[_CMD] = command

    def _event(self, trace: Trace, name: str, cycle: Cycle) -> None:
        trace.events[name] = cycle.t
        if self.on_event is not None:
            self.on_event(name, cycle)
