"""PyBullet backend of :class:`dsbench.robot.Robot`: the UR5e stepped at 500 Hz, headless or in the GUI.

The arm is driven as its controller drives it: each period a Cartesian command (speedL twist,
or a servoL pose error turned into a twist) becomes joint speeds by damped least squares
through the Jacobian, scaled down together so no joint exceeds pi rad/s, and is applied by
velocity motors limited to the UR5e joint torques while PyBullet integrates the dynamics.
A contact between the arm and anything but its held payload, or a joint about to pass its
limit, is a protective stop, as on the real arm.
"""

from __future__ import annotations

import time as _time

import numpy as np

from dsbench.robot.base import Robot, SafetyStatus
from dsbench.robot import rotations
from dsbench.ur5e import model

#: elbow up, wrist down, tool pointing at the floor: the usual UR start pose
HOME_Q = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])

# Damping of the least-squares inverse grows as the manipulability sqrt(det J J^T) falls below
# MANIP_THRESHOLD (Nakamura & Hanafusa), so tracking is exact away from singularities and
# joint speeds stay bounded near them.
MANIP_THRESHOLD = model.MIN_MANIPULABILITY
MAX_DAMPING = 0.05

_FINGERS = (8, 9)  # joint indices of the two finger sliders in the generated URDF


