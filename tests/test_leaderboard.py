"""Leaderboard tables from results rows: pooling, ranks, formats."""

import json

import numpy as np
import pandas as pd
import pytest

from dsbench.leaderboard import per_dataset, render, summary


def row(learner, dataset, dtw_values, convergence, status="ok", params="{}", seed=0):
    return {"key": f"{learner}{dataset}{seed}{params}", "learner": learner, "params": params, "dataset": dataset,
            "seed": seed, "status": status, "error": "", "dtw": float(np.mean(dtw_values)) if dtw_values else float("nan"), "convergence": convergence,
            "values": json.dumps({"dtw": dtw_values, "convergence": [convergence]}),
            "units": json.dumps({"dtw": "mm", "convergence": "fraction"}), "protocol": "v1", "git": "abc",
            "machine": "m", "date": "d"}


@pytest.fixture
def results():
    return pd.DataFrame([
        row("a", "lasa/X", [1.0, 3.0], 1.0), row("a", "lasa/Y", [5.0], 0.5),
        row("b", "lasa/X", [2.0, 2.0], 1.0), row("b", "lasa/Y", [2.0], 1.0),
        row("b", "lasa/Y", [], 0.0, status="failed", seed=1),
        row("a", "lasa/X", [0.5, 0.5], 1.0, params='{"k": 2}'),
    ])


def test_summary_pools_demos_ranks_and_counts_failures(results):
    table, units = summary(results, metrics=("dtw", "convergence"))
    t = table.set_index("entry")
    assert t.loc["a", "dtw"] == pytest.approx(3.0) and t.loc["a", "dtw_std"] == pytest.approx(np.std([1, 3, 5]))
    assert t.loc["b", "dtw"] == pytest.approx(2.0) and t.loc["b", "failed"] == 1 and t.loc["b", "jobs"] == 3
    assert t.loc["a", "convergence"] == pytest.approx(0.75)
    assert t.loc["a[k=2]", "rank_dtw"] == 1 and t.loc["b", "rank_dtw"] == 2 and t.loc["a", "rank_dtw"] == 3
    assert t.loc["b", "rank_convergence"] == 1  # higher is better
    assert units["dtw"] == "mm"
    assert list(table["entry"])[0] == "a[k=2]"


def test_per_dataset_and_formats(results):
    detail = per_dataset(results, "dtw")
    assert detail.loc["lasa/Y", "a"] == (5.0, 0.0)
    md = render(results, "md", metrics=("dtw", "convergence"), header_lines=["Made by `dsbench x`."])
    assert "| **b** |" in md and "Made by `dsbench x`." in md and "## dtw per dataset" in md
    assert "2.00 ± 0.000 (2)" in md
    csv = render(results, "csv", metrics=("dtw",))
    assert csv.splitlines()[0].startswith("entry,jobs,failed,seeds,dtw,dtw_std")
    html = render(results, "html", metrics=("dtw",))
    assert html.startswith("<!doctype html>") and "<td>b</td>" in html


def test_a_newer_row_supersedes_the_old_one(results):
    newer = row("b", "lasa/X", [10.0, 10.0], 1.0)
    newer["date"], newer["key"] = "e", "b-new-version"  # dates sort after "d"
    table, _ = summary(pd.concat([results, pd.DataFrame([newer])], ignore_index=True), metrics=("dtw",))
    t = table.set_index("entry")
    assert t.loc["b", "jobs"] == 3  # X (new), Y, Y seed 1: the old X row is gone
    assert t.loc["b", "dtw"] == pytest.approx(np.mean([10.0, 10.0, 2.0]))
