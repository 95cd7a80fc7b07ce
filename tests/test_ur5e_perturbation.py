"""Perturbations as a person makes them: continuous pushes and drifts whose swept volume clears the arm."""

import numpy as np
import pybullet as pb

from dsbench.ur5e import model, scenes, tasks
from dsbench.ur5e.sim import HOME_Q, UR5eSim

OFFSET = model.DEFAULT_TCP_OFFSET


def _at_start(robot, task, index):
    robot.reset_joints(tasks.start_joints(tasks.GOALS[task], tasks.starts(task)[index], OFFSET))


def test_the_swept_volume_check_rejects_a_path_through_the_arm_and_accepts_a_clear_one():
    with UR5eSim() as robot:
        scene = scenes.GraspScene(robot)
        _at_start(robot, "ur5e/grasp", 0)
        base = scenes.GraspScene.SATELLITE_POSE
        # a push that carries the satellite's bus through the gripper (its centre ends at the TCP)
        into = robot.tcp_transform()[:3, 3] - base[:3, 3]
        through = scenes.SatellitePush(base, into, 0.0, 1.0)
        assert not scenes.sweep_clears(robot, scene.satellite, through.swept())
        assert scenes.sweep_clearance(robot, scene.satellite, through.swept()) < 0.0  # it really overlaps
        clear = scenes.SatellitePush(base, -0.3 * into / np.linalg.norm(into) * 0.06, 0.0, 1.0)  # 6 cm away
        assert scenes.sweep_clears(robot, scene.satellite, clear.swept())
        # the check leaves the satellite where it was
        pos, _ = pb.getBasePositionAndOrientation(scene.satellite, physicsClientId=robot.client)
        np.testing.assert_allclose(pos, base[:3, 3], atol=1e-9)


def test_the_push_is_continuous_min_jerk_and_clears_the_arm():
    with UR5eSim() as robot:
        setup = tasks._Setup("ur5e/grasp", robot, tasks.CONDITIONS["ur5e/grasp"][1], [0, 1])
        _at_start(robot, "ur5e/grasp", 0)
        setup.arm_ready()
        positions, times = [], []
        for _ in range(int(1.6 / robot.period)):
            robot.stop()
            robot.wait_period()
            pos, _ = pb.getBasePositionAndOrientation(setup.scene.satellite, physicsClientId=robot.client)
            positions.append(pos)
            times.append(robot.time())
        positions, times = np.array(positions), np.array(times)
        assert setup.push is not None and setup.perturbation.startswith("pushed")
        step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
        moving = times[1:][step > 0]
        assert moving[0] >= tasks.PERTURB_AT and moving[-1] <= tasks.PERTURB_AT + scenes.PUSH_DURATION + 1e-9
        # peak speed of a min-jerk move of d over T is 1.875 d / T: about 0.6 mm per 2 ms cycle, never a jump
        d = np.linalg.norm(tasks.DISPLACEMENT[0])
        assert step.max() <= 1.875 * d / scenes.PUSH_DURATION * robot.period * 1.05
        np.testing.assert_allclose(np.linalg.norm(positions[-1] - positions[0]), d, rtol=1e-6)
        assert not robot.is_protective_stopped()
        # the goal the task scores against follows the satellite
        np.testing.assert_allclose(setup.goal(times[-1])[:3, 3],
                                   (setup.push.pose(times[-1]) @ scenes.handle_grasp(scenes.TARGET))[:3, 3])


def test_no_push_sweeps_into_a_gripper_at_the_handle_it_is_withheld():
    with UR5eSim() as robot:
        setup = tasks._Setup("ur5e/grasp", robot, tasks.CONDITIONS["ur5e/grasp"][1], [0, 1])
        robot.reset_joints(model.inverse_kinematics(tasks.GOALS["ur5e/grasp"], HOME_Q, OFFSET))  # open, round the bar
        for _ in range(int(1.2 / robot.period)):
            robot.stop()
            robot.wait_period()
        assert setup.push is None and setup.perturbation.startswith("withheld")
        assert "perturbation_withheld" in setup.events
        assert np.array_equal(setup.goal(1.2), tasks.GOALS["ur5e/grasp"])


def test_a_push_blocked_one_way_goes_the_first_clear_way_of_the_rule():
    with UR5eSim() as robot:
        scene = scenes.GraspScene(robot)
        base = scenes.GraspScene.SATELLITE_POSE
        goal = tasks.GOALS["ur5e/grasp"]
        shift, yaw = tasks.DISPLACEMENT
        q_goal = model.inverse_kinematics(goal, HOME_Q, OFFSET)

        def verdicts(above):  # the open gripper this far above the handle, on the approach axis
            m = goal.copy()
            m[:3, 3] -= above * goal[:3, 2]
            robot.reset_joints(model.inverse_kinematics(m, q_goal, OFFSET))
            return [scenes.sweep_clears(robot, scene.satellite, scenes.SatellitePush(base, d, y, 1.0).swept())
                    for d, y in scenes.SatellitePush.candidates(shift, yaw)]

        assert verdicts(0.09) == [True] * 4  # well above: the nominal push
        assert verdicts(0.03)[:2] == [False, True]  # 3 cm above: the nominal push tilts up into it; the mirror clears
        assert verdicts(0.0) == [False] * 4  # round the bar: no push (withheld)


def test_the_docking_target_never_drifts_towards_the_chaser_and_its_sweep_clears_the_arm():
    port = scenes.DockingScene.TARGET_POSE[:3, :3] @ np.array([1.0, 0.0, 0.0])
    for k in range(200):
        motion = scenes.TargetMotion.random(scenes.DockingScene.TARGET_POSE, np.random.default_rng([k, 3]))
        assert motion.velocity @ port <= 1e-12
        assert 0.008 - 1e-12 <= np.linalg.norm(motion.velocity) <= 0.016 + 1e-12
    for index in range(8):
        with UR5eSim() as robot:
            setup = tasks._Setup("ur5e/docking", robot, tasks.CONDITIONS["ur5e/docking"][0], [0, index + 1])
            _at_start(robot, "ur5e/docking", index)
            setup.arm_ready()
            assert scenes.sweep_clears(robot, setup.scene.target, setup.scene.motion.swept(tasks.TIME_LIMIT)), index
            # continuous: the target moves at most its drift plus its turn's sweep per cycle
            poses = [setup.scene.target_pose(t) for t in np.arange(0, 1.0, robot.period)]
            steps = np.linalg.norm(np.diff([p[:3, 3] for p in poses], axis=0), axis=1)
            assert steps.max() < 0.02 * robot.period
