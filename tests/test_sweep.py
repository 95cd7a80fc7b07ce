"""Grids and run files expand into the jobs they promise; bad run files fail on one line."""

import pytest

from dsbench.errors import DsbenchError
from dsbench.runner import make_jobs
from dsbench.sweep import build, load_run_file, parse_grid


def test_run_file_grid_and_flags_merge(tmp_path, toy_dataset):
    run = tmp_path / "sweep.toml"
    run.write_text(f'''
datasets = ["{toy_dataset}"]
seeds = [0, 1]

[learners.linear]
max_iter = 50
[learners.linear.grid]
margin = [0.001, 0.01, 0.1]
''')
    sweep = build(None, None, [2], ["linear.max_iter=60"], None, run)
    sets = sweep.param_sets()["linear"]
    assert sets == [{"max_iter": 60, "margin": m} for m in (0.001, 0.01, 0.1)]
    assert sweep.seeds == [0, 1, 2]
    jobs = make_jobs(sweep.learners, sweep.datasets, sweep.seeds, sweep.param_sets())
    assert len(jobs) == 9 and len({j.key for j in jobs}) == 9


def test_grid_flag_parses_json_values():
    assert parse_grid(["linear.margin=0.1,1e-3"], ["linear"]) == {"linear": {"margin": [0.1, 0.001]}}
    assert parse_grid(["widths=[[8,8],[16]]"], ["il2s"]) == {"il2s": {"widths": [[8, 8], [16]]}}


@pytest.mark.parametrize("text,needle", [
    ("datasets = [", "not valid TOML"),
    ("colour = 3", "unknown key 'colour'"),
    ("[learners.linear.grid]\nmargin = 0.1", "non-empty lists"),
    ("seeds = ['a']", "list of integers"),
])
def test_bad_run_files(tmp_path, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(DsbenchError, match=needle) as info:
        load_run_file(path)
    assert "bad.toml" in str(info.value)


def test_leaderboard_marks_the_best_parameter_set(tmp_path):
    import json

    import pandas as pd

    from dsbench.leaderboard import render, summary

    def row(margin, dtw, seed):
        return {"key": f"{margin}{seed}", "learner": "linear", "params": json.dumps({"margin": margin}),
                "dataset": "lasa/X", "seed": seed, "status": "ok", "error": "", "dtw": dtw,
                "values": json.dumps({"dtw": [dtw]}), "units": json.dumps({"dtw": "mm"}), "protocol": "v1",
                "git": "g", "machine": "m", "date": "d"}

    df = pd.DataFrame([row(0.1, 5.0, 0), row(0.1, 7.0, 1), row(0.01, 3.0, 0), row(0.01, 4.0, 1)])
    table, _ = summary(df, metrics=("dtw",))
    best = table.set_index("entry")["best"]
    assert best["linear[margin=0.01]"] and not best["linear[margin=0.1]"]
    assert table.set_index("entry").loc["linear[margin=0.1]", "dtw"] == pytest.approx(6.0)  # over seeds
    assert "**linear[margin=0.01]** ★" in render(df, "md", metrics=("dtw",))
