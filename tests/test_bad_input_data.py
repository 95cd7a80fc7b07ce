"""Issue 16, data side: recordings load wherever a dataset path does; bad data is one plain line."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dsbench import evaluation, metrics, registry
from dsbench.errors import DataError
from dsbench.loaders import load_path
from dsbench.ur5e import recording

ROOT = Path(__file__).resolve().parent.parent
GRASP = ROOT / "datasets" / "ur5e" / "grasp"


def one_line_exit_2(res, *names):
    """A bad input as the CLI must report it: status 2, one stderr line naming each of ``names``."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for name in names:
        assert name in lines[0], lines[0]
    return lines[0]


# -- 1. ur_rtde recordings load through load_path (validate, run, fit, evaluate) ------------------
def test_shipped_recording_folder_loads_as_the_registered_dataset():
    by_path = load_path(GRASP)
    registered = registry.datasets().get("ur5e/grasp")()
    assert by_path.dim == 3 and by_path.units == ("m", "s") and len(by_path) == len(registered) == 7
    for a, b in zip(by_path, registered):
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.xd, b.xd)
    assert load_path(GRASP / "demo_003.csv").dim == 3  # one recorded file alone


def test_real_arm_recording_without_goal_columns_loads_in_the_mean_goal_frame(tmp_path):
    """What `dsbench hardware record` writes: ur_rtde's columns, controller clock, no goal pose."""
    for f in sorted(GRASP.glob("demo_*.csv"))[:3]:
        df = pd.read_csv(f).drop(columns=recording.GOAL_COLUMNS)
        df["timestamp"] += 1000.0
        df["target_q_0"] = df["actual_q_0"]
        df.to_csv(tmp_path / f.name, index=False)
    demos = load_path(tmp_path)
    assert demos.dim == 3 and len(demos) == 3 and demos.units == ("m", "s")
    assert all(d.t[0] == 0.0 for d in demos)
    assert max(np.linalg.norm(d.x[-1]) for d in demos) < 1e-3  # m: the demos end together


def test_cli_validate_accepts_a_recording_folder(cli):
    res = cli("validate", GRASP)
    assert res.returncode == 0, res.stderr
    assert "7 demos, dimension 3" in res.stdout and "missing column" not in res.stderr


def test_folder_mixing_recordings_and_t_x_files_is_refused(tmp_path):
    df = pd.read_csv(GRASP / "demo_000.csv")
    df.to_csv(tmp_path / "a.csv", index=False)
    (tmp_path / "b.csv").write_text("t,x0\n0,1\n0.1,0\n")
    with pytest.raises(DataError, match=r"mixes ur_rtde recordings \(a.csv\) with t, x0.. demonstration files \(b.csv\)"):
        load_path(tmp_path)


def test_recording_errors_say_sample_and_file_line(tmp_path):
    df = pd.read_csv(GRASP / "demo_000.csv").astype({"actual_TCP_pose_1": object})
    df.loc[7, "actual_TCP_pose_1"] = "oops"
    df.to_csv(tmp_path / "text.csv", index=False)
    with pytest.raises(DataError, match=re.escape("text.csv: sample 7 (file line 9), column 'actual_TCP_pose_1': "
                                                  "not a number ('oops')")):
        load_path(tmp_path / "text.csv")


# -- 2. a truncated NPZ ---------------------------------------------------------------------------
def _npz(path, n=5):
    t = np.linspace(0, 1, n)
    np.savez(path, t=t, x=np.column_stack([np.linspace(1, 0, n)] * 2))
    return path


