"""The two UR5e satellite tasks, executed by a policy in the simulator and scored.

A run puts the arm at rest at a start (a pose in the goal frame), lets the control loop of
:mod:`dsbench.control.loop` drive it with a :class:`dsbench.pose.PosePolicy` towards the goal
pose streamed by the scene (:class:`~dsbench.ur5e.scenes.PoseStream`, 100 Hz), and ends at
success or at the time limit. Success is judged on the true goal, not on the stream:

* ``ur5e/grasp``: the TCP within 5 mm and 3° of the handle's grasp pose with the gripper
  closed (the loop closes it once within 4 mm and 2.5° of the goal it sees; the fingers are
  closed when they are at the bar, opening ≤ the bar's diameter + 1 mm). With ``perturb_at``
  the satellite is pushed from that time on (``DISPLACEMENT``: 6 cm and 10°, as the paper moves
  it at t = 1 s), continuously, over ``scenes.PUSH_DURATION`` along a minimum-jerk profile, in
  the first direction of :meth:`~dsbench.ur5e.scenes.SatellitePush.candidates` whose swept volume
  clears the arm and gripper (see :mod:`dsbench.ur5e.scenes`); closing the gripper grips the
  satellite, so a grasp made before the push stops it where it is.
* ``ur5e/docking``: the TCP (carrying the chaser) within 5 mm and 3° of its docking pose on
  the drifting target, held for 0.5 s; the target drifts and turns along
  ``TargetMotion.random`` drawn from the run's seed and start (never towards the chaser; the
  first of its ``alternatives()`` whose swept volume over the run clears the arm at the start).

Each run ends with one :data:`OUTCOMES` category and a reason (``RunResult.outcome``,
``RunResult.reason``): ``success``; ``collision`` (the arm touched something: a protective
stop); ``guard_stop`` (the kinematic guard or another safety hook stopped it, e.g. heading into
a singularity); ``joint_limit`` (a joint at its end of travel or speed limit, by the guard or the
controller); ``timeout`` (the time limit, not at the goal); ``error`` (anything else the loop
reported, e.g. an emergency stop).

Starts (``starts(task)``, goal frame, the paper's start sweep): eight at 45° steps of azimuth
on a ring tilted 20° round an axis, alternately 0.22 and 0.28 m from the goal, each turned 20°
away from the goal orientation about an axis that changes from start to start. The ring's axis
is the task's approach axis (docking) or leans 35° from it away from the robot base (grasp,
where the base's side is out of reach). The starts lie near the demonstrations' range
(0.22-0.34 m, within 35° of the approach, 8-25° turned).

The benchmark sweep (:func:`sweep`, what the evaluators report) runs every start under two
conditions per task: grasp ``clean`` and ``perturbed`` (displacement at t = 1 s); docking
``clean`` and ``noisy`` (stream noise 1 mm and 0.6° per axis, 20% of the samples dropped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dsbench.control.loop import ControlLoop, Limits, Trace
from dsbench.control.target import GoalStream
from dsbench.robot import rotations
from dsbench.ur5e import model
from dsbench.ur5e.demonstrator import local_transform
from dsbench.ur5e.scenes import (CHASER, HANDLE_RADIUS, TARGET, DockingScene, GraspScene, PoseStream, SatellitePush,
                                 TargetMotion, docked, handle_grasp, set_body_pose, sweep_clears)
from dsbench.ur5e.sim import HOME_Q, UR5eSim

TASKS = ("ur5e/grasp", "ur5e/docking")
SUCCESS_POSITION = 0.005  # m
SUCCESS_ROTATION = math.radians(3.0)
DOCKING_HOLD = 0.5  # s within the success tolerances
GRASP_TOLERANCE = (0.004, math.radians(2.5))  # the loop closes the gripper inside these
GRIPPER_CLOSED = 2 * HANDLE_RADIUS + 0.001  # m between the fingers: they are at the bar
TIME_LIMIT = 15.0  # s of simulated time per run
#: the grasp task's displacement of the satellite: shift (base frame, m) and turn about the vertical
#: through its centre; the push may be mirrored or turned to keep clear of the arm (scenes.SatellitePush)
DISPLACEMENT = (np.array([0.05, -0.03, 0.0]), math.radians(10.0))
PERTURB_AT = 1.0  # s, the paper's displacement time (the push starts then)
#: what ended a run (RunResult.outcome)
OUTCOMES = ("success", "collision", "guard_stop", "joint_limit", "timeout", "error")
#: a measured speed above its limit by more than this fraction is a violation (the arm's
#: velocity loop overshoots a commanded step by a little)
LIMIT_TOLERANCE = 0.02
#: rotation noise of a stream per unit of position noise: the same fraction of the success tolerance
NOISE_ROT_PER_POS = SUCCESS_ROTATION / SUCCESS_POSITION  # rad per m

START_TILT = math.radians(20.0)
START_DISTANCES = (0.22, 0.28)  # m, alternating
START_TURN = math.radians(20.0)
#: the ring's axis leans this far from the approach axis away from the robot base: on the grasp
#: task, starts on the base's side of the handle would put the wrist over the base (out of reach)
START_LEAN = {"ur5e/grasp": math.radians(35.0), "ur5e/docking": 0.0}


@dataclass(frozen=True)
class Condition:
    name: str
    perturb_at: float | None = None
    noise: float = 0.0  # m, position noise std of the stream (orientation: NOISE_ROT_PER_POS times this)
    dropout: float = 0.0


CONDITIONS = {
    "ur5e/grasp": (Condition("clean"), Condition("perturbed", perturb_at=PERTURB_AT)),
    "ur5e/docking": (Condition("clean"), Condition("noisy", noise=0.001, dropout=0.2)),
}


#: the goal pose of each task at t = 0 (base frame)
GOALS = {"ur5e/grasp": GraspScene.SATELLITE_POSE @ handle_grasp(TARGET),
         "ur5e/docking": DockingScene.TARGET_POSE @ docked(TARGET, CHASER) @ handle_grasp(CHASER)}


def approach(task: str) -> np.ndarray:
    return {"ur5e/grasp": GraspScene.approach, "ur5e/docking": DockingScene.approach}[task]


def _start_frame(task: str) -> tuple[np.ndarray, np.ndarray]:
    """(the start ring's axis, the unit vector across it pointing away from the robot base), goal frame."""
    a = approach(task) / np.linalg.norm(approach(task))
    goal = GOALS[task]
    base = np.linalg.inv(goal) @ np.array([0.0, 0.0, model.DH_D[0], 1.0])  # the shoulder, in the goal frame
    away = a * (base[:3] @ a) - base[:3]
    away /= np.linalg.norm(away)
    axis = rotations.rotvec_to_matrix(np.cross(a, away) * START_LEAN[task]) @ a
    return axis, away


def start_axis(task: str) -> np.ndarray:
    """The axis the documented starts lie round (goal frame); the scripted demonstrations start
    round it too, so that the starts lie in the demonstrated region."""
    return _start_frame(task)[0]


def starts(task: str) -> np.ndarray:
    """The eight documented starts (8, 6) of a task: [position (m), rotation vector (rad)] in the goal frame."""
    axis, away = _start_frame(task)
    u = away - axis * (away @ axis)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    out = np.empty((8, 6))
    for i in range(8):
        phi = i * math.pi / 4
        side = math.cos(phi) * u + math.sin(phi) * w
        out[i, :3] = START_DISTANCES[i % 2] * (math.cos(START_TILT) * axis + math.sin(START_TILT) * side)
        # turned about an axis that sweeps from the ring's axis to the ring's tangent, alternating in sign
        mix = math.pi / 2 * (i % 4) / 3.0
        turn = math.cos(mix) * axis + math.sin(mix) * np.cross(axis, side)
        out[i, 3:] = START_TURN * (1 if i % 2 == 0 else -1) * turn
    return out


@dataclass
class RunResult:
    task: str
    start: int  # index into starts(task), or -1 for a given state
    condition: str
    success: bool
    time_to_success: float  # s from the start (NaN on failure); docking: when the held interval began
    final_position_error: float  # m, at the end of the run, against the true goal
    final_rotation_error: float  # rad
    path_length: float  # m, of the TCP
    peak_speed: float  # m/s, measured TCP speed
    peak_acceleration: float  # m/s^2, of the measured TCP velocity over 10 ms
    joint_violations: int  # cycles beyond a joint position or speed limit (a joint-limit stop counts)
    speed_violations: int  # cycles with the TCP faster than the loop's limits
    outcome: str  # one of OUTCOMES
    trace: Trace = field(repr=False)
    reason: str = ""  # why it ended, in words (the loop's own account: trace.outcome)
    perturbation: str = ""  # grasp: how the satellite was moved (or withheld); docking: the drift used

    def as_dict(self) -> dict:
        """The run without its trace, as JSON values (NaN as None): ``dsbench sim --json`` and the
        results rows' ``runs`` column."""
        import dataclasses

        def plain(v):
            v = v.item() if isinstance(v, np.generic) else v
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "trace"}

    def line(self) -> str:
        tts = f"{self.time_to_success:.2f} s" if self.success else "–"
        why = self.outcome if self.outcome == "success" else f"{self.outcome}: {self.reason}"
        return (f"{self.task} start {self.start} {self.condition}: {'success' if self.success else 'FAIL'} "
                f"({why}) in {tts}, final {self.final_position_error * 1e3:.2f} mm "
                f"{math.degrees(self.final_rotation_error):.2f}°, path {self.path_length:.3f} m, "
                f"peak {self.peak_speed:.3f} m/s {self.peak_acceleration:.2f} m/s², "
                f"violations joint {self.joint_violations} speed {self.speed_violations}")


