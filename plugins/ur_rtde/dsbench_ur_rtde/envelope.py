"""The safety envelope: what every command passes through, every cycle, before it leaves.

The control loop (:class:`dsbench.control.ControlLoop`) runs with ``hooks=envelope.hooks(...)``
instead of its defaults, in this order (each is a ``hook(cycle, command) -> command``):

1. :class:`StateGuard` - the measured state: NaN/inf (stop), TCP outside the workspace box
   (stop), TCP faster than 1.5x the limit (stop: the arm is not doing what it is told), safety
   mode not normal (stop).
2. :class:`TargetGuardHook` - the target's health (:class:`TargetHealth`, fed by
   :class:`dsbench_ur_rtde.targets.GuardedTarget`, which rejects NaN, outlier jumps, targets
   outside the box and malformed packets before the goal estimator sees them): no fresh accepted
   sample for ``stale_timeout`` s, or a rejection not yet followed by ``resume_samples`` good
   ones, commands zero: decelerate and hold.
3. :class:`CommandGuard` - a non-finite command from the policy (stop), then the TCP speed limit
   (linear and angular norms scaled down, direction kept).
4. :class:`WorkspaceBrake` - the velocity component towards each face of the box is capped at
   ``sqrt(2 a_b d)``, d the distance to the box shrunk by ``margin``, a_b half the acceleration
   limit: the TCP can always brake before the face with the acceleration it is allowed.
5. :class:`RateLimit` - the command moves at most ``acceleration * period`` per cycle from the
   previous one (starting from the measured twist), so holds and clips decelerate smoothly.
6. :class:`dsbench.control.KinematicGuard` (from :func:`dsbench.ur5e.model.kinematic_guard`, with
   the envelope's ``tcp_offset``) - the measured joints, extrapolated 0.2 s: a joint within
   0.2 rad of its end of travel, or the arm heading deeper into a singularity (stop).

"Stop" raises :class:`dsbench.control.SafetyStop`: the loop sends no further command and calls
``robot.stop()`` in the same cycle. :class:`GuardedRobot` wraps the backend the loop talks to:
it re-checks every outgoing twist against the limits (a last line, never expected to fire),
counts control-period overruns (compute time between the end of one period and the next
command beyond the budget; ``max_overruns`` in a row stop the run), and in a dry run computes
and logs commands without sending them.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from dsbench.control.safety import SafetyHook, SafetyStop
from dsbench.errors import DsbenchError
from dsbench.robot.base import Robot, SafetyStatus
from dsbench.ur5e.model import DEFAULT_TCP_OFFSET, kinematic_guard

#: the box of the PyBullet scenes (their goals and documented starts with 10 cm to spare), base frame, m
SIM_WORKSPACE = ((-1.00, -0.60, -0.10), (-0.20, 0.20, 0.65))


@dataclass(frozen=True)
class Box:
    lo: tuple
    hi: tuple

    def __post_init__(self):
        lo, hi = np.asarray(self.lo, dtype=float), np.asarray(self.hi, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) \
                or not np.all(hi > lo):
            raise DsbenchError(f"the workspace box needs 3 finite lower bounds below 3 upper bounds, got {self.lo}, "
                               f"{self.hi}")

    @classmethod
    def parse(cls, text: str) -> "Box":
        """'xmin,xmax,ymin,ymax,zmin,zmax' in m, base frame."""
        try:
            v = [float(s) for s in text.split(",")]
        except ValueError:
            v = []
        if len(v) != 6:
            raise DsbenchError(f"--workspace {text!r} must be six numbers xmin,xmax,ymin,ymax,zmin,zmax (m)")
        return cls((v[0], v[2], v[4]), (v[1], v[3], v[5]))

    def contains(self, p, margin: float = 0.0) -> bool:
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= np.asarray(self.lo) + margin) and np.all(p <= np.asarray(self.hi) - margin))

    def text(self) -> str:
        return " x ".join(f"[{a:.3f}, {b:.3f}]" for a, b in zip(self.lo, self.hi)) + " m"


@dataclass(frozen=True)
class Envelope:
    """Limits of a run; the defaults are deliberately slow (a UR5e allows 1 m/s at the tool)."""

    workspace: Box = field(default_factory=lambda: Box(*SIM_WORKSPACE))
    speed: float = 0.25  # m/s, TCP
    angular_speed: float = 0.5  # rad/s
    acceleration: float = 0.5  # m/s^2, of the command
    angular_acceleration: float = 1.0  # rad/s^2
    margin: float = 0.01  # m: the brake aims at the box shrunk by this much
    stale_timeout: float = 0.1  # s without an accepted target sample: hold
    resume_samples: int = 3  # good samples after a rejection before the hold ends
    max_jump: float = 0.03  # m between consecutive accepted target samples; beyond: outlier
    max_jump_rotation: float = math.radians(10.0)
    confirm_samples: int = 5  # consecutive consistent outliers = the target really moved
    overspeed: float = 1.5  # measured TCP speed beyond this times the limit: stop
    cycle_budget: float | None = None  # s of compute per cycle (None: the robot's period)
    max_overruns: int = 5  # consecutive overruns that stop the run (0: count only)
    stop_acceleration: float = 2.0  # m/s^2 of the final speedStop
    tcp_offset: float = DEFAULT_TCP_OFFSET  # m from the flange along tool z: the TCP set on the controller

    def __post_init__(self):
        positive = ("speed", "angular_speed", "acceleration", "angular_acceleration", "stale_timeout", "max_jump",
                    "max_jump_rotation", "overspeed", "stop_acceleration")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise DsbenchError(f"envelope {name} must be a positive number, got {value!r}")
        if not (isinstance(self.tcp_offset, (int, float)) and math.isfinite(self.tcp_offset) and self.tcp_offset >= 0):
            raise DsbenchError(f"envelope tcp_offset must be a finite distance >= 0 (m), got {self.tcp_offset!r}")
        if self.margin < 0 or self.resume_samples < 1 or self.confirm_samples < 2 or self.max_overruns < 0:
            raise DsbenchError("envelope margin >= 0, resume_samples >= 1, confirm_samples >= 2 and max_overruns >= 0")

    def hooks(self, period: float, health: "TargetHealth", events: "EventSink") -> list:
        return [StateGuard(self, events), TargetGuardHook(health, events), CommandGuard(self, events),
                WorkspaceBrake(self), RateLimit(self, period), kinematic_guard(self.tcp_offset)]


class EventSink:
    """Safety events of a run: (robot time, name, detail); a run log subscribes to them."""

    def __init__(self):
        self.events: list[tuple[float, str, str]] = []
        self.listeners = []

    def __call__(self, t: float, name: str, detail: str = "") -> None:
        self.events.append((float(t), name, detail))
        for fn in self.listeners:
            fn(name)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for _, name, _ in self.events:
            out[name] = out.get(name, 0) + 1
        return out


# -- the hooks -------------------------------------------------------------------------------------
class StateGuard(SafetyHook):
    def __init__(self, env: Envelope, events: EventSink):
        self.env = env
        self.events = events
        self.robot = None

    def reset(self, robot, cycle) -> None:
        self.robot = robot

    def _stop(self, cycle, name, detail):
        self.events(cycle.t, name, detail)
        raise SafetyStop(f"{name}: {detail}")

    def __call__(self, cycle, command):
        if not (np.all(np.isfinite(cycle.pose)) and np.all(np.isfinite(cycle.tcp_speed))
                and np.all(np.isfinite(cycle.q)) and np.all(np.isfinite(cycle.qd))):
            self._stop(cycle, "nan_state", "the robot reported a non-finite pose, speed or joint state")
        if not self.env.workspace.contains(cycle.pose[:3]):
            self._stop(cycle, "workspace", f"TCP at {np.round(cycle.pose[:3], 4).tolist()} m is outside the box "
                                           f"{self.env.workspace.text()}")
        v = cycle.tcp_speed
        lin, ang = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2), math.sqrt(v[3] ** 2 + v[4] ** 2 + v[5] ** 2)
        if lin > self.env.overspeed * self.env.speed or ang > self.env.overspeed * self.env.angular_speed:
            self._stop(cycle, "overspeed", f"measured TCP speed {lin:.3f} m/s, {ang:.3f} rad/s beyond "
                                           f"{self.env.overspeed}x the limits")
        if self.robot is not None:
            status = self.robot.safety_status()
            if status is not SafetyStatus.NORMAL:
                self._stop(cycle, "safety_mode", f"the robot reports {status.value}")
        return command


class TargetHealth:
    """Whether the target stream may drive the arm now: fresh, accepted samples since the last rejection."""

    def __init__(self, env: Envelope):
        self.env = env
        self.last_accept = -math.inf
        self.good_streak = 0
        self.ever = False
        self.reason = "no target sample yet"
        self.rejected = 0

    def accept(self, t: float) -> None:
        self.last_accept = float(t)
        self.good_streak += 1
        self.ever = True

    def reject(self, t: float, reason: str) -> None:
        self.good_streak = 0
        self.rejected += 1
        self.reason = reason

    def fault(self, t: float) -> str | None:
        """None when healthy, else why not."""
        if not self.ever:
            return "no target sample yet"
        if t - self.last_accept > self.env.stale_timeout:
            return f"stale target: no accepted sample for {t - self.last_accept:.3f} s"
        if self.good_streak < self.env.resume_samples:
            return self.reason
        return None


class TargetGuardHook(SafetyHook):
    """Zero command (decelerate and hold) while the target is unhealthy; events on entering and leaving."""

    def __init__(self, health: TargetHealth, events: EventSink):
        self.health = health
        self.events = events
        self.holding = False

    def __call__(self, cycle, command):
        why = self.health.fault(cycle.t)
        if why is None:
            if self.holding:
                self.holding = False
                self.events(cycle.t, "resume", "target healthy again")
            return command
        if not self.holding:
            self.holding = True
            self.events(cycle.t, "hold", why)
        command[:] = 0.0
        return command


def _norm3(v, start: int) -> float:
    return math.sqrt(v[start] ** 2 + v[start + 1] ** 2 + v[start + 2] ** 2)


class CommandGuard(SafetyHook):
    def __init__(self, env: Envelope, events: EventSink):
        self.env = env
        self.events = events

    def __call__(self, cycle, command):
        if not np.all(np.isfinite(command)):
            self.events(cycle.t, "nan_command", "the policy returned a non-finite twist")
            raise SafetyStop("nan_command: the policy returned a non-finite twist")
        for start, limit in ((0, self.env.speed), (3, self.env.angular_speed)):
            n = _norm3(command, start)
            if n > limit:
                command[start:start + 3] *= limit / n
        return command


class WorkspaceBrake(SafetyHook):
    def __init__(self, env: Envelope):
        self.lo = np.asarray(env.workspace.lo, dtype=float) + env.margin
        self.hi = np.asarray(env.workspace.hi, dtype=float) - env.margin
        self.two_a = env.acceleration  # 2 * (acceleration / 2)

    def __call__(self, cycle, command):
        p = cycle.pose
        for i in range(3):
            v = command[i]
            if v > 0:
                cap = math.sqrt(self.two_a * max(self.hi[i] - p[i], 0.0))
                if v > cap:
                    command[i] = cap
            elif v < 0:
                cap = math.sqrt(self.two_a * max(p[i] - self.lo[i], 0.0))
                if -v > cap:
                    command[i] = -cap
        return command


class RateLimit(SafetyHook):
    """Acceleration limit on the command (linear and angular parts separately), from the measured twist."""

    def __init__(self, env: Envelope, period: float):
        self.steps = (env.acceleration * period, env.angular_acceleration * period)
        self.previous = np.zeros(6)

    def reset(self, robot, cycle) -> None:
        measured = np.array(cycle.tcp_speed, dtype=float)
        self.previous = measured if np.all(np.isfinite(measured)) else np.zeros(6)

    def __call__(self, cycle, command):
        out = self.previous.copy()
        for start, step in zip((0, 3), self.steps):
            delta = command[start:start + 3] - out[start:start + 3]
            n = math.sqrt(float(delta @ delta))
            out[start:start + 3] += delta if n <= step else delta * (step / n)
        self.previous = out
        return out.copy()


# -- the robot the loop talks to -------------------------------------------------------------------
class GuardedRobot(Robot):
    """A Robot proxy: checks each outgoing twist, counts overruns, and in a dry run sends nothing."""

    def __init__(self, robot: Robot, env: Envelope, events: EventSink, *, dry_run: bool = False,
                 clock=_time.perf_counter):
        self.robot = robot
        self.env = env
        self.events = events
        self.dry_run = bool(dry_run)
        self.period = robot.period
        self.budget = env.cycle_budget if env.cycle_budget is not None else robot.period
        self.clock = clock
        self.previous = None
        self.cycle_start = None
        self.compute: list[float] = []
        self.overruns = 0
        self.overrun_streak = 0
        self.sent = 0
        self.on_sent = None  # callable(command) for the run log
        self._steps = (env.acceleration * robot.period, env.angular_acceleration * robot.period)

    # lifecycle and state: passed through
    @property
    def connected(self) -> bool:
        return self.robot.connected

    def connect(self) -> None:
        self.robot.connect()

    def disconnect(self) -> None:
        self.robot.disconnect()

    def time(self) -> float:
        return self.robot.time()

    def tcp_pose(self):
        if self.cycle_start is None:
            self.cycle_start = self.clock()
        return self.robot.tcp_pose()

    def tcp_speed(self):
        return self.robot.tcp_speed()

    def joint_positions(self):
        return self.robot.joint_positions()

    def joint_velocities(self):
        return self.robot.joint_velocities()

    def safety_status(self):
        return self.robot.safety_status()

    def unlock_protective_stop(self) -> None:
        self.robot.unlock_protective_stop()

    def check_ready(self) -> None:
        """The backend's own start checks (robot mode, safety mode, control script), where it has them."""
        check = getattr(self.robot, "check_ready", None)
        if check is not None:
            check()

    def gripper_open(self) -> None:
        if not self.dry_run:
            self.robot.gripper_open()

    def gripper_close(self) -> None:
        if not self.dry_run:
            self.robot.gripper_close()

    def servo_l(self, pose, *, lookahead_time: float = 0.1) -> None:
        raise DsbenchError("the guarded runner commands twists (speedL) only")

    def speed_l(self, xd, acceleration: float = 0.5) -> None:
        xd = np.asarray(xd, dtype=float)
        t = self.robot.time()
        if self.cycle_start is not None:
            spent = self.clock() - self.cycle_start
            self.compute.append(spent)
            if spent > self.budget:
                self.overruns += 1
                self.overrun_streak += 1
                self.events(t, "overrun", f"cycle compute {spent * 1e3:.2f} ms > budget {self.budget * 1e3:.2f} ms")
                if self.env.max_overruns and self.overrun_streak >= self.env.max_overruns:
                    detail = f"{self.overrun_streak} control periods in a row over budget"
                    self.events(t, "overrun_stop", detail)
                    raise SafetyStop(f"overrun: {detail}")
            else:
                self.overrun_streak = 0
        bad = self._violation(xd)
        if bad:
            self.events(t, "envelope", bad)
            raise SafetyStop(f"envelope: {bad}")
        self.previous = xd.copy()
        if self.on_sent is not None:
            self.on_sent(xd)
        if not self.dry_run:
            self.robot.speed_l(xd, acceleration)
            self.sent += 1

    def _violation(self, xd) -> str | None:
        env = self.env
        if xd.shape != (6,) or not np.all(np.isfinite(xd)):
            return f"non-finite twist {xd}"
        if _norm3(xd, 0) > env.speed * (1 + 1e-9) or _norm3(xd, 3) > env.angular_speed * (1 + 1e-9):
            return f"twist {np.round(xd, 4).tolist()} beyond the speed limits"
        if self.previous is not None:
            d = xd - self.previous
            if _norm3(d, 0) > self._steps[0] * (1 + 1e-6) + 1e-12 or _norm3(d, 3) > self._steps[1] * (1 + 1e-6) + 1e-12:
                return "twist step beyond the acceleration limits"
        return None

    def stop(self, acceleration: float | None = None) -> None:
        self.previous = None
        self.robot.stop(self.env.stop_acceleration if acceleration is None else acceleration)

    def wait_period(self) -> None:
        self.robot.wait_period()
        self.cycle_start = self.clock()