def test_truncated_npz_is_one_error_line(tmp_path, cli):
    whole = _npz(tmp_path / "whole.npz").read_bytes()
    for cut in (len(whole) // 2, len(whole) - 10):
        (tmp_path / "cut.npz").write_bytes(whole[:cut])
        with pytest.raises(DataError, match=r"cut.npz: unreadable NPZ"):
            load_path(tmp_path / "cut.npz")
    one_line_exit_2(cli("validate", tmp_path / "cut.npz"), "cut.npz", "unreadable NPZ")


def test_npy_array_or_scalar_named_npz_is_one_error_line(tmp_path):
    with open(tmp_path / "plain.npz", "wb") as fh:
        np.save(fh, np.zeros((3, 2)))
    with pytest.raises(DataError, match="plain.npz: unreadable NPZ .*not an archive of named arrays"):
        load_path(tmp_path / "plain.npz")
    np.savez(tmp_path / "scalar.npz", t=np.float64(1.0), x=np.zeros((3, 2)))
    with pytest.raises(DataError, match="scalar.npz: array 't' is a single value"):
        load_path(tmp_path / "scalar.npz")


# -- 3. values so large that derived quantities overflow -----------------------------------------
def test_huge_value_overflowing_the_velocities_is_a_data_error(tmp_path, cli):
    path = tmp_path / "big.csv"
    path.write_text("t,x0,x1\n0,1e308,1\n0.1,0.5,0.5\n0.2,0,0\n")
    with pytest.raises(DataError) as info:
        load_path(path)
    msg = str(info.value)
    assert "big.csv" in msg and "field xd (finite differences of x)" in msg and "sample 0 (file line 2)" in msg
    one_line_exit_2(cli("validate", path), "big.csv", "finite differences")


def test_huge_values_overflowing_the_workspace_are_a_data_error(tmp_path):
    """Velocities given (so none overflow), but the bounding box diagonal does."""
    rows = "t,x0,x1,xd0,xd1\n0,{v},{v},0,0\n0.1,0,0,0,0\n"
    (tmp_path / "a.csv").write_text(rows.format(v=1e308))
    (tmp_path / "b.csv").write_text(rows.format(v=-1e308))
    with pytest.raises(DataError, match=r"a.csv: the workspace size .* is not finite; values as large as 1e\+308 m"):
        load_path(tmp_path, goal=[0.0, 0.0])


def test_goal_mean_overflowing_is_a_data_error(tmp_path):
    rows = "t,x0,xd0\n0,0,0\n0.1,{v},0\n"
    (tmp_path / "a.csv").write_text(rows.format(v=1.5e308))
    (tmp_path / "b.csv").write_text(rows.format(v=1.5e308))
    with pytest.raises(DataError, match=r"the goal \(the mean of the demos' final states\) is not finite \(inf\)"):
        load_path(tmp_path)


class _Diverging:
    """A learner whose field is NaN away from the goal: its reproductions turn non-finite."""

    def predict(self, x):
        return np.where(np.linalg.norm(x, axis=1, keepdims=True) > 0.5, np.nan, -x)


def test_rmse_of_a_non_finite_reproduction_is_inf_not_nan():
    pred = np.array([[0.0, 0.0], [np.nan, 1.0], [np.inf, -np.inf]])
    assert metrics.rmse(pred, np.zeros((3, 2))) == np.inf
    assert metrics.rmse(np.array([[np.inf, 0.0]]), np.array([[np.inf, 0.0]])) == np.inf  # inf - inf
    from dsbench.testing import toy_demos

    demos = toy_demos(2, 50)
    out = evaluation.Evaluation(_Diverging(), demos).run({n: evaluation.EVALUATORS[n] for n in ("rmse", "final")})
    assert out["rmse"]["values"] == [np.inf, np.inf] and out["rmse"]["mean"] == np.inf
    assert out["final"]["values"] == [np.inf, np.inf]


# -- 4. validate names the demo at fault, with plain numbers ----------------------------------------
def _line(n, start):
    t = np.linspace(0, 1, n)
    return np.column_stack([t, np.outer(1 - t, start)])


def test_truncated_demo_is_blamed_not_demo_0(tmp_path, cli):
    """A goal that is the mean of the ends is pulled off by the bad demo: blame it, not demo 0."""
    for i in range(5):
        demo = _line(50, [4.0 + i, 2.0])
        if i == 2:
            demo = demo[:20]  # recording stopped early: ends 60% of the way
        np.savetxt(tmp_path / f"demo{i}.csv", demo, delimiter=",", header="t,x0,x1", comments="")
    with pytest.raises(DataError) as info:
        load_path(tmp_path)
    msg = str(info.value)
    assert msg.startswith(f"{tmp_path / 'demo2.csv'} ends ") and "demo0" not in msg and "demo1" not in msg
    assert "from where the other demos end (the median of the final states" in msg
    line = one_line_exit_2(cli("validate", tmp_path), "demo2.csv")
    assert "demo0.csv" not in line and "np." not in line


def test_two_bad_demos_are_both_named_worst_first(tmp_path):
    for i in range(7):
        demo = _line(50, [4.0, 2.0 + i])
        demo = demo[:30] if i == 5 else demo[:40] if i == 1 else demo
        np.savetxt(tmp_path / f"demo{i}.csv", demo, delimiter=",", header="t,x0,x1", comments="")
    with pytest.raises(DataError) as info:
        load_path(tmp_path)
    msg = str(info.value)
    assert msg.startswith("2 demos end too far from where the other demos end")
    assert msg.index("demo5.csv") < msg.index("demo1.csv") and "demo0.csv" not in msg


def test_split_file_errors_name_the_demo_sample_and_file_line(tmp_path):
    """Samples count within their demo; the file line counts blank lines too."""
    path = tmp_path / "all.csv"
    path.write_text("demo,t,x0\n7,0,1\n7,0.1,0\n\n3,0,1\n3,0.1,nan\n3,0.2,0\n")
    with pytest.raises(DataError, match=re.escape(f"{path}: demo 3: field x has a non-finite value (nan) at "
                                                  "sample 1 (file line 6), column 0")):
        load_path(path)
    path.write_text("demo,t,x0\n7,0,1\n7,0.1,0\n3,0,1\n3,0.1,x\n")
    with pytest.raises(DataError, match=re.escape("demo 3: sample 1 (file line 5), column 'x0': not a number ('x')")):
        load_path(path)


# -- 5. protocol.md's `final` says what the code does ---------------------------------------------
def test_final_runs_5_t_max_steps_for_every_demo_as_documented():
    row = next(line for line in (ROOT / "docs" / "protocol.md").read_text().splitlines() if line.startswith("| `final`"))
    assert "5·T_max" in row and "longest demo" in row

    from dsbench.data import demo_set

    t_long, t_short = np.linspace(0, 1, 40), np.linspace(0, 1, 10)
    demos = demo_set("two", [(t_long, np.linspace(1, 0, 40)), (t_short, np.linspace(2, 0, 10))], goal=[0.0])

    class Slow:
        def predict(self, x):
            return -0.1 * x

    ev = evaluation.Evaluation(Slow(), demos)
    t_max = 40
    for d, x0, got in zip(demos, (1.0, 2.0), ev.extended_finals[:, 0]):
        dt = (d.t[-1] - d.t[0]) / (len(d) - 1)
        assert got == pytest.approx(x0 * (1 - 0.1 * dt) ** (evaluation.EXTEND_FACTOR * t_max), rel=1e-12)