def classify(trace_outcome: str, success: bool, at_joint_limit: bool = False, contact: str = "") -> tuple[str, str]:
    """(one of OUTCOMES, reason) for a run that ended with the loop's ``trace_outcome``; ``at_joint_limit``:
    a protective stop came from a joint about to pass its limit, not from a contact; ``contact``: what the
    sim says touched what (``UR5eSim.stop_reason``: "finger_left touched satellite/handle_post: 0.4 mm deep")."""
    text = trace_outcome or "unknown"
    if success:
        return "success", text
    if text.startswith("safety_stop: joint") or (text.startswith("protective_stop") and at_joint_limit):
        return "joint_limit", (text.split(": ", 1)[1] if text.startswith("safety_stop") else
                               "a joint about to pass its limit (controller's protective stop)")
    if text.startswith("safety_stop"):
        return "guard_stop", text.split(": ", 1)[1] if ": " in text else text
    if text.startswith("protective_stop"):
        return "collision", f"contact: {contact}" if contact else "contact: protective stop"
    if text.startswith("time_limit"):
        return "timeout", "time limit reached away from the goal"
    if text.startswith("stopped"):
        return "error", "stopped without success"
    return "error", text


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    cos = (float(np.sum(Ra * Rb)) - 1.0) / 2.0  # trace(Raᵀ Rb)
    return math.acos(min(1.0, max(-1.0, cos)))


