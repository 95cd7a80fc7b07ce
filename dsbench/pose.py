"""Pose DS: any Euclidean learner drives position and orientation (DESIGN §3).

State. A TCP pose (position p, unit quaternion q, scalar-last) is seen from the goal pose
(p_g, q_g) as the 6-vector ``[R_gᵀ (p − p_g), log(q_g⁻¹ q)]``: the position in the goal frame
(m) and the rotation vector of the orientation relative to the goal's (rad), i.e. a point of
the tangent space of SO(3) at the goal orientation. This is exactly the state of the
``ur5e/*-pose`` datasets. The log map picks the rotation angle in [0, π], so q and −q (the
same orientation) give the same state, hence the same command: the double cover is handled
by the map, not by the learner.

One DS or two. A learner fitted on the 6-D state is *one* DS over position and orientation
together: it sees [p, r] and may couple them (the ``linear`` baseline fits a full 6×6 matrix).
A learner fitted on position alone (3-D, the ``ur5e/grasp`` / ``ur5e/docking`` datasets) gives
*two*: the learned DS for position and the fixed law ṙ = −k r for orientation
(``ORIENTATION_RATE`` k = 2 s⁻¹), which turns the TCP about the fixed axis r̂ straight to the goal
orientation, exponentially (V = ½‖r‖² decreases at rate 2k), so the orientation settles well
before a demonstrated position motion does.

Tangent velocity to angular velocity. With R_rel = R_gᵀ R = exp([r]×), the learner's output is
ṙ. Differentiating, Ṙ_rel R_relᵀ = [J_l(r) ṙ]× with the left Jacobian of SO(3)

    J_l(r) = I + (1 − cos θ)/θ² [r]× + (θ − sin θ)/θ³ [r]×²,   θ = ‖r‖,

and, for a goal turning at ω_g (base frame), Ṙ_rel R_relᵀ = [R_gᵀ (ω − ω_g)]×. Hence the TCP's
angular velocity in the base frame is

    ω = ω_g + R_g J_l(r) ṙ.

J_l is the identity only at r = 0; using ω = R_g ṙ instead would be wrong by O(θ) far from the
goal (at 170° the error is larger than ṙ itself). J_l(r) r = r, so the fixed law ṙ = −k r gives
ω = ω_g − k R_g r. J_l is invertible for θ < 2π, in particular on the whole [0, π] the log map
returns (``angular_to_tangent`` is its inverse).

Position likewise: x = R_gᵀ (p − p_g) gives ṗ = ṗ_g + ω_g × (p − p_g) + R_g ẋ, the velocity of
the point that rides with the goal frame plus the DS's own motion in it.
"""

from __future__ import annotations

import math

import numpy as np

from dsbench.robot import rotations

ORIENTATION_RATE = 2.0  # 1/s, k of the fixed orientation law ṙ = −k r used with a 3-D learner

# Below this angle the closed forms of J_l are 0/0 and their Taylor series are used instead.
_SMALL = 1e-4


def to_tangent(position, quat, goal_position, goal_quat) -> np.ndarray:
    """States (..., 6) of poses (positions (..., 3), quaternions (..., 4)) seen from the goal pose."""
    position = np.asarray(position, dtype=float)
    goal_position = np.asarray(goal_position, dtype=float)
    rg = rotations.quat_to_matrix(goal_quat)
    x = np.einsum("...ji,...j->...i", rg, position - goal_position)
    r = rotations.relative_rotvec(goal_quat, quat)
    return np.concatenate([x, np.broadcast_to(r, x.shape[:-1] + (3,))], axis=-1)


