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
    from dsbench.report.page import tables_page  # what `dsbench leaderboard --format html` prints

    html = tables_page(results, metrics=("dtw",), header_lines=["Made by `dsbench x`."])
    assert html.lower().startswith("<!doctype html>") and ">b<" in html and "<script" in html
    assert "**" not in html and "`" not in html  # markdown is rendered, not shown


def test_a_newer_row_supersedes_the_old_one(results):
    newer = row("b", "lasa/X", [10.0, 10.0], 1.0)
    newer["date"], newer["key"] = "e", "b-new-version"  # dates sort after "d"
    table, _ = summary(pd.concat([results, pd.DataFrame([newer])], ignore_index=True), metrics=("dtw",))
    t = table.set_index("entry")
    assert t.loc["b", "jobs"] == 3  # X (new), Y, Y seed 1: the old X row is gone
    assert t.loc["b", "dtw"] == pytest.approx(np.mean([10.0, 10.0, 2.0]))


def six_shapes(gap: float, seeds=(0, 1)):
    """Three learners on the six lasa/tune shapes: a and b close, c far behind."""
    shapes = ["Angle", "CShape", "GShape", "PShape", "Sshape", "Worm"]
    out = []
    for i, shape in enumerate(shapes):
        for seed in seeds:
            base = 10.0 + 3.0 * i + seed
            out.append(row("a", f"lasa/{shape}", [base, base + 1.0], 1.0, seed=seed))
            out.append(row("b", f"lasa/{shape}", [base + gap, base + 1.0 + gap], 1.0, seed=seed))
            out.append(row("c", f"lasa/{shape}", [base + 40.0, base + 41.0], 0.5, seed=seed))
    return pd.DataFrame(out)


def test_the_header_names_each_datasets_seeds_when_they_differ():
    df = six_shapes(gap=0.5, seeds=(0, 1, 2))
    df = df[~(df["dataset"].isin(["lasa/Sshape", "lasa/Worm"]) & (df["seed"] > 0))]  # two shapes with seed 0 only
    md = render(df, "md", metrics=("dtw",))
    assert ("**Seeds:** not the same on every dataset: 3 (0, 1, 2) on 4 datasets (lasa/Angle, lasa/CShape, "
            "lasa/GShape, lasa/PShape); 1 (0) on 2 datasets (lasa/Sshape, lasa/Worm).") in md
    assert "per dataset." not in md


def test_intervals_ties_and_the_paired_test_with_enough_datasets():
    df = six_shapes(gap=0.5)
    table, _ = summary(df, metrics=("dtw", "convergence"))
    t = table.set_index("entry")
    assert table.attrs["intervals"] and t.loc["a", "datasets"] == 6
    assert t.loc["a", "dtw_lo"] < t.loc["a", "dtw"] < t.loc["a", "dtw_hi"]
    assert (t.loc["a", "rank_dtw"], t.loc["b", "rank_dtw"], t.loc["c", "rank_dtw"]) == (1, 1, 3)
    assert t.loc["a", "tie_dtw"] and t.loc["b", "tie_dtw"] and not t.loc["c", "tie_dtw"]
    md = render(df, "md", metrics=("dtw", "convergence"))
    line = next(x for x in md.splitlines() if x.startswith("| **b** |"))
    assert f"{t.loc['b', 'dtw']:.1f} [" in line and "(=1)" in line
    assert "**Split:** `lasa/tune`, 6 datasets: the tuning shapes" in md
    assert "**Seeds:** 2 (0, 1) per dataset." in md and "95% percentile bootstrap interval" in md
    # b is worse than a on every shape by 0.5 mm: the interval ties them, the paired test does not
    paired = next(x for x in md.splitlines() if x.startswith("**Paired test of the top two**"))
    assert "a vs b on 6 datasets, Wilcoxon signed-rank p = 0.031 (two-sided); a is lower on 6 of 6." in paired
    assert ",dtw_lo,dtw_hi," in render(df, "csv", metrics=("dtw",)).splitlines()[0]
    # far apart: no tie
    t = summary(six_shapes(gap=30.0), metrics=("dtw",))[0].set_index("entry")
    assert (t.loc["a", "rank_dtw"], t.loc["b", "rank_dtw"], t.loc["c", "rank_dtw"]) == (1, 2, 3)
    assert not t["tie_dtw"].any()


