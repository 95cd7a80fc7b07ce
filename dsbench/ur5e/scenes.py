"""The two satellite scenes of the IL2S paper, built around a :class:`~dsbench.ur5e.sim.UR5eSim`.

* ``grasp``: a satellite mock-up (bus, two solar panels, a grasp handle on its top face) on a
  fixed mount; the goal is the TCP closed round the handle.
* ``docking``: the arm holds a small satellite by its handle; a second, larger one drifts and
  turns slowly along a scripted path; the goal is the held satellite's docking port mated with
  the target's, so it moves with the target. The target's pose is published like a
  motion-capture stream (100 Hz, optional Gaussian noise and dropouts).

Every pose here is a 4x4 transform in the robot base frame unless named ``*_pose`` (UR 6-vector).
The goal frame of a task is the TCP frame at the goal: the datasets express motion in it.

A fair scene (DESIGN §7). The satellites stand where the arm is dexterous: from every documented
start (``tasks.starts``), along the straight line from it to the goal, at the goal and wherever the
scripted goal motion takes it, the manipulability √det(J Jᵀ) stays at least twice the kinematic
guard's threshold (``model.MIN_MANIPULABILITY``) and every joint well inside its travel
(``tests/test_ur5e_workspace.py`` checks it). Objects move as a person would move them, never
through the arm:

* the grasp satellite is pushed (:class:`SatellitePush`): a minimum-jerk motion over
  ``PUSH_DURATION`` (0.35 s), never a jump. When the push begins, its swept volume (the satellite
  at ``SWEEP_SAMPLES`` poses along the path) is checked against every link of the arm and the
  gripper with ``SWEEP_MARGIN`` (:func:`sweep_clears`, PyBullet closest points). The rule: the
  displacement candidates are tried in a fixed order, the nominal one (d, yaw), its mirror
  (−d, −yaw), then d turned 90° about the vertical (with yaw), and its mirror; the first whose
  swept volume clears is used. If none clears (the gripper is already at the handle), the person
  does not push: the satellite stays where it is and the run's trace notes
  ``perturbation_withheld``. A contact during the push is then the policy's own failure.
* the docking target drifts (:class:`TargetMotion`) away from its docking port's side: the drift
  velocity never has a component along the target's +x (the port axis, where the chaser comes
  from; a drawn direction with one is mirrored across the plane normal to that axis). Before a
  run, the target's swept volume over the run (sampled every ``DRIFT_SAMPLE_S``) is checked
  against the arm and the chaser at the start pose; if it does not clear, the candidates of
  :meth:`TargetMotion.alternatives` are tried in order (lateral drift mirrored, spin reversed,
  both, then a straight retreat along −x without spin).
"""

from __future__ import annotations

import abc
import hashlib
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsbench.robot import rotations
from dsbench.ur5e.demonstrator import min_jerk
from dsbench.ur5e.sim import UR5eSim
from dsbench.files import atomic_write_text

HANDLE_HEIGHT = 0.05  # handle bar axis above the face it stands on (m)
HANDLE_RADIUS = 0.01
HANDLE_LENGTH = 0.10
PORT_LENGTH = 0.03  # docking port collar, each satellite
PUSH_DURATION = 0.35  # s, the grasp satellite's push (minimum-jerk)
SWEEP_MARGIN = 0.02  # m, clearance a moved object's swept volume keeps from the arm and gripper
SWEEP_SAMPLES = 9  # poses along a push at which the swept volume is checked
DRIFT_SAMPLE_S = 0.25  # s between the docking target's checked poses


@dataclass(frozen=True)
class SatelliteSpec:
    bus: float  # cube side (m)
    panel_span: float  # each panel's length away from the bus (m)
    panel_width: float
    colour: str = "0.85 0.7 0.25 1"  # gold foil


TARGET = SatelliteSpec(bus=0.24, panel_span=0.30, panel_width=0.14)
CHASER = SatelliteSpec(bus=0.14, panel_span=0.16, panel_width=0.09, colour="0.75 0.75 0.78 1")


