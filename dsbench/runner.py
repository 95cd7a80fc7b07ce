"""``dsbench run``: learners × parameter sets × datasets × seeds → jobs, run by an executor.

The driver alone writes rows (atomically, one file per job), so a worker that raises, hangs past
the timeout or is lost costs at most its own job, and a killed run resumes where it stopped.
Executors (``dsbench/executors/``) only run jobs: worker processes here, or Ray tasks on a cluster.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from dsbench import provenance, registry
from dsbench.errors import DsbenchError, UnknownNameError
from dsbench.evaluation import PROTOCOL
from dsbench.results import ResultsStore

DEFAULT_TIMEOUT = 1800.0
MAX_ATTEMPTS = 2  # a job whose worker is lost (killed, crashed) is run once more, then recorded as failed


@dataclass(frozen=True)
class Job:
    learner: str
    dataset: str
    seed: int
    params: dict = field(default_factory=dict)  # the user's overrides; defaults come with the version
    versions: dict = field(default_factory=dict)
    data_hash: str = ""  # content hash for datasets read from user files

    @property
    def key(self) -> str:
        ident = {
            "learner": self.learner, "params": self.params, "dataset": self.dataset, "seed": self.seed,
            "versions": self.versions, "data": self.data_hash, "protocol": PROTOCOL,
        }
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:24]

    def label(self) -> str:
        extra = ",".join(f"{k}={v}" for k, v in sorted(self.params.items()))
        return f"{self.learner}{'[' + extra + ']' if extra else ''} on {self.dataset} seed {self.seed}"


# -- job list ------------------------------------------------------------------------------------
def expand_datasets(names: list[str]) -> list[str]:
    """Dataset names with groups (``lasa/six``) expanded, paths kept, duplicates dropped."""
    regs = registry.datasets()
    out: list[str] = []
    for name in names:
        if name not in regs and Path(name).exists():
            members = [name]
        else:
            target = regs.get(name)
            members = list(target) if isinstance(target, (list, tuple)) else [name]
        for m in members:
            if m not in out:
                out.append(m)
    return out


def load_dataset(name: str):
    """A DemoSet by registered name or by path to the user's CSV/NPZ files."""
    regs = registry.datasets()
    if name not in regs and Path(name).exists():
        from dsbench.loaders import load_path

        return load_path(name)
    target = regs.get(name)
    if isinstance(target, (list, tuple)):
        raise DsbenchError(f"dataset {name!r} is a group of {len(target)}; pick one of its members or use `dsbench run`")
    return target()


def learner_versions(name: str) -> dict:
    from dsbench import __version__
    from dsbench.plugins import plugin_infos

    entry = registry.learners().entry(name)
    info = plugin_infos().get(entry.plugin)
    versions = {"dsbench": __version__}
    if info is not None and not info.builtin:
        versions[entry.plugin] = info.version
    return versions


def check_params(learner: str, params: dict) -> None:
    cls = registry.learners().get(learner)
    valid = set(cls._param_names())
    bad = sorted(set(params) - valid)
    if bad:
        raise DsbenchError(f"learner {learner!r} has no parameter {', '.join(bad)} (valid: {', '.join(sorted(valid))})")


def make_jobs(learners: list[str], datasets: list[str], seeds: list[int],
              params: dict[str, dict | list[dict]] | None = None) -> list[Job]:
    """The job list; ``params[learner]`` is one set of overrides or a list of them (a grid)."""
    params = params or {}
    for name in learners:
        registry.learners().entry(name)
    unknown = sorted(set(params) - set(learners))
    if unknown:
        raise UnknownNameError(f"parameters given for {', '.join(unknown)}, which is not among the learners run")
    param_sets = {}
    for name in learners:
        sets = params.get(name, {})
        param_sets[name] = [sets] if isinstance(sets, dict) else list(sets) or [{}]
        for one in param_sets[name]:
            check_params(name, one)
    names = expand_datasets(datasets)
    hashes = {}
    for name in names:
        load_dataset(name)  # bad data stops the run here, with one line, before any job starts
        if name not in registry.datasets():
            from dsbench.loaders import content_hash

            hashes[name] = content_hash(name)
    jobs = []
    for learner in learners:
        versions = learner_versions(learner)
        for one in param_sets[learner]:
            for dataset in names:
                for seed in seeds:
                    jobs.append(Job(learner, dataset, int(seed), dict(one), versions, hashes.get(dataset, "")))
    return jobs


# -- one job, wherever it runs --------------------------------------------------------------------
def fit_and_evaluate(learner_name: str, params: dict, dataset: str, seed: int, evaluators=None):
    """Fit one learner on one dataset and score it; returns (learner, demos, fit_s, metrics)."""
    from dsbench.evaluation import Evaluation

    demos = load_dataset(dataset)
    cls = registry.learners().get(learner_name)
    kwargs = dict(params)
    if "seed" in cls._param_names() and "seed" not in kwargs:
        kwargs["seed"] = seed
    learner = cls(**kwargs)
    t0 = time.perf_counter()
    learner.fit(demos)
    fit_s = time.perf_counter() - t0
    evs = evaluators if evaluators is not None else {n: registry.evaluators().get(n) for n in registry.evaluators()}
    metrics = Evaluation(learner, demos, seed=seed, fit_s=fit_s).run(evs)
    return learner, demos, fit_s, metrics


