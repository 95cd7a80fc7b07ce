import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dsbench import registry
from dsbench.errors import DataError
from dsbench.robot import rotations
from dsbench.ur5e import datasets, recording
from dsbench.ur5e.sim import pose_error

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = {task: sorted((ROOT / "datasets" / "ur5e" / task.split("/")[1]).glob("demo_*.csv")) for task in recording.TASKS}


@pytest.mark.parametrize("task", recording.TASKS)
def test_shipped_recordings_end_at_the_goal_within_joint_limits(task):
    files = SHIPPED[task]
    assert len(files) >= 7
    assert sum(f.stat().st_size for f in files) < 2.2e6
    for f in files:
        df = pd.read_csv(f)
        assert list(df.columns) == recording.COLUMNS
        t = df["timestamp"].to_numpy()
        np.testing.assert_allclose(np.diff(t), 0.002, atol=1e-9)  # 500 Hz
        last = df.iloc[-1]
        tcp = rotations.pose_to_matrix(last[recording.TCP_COLUMNS].to_numpy(dtype=float))
        goal = rotations.pose_to_matrix(last[recording.GOAL_COLUMNS].to_numpy(dtype=float))
        err = pose_error(goal, tcp)
        assert np.linalg.norm(err[:3]) < 1e-3, f"{f} ends {np.linalg.norm(err[:3]) * 1e3:.3f} mm from its goal"
        assert math.degrees(np.linalg.norm(err[3:])) < 0.5, f"{f} ends off the goal orientation"
        q = df[recording.Q_COLUMNS].to_numpy()
        assert np.max(np.abs(q)) <= 2 * math.pi
        qd = np.diff(q, axis=0) / np.diff(t)[:, None]
        assert np.max(np.abs(qd)) <= math.pi, f"{f} exceeds the joint speed limit"


@pytest.mark.parametrize("name,dim", [("ur5e/grasp", 3), ("ur5e/docking", 3), ("ur5e/grasp-pose", 6),
                                      ("ur5e/docking-pose", 6)])
def test_shipped_datasets_validate_and_reload_identically(name, dim):
    demos = registry.datasets().get(name)()
    again = registry.datasets().get(name)()
    assert demos.dim == dim and len(demos) >= 7 and demos.units == ("m", "s")
    for a, b in zip(demos, again):
        assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x) and np.array_equal(a.xd, b.xd)
        np.testing.assert_allclose(np.diff(a.t), 0.01, atol=1e-9)  # every 5th sample of 500 Hz
        assert np.linalg.norm(a.x[-1, :3]) < 1e-3
        if dim == 6:
            assert np.linalg.norm(a.x[-1, 3:]) < math.radians(0.5)
    assert np.array_equal(demos.goal, np.zeros(dim))


def test_pose_variant_extends_the_position_variant_with_the_rotation_to_the_goal():
    pos, full = registry.datasets().get("ur5e/docking")(), registry.datasets().get("ur5e/docking-pose")()
    for a, b in zip(pos, full):
        assert np.array_equal(a.x, b.x[:, :3])
    df = pd.read_csv(SHIPPED["ur5e/docking"][0])
    tcp, goal = df[recording.TCP_COLUMNS].to_numpy(), df[recording.GOAL_COLUMNS].to_numpy()
    i = (len(df) - 1) % 5  # the first kept sample: counted back from the last in steps of 5
    expected_r = (rotations.quat_conj(rotations.rotvec_to_quat(goal[i, 3:])))
    expected_r = rotations.quat_log(rotations.quat_mul(expected_r, rotations.rotvec_to_quat(tcp[i, 3:])))
    np.testing.assert_allclose(full.demos[0].x[0, 3:], expected_r, atol=1e-12)
    rg = rotations.rotvec_to_matrix(goal[i, 3:])
    np.testing.assert_allclose(full.demos[0].x[0, :3], rg.T @ (tcp[i, :3] - goal[i, :3]), atol=1e-12)


