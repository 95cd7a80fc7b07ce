"""A fair task (DESIGN §7): starts, straight paths, goals and demonstrations lie in the dexterous workspace.

Manipulability √det(J Jᵀ) at least twice the kinematic guard's threshold everywhere, and every joint at
least JOINT_CLEARANCE from its end of travel (five times the guard's margin).
"""

import math

import numpy as np
import pandas as pd
import pytest

from dsbench.ur5e import model, scenes, tasks
from dsbench.ur5e.datasets import DATA_DIR, TASK_DIRS
from dsbench.ur5e.demonstrator import local_transform
from dsbench.ur5e.sim import HOME_Q

OFFSET = model.DEFAULT_TCP_OFFSET
MIN_M = 2 * model.MIN_MANIPULABILITY
JOINT_CLEARANCE = 5 * model.JOINT_MARGIN  # rad from ±2π
LINE_SAMPLES = 25


def _ok(q, where):
    m = model.manipulability(q, OFFSET)
    assert m >= MIN_M, f"{where}: manipulability {m:.4f} < {MIN_M}"
    assert np.max(np.abs(q)) <= model.JOINT_LIMIT - JOINT_CLEARANCE, f"{where}: joints {np.round(q, 3)}"
    return m


@pytest.mark.parametrize("task", tasks.TASKS)
def test_every_start_and_the_straight_line_from_it_to_the_goal_are_dexterous(task):
    goal = tasks.GOALS[task]
    _ok(model.inverse_kinematics(goal, HOME_Q, OFFSET), f"{task} goal")
    for i, state in enumerate(tasks.starts(task)):
        q = tasks.start_joints(goal, state, OFFSET)  # the joints a run starts from
        _ok(q, f"{task} start {i}")
        # the straight line in the goal frame: position and rotation vector shrink together to the goal
        for lam in np.linspace(0.0, 1.0, LINE_SAMPLES):
            q = model.inverse_kinematics(goal @ local_transform((1 - lam) * state), q, OFFSET)
            _ok(q, f"{task} start {i}, {lam:.2f} of the way")


def test_the_pushed_grasp_goal_stays_dexterous_in_every_push_direction():
    q_goal = model.inverse_kinematics(tasks.GOALS["ur5e/grasp"], HOME_Q, OFFSET)
    shift, yaw = tasks.DISPLACEMENT
    for d, y in scenes.SatellitePush.candidates(shift, yaw):
        push = scenes.SatellitePush(scenes.GraspScene.SATELLITE_POSE, d, y, tasks.PERTURB_AT)
        q = q_goal
        for pose in push.swept():
            q = model.inverse_kinematics(pose @ scenes.handle_grasp(scenes.TARGET), q, OFFSET)
            _ok(q, f"grasp goal pushed by {d}")


def test_the_drifting_docking_goal_stays_dexterous_over_every_sweep_run():
    offset = scenes.docked(scenes.TARGET, scenes.CHASER) @ scenes.handle_grasp(scenes.CHASER)
    q_goal = model.inverse_kinematics(tasks.GOALS["ur5e/docking"], HOME_Q, OFFSET)
    for index in range(8):  # the sweep's seed 0: each start draws its target motion from [0, index + 1]
        motion = scenes.TargetMotion.random(scenes.DockingScene.TARGET_POSE, np.random.default_rng([0, index + 1]))
        for k, alternative in enumerate(motion.alternatives()):
            q = q_goal
            for t in np.arange(0.0, tasks.TIME_LIMIT + 1e-9, 0.25):
                q = model.inverse_kinematics(alternative.pose(t) @ offset, q, OFFSET)
                _ok(q, f"docking start {index} drift {k} at {t:.2f} s")


@pytest.mark.parametrize("task", tasks.TASKS)
def test_every_shipped_demonstration_is_dexterous(task):
    files = sorted((DATA_DIR / TASK_DIRS[task]).glob("demo_*.csv"))
    assert len(files) == 7
    for f in files:
        q = pd.read_csv(f)[[f"actual_q_{i}" for i in range(6)]].to_numpy()
        worst = min(model.manipulability(row, OFFSET) for row in q[::5])
        assert worst >= MIN_M, f"{f.name}: manipulability down to {worst:.4f}"
        assert np.max(np.abs(q)) <= model.JOINT_LIMIT - JOINT_CLEARANCE, f.name


def test_goal_orientations_stay_away_from_a_half_turn():
    for task in tasks.TASKS:
        angle = np.linalg.norm(model.matrix_to_rotvec(tasks.GOALS[task][:3, :3]))
        assert angle < math.pi - 0.5, f"{task}: the UR rotation vector flips near a half turn"