def dls_joint_speeds(jac: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Joint speeds for a TCP twist: damped least squares, then scaled into the speed limits."""
    jjt = jac @ jac.T
    manip = np.sqrt(max(np.linalg.det(jjt), 0.0))
    damping = MAX_DAMPING * (1.0 - manip / MANIP_THRESHOLD) if manip < MANIP_THRESHOLD else 0.0
    qd = jac.T @ np.linalg.solve(jjt + damping**2 * np.eye(6), twist)
    peak = np.max(np.abs(qd))
    if peak > model.JOINT_SPEED_LIMIT:
        qd *= model.JOINT_SPEED_LIMIT / peak  # one factor for all joints keeps the TCP on its direction
    return qd


def pose_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Twist-like error (6,) from one 4x4 pose to another: position difference and rotation vector, base frame."""
    return np.concatenate([target[:3, 3] - current[:3, 3],
                           rotations.matrix_to_rotvec(target[:3, :3] @ current[:3, :3].T)])


class UR5eSim(Robot):
    """The simulated UR5e with its parallel gripper.

    ``gui`` opens the PyBullet window and paces the loop to real time; ``tcp_offset`` places the
    TCP along tool0 z (m), like the TCP setting on the teach pendant.
    """

    def __init__(self, *, gui: bool = False, tcp_offset: float = model.DEFAULT_TCP_OFFSET, q0=HOME_Q,
                 gravity: bool = True):
        self.gui = gui
        self.tcp_offset = float(tcp_offset)
        self.q0 = np.array(q0, dtype=float)
        self.gravity = gravity
        self.client: int | None = None
        self.robot_id: int | None = None
        self._step_callbacks = []
        self._attached: dict[int, np.ndarray] = {}

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self.client is not None

    def connect(self) -> None:
        if self.client is not None:
            return
        import pybullet as pb

        self._pb = pb
        self.client = pb.connect(pb.GUI if self.gui else pb.DIRECT)
        c = self.client
        if self.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 1, physicsClientId=c)
            pb.resetDebugVisualizerCamera(1.6, 50, -30, [-0.3, -0.2, 0.2], physicsClientId=c)
        pb.setTimeStep(self.period, physicsClientId=c)
        pb.setGravity(0, 0, -9.81 if self.gravity else 0.0, physicsClientId=c)
        path = model.write_urdf(self.tcp_offset)
        self.robot_id = pb.loadURDF(str(path), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                    physicsClientId=c)
        self._step_callbacks = []  # a new session: the old one's bodies are gone
        self._attached = {}
        self._steps = 0
        self._wall0 = _time.perf_counter()
        self._safety = SafetyStatus.NORMAL
        self.stop_reason = ""  # why the last protective stop came (empty while none has): what touched what
        self._mode = "speed"
        self._twist_target = np.zeros(6)
        self._twist = np.zeros(6)
        self._acc = 0.5
        self._servo_pose = None
        self._lookahead = 0.1
        self.reset_joints(self.q0)
        self.gripper_open()
        for j in _FINGERS:
            pb.resetJointState(self.robot_id, j, model.GRIPPER_STROKE, physicsClientId=c)

    def disconnect(self) -> None:
        if self.client is None:
            return
        self._pb.disconnect(physicsClientId=self.client)
        self.client = None
        self.robot_id = None

    # -- scene hooks -----------------------------------------------------------------------
    def reset_joints(self, q) -> None:
        """Teleport the arm to joint angles q at rest (set-up only, not a motion)."""
        q = np.asarray(q, dtype=float)
        for j in range(6):
            self._pb.resetJointState(self.robot_id, j, q[j], 0.0, physicsClientId=self.client)
        self._twist_target[:] = 0.0
        self._twist[:] = 0.0
        self._mode = "speed"
        self._read_state()
        self._place_attached()

    def add_step_callback(self, fn) -> None:
        """``fn(t)`` runs before each physics step with the time the step ends at (moving scenery)."""
        self._step_callbacks.append(fn)

    def attach(self, body_id: int, offset_pose) -> None:
        """Carry a body rigidly at ``offset_pose`` (UR pose in the TCP frame) without colliding with the arm.

        The payload is moved kinematically with the TCP: its weight does not load the arm.
        """
        self._attached[body_id] = rotations.pose_to_matrix(offset_pose)
        for link in range(-1, self._pb.getNumJoints(self.robot_id, physicsClientId=self.client)):
            self._pb.setCollisionFilterPair(self.robot_id, body_id, link, -1, 0, physicsClientId=self.client)
        self._place_attached()

    @property
    def attached(self) -> tuple:
        """The bodies the arm carries (see :meth:`attach`)."""
        return tuple(self._attached)

    def _place_attached(self) -> None:
        for body, offset in self._attached.items():
            m = self._tcp @ offset
            q = rotations.matrix_to_quat(m[:3, :3])
            self._pb.resetBasePositionAndOrientation(body, m[:3, 3], q, physicsClientId=self.client)

    # -- state -----------------------------------------------------------------------------
    def _read_state(self) -> None:
        states = self._pb.getJointStates(self.robot_id, range(6), physicsClientId=self.client)
        self._q = np.array([s[0] for s in states])
        self._qd = np.array([s[1] for s in states])
        self._jac, self._tcp = model.jacobian(self._q, self.tcp_offset)

    def time(self) -> float:
        return self._steps * self.period

    def tcp_transform(self) -> np.ndarray:
        """The actual TCP pose as a 4x4 transform in the base frame."""
        return self._tcp.copy()

    def tcp_pose(self) -> np.ndarray:
        return rotations.matrix_to_pose(self._tcp)

    def tcp_speed(self) -> np.ndarray:
        return self._jac @ self._qd

    def manipulability(self) -> float:
        """√det(J Jᵀ) of the TCP Jacobian now (Yoshikawa); the guard stops runs heading below model.MIN_MANIPULABILITY."""
        return float(np.sqrt(max(np.linalg.det(self._jac @ self._jac.T), 0.0)))

    def joint_positions(self) -> np.ndarray:
        return self._q.copy()

    def joint_velocities(self) -> np.ndarray:
        return self._qd.copy()

    def safety_status(self) -> SafetyStatus:
        return self._safety

    # -- commands --------------------------------------------------------------------------
    def speed_l(self, xd, acceleration: float = 0.5) -> None:
        xd = np.asarray(xd, dtype=float).reshape(6)
        if not np.all(np.isfinite(xd)) or not acceleration > 0:
            raise ValueError(f"speed_l needs a finite twist and a positive acceleration, got {xd}, {acceleration}")
        self._mode = "speed"
        self._twist_target = xd.copy()
        self._acc = float(acceleration)

    def servo_l(self, pose, *, lookahead_time: float = 0.1) -> None:
        pose = np.asarray(pose, dtype=float).reshape(6)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"servo_l needs a finite pose, got {pose}")
        self._mode = "servo"
        self._servo_pose = rotations.pose_to_matrix(pose)
        self._lookahead = max(float(lookahead_time), self.period)

    def stop(self, acceleration: float = 2.0) -> None:
        self.speed_l(np.zeros(6), acceleration)

    def unlock_protective_stop(self) -> None:
        self._safety = SafetyStatus.NORMAL
        self._twist_target[:] = 0.0
        self._twist[:] = 0.0
        self._mode = "speed"

    def _gripper(self, target: float) -> None:
        self._pb.setJointMotorControlArray(self.robot_id, _FINGERS, self._pb.POSITION_CONTROL,
                                           targetPositions=[target, target], forces=[40.0, 40.0],
                                           physicsClientId=self.client)

    def gripper_open(self) -> None:
        self._gripper(model.GRIPPER_STROKE)

    def gripper_close(self) -> None:
        self._gripper(0.0)

    def gripper_opening(self) -> float:
        """Distance between the fingers' inner faces (m)."""
        states = self._pb.getJointStates(self.robot_id, _FINGERS, physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    # -- stepping --------------------------------------------------------------------------
    def _command_twist(self) -> np.ndarray:
        if self._mode == "servo":
            self._twist = pose_error(self._servo_pose, self._tcp) / self._lookahead
            return self._twist
        step = self._acc * self.period
        for part in (slice(0, 3), slice(3, 6)):
            delta = self._twist_target[part] - self._twist[part]
            norm = np.linalg.norm(delta)
            self._twist[part] += delta if norm <= step else delta * (step / norm)
        return self._twist

    def wait_period(self) -> None:
        pb, c = self._pb, self.client
        if self._safety is SafetyStatus.NORMAL:
            qd = dls_joint_speeds(self._jac, self._command_twist())
            beyond = np.flatnonzero(np.abs(self._q + qd * self.period) > model.JOINT_LIMIT)
            if beyond.size:
                j = int(beyond[0])
                self._protective_stop(f"joint {model.JOINT_NAMES[j]} at {self._q[j]:.4f} rad would pass its limit "
                                      f"±{model.JOINT_LIMIT:.4f}")
                qd = np.zeros(6)
        else:
            qd = np.zeros(6)
        pb.setJointMotorControlArray(self.robot_id, range(6), pb.VELOCITY_CONTROL, targetVelocities=qd,
                                     forces=model.JOINT_TORQUE_LIMIT, physicsClientId=c)
        self._steps += 1
        for fn in self._step_callbacks:
            fn(self.time())
        pb.stepSimulation(physicsClientId=c)
        self._read_state()
        self._place_attached()
        if self._safety is SafetyStatus.NORMAL and (contact := self._touching()):
            self._protective_stop(contact)
        if self.gui:
            lag = self.time() - (_time.perf_counter() - self._wall0)
            if lag > 0:
                _time.sleep(lag)

    def _touching(self) -> str:
        """What the arm touches, in words (the deepest contact with a body not attached to it), or ""."""
        pb, c = self._pb, self.client
        hits = [p for p in pb.getContactPoints(bodyA=self.robot_id, physicsClientId=c)
                if p[2] not in self._attached and p[8] < 0]
        if not hits:
            return ""
        p = min(hits, key=lambda p: p[8])
        # the depth after ": ", so that a table counts the runs of one contact together (leaderboard._reason_kind)
        return f"{self._link_name(self.robot_id, p[3])} touched {self._link_name(p[2], p[4])}: {-1e3 * p[8]:.2f} mm deep"

    def _link_name(self, body: int, link: int) -> str:
        """The robot's links by their URDF names (wrist_3_link, finger_left), another body's as body/link."""
        pb, c = self._pb, self.client
        base, name = (part.decode() for part in pb.getBodyInfo(body, physicsClientId=c))
        link_name = base if link < 0 else pb.getJointInfo(body, link, physicsClientId=c)[12].decode()
        return link_name if body == self.robot_id else f"{name}/{link_name}"

    def _protective_stop(self, why: str) -> None:
        self.stop_reason = why
        self._safety = SafetyStatus.PROTECTIVE_STOP
        self._twist_target[:] = 0.0
        self._twist[:] = 0.0


def sim_steps_per_second(seconds: float = 2.0) -> float:
    """Control periods simulated per wall-clock second, headless, with a speedL command each period.

    500 steps/s is real time at 500 Hz.
    """
    with UR5eSim() as robot:
        n = int(round(seconds / robot.period))
        start = _time.perf_counter()
        for k in range(n):
            phase = 2 * np.pi * k * robot.period
            robot.speed_l([0.05 * np.sin(phase), 0.05 * np.cos(phase), 0.02 * np.sin(2 * phase), 0, 0, 0.1], 2.0)
            robot.wait_period()
        return n / (_time.perf_counter() - start)
