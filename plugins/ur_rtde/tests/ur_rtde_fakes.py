"""Stand-ins for the tests: a recording ur_rtde (the two interface classes) behind a kinematic arm, faulty
target streams, and the envelope checks every run must pass. The kinematic Robot with faults is
dsbench.testing.KinematicArm."""

from __future__ import annotations

import math
import time
import types

import numpy as np

from dsbench.pose import PosePolicy
from dsbench.robot import rotations
from dsbench.testing import KinematicArm, LinearPolicy

START = np.array([-0.45, -0.10, 0.30, 2.2214, 2.2214, 0.0])  # inside SIM_WORKSPACE, tool down
GOAL = np.array([-0.55, -0.15, 0.22, 2.0, 2.3, 0.2])


def policy(gain: float = 2.0) -> PosePolicy:
    return PosePolicy(LinearPolicy(-gain * np.eye(6)))


# -- ur_rtde ----------------------------------------------------------------------------------------
class FakeController:
    """The controller behind the two interfaces; its arm is a KinematicArm (follows speedL with its acceleration)."""

    def __init__(self, pose=START, period=0.002):
        self.calls: list[tuple] = []
        self.arm = KinematicArm(pose, period=period)
        self.arm.connect()
        self.t = 100.0  # controller clock, not from 0
        self.period = period
        self.safety_mode = 1
        self.robot_mode = 7
        self.program_running = True
        self.fail = {}  # method name -> exception to raise
        self.on_wait = None  # callable(controller) after each waitPeriod
        self.waits = 0
        self.free_running = False
        self.t0 = time.perf_counter()

    def record(self, name, *args):
        self.calls.append((name, *args))
        if name in self.fail:
            raise self.fail[name]

    @property
    def pose(self) -> np.ndarray:
        return self.arm.tcp_pose()

    def step(self):
        self.arm.wait_period()
        self.t += self.period
        self.waits += 1
        if self.on_wait is not None:
            self.on_wait(self)


def fake_rtde(controller: FakeController):
    """Modules (rtde_control, rtde_receive) whose classes record every call into controller.calls."""
    c = controller

    class RTDEControlInterface:
        def __init__(self, host, frequency=-1.0):
            c.record("RTDEControlInterface", host, frequency)

        def setWatchdog(self, f):
            c.record("setWatchdog", f)
            return True

        def kickWatchdog(self):
            c.record("kickWatchdog")
            return True

        def initPeriod(self):
            c.record("initPeriod")
            return c.t

        def waitPeriod(self, t_start):
            c.record("waitPeriod", t_start)
            c.step()

        def speedL(self, xd, acceleration=0.25, time=0.0):
            c.record("speedL", list(xd), acceleration, time)
            c.arm.speed_l(xd, acceleration)
            return True

        def servoL(self, pose, speed, acceleration, time, lookahead, gain):
            c.record("servoL", list(pose), speed, acceleration, time, lookahead, gain)
            return True

        def speedStop(self, a=10.0):
            c.record("speedStop", a)
            c.arm.speed_l(np.zeros(6), c.arm.acc)
            return True

        def servoStop(self, a=10.0):
            c.record("servoStop", a)
            return True

        def stopScript(self):
            c.record("stopScript")

        def disconnect(self):
            c.record("control.disconnect")

        def isProgramRunning(self):
            return c.program_running

        def teachMode(self):
            c.record("teachMode")
            return True

        def endTeachMode(self):
            c.record("endTeachMode")
            return True

    class RTDEReceiveInterface:
        def __init__(self, host, frequency=-1.0):
            c.record("RTDEReceiveInterface", host, frequency)
            self.recording = None

        def getTimestamp(self):
            if c.free_running:  # the controller's clock runs whether or not anyone waits on it
                return c.t + time.perf_counter() - c.t0
            return c.t

        def getActualTCPPose(self):
            c.record("getActualTCPPose")
            return c.pose.tolist()

        def getActualTCPSpeed(self):
            return c.arm.tcp_speed().tolist()

        def getActualQ(self):
            return [0.0] * 6

        def getActualQd(self):
            return [0.0] * 6

        def getSafetyMode(self):
            return c.safety_mode

        def getRobotMode(self):
            return c.robot_mode

        def isProtectiveStopped(self):
            return c.safety_mode == 3

        def isEmergencyStopped(self):
            return c.safety_mode in (6, 7)

        def startFileRecording(self, filename, variables=()):
            c.record("startFileRecording", filename, list(variables))
            self.recording = filename
            return True

        def stopFileRecording(self):
            c.record("stopFileRecording")
            if self.recording is not None:  # what ur_rtde's recorder writes: a header, then one row per sample
                cols = ["timestamp"] + [f"actual_q_{i}" for i in range(6)] + [f"actual_TCP_pose_{i}" for i in range(6)]
                rows = [",".join(cols)]
                for k in range(50):
                    p = START + np.array([0.002 * k, 0, 0, 0, 0, 0])
                    rows.append(",".join(f"{v:.6f}" for v in [c.t + 0.002 * k, *np.zeros(6), *p]))
                with open(self.recording, "w") as f:
                    f.write("\n".join(rows) + "\n")
                self.recording = None

        def disconnect(self):
            c.record("receive.disconnect")

    control = types.SimpleNamespace(RTDEControlInterface=RTDEControlInterface)
    receive = types.SimpleNamespace(RTDEReceiveInterface=RTDEReceiveInterface)
    return control, receive