def transform(rotvec=(0.0, 0.0, 0.0), xyz=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotations.rotvec_to_matrix(np.asarray(rotvec, dtype=float))
    m[:3, 3] = xyz
    return m


def handle_grasp(spec: SatelliteSpec) -> np.ndarray:
    """TCP pose closed round the handle, in the satellite frame: tool z into the top face, tool x along the bar."""
    return transform((math.pi, 0, 0), (0, 0, spec.bus / 2 + HANDLE_HEIGHT))


def docked(target: SatelliteSpec, chaser: SatelliteSpec) -> np.ndarray:
    """Chaser frame in the target frame when their +x ports are mated face to face."""
    return transform((0, 0, math.pi), (target.bus / 2 + chaser.bus / 2 + 2 * PORT_LENGTH, 0, 0))


def satellite_urdf(spec: SatelliteSpec) -> str:
    """A static satellite: bus at the origin, panels along +-y, handle on +z, docking port on +x."""
    def box(name, size, xyz, rgba):
        return _part(name, f'<box size="{_f(size)}"/>', xyz, (0, 0, 0), rgba)

    def cyl(name, radius, length, xyz, rpy, rgba):
        return _part(name, f'<cylinder radius="{radius!r}" length="{length!r}"/>', xyz, rpy, rgba)

    h = spec.bus / 2
    panel = "0.1 0.15 0.45 1"
    metal = "0.6 0.6 0.62 1"
    parts = [box("panel_pos", (spec.panel_width, spec.panel_span, 0.008), (0, h + 0.03 + spec.panel_span / 2, 0), panel),
             box("panel_neg", (spec.panel_width, spec.panel_span, 0.008), (0, -h - 0.03 - spec.panel_span / 2, 0), panel),
             cyl("strut_pos", 0.006, 0.03, (0, h + 0.015, 0), (math.pi / 2, 0, 0), metal),
             cyl("strut_neg", 0.006, 0.03, (0, -h - 0.015, 0), (math.pi / 2, 0, 0), metal),
             cyl("handle_bar", HANDLE_RADIUS, HANDLE_LENGTH, (0, 0, h + HANDLE_HEIGHT), (0, math.pi / 2, 0), metal),
             cyl("handle_post_pos", 0.008, HANDLE_HEIGHT, (HANDLE_LENGTH / 2 - 0.008, 0, h + HANDLE_HEIGHT / 2), (0, 0, 0), metal),
             cyl("handle_post_neg", 0.008, HANDLE_HEIGHT, (-HANDLE_LENGTH / 2 + 0.008, 0, h + HANDLE_HEIGHT / 2), (0, 0, 0), metal),
             cyl("docking_port", 0.04, PORT_LENGTH, (h + PORT_LENGTH / 2, 0, 0), (0, math.pi / 2, 0), metal)]
    body = (f'<link name="bus">{_STATIC}<visual><geometry><box size="{_f((spec.bus,) * 3)}"/></geometry>'
            f'<material name="bus_m"><color rgba="{spec.colour}"/></material></visual>'
            f'<collision><geometry><box size="{_f((spec.bus,) * 3)}"/></geometry></collision></link>')
    links, joints = zip(*parts)
    return "\n".join(['<?xml version="1.0"?><robot name="satellite">', body, *links, *joints, "</robot>"])


# massless: the satellites are static bodies, moved only by the scene
_STATIC = '<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>'


def _f(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def _part(name, geometry, xyz, rpy, rgba) -> tuple[str, str]:
    link = (f'<link name="{name}">{_STATIC}<visual><origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/><geometry>{geometry}</geometry>'
            f'<material name="{name}_m"><color rgba="{rgba}"/></material></visual>'
            f'<collision><origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/><geometry>{geometry}</geometry></collision></link>')
    joint = f'<joint name="{name}_fix" type="fixed"><parent link="bus"/><child link="{name}"/></joint>'
    return link, joint


def load_satellite(robot: UR5eSim, spec: SatelliteSpec, pose: np.ndarray) -> int:
    import pybullet as pb

    folder = Path(tempfile.gettempdir()) / "dsbench-ur5e"
    folder.mkdir(parents=True, exist_ok=True)
    text = satellite_urdf(spec)
    path = folder / f"satellite_{hashlib.sha256(text.encode()).hexdigest()[:12]}.urdf"
    if not path.is_file():
        atomic_write_text(path, text)
    body = pb.loadURDF(str(path), useFixedBase=True, physicsClientId=robot.client)
    set_body_pose(robot, body, pose)
    return body


def set_body_pose(robot: UR5eSim, body: int, pose: np.ndarray) -> None:
    import pybullet as pb

    pb.resetBasePositionAndOrientation(body, pose[:3, 3], rotations.matrix_to_quat(pose[:3, :3]),
                                       physicsClientId=robot.client)


def sweep_clearance(robot: UR5eSim, body: int, poses, *, margin: float = SWEEP_MARGIN,
                    ignore: tuple = ()) -> float:
    """The least distance (m, capped at ``margin``) between ``body`` placed at each of ``poses`` (4x4)
    and the arm, its gripper and whatever it carries (``robot.attached``), bodies in ``ignore``
    excepted. The body is put back where it was; the arm is not moved."""
    import pybullet as pb

    c = robot.client
    pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=c)
    others = [robot.robot_id, *[b for b in robot.attached if b != body and b not in ignore]]
    least = margin
    try:
        for pose in poses:
            set_body_pose(robot, body, pose)
            for other in others:
                for point in pb.getClosestPoints(body, other, margin, physicsClientId=c):
                    least = min(least, point[8])
    finally:
        pb.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=c)
    return least


