"""Safety hooks: each control cycle the command passes through them in order before it is sent.

A hook is a callable ``hook(cycle, command) -> command`` (``cycle`` is the loop's
:class:`~dsbench.control.loop.Cycle`, read-only for hooks) with an optional ``reset(robot,
cycle)`` called once before the first cycle. It may return a changed command (clipping) or raise
:class:`SafetyStop` to end the run: the loop then stops the arm and records the reason. The
defaults clip TCP speed and acceleration; a hardware runner adds its own (workspace box,
stale-target watchdog, NaN guard) to the list.
"""

from __future__ import annotations

import math

import numpy as np


class SafetyStop(Exception):
    """Raised by a hook to end the run; the message is the reason recorded in the trace."""


class SafetyHook:
    """Base class of the hooks (subclassing is optional: any callable with this signature works)."""

    def reset(self, robot, cycle) -> None:
        """Called once before the first cycle."""

    def __call__(self, cycle, command: np.ndarray) -> np.ndarray:
        return command


def _scale_to(part: np.ndarray, limit: float) -> None:
    norm = math.sqrt(float(part @ part))
    if norm > limit:
        part *= limit / norm


class SpeedLimit(SafetyHook):
    """Scale the linear and the angular part of the twist down to their limits (direction kept)."""

    def __init__(self, linear: float, angular: float):
        self.linear = float(linear)
        self.angular = float(angular)

    def __call__(self, cycle, command):
        _scale_to(command[:3], self.linear)
        _scale_to(command[3:], self.angular)
        return command


class AccelerationLimit(SafetyHook):
    """Move the command at most ``limit · period`` per cycle away from the previous one.

    Applied after :class:`SpeedLimit` it keeps the speed bound: each step lies between two
    commands inside it. The first cycle starts from the TCP's measured twist.
    """

    def __init__(self, linear: float, angular: float, period: float):
        self.linear_step = float(linear) * period
        self.angular_step = float(angular) * period
        self.previous = np.zeros(6)

    def reset(self, robot, cycle) -> None:
        self.previous = np.array(cycle.tcp_speed, dtype=float)

    def __call__(self, cycle, command):
        delta = command - self.previous
        _scale_to(delta[:3], self.linear_step)
        _scale_to(delta[3:], self.angular_step)
        self.previous = self.previous + delta
        return self.previous.copy()


#: a run that starts near a singularity may sink to this fraction of its start's manipulability
START_SLACK = 0.5


class KinematicGuard(SafetyHook):
    """Stop before a joint reaches its end of travel, or before the arm moves deeper into a singularity.

    Both are judged on the measured joints extrapolated ``lookahead`` seconds at their measured
    speeds, so the arm still has room to brake. Near a singularity (Yoshikawa's manipulability
    √det(J Jᵀ) under ``min_manipulability``) a bounded TCP twist needs unbounded joint speeds: a
    controller that damps them no longer moves the TCP as commanded and the arm can lurch (in
    PyBullet as on a real UR, which then faults). A DS is stable, not confined: far from its
    demonstrations it may sweep the TCP on a detour into such a pose. Leaving a singular pose
    is allowed; a run that starts close to one (manipulability m₀ under the threshold) may sink
    to 0.5 m₀ before it is stopped. Heading further in ends the run, which then fails cleanly
    instead of violating a limit. ``jacobian(q)`` returns the (6, 6) TCP Jacobian.
    """

    def __init__(self, jacobian, *, min_manipulability: float, joint_limit: float, joint_margin: float,
                 lookahead: float):
        self.jacobian = jacobian
        self.min_manipulability = float(min_manipulability)
        self.joint_limit = float(joint_limit)
        self.joint_margin = float(joint_margin)
        self.lookahead = float(lookahead)
        self.floor = self.min_manipulability

    def reset(self, robot, cycle) -> None:
        self.floor = min(self.min_manipulability, START_SLACK * self.manipulability(cycle.q))

    def manipulability(self, q: np.ndarray) -> float:
        jac = self.jacobian(q)
        return math.sqrt(max(float(np.linalg.det(jac @ jac.T)), 0.0))

    def __call__(self, cycle, command):
        ahead = cycle.q + self.lookahead * cycle.qd
        worst = int(np.argmax(np.abs(ahead)))
        if abs(ahead[worst]) > self.joint_limit - self.joint_margin:
            raise SafetyStop(f"joint {worst} heading to {ahead[worst]:.3f} rad, within {self.joint_margin} rad of "
                             f"its limit ±{self.joint_limit:.3f}")
        m_ahead = self.manipulability(ahead)
        if m_ahead < self.floor:
            m_now = self.manipulability(cycle.q)
            if m_ahead < m_now:
                raise SafetyStop(f"heading into a singularity: manipulability {m_now:.4f} falling to {m_ahead:.4f} "
                                 f"(< {self.floor:.4f}) at q = {np.round(cycle.q, 3).tolist()}")
        return command
