import math

import numpy as np
import pytest

from dsbench import pose
from dsbench.baseline import LinearDS
from dsbench.robot import rotations
from dsbench.testing import toy_demos


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


class Fixed:
    """A fitted 'learner' xd = A x (what a pose policy needs: dim_ and predict)."""

    def __init__(self, A):
        self.A = np.asarray(A, dtype=float)
        self.dim_ = self.A.shape[0]

    def predict(self, x):
        return np.asarray(x, dtype=float) @ self.A.T


def test_tangent_map_round_trips_and_ignores_the_quaternion_sign():
    rng = np.random.default_rng(0)
    q, qg = random_quats(rng, 200), random_quats(rng, 200)
    p, pg = rng.normal(size=(200, 3)), rng.normal(size=(200, 3))
    state = pose.to_tangent(p, q, pg, qg)
    assert np.all(np.linalg.norm(state[:, 3:], axis=1) <= math.pi + 1e-12)
    np.testing.assert_array_equal(state, pose.to_tangent(p, -q, pg, qg))
    np.testing.assert_allclose(state, pose.to_tangent(p, q, pg, -qg), atol=1e-12)
    p2, q2 = pose.from_tangent(state, pg, qg)
    np.testing.assert_allclose(p2, p, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(q2 * q, axis=1)), 1.0, atol=1e-12)  # same rotation, either sign
    # and the other way: a tangent state within the log map's range comes back unchanged
    r = rng.normal(size=(200, 3))
    r *= (rng.uniform(0, math.pi - 1e-3, 200) / np.linalg.norm(r, axis=1))[:, None]
    s = np.concatenate([rng.normal(size=(200, 3)), r], axis=1)
    np.testing.assert_allclose(pose.to_tangent(*pose.from_tangent(s, pg, qg), pg, qg), s, atol=1e-9)


def test_tangent_state_matches_the_pose_datasets_definition():
    rng = np.random.default_rng(1)
    from dsbench.ur5e.datasets import to_goal_frame

    tcp = np.concatenate([rng.normal(size=(50, 3)), rotations.quat_to_rotvec(random_quats(rng, 50))], axis=1)
    goal = np.concatenate([rng.normal(size=(50, 3)), rotations.quat_to_rotvec(random_quats(rng, 50))], axis=1)
    ours = pose.to_tangent(tcp[:, :3], rotations.rotvec_to_quat(tcp[:, 3:]), goal[:, :3],
                           rotations.rotvec_to_quat(goal[:, 3:]))
    np.testing.assert_allclose(ours, to_goal_frame(tcp, goal, pose=True), atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 1e-6, 0.4, 2.0, math.pi - 1e-3, math.pi])
def test_left_jacobian_maps_rotation_vector_rates_to_angular_velocity(theta):
    rng = np.random.default_rng(2)
    axis = rng.normal(size=3)
    r = axis / np.linalg.norm(axis) * theta
    rdot = rng.normal(size=3)
    h = 1e-6
    numeric = rotations.matrix_to_rotvec(rotations.rotvec_to_matrix(r + h * rdot) @ rotations.rotvec_to_matrix(r).T) / h
    omega = pose.tangent_to_angular(r, rdot)
    np.testing.assert_allclose(omega, numeric, atol=2e-5)
    np.testing.assert_allclose(omega, pose.left_jacobian(r) @ rdot, atol=1e-12)
    np.testing.assert_allclose(pose.angular_to_tangent(r, omega), rdot, atol=1e-9)
    if theta > 0.5:
        assert np.linalg.norm(omega - rdot) > 0.05 * np.linalg.norm(rdot), "identity would be wrong here"


