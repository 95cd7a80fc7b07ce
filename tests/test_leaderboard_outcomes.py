"""A UR5e store's leaderboard: the task metrics by default and an outcome table with the reasons."""

import json

import numpy as np
import pandas as pd

from dsbench.leaderboard import TASK_METRICS, default_metrics, outcomes, render


def task_row(learner, dataset, runs):
    success = [float(r[1] == "success") for r in runs]
    return {"key": learner + dataset, "learner": learner, "params": "{}", "dataset": dataset, "seed": 0,
            "status": "ok", "error": "", "date": "d", "task_success": float(np.mean(success)),
            "dtw": 0.1, "values": json.dumps({"task_success": success, "dtw": [0.1]}),
            "units": json.dumps({"task_success": "fraction", "dtw": "m"}),
            "runs": json.dumps([{"start": i, "condition": c, "outcome": o, "reason": why}
                                for i, (c, o, why) in enumerate(runs)])}


def store():
    return pd.DataFrame([
        task_row("il2s", "ur5e/grasp", [("clean", "success", "stopped"), ("perturbed", "collision", "contact"),
                                        ("perturbed", "collision", "contact"), ("clean", "success", "stopped")]),
        task_row("linear", "ur5e/grasp", [("clean", "timeout", "time limit"), ("perturbed", "success", "stopped"),
                                          ("perturbed", "guard_stop", "heading into a singularity"),
                                          ("clean", "success", "stopped")]),
    ])


def test_outcome_counts_per_learner_dataset_and_condition():
    table = outcomes(store()).set_index(["entry", "condition"])
    assert table.loc[("il2s", "perturbed"), "collision"] == 2 and table.loc[("il2s", "clean"), "success"] == 2
    assert table.loc[("linear", "perturbed"), "guard_stop"] == 1
    assert table.loc[("linear", "perturbed"), "reasons"] == "guard_stop: heading into a singularity ×1"
    assert (table["runs"] == 2).all()


def test_a_task_store_gets_task_metrics_and_the_outcome_table_without_flags():
    df = store()
    assert default_metrics(df) == TASK_METRICS
    md = render(df, "md")
    assert "task_success (fraction)" in md and "## task_success per dataset" in md
    assert "## Outcomes of the task runs" in md
    line = next(x for x in md.splitlines() if x.startswith("| **il2s** | ur5e/grasp | perturbed"))
    assert "| 2 | 0 | 2 |" in line and "collision: contact ×2" in line
    # a LASA store has neither
    lasa = df.drop(columns=["task_success", "runs"])
    assert "Outcomes" not in render(lasa, "md") and "dtw per dataset" in render(lasa, "md")


def test_failures_alike_are_counted_together_without_their_figures():
    df = pd.DataFrame([task_row("il2s", "ur5e/docking", [
        ("clean", "guard_stop", "heading into a singularity: manipulability 0.0523 falling to 0.0090 at q = [0.5]"),
        ("clean", "guard_stop", "heading into a singularity: manipulability 0.0615 falling to 0.0097 at q = [0.6]"),
        ("clean", "collision", "contact: protective stop")])])
    reasons = outcomes(df).iloc[0]["reasons"]
    assert reasons == "guard_stop: heading into a singularity ×2; collision: contact: protective stop ×1"
    # what touched what is part of the kind, its depth is not; a digit inside a link's name is no figure
    df = pd.DataFrame([task_row("il2s", "ur5e/grasp", [
        ("clean", "collision", "contact: wrist_3_link touched satellite/handle_post: 0.42 mm deep"),
        ("clean", "collision", "contact: wrist_3_link touched satellite/handle_post: 1.70 mm deep"),
        ("clean", "collision", "contact: finger_left touched satellite/handle_post: 0.05 mm deep")])])
    assert outcomes(df).iloc[0]["reasons"] == ("collision: contact: wrist_3_link touched satellite/handle_post ×2; "
                                               "collision: contact: finger_left touched satellite/handle_post ×1")


def test_the_oracle_is_listed_but_not_ranked():
    df = pd.DataFrame([
        task_row("oracle", "ur5e/grasp", [("clean", "success", "stopped")] * 2),
        task_row("il2s", "ur5e/grasp", [("clean", "success", "stopped"), ("clean", "timeout", "time limit")]),
        task_row("linear", "ur5e/grasp", [("clean", "timeout", "time limit")] * 2),
    ])
    md = render(df, "md", metrics=("task_success",))
    rows = [x for x in md.splitlines() if x.startswith("| **")][:3]
    assert rows[0].startswith("| **il2s** |") and "(1)" in rows[0]
    assert rows[1].startswith("| **linear** |") and "(2)" in rows[1]
    assert rows[2].startswith("| **oracle** (reference, not ranked) |") and "(–)" in rows[2]