class _Setup:
    """The scene of one run: the true goal(t), the goal stream, and what closing the gripper does."""

    def __init__(self, task: str, robot: UR5eSim, condition: Condition, rng_seed, time_limit: float = TIME_LIMIT):
        rng = np.random.default_rng(rng_seed)
        self.robot = robot
        self.grasp_time = None
        self.time_limit = float(time_limit)
        self.perturbation = ""
        self.push = None
        self.events: dict = {}  # added to the trace's events
        if task == "ur5e/grasp":
            self.scene = GraspScene(robot)
            self.offset = handle_grasp(TARGET)
            self._base = GraspScene.SATELLITE_POSE
            self._perturb_at = condition.perturb_at
            self._checked = False
            self.body_pose = self._satellite_pose
            if self._perturb_at is not None:
                robot.add_step_callback(self._push_step)
        else:
            self.scene = DockingScene(robot, TargetMotion.random(DockingScene.TARGET_POSE, rng))
            self.offset = docked(TARGET, CHASER) @ handle_grasp(CHASER)
            self.body_pose = self.scene.target_pose
        noise = condition.noise
        self.stream = GoalStream(PoseStream(self.body_pose, noise_pos=noise, noise_rot=noise * NOISE_ROT_PER_POS,
                                            dropout=condition.dropout, seed=int(rng.integers(2**31))), self.offset)

    def arm_ready(self) -> None:
        """The arm stands at its start: keep the docking target's drift clear of it (scenes module rule)."""
        if isinstance(self.scene, DockingScene):
            options = self.scene.motion.alternatives()
            for k, motion in enumerate(options):
                if sweep_clears(self.robot, self.scene.target, motion.swept(self.time_limit)):
                    break
            self.scene.motion = motion
            self.perturbation = "drift as drawn" if k == 0 else f"drift alternative {k} (the drawn one swept into the arm)"

    def _satellite_pose(self, t: float) -> np.ndarray:
        return self.push.pose(t) if self.push is not None else self._base

    def _push_step(self, t: float) -> None:
        if self.push is None and not self._checked and t >= self._perturb_at:
            self._checked = True
            if self.grasp_time is not None:
                self.perturbation = "none: grasped before the push"
                return
            shift, yaw = DISPLACEMENT
            for k, (d, y) in enumerate(SatellitePush.candidates(shift, yaw)):
                push = SatellitePush(self._base, d, y, self._perturb_at)
                if sweep_clears(self.robot, self.scene.satellite, push.swept()):
                    self.push = push
                    self.perturbation = (f"pushed {np.round(d * 1e3).astype(int).tolist()} mm, "
                                         f"{math.degrees(y):+.0f}° (candidate {k})")
                    break
            else:
                self.perturbation = "withheld: every push direction would sweep into the arm"
                self.events["perturbation_withheld"] = t
                return
        if self.push is not None:
            set_body_pose(self.robot, self.scene.satellite, self.push.pose(t))

    def goal(self, t: float) -> np.ndarray:
        return self.body_pose(t) @ self.offset

    def on_event(self, name: str, cycle) -> None:
        if name == "gripper_close" and isinstance(self.scene, GraspScene):
            # The sim does not model a grip's contacts (fingers squeezing a static bar would
            # count as a collision and lock the arm): from here the satellite is no obstacle,
            # and a push in progress stops (the arm holds the satellite).
            self.grasp_time = cycle.t
            if self.push is not None:
                self.push.hold(cycle.t)
            _ignore_collisions(self.robot, self.scene.satellite)


