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
