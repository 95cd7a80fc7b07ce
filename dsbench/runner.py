"""``dsbench run``: learners × datasets × seeds → jobs, each in its own worker process.

The driver alone writes rows (atomically, one file per job), so a worker that raises, hangs past
the timeout or is killed costs at most its own job, and a killed run resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import multiprocessing.connection
import os
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dsbench import provenance, registry
from dsbench.errors import DsbenchError, UnknownNameError
from dsbench.evaluation import PROTOCOL
from dsbench.results import ResultsStore

DEFAULT_TIMEOUT = 1800.0
STARTUP_TIMEOUT = 300.0  # imports and numba compilation of a fresh worker, not charged to a job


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


def make_jobs(learners: list[str], datasets: list[str], seeds: list[int], params: dict[str, dict] | None = None) -> list[Job]:
    params = params or {}
    for name in learners:
        registry.learners().entry(name)
    unknown = sorted(set(params) - set(learners))
    if unknown:
        raise UnknownNameError(f"parameters given for {', '.join(unknown)}, which is not among the learners run")
    for name in learners:
        check_params(name, params.get(name, {}))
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
        for dataset in names:
            for seed in seeds:
                jobs.append(Job(learner, dataset, int(seed), dict(params.get(learner, {})), versions, hashes.get(dataset, "")))
    return jobs


# -- one job, in a worker process --------------------------------------------------------------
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


def _execute(job: dict, models_dir: str) -> dict:
    try:
        learner, demos, fit_s, metrics = fit_and_evaluate(job["learner"], job["params"], job["dataset"], job["seed"])
        tmp = Path(models_dir) / f".tmp-{os.getpid()}-{job['seed']}.npz"
        learner.save(tmp)
        return {"status": "ok", "metrics": metrics, "fit_s": fit_s, "model_tmp": str(tmp),
                "params_full": learner.get_params(), "units": list(demos.units), "n_demos": len(demos)}
    except Exception as exc:  # the driver turns this into a failed row
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _serve(models_dir: str, conn) -> None:
    """Worker loop: jobs in, results out, until told to stop. A worker is reused across jobs so
    that heavy imports and numba compilation (tslearn's DTW) are paid once per worker, before its
    first job's clock starts."""
    import numpy as np

    from dsbench import metrics

    warm = np.zeros((3, 2))
    metrics.dtw(warm, warm)
    metrics.frechet(warm, warm)
    registry.registries()
    conn.send("ready")
    while True:
        job = conn.recv()
        if job is None:
            return
        conn.send(_execute(job, models_dir))


class _Worker:
    def __init__(self, ctx, models_dir: str, threads: int):
        self.conn, child = ctx.Pipe()
        saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        for k, v in saved.items():  # share the cores between workers unless the user chose
            if v is None:
                os.environ[k] = str(threads)
        try:
            self.proc = ctx.Process(target=_serve, args=(models_dir, child), daemon=True)
            self.proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
        child.close()
        self.job: Job | None = None
        self.started = 0.0

    def wait_ready(self, timeout: float = STARTUP_TIMEOUT) -> None:
        if not self.conn.poll(timeout):
            self.kill()
            raise DsbenchError(f"a worker process did not start within {timeout:g} s")
        try:
            self.conn.recv()
        except EOFError:
            raise DsbenchError(f"a worker process died while starting (exit code {self.proc.exitcode})") from None

    def submit(self, job: Job) -> None:
        self.job, self.started = job, time.monotonic()
        self.conn.send(asdict(job))

    def kill(self) -> None:
        self.proc.kill()
        self.proc.join(5)
        self.conn.close()

    def close(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()
        self.conn.close()


# -- the driver ----------------------------------------------------------------------------------
@dataclass
class RunSummary:
    total: int = 0
    cached: int = 0
    ok: int = 0
    failed: int = 0
    seconds: float = 0.0

    def line(self) -> str:
        ran = self.ok + self.failed
        rate = 60.0 * ran / self.seconds if self.seconds > 0 and ran else 0.0
        return (f"{self.total} jobs: {self.ok} ok, {self.failed} failed, {self.cached} already done; "
                f"{self.seconds:.1f} s, {rate:.2f} jobs/min")


def _row(job: Job, result: dict, duration: float, store: ResultsStore) -> dict:
    row = {
        "key": job.key, "learner": job.learner, "params": json.dumps(job.params, sort_keys=True),
        "dataset": job.dataset, "seed": job.seed, "status": result["status"], "error": result.get("error", ""),
        "duration_s": duration, "protocol": PROTOCOL, "versions": json.dumps(job.versions, sort_keys=True),
        "git": provenance.git_revision(), "machine": provenance.machine(), "date": provenance.now(),
        "model": "", "params_full": json.dumps(result.get("params_full", {}), sort_keys=True, default=str),
        "values": "{}", "units": "{}",
    }
    metrics = result.get("metrics") or {}
    for name, m in metrics.items():
        row[name] = m["mean"]
        row[f"{name}_std"] = m["std"]
    row["values"] = json.dumps({n: m["values"] for n, m in metrics.items()})
    row["units"] = json.dumps({n: m["unit"] for n, m in metrics.items()})
    if result.get("model_tmp"):
        final = store.store_model(Path(result["model_tmp"]))
        row["model"] = str(final.relative_to(store.root))
    return row


def run_jobs(jobs: list[Job], store: ResultsStore, *, workers: int = 1, timeout: float = DEFAULT_TIMEOUT,
             retry_failed: bool = False, progress: bool = True, on_row=None) -> RunSummary:
    from tqdm import tqdm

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
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch threads or plugin state
    threads = max(1, (os.cpu_count() or 1) // max(1, workers))
    bar = tqdm(total=len(todo), disable=not progress or None, unit="job", dynamic_ncols=True)
    pool: list[_Worker] = []
    pending = list(todo)

    def finish(worker: _Worker, result: dict) -> None:
        job = worker.job
        worker.job = None
        row = _row(job, result, time.monotonic() - worker.started, store)
        store.write_row(row)
        summary.ok += row["status"] == "ok"
        summary.failed += row["status"] != "ok"
        if row["status"] != "ok":
            bar.write(f"failed: {job.label()}: {row['error']}")
        if on_row is not None:
            on_row(row)
        bar.update(1)

    try:
        while pending or any(w.job for w in pool):
            for worker in pool:
                if worker.job is None and pending:
                    worker.submit(pending.pop(0))
            fresh = [_Worker(ctx, str(store.models_dir), threads) for _ in range(min(len(pending), workers - len(pool)))]
            for worker in fresh:  # started together, warmed in parallel
                pool.append(worker)
                worker.wait_ready()
                worker.submit(pending.pop(0))
            busy = [w for w in pool if w.job is not None]
            ready = mp.connection.wait([w.conn for w in busy], timeout=0.2)
            for worker in busy:
                if worker.conn in ready:
                    try:
                        result = worker.conn.recv()
                    except (EOFError, OSError):  # died without a word: killed, segfault, out of memory
                        worker.proc.join(5)
                        result = {"status": "failed", "error": f"worker exited with code {worker.proc.exitcode} before reporting"}
                        worker.kill()
                        pool.remove(worker)
                    finish(worker, result)
                elif time.monotonic() - worker.started > timeout:
                    worker.kill()
                    pool.remove(worker)
                    finish(worker, {"status": "failed", "error": f"timeout: no result after {timeout:g} s"})
    finally:
        for worker in pool:
            if worker.job is None:
                worker.close()
            else:
                worker.kill()
        bar.close()
    summary.seconds = time.perf_counter() - t_start
    return summary
