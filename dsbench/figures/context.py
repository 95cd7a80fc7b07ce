"""Results and models for figures, through the runner's cache: nothing is trained twice."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from dsbench import registry
from dsbench.errors import DsbenchError
from dsbench.executors import make_executor
from dsbench.learner import load_model
from dsbench.results import ResultsStore
from dsbench.runner import make_jobs, run_jobs


class FigureContext:
    """``overrides[learner]`` are parameters added to every job of that learner (tests use small ones)."""

    def __init__(self, results="results/lasa", *, train: bool = True, overrides: dict | None = None,
                 workers: int = 1, progress: bool = False, figure: str = "", executor=None,
                 ur5e_results="results/ur5e", robot_learner: str = "il2s", ur5e_starts=tuple(range(8)),
                 time_limit: float = 15.0, noise_levels=(0.0, 0.001, 0.003)):
        self.store = ResultsStore(results)
        self.ur5e_store = ResultsStore(ur5e_results)  # the UR5e figures' models: that of leaderboards/ur5e.toml
        self.robot_learner = robot_learner
        self.ur5e_starts = tuple(ur5e_starts)
        self.time_limit = time_limit
        self.noise_levels = tuple(noise_levels)
        self.train = train
        self.overrides = overrides or {}
        self.workers = workers
        self.progress = progress
        self.figure = figure
        self.executor = executor  # a factory; None: local worker processes
        self._models: dict = {}

    def require(self, learner: str) -> None:
        if learner not in registry.learners():
            raise DsbenchError(f"{self.figure or 'this figure'} needs learner {learner!r}, which is not installed "
                               f"(pip install -e plugins/{learner})")

    def rows(self, learner: str, datasets: list[str], params: dict | None = None, seeds=(0,), store=None) -> pd.DataFrame:
        """Rows of these jobs, running the missing ones (or failing clearly with ``train=False``)."""
        self.require(learner)
        store = store or self.store
        params = {**self.overrides.get(learner, {}), **(params or {})}
        jobs = make_jobs([learner], datasets, list(seeds), {learner: params})
        missing = [j for j in jobs if store.status(j.key) != "ok"]
        if missing and not self.train:
            raise DsbenchError(f"{self.figure or 'this figure'} needs {len(missing)} results missing from "
                               f"{store.root} (first: {missing[0].label()}); run without --no-train")
        if missing:
            executor = self.executor() if self.executor else make_executor("local", workers=self.workers)
            run_jobs(missing, store, executor=executor, progress=self.progress, retry_failed=True)
        frames = []
        for job in jobs:
            path = store.rows_dir / f"{job.key}.parquet"
            row = pd.read_parquet(path)
            if row["status"].iloc[0] != "ok":
                raise DsbenchError(f"{self.figure or 'figure'}: job {job.label()} failed: {row['error'].iloc[0]}")
            frames.append(row)
        return pd.concat(frames, ignore_index=True)

    def model(self, learner: str, dataset: str, params: dict | None = None, seed: int = 0, store=None):
        store = store or self.store
        key = (str(store.root), learner, dataset, json.dumps(params or {}, sort_keys=True), seed)
        if key not in self._models:
            row = self.rows(learner, [dataset], params, (seed,), store=store).iloc[0]
            path = store.root / row["model"]
            if not Path(path).is_file():
                raise DsbenchError(f"model file {path} of {learner} on {dataset} is missing; delete its row to refit")
            self._models[key] = load_model(path)
        return self._models[key]


def per_demo(rows: pd.DataFrame, metric: str) -> list[float]:
    return [v for s in rows["values"] for v in json.loads(s).get(metric, [])]
