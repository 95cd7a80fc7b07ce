import math

import numpy as np
import pytest

from dsbench.robot import rotations
from dsbench.ur5e.scenes import CHASER, DockingScene, GraspScene, PoseStream, TargetMotion, handle_grasp
from dsbench.ur5e.sim import UR5eSim


def test_grasp_goal_is_the_handle_and_stands_still():
    with UR5eSim() as robot:
        scene = GraspScene(robot)
        assert np.array_equal(scene.goal(0.0), scene.goal(5.0))
        angle = np.linalg.norm(rotations.matrix_to_rotvec(scene.goal(0.0)[:3, :3]))
        assert angle < math.pi - 0.5, "goal orientation too close to a half turn (UR rotation vectors flip there)"


def test_docking_goal_moves_with_the_target():
    rng = np.random.default_rng(0)
    motion = TargetMotion.random(DockingScene.TARGET_POSE, rng)
    with UR5eSim() as robot:
        scene = DockingScene(robot, motion)
        for t in (0.0, 1.0, 3.0):
            rel = np.linalg.inv(scene.target_pose(t)) @ scene.goal(t)
            np.testing.assert_allclose(rel, np.linalg.inv(scene.target_pose(0)) @ scene.goal(0), atol=1e-12)
        drift = np.linalg.norm(scene.target_pose(1.0)[:3, 3] - scene.target_pose(0.0)[:3, 3])
        assert drift == pytest.approx(np.linalg.norm(motion.velocity), rel=3e-3)
        turn = np.linalg.norm(rotations.matrix_to_rotvec(scene.target_pose(1.0)[:3, :3] @ scene.target_pose(0.0)[:3, :3].T))
        assert turn == pytest.approx(np.linalg.norm(motion.spin), rel=3e-3)
        assert np.linalg.norm(scene.target_pose(1e4)[:3, 3] - scene.target_pose(0)[:3, 3]) < 0.2, "stays in reach"
        # the held satellite rides with the TCP, held by its handle
        import pybullet as pb

        for _ in range(20):
            robot.speed_l([0.05, 0, 0, 0, 0, 0], 5.0)
            robot.wait_period()
        pos, orn = pb.getBasePositionAndOrientation(scene.chaser, physicsClientId=robot.client)
        expected = robot.tcp_transform() @ np.linalg.inv(handle_grasp(CHASER))
        np.testing.assert_allclose(pos, expected[:3, 3], atol=1e-6)
        np.testing.assert_allclose(rotations.quat_to_matrix(np.array(orn)), expected[:3, :3], atol=1e-6)
        assert not robot.is_protective_stopped()
        stamp, seen = scene.stream(rate_hz=100.0).poll(robot.time())
        assert stamp == pytest.approx(0.04) and np.array_equal(seen, scene.target_pose(stamp))


def _truth(t):
    m = np.eye(4)
    m[:3, 3] = [t, 0.0, 0.0]
    m[:3, :3] = rotations.rotvec_to_matrix(np.array([0.0, 0.0, 0.1 * t]))
    return m


def _run(stream, seconds=20.0, dt=0.002):
    stamps, errs_p, errs_r = [], [], []
    for k in range(int(seconds / dt) + 1):
        got = stream.poll(k * dt)
        if got is not None and (not stamps or got[0] != stamps[-1]):
            stamp, m = got
            stamps.append(stamp)
            truth = _truth(stamp)
            errs_p.append(m[:3, 3] - truth[:3, 3])
            errs_r.append(rotations.matrix_to_rotvec(m[:3, :3] @ truth[:3, :3].T))
    return np.array(stamps), np.array(errs_p), np.array(errs_r)


def test_clean_stream_is_the_truth_at_100_hz():
    stamps, ep, er = _run(PoseStream(_truth), seconds=2.0)
    np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-12)
    assert len(stamps) == 201
    assert np.max(np.abs(ep)) == 0.0 and np.max(np.abs(er)) < 1e-12


def test_stream_noise_and_dropouts_are_as_configured():
    stream = PoseStream(_truth, noise_pos=0.002, noise_rot=0.01, dropout=0.2, seed=3)
    stamps, ep, er = _run(stream)
    delivered = len(stamps) / 2001
    assert delivered == pytest.approx(0.8, abs=0.03)
    assert np.max(np.diff(stamps)) > 0.011, "dropouts leave gaps in the stream"
    np.testing.assert_allclose(ep.std(axis=0), 0.002, rtol=0.1)
    np.testing.assert_allclose(er.std(axis=0), 0.01, rtol=0.1)
    assert np.abs(ep.mean()) < 2e-4
    # the consumer holds the last sample: it is never newer than now, and stale by at most the gap
    again = PoseStream(_truth, noise_pos=0.002, noise_rot=0.01, dropout=0.2, seed=3)
    assert again.poll(0.5)[0] <= 0.5
    same, ep2, _ = _run(PoseStream(_truth, noise_pos=0.002, noise_rot=0.01, dropout=0.2, seed=3))
    assert np.array_equal(same, stamps) and np.array_equal(ep2, ep), "a seed fixes the stream"


def test_stream_rejects_bad_settings_and_time_going_back():
    with pytest.raises(ValueError):
        PoseStream(_truth, dropout=1.0)
    stream = PoseStream(_truth)
    stream.poll(1.0)
    with pytest.raises(ValueError):
        stream.poll(0.5)