def _ignore_collisions(robot: UR5eSim, body: int) -> None:
    import pybullet as pb

    c = robot.client
    for link in range(-1, pb.getNumJoints(robot.robot_id, physicsClientId=c)):
        for other in range(-1, pb.getNumJoints(body, physicsClientId=c)):
            pb.setCollisionFilterPair(robot.robot_id, body, link, other, 0, physicsClientId=c)


def start_joints(goal0: np.ndarray, state: np.ndarray, tcp_offset: float) -> np.ndarray:
    """Joint angles with the TCP at ``state`` (goal frame) at t = 0, on the goal's own IK branch."""
    q_goal = model.inverse_kinematics(goal0, HOME_Q, tcp_offset)
    return model.inverse_kinematics(goal0 @ local_transform(state), q_goal, tcp_offset)


def run(task: str, policy, start, *, condition: Condition = Condition("clean"), seed: int = 0, gui: bool = False,
        time_limit: float = TIME_LIMIT, limits: Limits = Limits(), record=None, log=None) -> RunResult:
    """One run of ``task`` from ``start`` (an index into :func:`starts`, or a goal-frame state (3,) or (6,))."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    if isinstance(start, (int, np.integer)):
        index, state = int(start), starts(task)[int(start)]
    else:
        index = -1
        state = np.zeros(6)
        given = np.asarray(start, dtype=float).reshape(-1)
        state[: given.size] = given
    robot = UR5eSim(gui=gui)
    with robot:
        setup = _Setup(task, robot, condition, [seed, index + 1], time_limit)
        robot.reset_joints(start_joints(setup.goal(0.0), state, robot.tcp_offset))
        setup.arm_ready()
        monitor = _Monitor(task, setup, robot)
        # the TCP limits, and a stop before a joint's end of travel or deeper into a singularity
        # (where a real arm's controller would fault): a wandering policy fails its run
        # instead of violating limits
        hooks = [*limits.hooks(robot.period), model.kinematic_guard(robot.tcp_offset)]
        loop = ControlLoop(robot, policy, setup.stream, limits=limits, close_gripper=task == "ur5e/grasp",
                           grasp_tolerance=GRASP_TOLERANCE, hooks=hooks, on_event=setup.on_event)
        trace = loop.run(time_limit, stop=monitor)
        trace.events.update(setup.events)
    if record is not None:
        trace.write_csv(record)
    result = _score(task, index, condition.name, trace, monitor, setup, limits)
    if log is not None:
        log(result.line())
    return result


class _Monitor:
    """The task's success test on the true goal, each cycle; true once the run may stop."""

    def __init__(self, task: str, setup: _Setup, robot: UR5eSim):
        self.task = task
        self.setup = setup
        self.robot = robot
        self.success_at = math.nan
        self._inside_since = None
        self.t0 = robot.time()

    def __call__(self, cycle) -> bool:
        goal = self.setup.goal(cycle.t)
        d = cycle.pose[:3] - goal[:3, 3]
        inside = (d @ d < SUCCESS_POSITION**2 and _rotation_angle(goal[:3, :3], cycle.R) < SUCCESS_ROTATION)
        if self.task == "ur5e/grasp":
            if inside and cycle.gripper_closed and self.robot.gripper_opening() <= GRIPPER_CLOSED:
                self.success_at = cycle.t - self.t0
                return True
            return False
        if not inside:
            self._inside_since = None
            return False
        if self._inside_since is None:
            self._inside_since = cycle.t
        if cycle.t - self._inside_since >= DOCKING_HOLD - 1e-9:
            self.success_at = self._inside_since - self.t0
            return True
        return False


