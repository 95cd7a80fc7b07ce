"""The goal pose and its velocity, estimated from a polled pose stream (motion capture, a fixed goal).

The filter is an alpha-beta tracker (a steady-state Kalman filter of a constant-velocity
model) on SE(3), run once per new sample:

    predict     p⁻ = p + v Δt                 R⁻ = exp([ω Δt]×) R
    residual    e_p = z_p − p⁻                 e_r = log(z_R R⁻ᵀ)   (base frame)
    correct     p = p⁻ + α e_p,  v += β e_p / Δt      R = exp([α e_r]×) R⁻,  ω += β e_r / Δt

with Δt the time between the sample stamps, so dropouts (a missing sample) only lengthen one
step. α = 0.1 and the Benedict-Bordner β = α²/(2 − α) ≈ 0.0053 (critically damped, about 0.1 s
for the pose and 0.3 s for the velocity to settle at 100 Hz) cut white stream noise of σ to about
0.28 σ on the pose and to about 0.012 σ/Δt on the velocity (Kalata's steady-state variances),
against 1.4 σ/Δt for a raw finite difference, and do not lag a target moving at constant
velocity. A first-order low-pass on finite differences would need a time constant near 1 s, and
lag by as much, for the same velocity noise.

A residual beyond ``jump_position`` or ``jump_rotation`` is a displaced target, not motion
(the grasp task moves its satellite at once): the estimate restarts at the sample, at rest,
instead of feeding a spurious velocity spike into the command.

Between samples the estimate is extrapolated with its velocity; a stream silent for more than
``hold_after`` s is stale: the pose is held where the extrapolation stopped and the velocity is
reported as zero, so a lost stream leaves the arm converging on a still goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dsbench.robot import rotations


@dataclass(frozen=True)
class FilterConfig:
    alpha: float = 0.1  # pose correction gain per sample
    beta: float = 0.1**2 / (2 - 0.1)  # velocity correction gain per sample (Benedict-Bordner)
    jump_position: float = 0.02  # m: a larger residual restarts the estimate (target displaced)
    jump_rotation: float = math.radians(5.0)  # rad, likewise
    hold_after: float = 0.1  # s without a sample: hold the pose, zero velocity

    def __post_init__(self):
        if not (0 < self.alpha <= 1 and 0 <= self.beta < 2 and self.jump_position > 0 and self.jump_rotation > 0
                and self.hold_after >= 0):
            raise ValueError(f"invalid filter configuration {self}")


class TargetEstimator:
    """Goal pose (R (3, 3), p (3,)) and twist (v, ω) at any time from the samples fed to ``update``."""

    def __init__(self, config: FilterConfig = FilterConfig()):
        self.config = config
        self.stamp: float | None = None
        self.R = np.eye(3)
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.w = np.zeros(3)
        self.jumps = 0

    @property
    def ready(self) -> bool:
        return self.stamp is not None

    def update(self, stamp: float, pose: np.ndarray) -> None:
        """Fold in one sample (a 4x4 pose); samples must come in stamp order, each once."""
        z_R, z_p = pose[:3, :3], pose[:3, 3]
        if self.stamp is None:
            self._restart(stamp, z_R, z_p)
            return
        dt = stamp - self.stamp
        if dt <= 0:
            raise ValueError(f"target samples must have increasing stamps ({stamp} after {self.stamp})")
        cfg = self.config
        p_pred = self.p + self.v * dt
        R_pred = rotations.rotvec_to_matrix(self.w * dt) @ self.R
        e_p = z_p - p_pred
        e_r = rotations.matrix_to_rotvec(z_R @ R_pred.T)
        if math.sqrt(e_p @ e_p) > cfg.jump_position or math.sqrt(e_r @ e_r) > cfg.jump_rotation:
            self.jumps += 1
            self._restart(stamp, z_R, z_p)
            return
        self.p = p_pred + cfg.alpha * e_p
        self.R = rotations.rotvec_to_matrix(cfg.alpha * e_r) @ R_pred
        self.v = self.v + (cfg.beta / dt) * e_p
        self.w = self.w + (cfg.beta / dt) * e_r
        self.stamp = stamp

    def _restart(self, stamp, R, p) -> None:
        self.stamp = float(stamp)
        self.R = np.array(R, dtype=float)
        self.p = np.array(p, dtype=float)
        self.v = np.zeros(3)
        self.w = np.zeros(3)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """(R, p, v, ω, age) at time t; age is the time since the last sample (s)."""
        age = t - self.stamp
        if age > self.config.hold_after:
            tau = self.config.hold_after
            v = w = np.zeros(3)
        else:
            tau = max(age, 0.0)
            v, w = self.v, self.w
        if tau == 0.0:
            return self.R, self.p, v, w, age
        turn = self.w * tau
        # a still goal keeps its rotation object, so the loop can reuse what it derived from it
        R = self.R if turn @ turn < 1e-18 else rotations.rotvec_to_matrix(turn) @ self.R
        return R, self.p + self.v * tau, v, w, age


class GoalStream:
    """A stream of a tracked body's poses (``poll(t) -> (stamp, 4x4) or None``) composed with a fixed
    TCP offset in the body's frame (a grasp handle, a docking port): the goal as streamed."""

    def __init__(self, stream, offset: np.ndarray):
        self.stream = stream
        self.offset = offset
        self._seen = None
        self._out = None

    def poll(self, t: float):
        got = self.stream.poll(t)
        if got is not self._seen:
            self._seen = got
            self._out = None if got is None else (got[0], got[1] @ self.offset)
        return self._out