class Faulty:
    """A target source with one fault from stamp ``at`` on (stamps on the robot clock).

    kinds: dropout (no new samples for ``length`` s), freeze (the last sample repeated, stamp unchanged),
    spike (one sample displaced by ``size`` m), nan (one NaN sample), outside (the target leaves the box
    and stays there), none.
    """

    def __init__(self, source, kind="none", at=0.1, length=0.2, size=0.1):
        self.source, self.kind, self.at, self.length, self.size = source, kind, at, length, size
        self._seen = self._latest = None
        self._once = False

    def poll(self, t):
        got = self.source.poll(t)
        if got is None or got is self._seen:
            return self._latest
        self._seen = got
        stamp, m = got[0], np.array(got[1], dtype=float)
        window = self.at <= stamp < self.at + self.length
        if self.kind in ("dropout", "freeze") and window:
            return self._latest
        if self.kind in ("spike", "nan") and stamp >= self.at and not self._once:
            self._once = True
            if self.kind == "spike":
                m[:3, 3] += np.array([self.size, -self.size, 0.5 * self.size])
            else:
                m[1, 3] = math.nan
        if self.kind == "outside" and stamp >= self.at:
            m[2, 3] = 0.9
        self._latest = (stamp, m)
        return self._latest


def stream(pose, rate=100.0):
    from dsbench.ur5e.scenes import PoseStream

    m = rotations.pose_to_matrix(np.asarray(pose, dtype=float))
    return PoseStream(lambda t: m, rate_hz=rate)


def check_envelope(report, log_rows, arm_calls, env, period):
    """Zero workspace / speed / acceleration violations in a run's log and in the twists the arm received."""
    lo, hi = np.asarray(env.workspace.lo), np.asarray(env.workspace.hi)
    p = log_rows[:, 13:16]
    p = p[np.all(np.isfinite(p), axis=1)]  # an injected NaN reading is no position
    assert np.all(p >= lo) and np.all(p <= hi), "TCP left the workspace box"
    sent = np.array([c[2] for c in arm_calls if c[0] == "speed_l"]).reshape(-1, 6)
    assert np.all(np.linalg.norm(sent[:, :3], axis=1) <= env.speed * (1 + 1e-9))
    assert np.all(np.linalg.norm(sent[:, 3:], axis=1) <= env.angular_speed * (1 + 1e-9))
    if len(sent) > 1:
        d = np.diff(sent, axis=0)
        assert np.all(np.linalg.norm(d[:, :3], axis=1) <= env.acceleration * period * (1 + 1e-6) + 1e-12)
        assert np.all(np.linalg.norm(d[:, 3:], axis=1) <= env.angular_acceleration * period * (1 + 1e-6) + 1e-12)
    return sent


def record_sim_commands(robot, period=0.002):
    """Record the UR5eSim's speed_l / stop calls as KinematicArm does (its stop is a speed_l(0): kept apart)."""
    calls = []
    speed_l = robot.speed_l

    def record_speed_l(xd, acceleration=0.5):
        calls.append(("speed_l", round(robot.time() / period), np.array(xd)))
        speed_l(xd, acceleration)

    def record_stop(acceleration=2.0):
        calls.append(("stop", round(robot.time() / period)))
        speed_l(np.zeros(6), acceleration)

    robot.speed_l, robot.stop = record_speed_l, record_stop
    return calls
