"""Results and models for figures, through the runner's cache: nothing is trained twice.

A figure declares what it reads (:func:`needs`); :meth:`FigureContext.prepare` gathers the jobs of
every figure asked for and runs the missing ones in one batch per results store, on as many workers
as ``-j`` says, through the runner that ``dsbench run`` uses: the same rows and model files. Drawing
then reads the store only.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import NamedTuple

import pandas as pd

from dsbench import registry
from dsbench.errors import DsbenchError
from dsbench.executors import make_executor
from dsbench.learner import load_model
from dsbench.results import ResultsStore
from dsbench.runner import make_jobs, run_jobs


class Need(NamedTuple):
    """Jobs a figure reads, as :meth:`FigureContext.rows` takes them (``store`` None: the LASA store)."""

    learner: str
    datasets: list[str]
    params: dict | None = None
    seeds: tuple[int, ...] = (0,)
    store: ResultsStore | None = None


def needs(plan):
    """Decorator: ``plan(ctx) -> [Need, ...]`` is everything the figure asks ``ctx`` for."""

    def mark(fig):
        fig.needs = plan
        return fig

    return mark


class FigureContext:
    """``overrides[learner]`` are parameters added to every job of that learner (tests use small ones)."""

    def __init__(self, results="results/lasa", *, train: bool = True, overrides: dict | None = None,
                 workers: int = 1, progress: bool = False, figure: str = "", executor=None,
                 ur5e_results="results/ur5e", robot_learner: str = "il2s", ur5e_starts=tuple(range(8)),
                 time_limit: float = 15.0, noise_levels=(0.0, 0.001, 0.003), numerics: str | None = None):
        from dsbench import numerics as modes

        self.store = ResultsStore(results)
        # the jobs' (dsbench/numerics.py), those of the rows the figures read: by default this process's, so that
        # the rollouts and simulations the figures run here take the code paths the jobs took
        self.numerics = numerics or modes.current()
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
        self._jobs: dict = {}  # shared with for_figure's copies, like _tried
        self._tried: set[str] = set()  # keys run in this session: a job that failed is not run again
        self.asked: list = []  # (store root, job key) of every job a figure read, for the tests

    def for_figure(self, name: str) -> "FigureContext":
        """This context for drawing one figure: its name in messages, its own loaded models."""
        ctx = copy.copy(self)
        ctx.figure, ctx._models = name, {}
        return ctx

    def require(self, learner: str) -> None:
        if learner not in registry.learners():
            raise DsbenchError(f"{self.figure or 'this figure'} needs learner {learner!r}, which is not installed "
                               f"(pip install -e plugins/{learner})")

    def jobs(self, learner: str, datasets: list[str], params: dict | None = None, seeds=(0,), store=None):
        """(store, jobs) of a request, as ``dsbench run`` would make them."""
        self.require(learner)
        store = store or self.store
        params = {**self.overrides.get(learner, {}), **(params or {})}
        key = (str(store.root), learner, tuple(datasets), json.dumps(params, sort_keys=True), tuple(seeds))
        if key not in self._jobs:
            self._jobs[key] = make_jobs([learner], list(datasets), list(seeds), {learner: params},
                                       numerics=self.numerics)
        return store, self._jobs[key]

    def _run(self, jobs, store) -> None:
        executor = self.executor() if self.executor else make_executor("local", workers=self.workers)
        self._tried.update(j.key for j in jobs)
        run_jobs(jobs, store, executor=executor, progress=self.progress, retry_failed=True)

    def prepare(self, figures: dict) -> int:
        """Run, one batch per store, every job the ``figures`` ({name: figure}) need that has no ok row;
        returns how many ran. Figures without ``needs`` ask for theirs while drawing."""
        batches: dict[str, tuple[ResultsStore, dict]] = {}
        for name, fig in figures.items():
            self.figure = name  # names the figure in a missing-learner error
            for need in getattr(fig, "needs", lambda ctx: [])(self):
                store, jobs = self.jobs(*need)
                batch = batches.setdefault(str(store.root), (store, {}))[1]
                batch.update((j.key, j) for j in jobs if j.key not in batch)
        self.figure = ""
        ran = 0
        for store, batch in batches.values():
            missing = [j for j in batch.values() if store.status(j.key) != "ok" and j.key not in self._tried]
            if missing:
                self._run(missing, store)
                ran += len(missing)
        return ran

    def rows(self, learner: str, datasets: list[str], params: dict | None = None, seeds=(0,), store=None) -> pd.DataFrame:
        """Rows of these jobs, running the missing ones (or failing clearly with ``train=False``)."""
        store, jobs = self.jobs(learner, datasets, params, seeds, store)
        self.asked += [(str(store.root), j.key) for j in jobs]
        missing = [j for j in jobs if store.status(j.key) != "ok" and j.key not in self._tried]
        if missing and not self.train:
            raise DsbenchError(f"{self.figure or 'this figure'} needs {len(missing)} results missing from "
                               f"{store.root} (first: {missing[0].label()}); run without --no-train")
        if missing:
            self._run(missing, store)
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