def test_few_datasets_get_no_interval_and_say_why(results):
    md = render(results, "md", metrics=("dtw",))
    assert "**Intervals:** none: an entry has 1 dataset, and a bootstrap" in md and "Paired test" not in md
    assert "**Split:** 2 datasets, not a registered split." in md


def test_an_entry_on_one_shape_beside_full_entries_is_listed_not_ranked():
    # what `dsbench figures` leaves in results/lasa: an ablation on one shape beside the full entries
    df = six_shapes(gap=0.5)
    df = pd.concat([df, pd.DataFrame([row("a", "lasa/GShape", [0.1, 0.1], 1.0, params='{"k": 2}')])],
                   ignore_index=True)
    table, _ = summary(df, metrics=("dtw",))
    t = table.set_index("entry")
    assert table.attrs["intervals"]  # the full entries keep their intervals and ties
    assert t.loc["a[k=2]", "partial"] and np.isnan(t.loc["a[k=2]", "rank_dtw"]) and np.isnan(t.loc["a[k=2]", "mean_rank"])
    assert (t.loc["a", "rank_dtw"], t.loc["b", "rank_dtw"], t.loc["c", "rank_dtw"]) == (1, 1, 3)
    assert t.loc["a", "best"] and not t.loc["a[k=2]", "best"]  # its low mean does not make it a's best set
    md = render(df, "md", metrics=("dtw",))
    assert "| **a[k=2]** (1 dataset, not ranked) |" in md and "**Not ranked:** a[k=2]: fewer than 5" in md
    assert "a vs b on 6 datasets" in md  # the paired test is of the ranked top two
    from dsbench.report.page import tables_page

    assert "1 dataset, not ranked</span>" in tables_page(df, metrics=("dtw",))
    # with no entry on enough datasets, nothing is set apart: all ranked by mean, no intervals
    few = summary(df[df["dataset"].isin(["lasa/GShape", "lasa/PShape"])], metrics=("dtw",))[0].set_index("entry")
    assert not few["partial"].any() and few.loc["a[k=2]", "rank_dtw"] == 1


def test_the_same_rows_under_other_keys_make_the_same_table_to_the_last_bit():
    # a rerun after a code change that moved no metric stores equal rows under new keys (file names), so the
    # store reads them in another order; floating-point sums depend on the order, the table must not
    df = six_shapes(gap=0.5, seeds=(0, 1, 2))
    rng = np.random.default_rng(3)
    df["values"] = [json.dumps({"dtw": list(rng.uniform(0.1, 100.0, 3) * 10.0 ** rng.integers(-3, 4)),
                                "convergence": [1.0]}) for _ in range(len(df))]
    shuffled = df.sample(frac=1.0, random_state=7).reset_index(drop=True)
    shuffled["key"] = [f"k{i:03d}" for i in range(len(shuffled))]

    def naive_mean(rows):  # what pooling in the store's order gives: not the same bits in both orders
        return np.mean([v for s in rows[rows["learner"] == "a"]["values"] for v in json.loads(s)["dtw"]])

    assert naive_mean(df) != naive_mean(shuffled)  # the data can tell the orders apart
    first, _ = summary(df, metrics=("dtw", "convergence"))
    second, _ = summary(shuffled, metrics=("dtw", "convergence"))
    pd.testing.assert_frame_equal(first, second, check_exact=True)
    assert render(df, "csv", metrics=("dtw",)) == render(shuffled, "csv", metrics=("dtw",))
    assert render(df, "md", metrics=("dtw",)) == render(shuffled, "md", metrics=("dtw",))