def sweep_clears(robot: UR5eSim, body: int, poses, *, margin: float = SWEEP_MARGIN, ignore: tuple = ()) -> bool:
    """Whether ``body`` moved through ``poses`` keeps ``margin`` from the arm, gripper and payload."""
    return sweep_clearance(robot, body, poses, margin=margin, ignore=ignore) >= margin


class SatellitePush:
    """The grasp satellite pushed by a person: from ``start`` (4x4) by ``shift`` (m, base frame) and
    ``yaw`` (rad, about the base vertical through its centre) along a minimum-jerk profile over
    ``duration`` s from time ``at``; ``pose(t)`` is continuous, ``hold(t)`` freezes it where it is."""

    def __init__(self, start: np.ndarray, shift, yaw: float, at: float, duration: float = PUSH_DURATION):
        self.start = np.array(start, dtype=float)
        self.shift = np.asarray(shift, dtype=float)
        self.yaw = float(yaw)
        self.at = float(at)
        self.duration = float(duration)
        self.held_at: float | None = None

    def at_progress(self, s: float) -> np.ndarray:
        m = self.start.copy()
        m[:3, :3] = transform((0.0, 0.0, s * self.yaw))[:3, :3] @ self.start[:3, :3]
        m[:3, 3] = self.start[:3, 3] + s * self.shift
        return m

    def progress(self, t: float) -> float:
        if self.held_at is not None:
            t = min(t, self.held_at)
        return min_jerk((t - self.at) / self.duration) if t > self.at else 0.0

    def pose(self, t: float) -> np.ndarray:
        return self.at_progress(self.progress(t))

    def hold(self, t: float) -> None:
        """Stop the push at time t (the gripper closed on the handle)."""
        if self.held_at is None:
            self.held_at = float(t)

    def swept(self, samples: int = SWEEP_SAMPLES) -> list:
        return [self.at_progress(s) for s in np.linspace(0.0, 1.0, samples)]

    @staticmethod
    def candidates(shift, yaw: float) -> list:
        """(shift, yaw) in the order tried: nominal, mirrored, turned 90° about the vertical, its mirror."""
        shift = np.asarray(shift, dtype=float)
        turned = transform((0.0, 0.0, math.pi / 2))[:3, :3] @ shift
        return [(shift, yaw), (-shift, -yaw), (turned, yaw), (-turned, -yaw)]


