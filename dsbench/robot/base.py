"""The one Robot interface: the PyBullet UR5e and the real UR5e (through ur_rtde) implement it.

Conventions are those of the UR controller, so a control loop written against this class runs
unchanged on both: poses are (x, y, z, rx, ry, rz) in the robot base frame with the
orientation as a rotation vector (rad), Cartesian velocities are twists (vx, vy, vz, wx, wy, wz)
of the TCP in the base frame, lengths in m, angles in rad, time in s.

A fixed-rate loop sends one command per period and then waits for the period to end::

    with robot:                      # connect() ... stop() and disconnect()
        while not done:
            robot.speed_l(xd, acceleration=1.0)
            robot.wait_period()      # sim: advances the physics; hardware: waitPeriod

A command stays in force until the next one, as on the arm.
"""

from __future__ import annotations

import abc
import enum

import numpy as np


class SafetyStatus(enum.Enum):
    """The subset of the UR safety modes a control loop must react to."""

    NORMAL = "normal"
    PROTECTIVE_STOP = "protective_stop"  # collision or limit violation; needs unlock_protective_stop()
    EMERGENCY_STOP = "emergency_stop"  # e-stop pressed; a person must release it
    FAULT = "fault"


class Robot(abc.ABC):
    """A 6-axis arm with a parallel gripper, commanded at a fixed control rate."""

    #: control period in seconds (500 Hz on a UR e-series)
    period: float = 0.002

    # -- lifecycle -------------------------------------------------------------------------
    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection (or start the simulation); idempotent."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Close it; idempotent. Does not stop the arm: call stop() first."""

    @property
    @abc.abstractmethod
    def connected(self) -> bool: ...

    def __enter__(self) -> "Robot":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.connected:
                self.stop()
        finally:
            self.disconnect()

    # -- state -----------------------------------------------------------------------------
    @abc.abstractmethod
    def time(self) -> float:
        """Seconds on the robot's clock (sim time in the simulator)."""

    @abc.abstractmethod
    def tcp_pose(self) -> np.ndarray:
        """Actual TCP pose (6,): x, y, z (m), rotation vector (rad), base frame."""

    @abc.abstractmethod
    def tcp_speed(self) -> np.ndarray:
        """Actual TCP twist (6,): linear (m/s) and angular (rad/s) velocity, base frame."""

    @abc.abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Actual joint angles (6,) in rad, base to wrist 3."""

    @abc.abstractmethod
    def joint_velocities(self) -> np.ndarray:
        """Actual joint speeds (6,) in rad/s."""

    @abc.abstractmethod
    def safety_status(self) -> SafetyStatus: ...

    def is_protective_stopped(self) -> bool:
        return self.safety_status() is SafetyStatus.PROTECTIVE_STOP

    # -- commands --------------------------------------------------------------------------
    @abc.abstractmethod
    def speed_l(self, xd, acceleration: float = 0.5) -> None:
        """Move the TCP at the twist xd (6,), reaching it with at most ``acceleration`` (m/s^2, rad/s^2)."""

    @abc.abstractmethod
    def servo_l(self, pose, *, lookahead_time: float = 0.1) -> None:
        """Track the pose (6,), updated every period; ``lookahead_time`` smooths the approach."""

    @abc.abstractmethod
    def stop(self, acceleration: float = 2.0) -> None:
        """Decelerate the TCP to rest (speedStop)."""

    @abc.abstractmethod
    def unlock_protective_stop(self) -> None: ...

    @abc.abstractmethod
    def gripper_open(self) -> None: ...

    @abc.abstractmethod
    def gripper_close(self) -> None: ...

    @abc.abstractmethod
    def wait_period(self) -> None:
        """Block until the current control period ends (the sim steps its physics here)."""
