"""Protocol lodo (leave one demo out): the folds, the jobs they make, the rows and the table."""

import hashlib
import json

import pandas as pd
import pytest

from dsbench.baseline import LinearDS
from dsbench.errors import DsbenchError
from dsbench.evaluation import EVALUATORS, LODO, PROTOCOL, Evaluation, leave_one_out
from dsbench.executors.inline import InlineExecutor
from dsbench.leaderboard import render
from dsbench.loaders import load_path
from dsbench.results import ResultsStore
from dsbench.runner import make_jobs, run_jobs
from dsbench.testing import toy_demos, write_toy_dataset


def test_seven_folds_each_hold_out_one_distinct_demo_and_fit_on_the_other_six():
    demos = toy_demos(7, samples=40)
    held_ids = []
    for k in range(7):
        train, held = leave_one_out(demos, k)
        assert len(train) == 6 and len(held) == 1
        assert held.demos[0] is demos.demos[k]
        assert all(d is not demos.demos[k] for d in train)
        assert {id(d) for d in train} | {id(held.demos[0])} == {id(d) for d in demos}
        assert (train.goal == demos.goal).all() and train.units == demos.units and train.name == demos.name
        held_ids.append(id(held.demos[0]))
    assert len(set(held_ids)) == 7
    with pytest.raises(DsbenchError, match="has 1 demo"):
        leave_one_out(toy_demos(1, samples=40), 0)


def test_lodo_jobs_one_per_fold_and_v2_keys_unchanged(tmp_path):
    data = str(write_toy_dataset(tmp_path / "toy", n_demos=3, samples=60))
    (v2,) = make_jobs(["linear"], [data], [0])
    ident = {"learner": "linear", "params": {}, "dataset": v2.dataset, "seed": 0, "versions": v2.versions,
             "data": v2.data_hash, "code": v2.code, "protocol": PROTOCOL}
    # a v2 job's key is what it was before folds existed: stores made earlier stay cached
    assert v2.key == hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:24]
    lodo = make_jobs(["linear"], [data], [0, 1], protocol="lodo")
    assert [(j.seed, j.fold) for j in lodo] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert {j.protocol for j in lodo} == {LODO} and len({j.key for j in lodo} | {v2.key}) == 7
    with pytest.raises(DsbenchError, match="unknown protocol 'loo'"):
        make_jobs(["linear"], [data], [0], protocol="loo")
    one = str(write_toy_dataset(tmp_path / "one", n_demos=1, samples=60))
    with pytest.raises(DsbenchError, match="has 1 demo; it needs at least 2"):
        make_jobs(["linear"], [one], [0], protocol="lodo")


def test_lodo_rows_score_the_held_out_demo_and_the_table_says_so(tmp_path):
    data = write_toy_dataset(tmp_path / "toy", n_demos=3, samples=60)
    store = ResultsStore(tmp_path / "r")
    jobs = make_jobs(["linear"], [str(data)], [0], protocol="lodo")
    assert run_jobs(jobs, store, executor=InlineExecutor(), progress=False).ok == 3
    rows = store.load().sort_values("fold").reset_index(drop=True)
    assert rows["fold"].tolist() == [0, 1, 2] and set(rows["protocol"]) == {LODO}
    demos = load_path(data)
    train, held = leave_one_out(demos, 1)
    expected = Evaluation(LinearDS().fit(train), held, context=demos).run({"dtw": EVALUATORS["dtw"]})
    assert json.loads(rows.loc[1, "values"])["dtw"] == pytest.approx(expected["dtw"]["values"], rel=1e-9)
    assert len(json.loads(rows.loc[1, "values"])["dtw"]) == 1  # the held-out demo only
    md = render(rows, "md", metrics=("dtw", "convergence"))
    assert "**Protocol: leave one demo out** (lodo-v1)" in md
    assert "| **linear** | 1.00 | 3/3 | 1 |" in md  # the three folds pool into one entry
    # the same store's v2 rows never share a table with lodo rows
    v2 = dict(rows.iloc[0], key="v2row", protocol=PROTOCOL, fold=-1)
    with pytest.raises(DsbenchError, match="--protocol v2"):
        render(pd.concat([rows, pd.DataFrame([v2])], ignore_index=True), "md", metrics=("dtw",))


def test_bad_protocol_input_is_one_line_and_exit_2(capsys, tmp_path):
    from dsbench.cli import main

    one = write_toy_dataset(tmp_path / "one", n_demos=1, samples=60)
    for args, needle in ((["--protocol", "loo"], "invalid choice: 'loo'"),
                         (["--protocol", "lodo", "-d", str(one)], "has 1 demo; it needs at least 2")):
        code = main(["run", "-l", "linear", *args, "--results", str(tmp_path / "r"), "-q"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and needle in err[0], err
    run = tmp_path / "run.toml"
    run.write_text(f'datasets = ["{one}"]\nprotocol = "loo"\n[learners.linear]\n')
    assert main(["run", "-c", str(run), "--results", str(tmp_path / "r"), "-q"]) == 2
    assert "unknown protocol 'loo'" in capsys.readouterr().err
    assert not (tmp_path / "r" / "rows").exists() or not any((tmp_path / "r" / "rows").iterdir())
