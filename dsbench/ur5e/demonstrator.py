"""Demonstrators that drive the simulated UR5e to a scene's goal: scripted, and a person in the GUI.

The scripted demonstrator imitates a kinesthetic demonstration by a person: a smooth path in
the goal frame from a varied start through randomised via-points (a cubic spline through
start, a via-point, a pre-grasp point on the approach axis and the goal), timed by a
minimum-jerk profile so the speed is bell-shaped, with a slight 8-12 Hz tremor that fades out at
both ends. The arm follows it with speedL: the reference velocity plus a proportional
correction, then holds the (possibly moving) goal until it has settled there.

The path lives in the goal frame (position, and orientation as log(R_goal^T R)), so on a
moving goal the demonstration moves with the target, as a person tracking it would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from dsbench.robot import rotations
from dsbench.ur5e import model
from dsbench.ur5e.sim import HOME_Q, UR5eSim, pose_error


@dataclass(frozen=True)
class Style:
    """How the scripted demonstrator moves; the defaults made the shipped datasets."""

    duration: tuple = (1.8, 2.6)  # s, of the reference motion
    distance: tuple = (0.22, 0.34)  # m, start from goal
    cone_deg: float = 35.0  # starts lie within this angle of the task's start axis (tasks.start_axis)
    turn_deg: tuple = (8.0, 25.0)  # start orientation away from the goal's
    via_lateral: float = 0.06  # m, via-point off the straight line at most
    pre_distance: tuple = (0.03, 0.06)  # m, pre-goal point on the approach axis
    tremor_pos: float = 1.5e-4  # m, amplitude per component
    tremor_rot: float = math.radians(0.03)
    tremor_hz: tuple = (8.0, 12.0)
    gain: float = 12.0  # 1/s, correction of the tracking error
    max_correction: tuple = (0.1, 0.5)  # m/s, rad/s: how fast a large error is corrected
    acceleration: float = 10.0  # speedL acceleration bound (m/s^2, rad/s^2)
    settle_pos: float = 2e-4  # m: settled when this close ...
    settle_rot: float = math.radians(0.05)  # ... and this well aligned ...
    settle_s: float = 0.05  # ... for this long
    max_settle_s: float = 1.5
    #: a plan whose arm passes below this manipulability √det(J Jᵀ) is dropped: demonstrations stay
    #: in the dexterous workspace, twice the kinematic guard's threshold
    min_manipulability: float = 2 * model.MIN_MANIPULABILITY


def min_jerk(tau: float) -> float:
    """The minimum-jerk time law s(tau) on [0, 1]: zero speed and acceleration at both ends."""
    tau = min(max(tau, 0.0), 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def _perpendicular(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    w = rng.normal(size=3)
    w -= v * (w @ v) / (v @ v)
    return w / np.linalg.norm(w)


def _in_cone(axis: np.ndarray, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    """A unit vector uniform on the spherical cap round ``axis``."""
    cos_a = rng.uniform(math.cos(max_angle), 1.0)
    side = _perpendicular(axis, rng)
    return cos_a * axis + math.sqrt(1 - cos_a**2) * side


class Reference:
    """A planned demonstration in the goal frame: ``at(t)`` -> (position (3,), rotation vector (3,))."""

    def __init__(self, knots: np.ndarray, duration: float, tremor: list, tremor_pos: float, tremor_rot: float):
        from scipy.interpolate import CubicSpline

        chord = np.linalg.norm(np.diff(knots[:, :3], axis=0), axis=1) + 1e-9
        u = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
        self._spline = CubicSpline(u, knots, axis=0, bc_type="natural")
        self.duration = float(duration)
        self._tremor = tremor  # (frequency, phase, direction (6,))
        self._amp = np.array([tremor_pos] * 3 + [tremor_rot] * 3)

    @property
    def start(self) -> np.ndarray:
        return self._spline(0.0)

    def at(self, t: float) -> np.ndarray:
        """The goal-frame state (6,) at time t; the goal itself (zeros) after the end."""
        tau = t / self.duration
        s = min_jerk(tau)
        state = self._spline(s)
        if 0.0 < tau < 1.0:
            fade = math.sin(math.pi * tau) ** 2
            wobble = sum(d * math.sin(2 * math.pi * f * t + ph) for f, ph, d in self._tremor)
            state = state + fade * self._amp * wobble
        return state

    @classmethod
    def random(cls, approach: np.ndarray, rng: np.random.Generator, style: Style,
               start_axis: np.ndarray | None = None) -> "Reference":
        """A demonstration starting in the cone round ``start_axis`` (default: the approach axis),
        coming in along the approach axis for the last few cm."""
        approach = approach / np.linalg.norm(approach)
        cone = approach if start_axis is None else np.asarray(start_axis, dtype=float) / np.linalg.norm(start_axis)
        start = _in_cone(cone, math.radians(style.cone_deg), rng) * rng.uniform(*style.distance)
        pre = approach * rng.uniform(*style.pre_distance) + rng.normal(scale=0.003, size=3)
        via = (start + pre) / 2 + _perpendicular(start - pre, rng) * rng.uniform(0, style.via_lateral)
        turn_axis = rng.normal(size=3)
        rot_start = turn_axis / np.linalg.norm(turn_axis) * math.radians(rng.uniform(*style.turn_deg))
        rot_via = 0.5 * rot_start + rng.normal(scale=math.radians(3.0), size=3)
        rot_pre = rng.normal(scale=math.radians(0.5), size=3)
        knots = np.array([np.concatenate(k) for k in ((start, rot_start), (via, rot_via), (pre, rot_pre),
                                                       (np.zeros(3), np.zeros(3)))])
        tremor = []
        for _ in range(3):
            d = rng.normal(size=6)
            tremor.append((rng.uniform(*style.tremor_hz), rng.uniform(0, 2 * math.pi), d / np.linalg.norm(d)))
        return cls(knots, rng.uniform(*style.duration), tremor, style.tremor_pos, style.tremor_rot)


def local_transform(state: np.ndarray) -> np.ndarray:
    """Goal-frame state (position, rotation vector) as the TCP's 4x4 transform in the goal frame."""
    m = np.eye(4)
    m[:3, :3] = rotations.rotvec_to_matrix(state[3:])
    m[:3, 3] = state[:3]
    return m