def execute(job: dict) -> dict:
    """Run one job (a Job as a dict); never raises. The model comes back as bytes so that a
    worker on another machine needs no shared disk."""
    try:
        learner, demos, fit_s, metrics = fit_and_evaluate(job["learner"], job["params"], job["dataset"], job["seed"])
        with tempfile.TemporaryDirectory() as tmp:
            path = learner.save(Path(tmp) / "model.npz")
            model = path.read_bytes()
        return {"status": "ok", "metrics": metrics, "fit_s": fit_s, "model_bytes": model,
                "params_full": learner.get_params(), "units": list(demos.units), "n_demos": len(demos)}
    except Exception as exc:  # the driver turns this into a failed row
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def warm_up() -> None:
    """Pay imports and numba compilation (tslearn's DTW) before a worker's first job is timed."""
    import numpy as np

    from dsbench import metrics

    warm = np.zeros((3, 2))
    metrics.dtw(warm, warm)
    metrics.frechet(warm, warm)
    registry.registries()


# -- the driver ----------------------------------------------------------------------------------
@dataclass
class RunSummary:
    total: int = 0
    cached: int = 0
    ok: int = 0
    failed: int = 0
    seconds: float = 0.0
    executor: str = "local"

    def line(self) -> str:
        ran = self.ok + self.failed
        rate = 60.0 * ran / self.seconds if self.seconds > 0 and ran else 0.0
        return (f"{self.total} jobs: {self.ok} ok, {self.failed} failed, {self.cached} already done; "
                f"{self.seconds:.1f} s, {rate:.2f} jobs/min ({self.executor} executor)")


def _row(job: Job, result: dict, duration: float, store: ResultsStore) -> dict:
    row = {
        "key": job.key, "learner": job.learner, "params": json.dumps(job.params, sort_keys=True),
        "dataset": job.dataset, "seed": job.seed, "status": result["status"], "error": result.get("error", ""),
        "duration_s": duration, "protocol": PROTOCOL, "versions": json.dumps(job.versions, sort_keys=True),
        "git": provenance.git_revision(), "machine": result.get("machine") or provenance.machine(),
        "date": provenance.now(), "model": "",
        "params_full": json.dumps(result.get("params_full", {}), sort_keys=True, default=str),
    }
    metrics = result.get("metrics") or {}
    for name, m in metrics.items():
        row[name] = m["mean"]
        row[f"{name}_std"] = m["std"]
    row["values"] = json.dumps({n: m["values"] for n, m in metrics.items()})
    row["units"] = json.dumps({n: m["unit"] for n, m in metrics.items()})
    if result.get("model_bytes"):
        row["model"] = str(store.store_model(result["model_bytes"]).relative_to(store.root))
    return row


def run_jobs(jobs: list[Job], store: ResultsStore, *, executor=None, workers: int = 1, timeout: float = DEFAULT_TIMEOUT,
             retry_failed: bool = False, progress: bool = True, on_row=None) -> RunSummary:
    """Run the jobs not yet in ``store``; one row per job, written as each finishes."""
    from tqdm import tqdm

    from dsbench.executors.local import LocalExecutor

    store.ensure()
    summary = RunSummary(total=len(jobs))
    todo = []
    for job in jobs:
        status = store.status(job.key)
        if status == "ok" or (status is not None and not retry_failed):
            summary.cached += 1
        else:
            todo.append(job)
    t_start = time.perf_counter()
    executor = executor or LocalExecutor(workers=workers)
    summary.executor = executor.name
    attempts: dict[str, int] = {}
    pending = list(todo)
    bar = tqdm(total=len(todo), disable=not progress or None, unit="job", dynamic_ncols=True)
    try:
        while pending or executor.busy():
            while pending and executor.busy() < executor.capacity:
                job = pending.pop(0)
                attempts[job.key] = attempts.get(job.key, 0) + 1
                executor.submit(job, timeout)
            for job, result, duration in executor.wait(0.2):
                if result["status"] == "lost" and attempts[job.key] < MAX_ATTEMPTS:
                    bar.write(f"lost: {job.label()}: {result['error']}; running it again")
                    pending.insert(0, job)
                    continue
                if result["status"] == "lost":
                    result = {**result, "status": "failed"}
                row = _row(job, result, duration, store)
                store.write_row(row)
                summary.ok += row["status"] == "ok"
                summary.failed += row["status"] != "ok"
                if row["status"] != "ok":
                    bar.write(f"failed: {job.label()}: {row['error']}")
                if on_row is not None:
                    on_row(row)
                bar.update(1)
    finally:
        executor.close()
        bar.close()
    summary.seconds = time.perf_counter() - t_start
    return summary