def count_speed_violations(v: np.ndarray, w: np.ndarray, limits: Limits, outcome: str) -> int:
    """Cycles with the measured TCP speed (v, m/s) or turn rate (w, rad/s) above the loop's limits.

    The cycle that trips a protective stop on contact measures the impact, not the command: the
    run is a collision already, and the speed the contact gave the TCP is not the policy's."""
    fast = (v > limits.speed * (1 + LIMIT_TOLERANCE)) | (w > limits.angular_speed * (1 + LIMIT_TOLERANCE))
    return int(np.sum(fast[:-1] if outcome == "collision" else fast))


def _score(task, index, condition, trace: Trace, monitor: _Monitor, setup: _Setup, limits: Limits) -> RunResult:
    t = trace.t
    pose = trace.tcp_pose
    goal = setup.goal(t[-1])
    final_R = rotations.rotvec_to_matrix(pose[-1, 3:])
    speed = trace.tcp_speed
    v = np.linalg.norm(speed[:, :3], axis=1)
    w = np.linalg.norm(speed[:, 3:], axis=1)
    lag = max(1, int(round(0.01 / trace.period)))
    acc = (np.linalg.norm(speed[lag:, :3] - speed[:-lag, :3], axis=1) / (lag * trace.period)
           if len(t) > lag else np.zeros(1))
    q, qd = trace.q, trace.qd
    joint_bad = (np.any(np.abs(q) >= model.JOINT_LIMIT, axis=1)
                 | np.any(np.abs(qd) > model.JOINT_SPEED_LIMIT * (1 + LIMIT_TOLERANCE), axis=1))
    joint_violations = int(joint_bad.sum())
    at_joint_limit = bool(trace.outcome == "protective_stop"
                          and np.any(np.abs(q[-1] + qd[-1] * trace.period) > model.JOINT_LIMIT))
    joint_violations += at_joint_limit
    success = trace.outcome == "stopped" and not math.isnan(monitor.success_at)
    outcome, reason = classify(trace.outcome, success, at_joint_limit, setup.robot.stop_reason)
    speed_violations = count_speed_violations(v, w, limits, outcome)
    return RunResult(task=task, start=index, condition=condition, success=success,
                     time_to_success=monitor.success_at if success else math.nan,
                     final_position_error=float(np.linalg.norm(pose[-1, :3] - goal[:3, 3])),
                     final_rotation_error=_rotation_angle(goal[:3, :3], final_R),
                     path_length=float(np.sum(np.linalg.norm(np.diff(pose[:, :3], axis=0), axis=1))),
                     peak_speed=float(v.max()), peak_acceleration=float(acc.max()),
                     joint_violations=joint_violations, speed_violations=speed_violations, outcome=outcome,
                     trace=trace, reason=reason, perturbation=setup.perturbation)


def sweep(task: str, policy, *, seed: int = 0, starts_run=range(8), conditions=None, log=None) -> list[RunResult]:
    """The benchmark's runs of a task: every start under each of the task's conditions."""
    conditions = CONDITIONS[task] if conditions is None else conditions
    return [run(task, policy, i, condition=c, seed=seed, log=log) for c in conditions for i in starts_run]
