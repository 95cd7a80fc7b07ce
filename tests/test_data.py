"""The demonstration data model and the CSV/NPZ loader: every bad input is one clear error line."""

import numpy as np
import pytest

from dsbench.data import demo_set, finite_difference_velocity
from dsbench.errors import DataError
from dsbench.loaders import load_path


def write_csv(path, rows, header="t,x0,x1"):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def good_rows(n=5, start=(4.0, 2.0)):
    return [(0.1 * i, start[0] * (1 - i / (n - 1)), start[1] * (1 - i / (n - 1))) for i in range(n)]


def test_csv_demo_loads_in_goal_frame_with_documented_velocities(tmp_path):
    goal = np.array([10.0, -5.0])
    rows = [(t, x + goal[0], y + goal[1]) for t, x, y in good_rows()]
    demos = load_path(write_csv(tmp_path / "a.csv", rows), units=("mm", "s"))
    d = demos.demos[0]
    np.testing.assert_allclose(demos.goal, goal)
    np.testing.assert_allclose(d.x[-1], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(d.xd, finite_difference_velocity(d.t, d.x))
    np.testing.assert_allclose(d.xd[2], [-10.0, -5.0])  # (x[3] - x[1]) / 0.2 on a straight line


def test_demo_column_splits_one_file_and_given_velocities_are_kept(tmp_path):
    rows = [(k, *r, -1.0, -0.5) for k in (7, 3) for r in good_rows()]
    path = write_csv(tmp_path / "all.csv", rows, header="demo,t,x0,x1,xd0,xd1")
    demos = load_path(path)
    assert len(demos) == 2
    assert "demo 7" in demos.demos[0].label  # in order of appearance
    np.testing.assert_allclose(demos.demos[1].xd[:, 0], -1.0)


def test_folder_and_npz(tmp_path):
    for i in range(3):
        rows = np.array(good_rows(start=(4.0 + i, 2.0)))
        np.savez(tmp_path / f"demo{i}.npz", t=rows[:, 0], x=rows[:, 1:])
    demos = load_path(tmp_path)
    assert len(demos) == 3 and demos.dim == 2
    np.testing.assert_allclose(demos.demos[2].x[0], [6.0, 2.0])


BAD = {
    "nan": ("t,x0,x1\n0,1,1\n0.1,nan,0.5\n0.2,0,0\n", "non-finite value (nan)", "sample 1 (file line 3)"),
    "non-increasing time": ("t,x0,x1\n0,1,1\n0.1,0.5,0.5\n0.1,0,0\n", "t=0.1 after 0.1", "sample 2 (file line 4)"),
    "too short": ("t,x0,x1\n0,0,0\n", "at least 2", "b.csv"),
    "not at goal": (None, "b.csv ends 50 m from the goal", "b.csv"),
    "missing column": ("t,x0,x2\n0,1,1\n0.1,0,0\n", "missing column 'x1'", "b.csv"),
    "no time": ("x0,x1\n1,1\n0,0\n", "missing column 't'", "b.csv"),
    "text value": ("t,x0,x1\n0,1,1\n0.1,abc,0\n", "not a number ('abc')", "sample 1 (file line 3), column 'x0'"),
    "unreadable": (b"\xff\xfe\x00\x81garbage\x00", "unreadable", "b.csv"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_csv_gives_one_clear_error(tmp_path, case):
    content, expected, where = BAD[case]
    write_csv(tmp_path / "a.csv", good_rows())
    path = tmp_path / "b.csv"
    if content is None:  # a demo ending far from the others' goal
        rows = [(t, x + 50, y) for t, x, y in good_rows()]
        write_csv(path, rows)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(DataError) as info:
        load_path(tmp_path, goal=[0.0, 0.0] if case == "not at goal" else None)
    msg = str(info.value)
    assert expected in msg and where in msg and "\n" not in msg
    assert "np." not in msg and "a.csv" not in msg  # plain numbers; the good file is not blamed


def test_ragged_and_mixed_dimensions(tmp_path):
    np.savez(tmp_path / "r.npz", t=np.arange(4.0), x=np.zeros((3, 2)))
    with pytest.raises(DataError, match="ragged"):
        load_path(tmp_path / "r.npz")
    t = np.linspace(0, 1, 5)
    with pytest.raises(DataError, match="demo 1 has dimension 3 but demo 0 has 2"):
        demo_set("mixed", [(t, np.zeros((5, 2))), (t, np.zeros((5, 3)))])


def test_validation_rejects_inf_velocity_and_negative_dt():
    t = np.linspace(0, 1, 5)
    x = np.linspace(1, 0, 5)[:, None]
    xd = np.zeros((5, 1))
    xd[3] = np.inf
    with pytest.raises(DataError, match="field xd"):
        demo_set("v", [(t, x, xd)])
    with pytest.raises(DataError, match="not strictly increasing"):
        demo_set("t", [(t[::-1], x)])


def test_cli_reports_bad_data_on_one_line_with_status_2(tmp_path, cli):
    path = write_csv(tmp_path / "bad.csv", [(0, 1, 1), (0.1, float("nan"), 0), (0.2, 0, 0)])
    res = cli("validate", path)
    assert res.returncode == 2
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.csv" in lines[0] and "Traceback" not in res.stderr


def test_lasa_shapes_load_in_mm_with_seven_demos():
    from dsbench import lasa

    demos = lasa.load_shape("GShape")
    assert len(demos) == 7 and demos.dim == 2 and demos.units == ("mm", "s")
    assert all(len(d) == 1000 for d in demos)
    assert demos.workspace_size > 10  # mm, not m
    assert len(lasa.SHAPES) == 30 and set(lasa.SIX) <= set(lasa.SHAPES)