def preflight(robot: Robot, env: Envelope) -> np.ndarray:
    """Refuse to start on a robot not in normal mode, not at rest, or with the TCP outside the box; the TCP pose."""
    check = getattr(robot, "check_ready", None)
    if check is not None:
        check()
    status = robot.safety_status()
    if status is not SafetyStatus.NORMAL:
        raise DsbenchError(f"refusing to start: the robot is in {status.value}, not normal mode")
    pose = np.asarray(robot.tcp_pose(), dtype=float)
    if not np.all(np.isfinite(pose)):
        raise DsbenchError(f"refusing to start: the robot reports a non-finite TCP pose {pose}")
    if not env.workspace.contains(pose[:3], env.margin):
        raise DsbenchError(f"refusing to start: the TCP at {np.round(pose[:3], 4).tolist()} m is outside the "
                           f"workspace box {env.workspace.text()} (less its {env.margin} m margin); jog it inside "
                           "or give --workspace")
    speed = np.asarray(robot.tcp_speed(), dtype=float)
    if not np.all(np.isfinite(speed)) or _norm3(speed, 0) > 0.01 or _norm3(speed, 3) > 0.05:
        raise DsbenchError(f"refusing to start: the arm is moving ({np.round(speed, 4).tolist()}); wait until it is "
                           "at rest")
    return pose