def start_configuration(scene, state: np.ndarray, tcp_offset: float) -> np.ndarray:
    """Joint angles at a goal-frame state at t = 0, on the branch of the goal's own IK solution."""
    goal = scene.goal(0.0)
    q_goal = model.inverse_kinematics(goal, HOME_Q, tcp_offset)
    return model.inverse_kinematics(goal @ local_transform(state), q_goal, tcp_offset)


def track(robot: UR5eSim, desired, style: Style, on_period, current: np.ndarray | None = None) -> np.ndarray:
    """One period of following ``desired(t)`` (4x4, base frame): reference velocity plus correction.

    ``current`` is desired(now) when the caller has it (the previous call's return value).
    """
    target = desired(robot.time() + robot.period)
    if current is None:
        current = desired(robot.time())
    feedforward = pose_error(target, current) / robot.period
    correction = style.gain * pose_error(target, robot.tcp_transform())
    for part, cap in zip((slice(0, 3), slice(3, 6)), style.max_correction):
        norm = np.linalg.norm(correction[part])
        if norm > cap:
            correction[part] *= cap / norm
    robot.speed_l(feedforward + correction, style.acceleration)
    robot.wait_period()
    on_period()
    return target


def settle(robot: UR5eSim, scene, style: Style, on_period) -> bool:
    """Hold the goal until settled within the style's tolerances; False on a stop or a timeout."""
    held = 0
    end = robot.time() + style.max_settle_s
    current = None
    while robot.time() < end:
        current = track(robot, scene.goal, style, on_period, current)
        if robot.is_protective_stopped():
            return False
        err = pose_error(current, robot.tcp_transform())  # current: the goal now
        close = np.linalg.norm(err[:3]) < style.settle_pos and np.linalg.norm(err[3:]) < style.settle_rot
        held = held + 1 if close else 0
        if held * robot.period >= style.settle_s:
            return True
    return False