def from_tangent(state, goal_position, goal_quat) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`to_tangent`: (positions (..., 3), quaternions (..., 4), w >= 0)."""
    state = np.asarray(state, dtype=float)
    rg = rotations.quat_to_matrix(goal_quat)
    position = np.asarray(goal_position, dtype=float) + np.einsum("...ij,...j->...i", rg, state[..., :3])
    q = rotations.quat_mul(np.broadcast_to(goal_quat, state.shape[:-1] + (4,)), rotations.quat_exp(state[..., 3:]))
    return position, np.where(q[..., 3:] < 0, -q, q)


def _coefficients(theta: float) -> tuple[float, float]:
    """(1 − cos θ)/θ² and (θ − sin θ)/θ³ of J_l."""
    if theta < _SMALL:
        t2 = theta * theta
        return 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    return (1.0 - math.cos(theta)) / theta**2, (theta - math.sin(theta)) / theta**3


def left_jacobian(r) -> np.ndarray:
    """J_l(r) (3, 3) of SO(3) at the rotation vector r: ω = J_l(r) ṙ for R = exp([r]×)."""
    r = np.asarray(r, dtype=float).reshape(3)
    a, b = _coefficients(math.sqrt(float(r @ r)))
    k = rotations.skew(r)
    return np.eye(3) + a * k + b * (k @ k)


def tangent_to_angular(r, rdot) -> np.ndarray:
    """J_l(r) ṙ without forming the matrix: r × ṙ and r × (r × ṙ) (the 500 Hz path)."""
    r = np.asarray(r, dtype=float)
    rdot = np.asarray(rdot, dtype=float)
    a, b = _coefficients(math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]))
    c1 = _cross(r, rdot)
    c2 = _cross(r, c1)
    return rdot + a * c1 + b * c2


def angular_to_tangent(r, omega) -> np.ndarray:
    """ṙ = J_l(r)⁻¹ ω: the rate of the rotation vector of a body turning at ω (θ < 2π)."""
    r = np.asarray(r, dtype=float)
    omega = np.asarray(omega, dtype=float)
    theta = math.sqrt(float(r @ r))
    if theta < _SMALL:
        c = 1.0 / 12.0 + theta**2 / 720.0
    else:
        # (1 + cos θ) / (2θ sin θ) written with half angles stays finite at θ = π
        c = 1.0 / theta**2 - math.cos(theta / 2) / (2.0 * theta * math.sin(theta / 2))
    c1 = _cross(r, omega)
    return omega - 0.5 * c1 + c * _cross(r, c1)


def _cross(a, b) -> np.ndarray:
    # written out: numpy.cross costs several microseconds on one pair of 3-vectors
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class PosePolicy:
    """A fitted learner (state [p, r] or p alone, goal frame) as a TCP velocity policy.

    ``twist(R, p, R_g, p_g)`` is the base-frame TCP twist (v, ω) for a goal at rest; the control
    loop adds the goal's own motion (:meth:`feedforward`). ``shared`` says whether one DS drives
    position and orientation (6-D learner) or two (3-D learner + the fixed orientation law).
    """

    def __init__(self, learner, *, orientation_rate: float = ORIENTATION_RATE):
        dim = getattr(learner, "dim_", None)
        if dim not in (3, 6):
            raise ValueError(f"a pose policy needs a learner fitted on 3-D positions or 6-D poses, got dimension {dim}")
        if not orientation_rate > 0:
            raise ValueError(f"orientation_rate must be positive, got {orientation_rate}")
        self.learner = learner
        self.dim = int(dim)
        self.shared = self.dim == 6
        self.orientation_rate = float(orientation_rate)
        self._buf = np.zeros((1, self.dim))

    def state(self, R, p, R_g, p_g) -> np.ndarray:
        """The 6-D tangent state of the TCP (rotation R (3, 3), position p (3,)) seen from the goal."""
        x = R_g.T @ (p - p_g)
        r = rotations.matrix_to_rotvec(R_g.T @ R)
        return np.concatenate([x, r])

    def tangent_velocity(self, state: np.ndarray) -> np.ndarray:
        """(ẋ, ṙ) (6,) in the goal frame at a 6-D state."""
        self._buf[0] = state[: self.dim]
        out = np.asarray(self.learner.predict(self._buf), dtype=float)[0]
        if self.shared:
            return out
        return np.concatenate([out, -self.orientation_rate * state[3:]])

    def twist(self, R, p, R_g, p_g, state: np.ndarray | None = None) -> np.ndarray:
        """Base-frame TCP twist (v (m/s), ω (rad/s)) of the policy for a goal at rest."""
        if state is None:
            state = self.state(R, p, R_g, p_g)
        vel = self.tangent_velocity(state)
        return np.concatenate([R_g @ vel[:3], R_g @ tangent_to_angular(state[3:], vel[3:])])

    @staticmethod
    def feedforward(p, p_g, v_g, w_g) -> np.ndarray:
        """The twist that keeps the TCP still in a goal frame moving at (v_g, ω_g): ẋ*(t) of the command."""
        return np.concatenate([v_g + _cross(w_g, p - p_g), w_g])
