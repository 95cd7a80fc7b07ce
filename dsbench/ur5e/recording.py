"""Recording demonstrations at 500 Hz in the CSV layout of ur_rtde's ``startFileRecording``.

Columns: ``timestamp`` (s), ``actual_q_0..5`` (rad), ``actual_TCP_pose_0..5`` (m, rotation
vector in rad, base frame): the names and meaning of ur_rtde's, so a real arm's recording has
them too. One column group is added: ``goal_TCP_pose_0..5``, the task's TCP goal pose at that
instant (base frame, UR convention), which the scene knows and a real recording lacks.

Values are written rounded to 1e-6 (1 um, 1 urad) and the timestamp to 1e-3 s (the 2 ms period
is exact): a recording regenerated with the same command is byte-identical.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsbench.errors import DsbenchError
from dsbench.files import atomic_write_text
from dsbench.robot import rotations
from dsbench.ur5e import model
from dsbench.ur5e.demonstrator import Reference, SliderControls, Style, scripted_demo, teleop_demo
from dsbench.ur5e.scenes import SCENES, DockingScene, TargetMotion
from dsbench.ur5e.sim import UR5eSim
from dsbench.ur5e.tasks import start_axis

Q_COLUMNS = [f"actual_q_{i}" for i in range(6)]
TCP_COLUMNS = [f"actual_TCP_pose_{i}" for i in range(6)]
GOAL_COLUMNS = [f"goal_TCP_pose_{i}" for i in range(6)]
COLUMNS = ["timestamp", *Q_COLUMNS, *TCP_COLUMNS, *GOAL_COLUMNS]
TASKS = tuple(SCENES)
MAX_TRIES = 50  # plans per demo before giving up (a plan is dropped when the arm touches the satellite)


class Recorder:
    """Rows of the arm's state and the goal pose, one per control period."""

    def __init__(self, robot: UR5eSim, scene):
        self.robot = robot
        self.scene = scene
        self.rows: list[np.ndarray] = []

    def clear(self) -> None:
        self.rows = []

    def sample(self) -> None:
        t = self.robot.time()
        goal = rotations.matrix_to_pose(self.scene.goal(t))
        self.rows.append(np.concatenate([[t], self.robot.joint_positions(), self.robot.tcp_pose(), goal]))

    def table(self) -> np.ndarray:
        return np.array(self.rows)

    def write_csv(self, path) -> Path:
        """Write atomically (a temporary file renamed into place): never a half-written file."""
        path = Path(path)
        table = self.table()
        table[:, 0] -= table[0, 0]
        lines = [",".join(COLUMNS)]
        for row in table:
            lines.append(f"{row[0]:.3f}," + ",".join(_fmt(v) for v in row[1:]))
        return atomic_write_text(path, "\n".join(lines) + "\n")


def _fmt(v: float) -> str:
    s = f"{v:.6f}"
    return "0.000000" if s == "-0.000000" else s


def demo_rng(seed: int, index: int) -> np.random.Generator:
    """Demo ``index`` of a seed draws from its own stream: any one demo regenerates alone."""
    return np.random.default_rng([seed, index])


def build_scene(task: str, robot: UR5eSim, rng: np.random.Generator):
    if task == "ur5e/docking":
        return DockingScene(robot, TargetMotion.random(DockingScene.TARGET_POSE, rng))
    return SCENES[task](robot)


def scripted_recording(task: str, seed: int, index: int, *, gui: bool = False,
                       tcp_offset: float = model.DEFAULT_TCP_OFFSET, style: Style = Style()) -> Recorder:
    """Demo ``index`` of ``seed`` by the scripted demonstrator, each try in a fresh simulation."""
    rng = demo_rng(seed, index)
    for _ in range(MAX_TRIES):
        robot = UR5eSim(gui=gui, tcp_offset=tcp_offset)
        robot.connect()
        try:
            scene = build_scene(task, robot, rng)
            reference = Reference.random(scene.approach, rng, style, start_axis=start_axis(task))
            recorder = Recorder(robot, scene)
            if scripted_demo(robot, scene, reference, style, recorder.sample):
                return recorder
        except ValueError:  # the start is out of reach: plan another
            pass
        finally:
            robot.disconnect()
    raise DsbenchError(f"{task}: no collision-free demonstration in {MAX_TRIES} plans (seed {seed}, demo {index})")


def demo_path(out: Path, index: int) -> Path:
    return Path(out) / f"demo_{index:03d}.csv"


def record(task: str, *, n: int = 7, seed: int = 0, out, mode: str = "scripted", gui: bool = False,
           tcp_offset: float = model.DEFAULT_TCP_OFFSET, log=print) -> list[Path]:
    """Record ``n`` demonstrations of ``task`` into ``out`` as demo_000.csv, demo_001.csv, ..."""
    if task not in SCENES:
        raise DsbenchError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    if n < 1:
        raise DsbenchError(f"--n must be at least 1, got {n}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if mode == "scripted":
        for i in range(n):
            path = scripted_recording(task, seed, i, gui=gui, tcp_offset=tcp_offset).write_csv(demo_path(out, i))
            written.append(path)
            log(f"{path}")
        return written
    if mode != "teleop":
        raise DsbenchError(f"unknown mode {mode!r}; choose scripted or teleop")
    robot = UR5eSim(gui=True, tcp_offset=tcp_offset)
    with robot:
        scene = build_scene(task, robot, demo_rng(seed, 0))
        controls = SliderControls(robot)
        recorder = Recorder(robot, scene)
        log(f"{task}: move the TCP with the sliders; start / finish / discard / quit with the buttons")
        while len(written) < n:
            done = teleop_demo(robot, scene, controls, Style(), recorder.clear, recorder.sample)
            if done is None:
                break
            path = recorder.write_csv(demo_path(out, len(written)))
            written.append(path)
            log(f"{path}")
    return written