def test_regenerating_a_demo_is_byte_identical_on_one_machine_and_matches_the_shipped_file(tmp_path):
    task = "ur5e/docking"
    first = recording.scripted_recording(task, 0, 0).write_csv(tmp_path / "a.csv")
    again = recording.scripted_recording(task, 0, 0).write_csv(tmp_path / "b.csv")
    assert first.read_bytes() == again.read_bytes()  # nothing unseeded: the same command, the same bytes
    # the shipped file was recorded on an Intel Xeon; another CPU family may round differently through the closed
    # loop (cause not pinned down): on an AMD EPYC this demo differs by at most 2.3e-5, the seven docking demos by
    # 2.8e-4 (m or rad), the grasp demos not at all; 1e-3 says "the same motion"
    made, shipped = pd.read_csv(first), pd.read_csv(SHIPPED[task][0])
    assert list(made.columns) == list(shipped.columns) and len(made) == len(shipped)
    assert np.array_equal(made["timestamp"].to_numpy(), shipped["timestamp"].to_numpy())
    np.testing.assert_allclose(made.to_numpy(), shipped.to_numpy(), rtol=0, atol=1e-3)


def _as_real_arm_recording(src: Path, dst: Path, drop_goal=True) -> Path:
    """A shipped recording dressed as ur_rtde writes it: controller clock, more columns, no goal."""
    df = pd.read_csv(src)
    df["timestamp"] += 12345.678
    for i in range(6):
        df[f"target_q_{i}"] = df[f"actual_q_{i}"]
        df[f"actual_TCP_speed_{i}"] = 0.0
    if drop_goal:
        df = df.drop(columns=recording.GOAL_COLUMNS)
    df.to_csv(dst, index=False)
    return dst


def test_the_same_loader_reads_a_real_arm_recording(tmp_path):
    folder = tmp_path / "teach"
    folder.mkdir()
    for f in SHIPPED["ur5e/grasp"]:
        _as_real_arm_recording(f, folder / f.name)
    goal = pd.read_csv(SHIPPED["ur5e/grasp"][0])[recording.GOAL_COLUMNS].to_numpy()[0]
    real = datasets.load_recordings(folder, pose=True, goal=goal)
    sim = registry.datasets().get("ur5e/grasp-pose")()
    for a, b in zip(real, sim):
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
    # without a goal: the mean final pose, which the demos end within a fraction of a mm of
    guessed = datasets.load_recordings(folder, name="teach")
    assert guessed.dim == 3 and max(np.linalg.norm(d.x[-1]) for d in guessed) < 1e-3


def test_recording_errors_name_the_file_and_column(tmp_path):
    src = SHIPPED["ur5e/grasp"][0]
    df = pd.read_csv(src)
    bad = tmp_path / "nopose.csv"
    df.drop(columns=["actual_TCP_pose_3"]).to_csv(bad, index=False)
    with pytest.raises(DataError, match=r"nopose.csv: missing column 'actual_TCP_pose_3'"):
        datasets.load_recordings(bad)
    text = tmp_path / "text.csv"
    df2 = df.astype({"actual_TCP_pose_1": object})
    df2.loc[7, "actual_TCP_pose_1"] = "oops"
    df2.to_csv(text, index=False)
    with pytest.raises(DataError, match=r"text.csv: sample 7 \(file line 9\), column 'actual_TCP_pose_1': not a number"):
        datasets.load_recordings(text)
    back = tmp_path / "back.csv"
    df3 = df.copy()
    df3.loc[5, "timestamp"] = 0.0
    df3.to_csv(back, index=False)
    with pytest.raises(DataError, match=r"back.csv: timestamps must increase"):
        datasets.load_recordings(back)
    with pytest.raises(DataError, match="goal must be a UR pose"):
        datasets.load_recordings(src, goal=[0, 0, 0])


def test_linear_baseline_scores_on_ur5e_grasp_in_3d():
    from dsbench.baseline import LinearDS
    from dsbench.evaluation import Evaluation

    demos = registry.datasets().get("ur5e/grasp")()
    learner = LinearDS().fit(demos)
    # dtw is left out only for time: tslearn compiles it on first use (~30 s on a busy 2-core machine)
    names = ["rmse", "frechet", "vrmse", "final", "convergence"]
    result = Evaluation(learner, demos, seed=0, fit_s=0.0).run({n: registry.evaluators().get(n) for n in names})
    assert learner.dim_ == 3
    for n in names:
        assert np.isfinite(result[n]["mean"]), n
    assert result["rmse"]["unit"] == "m"
    assert result["convergence"]["mean"] == 1.0  # a stable linear DS converges from everywhere
    assert 0 < result["rmse"]["mean"] < demos.workspace_size
