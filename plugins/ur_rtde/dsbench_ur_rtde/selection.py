"""Which model to run: the best learner for a task in a results store, and the model file its row points to.

``--leaderboard`` accepts a results folder (the one ``dsbench run --results`` wrote: ``rows/`` and
``models/``) or a leaderboard file (``.csv``/``.md``/``.html`` from ``dsbench leaderboard``) beside
one. A leaderboard table pools every dataset it was made from and names no model files, so the
choice is always made on the store's rows: for a file ``leaderboards/NAME.csv`` the store is
``results/NAME`` next to the ``leaderboards`` folder (the project's convention), else
``results/NAME`` or ``results`` beside the file.

The task ``ur5e/grasp`` covers the rows of the datasets ``ur5e/grasp`` and ``ur5e/grasp-pose`` (a
dataset name ending in ``-pose`` alone covers itself). The best row has the best value of the
metric (default ``task_success``; the evaluator's ``higher_is_better`` decides the direction),
ties broken by ``task_time`` then ``task_pos_err`` (lower is better). Rows a run here would not
serve from the cache (their learner's code, the plugin versions or the data changed since) are
never picked. Reference policies that are not learned and must never drive an arm (a learner
class with ``hardware = False``, like the UR5e ``oracle`` that knows the simulated scene) are
listed in leaderboards but never picked, and :func:`refuse_reference` refuses their model files given with ``-m``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from dsbench.errors import DsbenchError

DEFAULT_METRIC = "task_success"
TIE_BREAKS = ("task_time", "task_pos_err")


@dataclass
class Choice:
    learner: str
    params: dict
    dataset: str
    seed: int
    metric: str
    value: float
    model_path: Path
    store: Path

    def line(self) -> str:
        extra = ",".join(f"{k}={v}" for k, v in sorted(self.params.items()))
        return (f"best on {self.dataset} by {self.metric} = {self.value:.4g}: {self.learner}"
                f"{'[' + extra + ']' if extra else ''} seed {self.seed}, model {self.model_path}")


def results_folder(path) -> Path:
    path = Path(path)
    if path.is_dir():
        if (path / "rows").is_dir():
            return path
        raise DsbenchError(f"{path} is not a results folder (it has no rows/); give the folder `dsbench run --results` "
                           "wrote, or a leaderboard file beside it")
    if not path.is_file():
        raise DsbenchError(f"--leaderboard {path}: no such file or folder")
    tried = [path.parent.parent / "results" / path.stem, path.parent / "results" / path.stem, path.parent / "results"]
    for folder in tried:
        if (folder / "rows").is_dir():
            return folder
    raise DsbenchError(f"--leaderboard {path}: found no results store beside it (tried {', '.join(map(str, tried))}); "
                       "give the results folder itself")


def hardware_allowed(learner_name: str) -> bool:
    """False for a registered learner flagged ``hardware = False`` (or ``oracle = True``)."""
    from dsbench import registry

    if learner_name not in registry.learners():
        return True  # not installed: loading its model fails with its own message
    cls = registry.learners().get(learner_name)
    return getattr(cls, "hardware", True) is not False and not getattr(cls, "oracle", False)


def refuse_reference(learner, path) -> None:
    """Raise for a loaded model of a reference policy (``hardware = False``): it never goes on an arm."""
    if getattr(learner, "hardware", True) is False or getattr(learner, "oracle", False):
        raise DsbenchError(f"model {path} is the {learner.name!r} reference policy, which knows the simulated scene "
                           "and is not a learned policy: it never runs on hardware (pick a learner's model)")


def task_datasets(task: str) -> list[str]:
    return [task] if task.endswith("-pose") else [task, f"{task}-pose"]


def pick_best(leaderboard, task: str, metric: str | None = None) -> Choice:
    from dsbench import registry
    from dsbench.leaderboard import is_stale, staleness
    from dsbench.results import ResultsStore

    root = results_folder(leaderboard)
    df = ResultsStore(root).load()
    ok = df[(df["status"] == "ok") & df["dataset"].isin(task_datasets(task))]
    if ok.empty:
        raise DsbenchError(f"no successful results for task {task!r} in {root} (datasets there: "
                           f"{', '.join(sorted(df['dataset'].unique()))})")
    # a row of code that has since changed scored another policy than the one its learner now is: never pick it
    stale = is_stale(staleness(ok))
    if stale.all():
        raise DsbenchError(f"every result for task {task!r} in {root} was made by code, plugin versions or data that "
                           f"have since changed; run `dsbench run` for it again before picking a model for the arm")
    ok = ok[~stale]
    metric = metric or DEFAULT_METRIC
    if metric not in ok.columns:
        have = sorted(c for c in ok.columns if f"{c}_std" in ok.columns)
        raise DsbenchError(f"metric {metric!r} is not in the results for {task} (have: {', '.join(have)})")
    evaluators = registry.evaluators()
    higher = evaluators.get(metric).higher_is_better if metric in evaluators else False
    candidates = []
    for _, row in ok.iterrows():
        if not hardware_allowed(str(row["learner"])):
            continue  # a reference (the oracle): in the leaderboard, never on the arm
        value = float(row[metric])
        model = str(row.get("model") or "")
        if math.isnan(value) or not model or not (root / model).is_file():
            continue
        key = [-value if higher else value]
        key += [float(row[m]) if m in ok.columns and not math.isnan(float(row[m])) else math.inf for m in TIE_BREAKS]
        candidates.append((key + [str(row["learner"]), str(row["dataset"])], row))
    if not candidates:
        raise DsbenchError(f"no result for {task} in {root} has a value of {metric} and an existing model file")
    candidates.sort(key=lambda c: c[0])
    row = candidates[0][1]
    return Choice(learner=str(row["learner"]), params=json.loads(row["params"] or "{}"), dataset=str(row["dataset"]),
                  seed=int(row["seed"]), metric=metric, value=float(row[metric]), model_path=root / str(row["model"]),
                  store=root)