def _tilted(centre, tilt: float, yaw: float) -> np.ndarray:
    """A pose at ``centre`` whose +z leans ``tilt`` rad towards the robot base, turned ``yaw`` about it.

    The tilt keeps the goal orientations away from a half turn, where the UR rotation vector flips.
    """
    centre = np.asarray(centre, dtype=float)
    towards = -centre[:2] / np.linalg.norm(centre[:2])
    axis = np.cross([0.0, 0.0, 1.0], [towards[0], towards[1], 0.0])
    m = transform(axis * tilt) @ transform((0, 0, yaw))
    m[:3, 3] = centre
    return m


class Scene(abc.ABC):
    """A task: what stands where, and the TCP goal pose (4x4, base frame) at each time."""

    name: str
    #: direction, in the goal frame, from the goal towards where approaches come from
    approach: np.ndarray

    @abc.abstractmethod
    def goal(self, t: float) -> np.ndarray: ...


class GraspScene(Scene):
    """A satellite standing still; the goal is the TCP round its handle, gripper open."""

    name = "ur5e/grasp"
    approach = np.array([0.0, 0.0, -1.0])  # from above the handle, against tool z
    SATELLITE_POSE = _tilted((-0.65, -0.45, 0.15), tilt=math.radians(40), yaw=math.radians(-150))

    def __init__(self, robot: UR5eSim):
        self.robot = robot
        self.satellite = load_satellite(robot, TARGET, self.SATELLITE_POSE)
        self._goal = self.SATELLITE_POSE @ handle_grasp(TARGET)
        robot.gripper_open()

    def goal(self, t: float) -> np.ndarray:
        return self._goal


@dataclass(frozen=True)
class TargetMotion:
    """The docking target's scripted path: a drift and a slow turn about a fixed axis.

    Both follow the phase P/(2 pi) sin(2 pi t / P) instead of t: within 1% of t up to 0.04 P
    (2.3 s of the default 60 s, about a demonstration), then slowing and turning back, so the
    target stays within |velocity| P / (2 pi) of its start however long a person teleoperates.
    """

    start: np.ndarray  # 4x4 at t = 0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s, base frame, at t = 0
    spin: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, rotation vector rate, base frame
    period: float = 60.0  # s

    def pose(self, t: float) -> np.ndarray:
        phase = self.period / (2 * math.pi) * math.sin(2 * math.pi * t / self.period)
        m = transform(self.spin * phase) @ self.start
        m[:3, 3] = self.start[:3, 3] + self.velocity * phase
        return m

    @classmethod
    def random(cls, start: np.ndarray, rng: np.random.Generator, *, speed=(0.008, 0.016),
               spin_deg=(1.5, 3.0)) -> "TargetMotion":
        """A random drift and turn; the drift never heads towards the port's side (the target's +x):
        a direction with a component along it is mirrored across the plane normal to it."""
        direction = rng.normal(size=3)
        axis = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        port = start[:3, :3] @ np.array([1.0, 0.0, 0.0])
        if direction @ port > 0:
            direction -= 2 * (direction @ port) * port
        return cls(start=start, velocity=direction * rng.uniform(*speed),
                   spin=axis / np.linalg.norm(axis) * math.radians(rng.uniform(*spin_deg)))

    def alternatives(self) -> list["TargetMotion"]:
        """This motion, then the ones tried in turn when its swept volume does not clear the arm:
        the lateral drift (normal to the port axis) mirrored, the spin reversed, both, and last a
        straight retreat along the target's −x at the same speed without turning."""
        port = self.start[:3, :3] @ np.array([1.0, 0.0, 0.0])
        along = port * (self.velocity @ port)
        lateral_mirrored = along - (self.velocity - along)
        speed = float(np.linalg.norm(self.velocity))
        return [self, TargetMotion(self.start, lateral_mirrored, self.spin, self.period),
                TargetMotion(self.start, self.velocity, -self.spin, self.period),
                TargetMotion(self.start, lateral_mirrored, -self.spin, self.period),
                TargetMotion(self.start, -port * speed, np.zeros(3), self.period)]

    def swept(self, duration: float, step: float = DRIFT_SAMPLE_S) -> list:
        return [self.pose(t) for t in np.arange(0.0, duration + 1e-9, step)]


