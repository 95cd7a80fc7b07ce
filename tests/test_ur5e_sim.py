import math
import re

import numpy as np
import pytest

from dsbench.robot import Robot, SafetyStatus, rotations
from dsbench.ur5e import model
from dsbench.ur5e.scenes import GraspScene
from dsbench.ur5e.sim import HOME_Q, UR5eSim, dls_joint_speeds, sim_steps_per_second


def run(robot, twist, steps, acceleration=2.0):
    for _ in range(steps):
        robot.speed_l(twist, acceleration)
        robot.wait_period()


def test_is_a_robot_and_reports_ur_conventions():
    with UR5eSim() as robot:
        assert isinstance(robot, Robot) and robot.period == 0.002
        np.testing.assert_allclose(robot.joint_positions(), HOME_Q, atol=1e-12)
        pose = robot.tcp_pose()
        np.testing.assert_allclose(rotations.pose_to_matrix(pose), model.forward_kinematics(HOME_Q, 0.14), atol=1e-12)
        assert robot.safety_status() is SafetyStatus.NORMAL
        assert robot.time() == 0.0
        robot.wait_period()
        assert robot.time() == pytest.approx(0.002)
    assert not robot.connected


def test_speed_l_moves_the_tcp_at_the_commanded_velocity():
    twist = np.array([0.05, -0.03, 0.02, 0.0, 0.0, 0.1])
    with UR5eSim() as robot:
        run(robot, twist, 100)  # ramp up at 2 m/s^2 takes 25 ms
        p0, r0, t0 = robot.tcp_pose()[:3], robot.tcp_transform()[:3, :3], robot.time()
        run(robot, twist, 250)
        dt = robot.time() - t0
        v = (robot.tcp_pose()[:3] - p0) / dt
        w = rotations.matrix_to_rotvec(robot.tcp_transform()[:3, :3] @ r0.T) / dt
        assert np.linalg.norm(v - twist[:3]) < 0.01 * np.linalg.norm(twist[:3]), v
        assert np.linalg.norm(w - twist[3:]) < 0.01 * np.linalg.norm(twist[3:]), w
        np.testing.assert_allclose(robot.tcp_speed(), twist, atol=2e-3)


def test_speed_l_respects_its_acceleration_bound():
    with UR5eSim() as robot:
        run(robot, [0.2, 0, 0, 0, 0, 0], 25, acceleration=1.0)  # 50 ms at 1 m/s^2: 0.05 m/s
        assert robot.tcp_speed()[0] == pytest.approx(0.05, abs=0.005)


def test_joint_speeds_are_clipped_to_pi_keeping_the_direction():
    jac, _ = model.jacobian(HOME_Q, 0.14)
    twist = np.array([3.0, 1.0, -2.0, 0.0, 0.0, 0.0])
    qd = dls_joint_speeds(jac, twist)
    assert np.max(np.abs(qd)) == pytest.approx(math.pi)
    v = jac @ qd
    assert np.dot(v[:3], twist[:3]) / (np.linalg.norm(v[:3]) * np.linalg.norm(twist[:3])) > 0.999
    with UR5eSim() as robot:
        run(robot, twist, 100, acceleration=100.0)
        assert np.max(np.abs(robot.joint_velocities())) <= math.pi * 1.01


def test_servo_l_reaches_the_pose():
    with UR5eSim() as robot:
        target = model.forward_kinematics(HOME_Q + np.array([0.2, -0.1, 0.15, 0.1, -0.2, 0.3]), 0.14)
        for _ in range(1000):
            robot.servo_l(rotations.matrix_to_pose(target), lookahead_time=0.05)
            robot.wait_period()
        err = robot.tcp_transform()
        assert np.linalg.norm(err[:3, 3] - target[:3, 3]) < 1e-5
        assert np.linalg.norm(rotations.matrix_to_rotvec(err[:3, :3] @ target[:3, :3].T)) < 1e-4


def test_contact_with_the_scene_is_a_protective_stop():
    with UR5eSim() as robot:
        scene = GraspScene(robot)
        into = scene.goal(0.0)[:3, 3] - robot.tcp_pose()[:3]
        for _ in range(3000):
            robot.speed_l(np.concatenate([0.2 * into / np.linalg.norm(into), np.zeros(3)]) * 1.5, 2.0)
            robot.wait_period()
            if robot.is_protective_stopped():
                break
        assert robot.is_protective_stopped(), "driving the gripper through the satellite must stop the arm"
        # and says what touched what: one of the arm's links and the satellite, and how deep
        touched, _, what = robot.stop_reason.partition(" touched ")
        links = re.findall(r'<link name="([^"]+)"', model.urdf())
        assert touched in links and what.startswith("satellite/") and what.endswith(" mm deep"), robot.stop_reason
        run(robot, [0.1, 0, 0, 0, 0, 0], 50)
        assert np.linalg.norm(robot.tcp_speed()) < 0.01, "a stopped arm ignores motion commands"
        robot.unlock_protective_stop()
        assert robot.safety_status() is SafetyStatus.NORMAL


def test_joint_limit_is_a_protective_stop():
    q0 = HOME_Q.copy()
    q0[5] = model.JOINT_LIMIT - 0.01
    with UR5eSim(q0=q0) as robot:
        jac, _ = model.jacobian(q0, 0.14)
        run(robot, jac @ np.array([0, 0, 0, 0, 0, 1.0]), 200, acceleration=50.0)
        assert robot.is_protective_stopped() and robot.stop_reason.startswith("joint wrist_3 at ")
        assert np.all(np.abs(robot.joint_positions()) <= model.JOINT_LIMIT)


def test_gripper_opens_and_closes():
    with UR5eSim() as robot:
        assert robot.gripper_opening() == pytest.approx(2 * model.GRIPPER_STROKE, abs=1e-3)
        robot.gripper_close()
        for _ in range(500):
            robot.wait_period()
        assert robot.gripper_opening() < 2e-3
        robot.gripper_open()
        for _ in range(500):
            robot.wait_period()
        assert robot.gripper_opening() == pytest.approx(2 * model.GRIPPER_STROKE, abs=1e-3)


def test_bad_commands_are_refused():
    with UR5eSim() as robot:
        with pytest.raises(ValueError):
            robot.speed_l([np.nan, 0, 0, 0, 0, 0])
        with pytest.raises(ValueError):
            robot.speed_l(np.zeros(6), acceleration=0.0)


def test_sim_steps_per_second_measures_something():
    assert sim_steps_per_second(seconds=0.1) > 0