def scripted_demo(robot: UR5eSim, scene, reference: Reference, style: Style, on_period) -> bool:
    """Perform one planned demonstration; ``on_period()`` runs after every period (recording).

    The arm is teleported to the start at rest first. False when it stopped (a contact or a
    joint limit), left the dexterous workspace (``style.min_manipulability``) or did not settle:
    the caller plans another.
    """
    robot.reset_joints(start_configuration(scene, reference.start, robot.tcp_offset))
    on_period()

    def desired(t):
        return scene.goal(t) @ local_transform(reference.at(t))

    current = None
    while robot.time() < reference.duration:
        current = track(robot, desired, style, on_period, current)
        if robot.is_protective_stopped() or robot.manipulability() < style.min_manipulability:
            return False
    return settle(robot, scene, style, on_period)


# -- a person at the GUI ---------------------------------------------------------------------
FINISH_TIMEOUT_S = 20.0  # for the arm to close the gap left by a person at "finish"


class SliderControls:
    """Teleoperation from the PyBullet GUI: six velocity sliders (base frame) and four buttons.

    Move the TCP with the sliders, press "start" to begin recording, "finish" to end the demo
    (the arm then closes the last gap to the goal by itself, recorded, so that every demo ends at
    the goal), "discard" to drop it, "quit" to leave.
    """

    LINEAR = 0.15  # m/s at full slider
    ANGULAR = 0.5  # rad/s at full slider
    AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
    BUTTONS = ("start", "finish", "discard", "quit")

    def __init__(self, robot: UR5eSim):
        import pybullet as pb

        self._pb, self._client = pb, robot.client
        self._sliders = [pb.addUserDebugParameter(a, -1.0, 1.0, 0.0, physicsClientId=robot.client) for a in self.AXES]
        # a parameter with min > max is a button; reading it gives the number of presses so far
        self._buttons = {b: pb.addUserDebugParameter(b, 1, 0, 0, physicsClientId=robot.client) for b in self.BUTTONS}
        self._presses = {b: 0 for b in self.BUTTONS}

    def twist(self) -> np.ndarray:
        raw = np.array([self._pb.readUserDebugParameter(s, physicsClientId=self._client) for s in self._sliders])
        return raw * np.array([self.LINEAR] * 3 + [self.ANGULAR] * 3)

    def events(self) -> set:
        out = set()
        for name, button in self._buttons.items():
            count = int(self._pb.readUserDebugParameter(button, physicsClientId=self._client))
            if count > self._presses[name]:
                self._presses[name] = count
                out.add(name)
        return out


def teleop_demo(robot: UR5eSim, scene, controls, style: Style, on_start, on_period):
    """One demonstration by a person; True when finished at the goal, None when they quit.

    ``on_start()`` runs when recording begins (clears the recorder); ``on_period()`` after every
    recorded period. A protective stop drops the demo in progress and unlocks the arm.
    """
    recording = False
    while True:
        events = controls.events()
        if "quit" in events:
            return None
        if "start" in events and not recording:
            recording = True
            on_start()
            on_period()
        if "discard" in events:
            recording = False
        if "finish" in events and recording:
            if settle(robot, scene, replace(style, max_settle_s=FINISH_TIMEOUT_S), on_period):
                return True
            recording = False
        robot.speed_l(controls.twist(), 1.0)
        robot.wait_period()
        if robot.is_protective_stopped():
            robot.unlock_protective_stop()
            recording = False
        if recording:
            on_period()