class DockingScene(Scene):
    """The arm carries the chaser by its handle; the goal mates its port with the drifting target's."""

    name = "ur5e/docking"
    approach = np.array([-1.0, 0.0, 0.0])  # the chaser's port faces tool +x: come from behind it
    TARGET_POSE = _tilted((-0.85, 0.05, 0.20), tilt=math.radians(50), yaw=math.radians(-90))

    def __init__(self, robot: UR5eSim, motion: TargetMotion | None = None):
        self.robot = robot
        self.motion = motion or TargetMotion(self.TARGET_POSE)
        self.target = load_satellite(robot, TARGET, self.motion.pose(0.0))
        self.chaser = load_satellite(robot, CHASER, robot.tcp_transform() @ np.linalg.inv(handle_grasp(CHASER)))
        robot.gripper_close()
        robot.attach(self.chaser, rotations.matrix_to_pose(np.linalg.inv(handle_grasp(CHASER))))
        self._tcp_in_target = docked(TARGET, CHASER) @ handle_grasp(CHASER)
        robot.add_step_callback(lambda t: set_body_pose(robot, self.target, self.motion.pose(t)))

    def target_pose(self, t: float) -> np.ndarray:
        return self.motion.pose(t)

    def goal(self, t: float) -> np.ndarray:
        return self.motion.pose(t) @ self._tcp_in_target

    def stream(self, **kwargs) -> "PoseStream":
        """The target's pose as a motion-capture system would publish it (see PoseStream)."""
        return PoseStream(self.target_pose, **kwargs)


class PoseStream:
    """A pose published at ``rate_hz`` with Gaussian noise and dropouts, read by polling.

    Sample k is taken at k / rate_hz; it is lost with probability ``dropout``; a delivered one
    carries position noise of std ``noise_pos`` (m, per axis) and an orientation error whose
    rotation vector has std ``noise_rot`` (rad, per axis). ``poll(t)`` (t non-decreasing) returns
    the latest delivered (stamp, 4x4) up to t, or None before the first one: a consumer sees a
    dropout as a sample that grows stale.
    """

    def __init__(self, source, *, rate_hz: float = 100.0, noise_pos: float = 0.0, noise_rot: float = 0.0,
                 dropout: float = 0.0, seed: int = 0):
        if rate_hz <= 0 or noise_pos < 0 or noise_rot < 0 or not 0 <= dropout < 1:
            raise ValueError("PoseStream needs rate_hz > 0, noise >= 0 and 0 <= dropout < 1")
        self.source = source
        self.rate_hz = float(rate_hz)
        self.noise_pos = float(noise_pos)
        self.noise_rot = float(noise_rot)
        self.dropout = float(dropout)
        self._rng = np.random.default_rng(seed)
        self._next = 0
        self._latest = None
        self._t = -math.inf

    def poll(self, t: float):
        if t < self._t:
            raise ValueError(f"PoseStream.poll times must not decrease ({t} after {self._t})")
        self._t = t
        # a small slack so that a sample due at exactly t (up to rounding) is delivered at t
        while self._next / self.rate_hz <= t + 1e-9:
            stamp = self._next / self.rate_hz
            self._next += 1
            # draw every random number for every sample, so noise does not depend on dropouts
            lost = self._rng.random() < self.dropout
            dp = self._rng.normal(scale=self.noise_pos, size=3) if self.noise_pos else np.zeros(3)
            dr = self._rng.normal(scale=self.noise_rot, size=3) if self.noise_rot else np.zeros(3)
            if lost:
                continue
            m = np.array(self.source(stamp), dtype=float)
            m[:3, :3] = rotations.rotvec_to_matrix(dr) @ m[:3, :3]
            m[:3, 3] += dp
            self._latest = (stamp, m)
        return self._latest


SCENES = {"ur5e/grasp": GraspScene, "ur5e/docking": DockingScene}
