import math

import numpy as np
import pytest

from dsbench.robot import rotations
from dsbench.ur5e import model
from dsbench.ur5e.sim import HOME_Q, UR5eSim

# the published UR5e DH table, written out again here so a typo in the model shows
D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
ALPHA = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]


def dh_closed_form(q):
    out = np.eye(4)
    for i in range(6):
        ct, st, ca, sa = math.cos(q[i]), math.sin(q[i]), math.cos(ALPHA[i]), math.sin(ALPHA[i])
        out = out @ np.array([[ct, -st * ca, st * sa, A[i] * ct],
                              [st, ct * ca, -ct * sa, A[i] * st],
                              [0.0, sa, ca, D[i]],
                              [0.0, 0.0, 0.0, 1.0]])
    return out


def test_pybullet_model_matches_dh_closed_form_over_1000_configs():
    import pybullet as pb

    rng = np.random.default_rng(0)
    qs = rng.uniform(-model.JOINT_LIMIT, model.JOINT_LIMIT, (1000, 6))
    with UR5eSim(gravity=False) as robot:
        c, body = robot.client, robot.robot_id
        worst_pos = worst_rot = 0.0
        for q in qs:
            for j in range(6):
                pb.resetJointState(body, j, q[j], physicsClientId=c)
            state = pb.getLinkState(body, 6, computeForwardKinematics=True, physicsClientId=c)  # tool0
            ref = dh_closed_form(q)
            m = rotations.quat_to_matrix(np.array(state[5]))
            worst_pos = max(worst_pos, np.max(np.abs(np.array(state[4]) - ref[:3, 3])))
            worst_rot = max(worst_rot, np.linalg.norm(rotations.matrix_to_rotvec(ref[:3, :3].T @ m)))
    assert worst_pos < 1e-6, f"tool0 position off the DH closed form by {worst_pos:.3g} m"
    assert worst_rot < 1e-6, f"tool0 orientation off the DH closed form by {worst_rot:.3g} rad"
    np.testing.assert_allclose(model.forward_kinematics(qs[:50]), [dh_closed_form(q) for q in qs[:50]], atol=1e-12)


def test_tcp_link_sits_tcp_offset_along_tool_z():
    import pybullet as pb

    with UR5eSim(tcp_offset=0.2) as robot:
        state = pb.getLinkState(robot.robot_id, 10, computeForwardKinematics=True, physicsClientId=robot.client)
        ref = dh_closed_form(HOME_Q)
        np.testing.assert_allclose(state[4], ref[:3, 3] + 0.2 * ref[:3, 2], atol=1e-6)
        np.testing.assert_allclose(robot.tcp_transform(), model.forward_kinematics(HOME_Q, 0.2), atol=1e-9)


def test_jacobian_matches_finite_differences_of_the_fk():
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.4])
    jac, _ = model.jacobian(q, 0.14)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        t1, t0 = model.forward_kinematics(q + dq, 0.14), model.forward_kinematics(q - dq, 0.14)
        np.testing.assert_allclose((t1[:3, 3] - t0[:3, 3]) / (2 * h), jac[:3, j], atol=1e-7)
        w = rotations.matrix_to_rotvec(t1[:3, :3] @ t0[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(w, jac[3:, j], atol=1e-7)


def test_inverse_kinematics_stays_on_the_seed_branch():
    target = model.forward_kinematics(np.array([0.2, -1.4, 1.7, -1.8, -1.6, 0.3]), 0.14)
    q = model.inverse_kinematics(target, HOME_Q, 0.14)
    np.testing.assert_allclose(model.forward_kinematics(q, 0.14), target, atol=1e-9)
    assert np.all(np.abs(q - HOME_Q) <= math.pi)
    far = target.copy()
    far[:3, 3] = [2.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="did not converge"):
        model.inverse_kinematics(far, HOME_Q, 0.14)


def test_urdf_declares_the_ur5e_limits_and_masses():
    import pybullet as pb

    with UR5eSim() as robot:
        infos = [pb.getJointInfo(robot.robot_id, j, physicsClientId=robot.client) for j in range(6)]
        masses = [pb.getDynamicsInfo(robot.robot_id, j, physicsClientId=robot.client)[0] for j in range(6)]
    for info in infos:
        assert info[8] == pytest.approx(-2 * math.pi) and info[9] == pytest.approx(2 * math.pi)
        assert info[11] == pytest.approx(math.pi)
    assert masses == pytest.approx(list(model.LINK_MASS[1:]))