def test_antipodal_quaternion_gives_the_same_command():
    rng = np.random.default_rng(3)
    A = -np.eye(6) + 0.3 * rng.normal(size=(6, 6))
    policy = pose.PosePolicy(Fixed(A))
    qg = random_quats(rng, 1)[0]
    for q in random_quats(rng, 20):
        p, pg = rng.normal(size=3), rng.normal(size=3)
        commands = []
        for sign in (1.0, -1.0):
            state = pose.to_tangent(p, sign * q, pg, qg)
            Rg = rotations.quat_to_matrix(qg)
            commands.append(policy.twist(rotations.quat_to_matrix(sign * q), p, Rg, pg, state))
        np.testing.assert_array_equal(commands[0], commands[1])


def _integrate(policy, R, p, Rg, pg, seconds=8.0, dt=0.002):
    """The TCP driven kinematically by the policy's twist."""
    for _ in range(int(seconds / dt)):
        twist = policy.twist(R, p, Rg, pg)
        p = p + twist[:3] * dt
        R = rotations.rotvec_to_matrix(twist[3:] * dt) @ R
    return R, p


@pytest.mark.parametrize("shared", [False, True])
def test_policy_converges_to_a_goal_orientation_170_degrees_away(shared):
    rng = np.random.default_rng(4)
    Rg = rotations.rotvec_to_matrix(np.array([0.3, -1.1, 0.6]))
    axis = rng.normal(size=3)
    R0 = Rg @ rotations.rotvec_to_matrix(axis / np.linalg.norm(axis) * math.radians(170))
    pg = np.array([0.4, -0.2, 0.3])
    if shared:
        A = -np.eye(6)
        A[:3, 3:] = 0.2 * rng.normal(size=(3, 3))  # orientation error also moves the position
        learner = Fixed(A)
    else:
        learner = Fixed(-1.5 * np.eye(3))
    policy = pose.PosePolicy(learner)
    assert policy.shared is shared
    assert math.degrees(np.linalg.norm(policy.state(R0, pg, Rg, pg)[3:])) == pytest.approx(170)
    R, p = _integrate(policy, R0, pg + np.array([0.2, 0.1, -0.1]), Rg, pg, seconds=12.0)
    angle = np.linalg.norm(rotations.matrix_to_rotvec(Rg.T @ R))
    assert math.degrees(angle) < 0.01
    assert np.linalg.norm(p - pg) < 1e-4


def test_fixed_orientation_law_turns_about_the_error_axis_and_stops_at_the_goal():
    policy = pose.PosePolicy(Fixed(-np.eye(3)))
    Rg = rotations.rotvec_to_matrix(np.array([0.2, 0.5, -0.4]))
    r = np.array([0.0, 2.5, 0.0])
    twist = policy.twist(Rg @ rotations.rotvec_to_matrix(r), np.zeros(3), Rg, np.zeros(3))
    np.testing.assert_allclose(twist[3:], -pose.ORIENTATION_RATE * Rg @ r, atol=1e-12)
    np.testing.assert_array_equal(policy.twist(Rg, np.ones(3), Rg, np.ones(3)), np.zeros(6))


def test_feedforward_keeps_a_tcp_still_in_a_moving_goal_frame():
    rng = np.random.default_rng(5)
    v, w = rng.normal(size=3), rng.normal(size=3)
    Rg, pg = rotations.rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3)
    R, p = rotations.rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3)
    policy = pose.PosePolicy(Fixed(-np.eye(6)))
    before = policy.state(R, p, Rg, pg)
    ff = policy.feedforward(p, pg, v, w)
    dt = 1e-6
    step = lambda rot, pos, lin, ang: (rotations.rotvec_to_matrix(ang * dt) @ rot, pos + lin * dt)
    after = policy.state(*step(R, p, ff[:3], ff[3:]), *step(Rg, pg, v, w))
    np.testing.assert_allclose((after - before) / dt, 0.0, atol=1e-4)


def test_pose_policy_rejects_other_dimensions():
    with pytest.raises(ValueError, match="3-D positions or 6-D poses"):
        pose.PosePolicy(LinearDS().fit(toy_demos(3, 80)))
