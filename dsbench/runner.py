"""``dsbench run``: learners × parameter sets × datasets × seeds → jobs, run by an executor.

The driver alone writes rows (atomically, one file per job), so a worker that raises, hangs past
the timeout or is lost costs at most its own job, and a killed run resumes where it stopped.
Executors (``dsbench/executors/``) only run jobs (:mod:`dsbench.worker`): worker processes here, or Ray
tasks on a cluster.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path

from dsbench import provenance, registry
from dsbench.errors import DsbenchError, UnknownNameError
from dsbench.evaluation import PROTOCOL, PROTOCOLS
from dsbench.results import ResultsStore

DEFAULT_TIMEOUT = 1800.0
MAX_ATTEMPTS = 2  # a job whose worker is lost (killed, crashed) is run once more, then recorded as failed


@dataclass(frozen=True)
class Job:
    learner: str
    dataset: str  # a registered name, or the resolved path of the user's files
    seed: int
    params: dict = field(default_factory=dict)  # the user's overrides; defaults come with the code
    versions: dict = field(default_factory=dict)
    data_hash: str = ""  # content hash of the loaded demonstrations
    code: dict = field(default_factory=dict)  # source hash of each package the result depends on
    protocol: str = PROTOCOL  # the version rows record: v2, or lodo-v1 (leave one demo out)
    fold: int | None = None  # protocol lodo: the index of the demo held out (None: every demo is scored)
    numerics: str = "native"  # the code paths its libraries take (dsbench/numerics.py)

    @property
    def key(self) -> str:
        # what changes a result: the code (not its version string), the data, the protocol, the job
        ident = {
            "learner": self.learner, "params": self.params, "dataset": self.dataset, "seed": self.seed,
            "versions": self.versions, "data": self.data_hash, "code": self.code, "protocol": self.protocol,
        }
        if self.fold is not None:  # only lodo jobs have one: a v2 job's key is what it always was
            ident["fold"] = self.fold
        if self.numerics != "native":  # other code paths give other bits: another result (a native key as before)
            ident["numerics"] = self.numerics
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:24]

    def label(self) -> str:
        extra = ",".join(f"{k}={v}" for k, v in sorted(self.params.items()))
        fold = f" fold {self.fold}" if self.fold is not None else ""
        numerics = f" ({self.numerics} numerics)" if self.numerics != "native" else ""
        return f"{self.learner}{'[' + extra + ']' if extra else ''} on {self.dataset} seed {self.seed}{fold}{numerics}"


# -- job list ------------------------------------------------------------------------------------
def is_path_dataset(name: str) -> bool:
    return name not in registry.datasets() and Path(name).exists()


def canonical_dataset(name: str) -> str:
    """The dataset's identity: its registered name, or its resolved path (so ``my_demos``,
    ``my_demos/`` and ``/abs/my_demos`` are one dataset)."""
    return Path(name).resolve().as_posix() if is_path_dataset(name) else name


def short_dataset_name(dataset: str) -> str:
    """What tables show for a dataset: registered names as they are, paths relative to the
    working folder when below it, else their last component."""
    if dataset in registry.datasets() or not dataset.startswith("/"):
        return dataset
    path = Path(dataset)
    try:
        return path.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return path.name


def expand_datasets(names: list[str]) -> list[str]:
    """Dataset names with groups (``lasa/six``) expanded, paths canonical, duplicates dropped."""
    regs = registry.datasets()
    out: list[str] = []
    for name in names:
        if is_path_dataset(name):
            members = [canonical_dataset(name)]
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
    if is_path_dataset(name):
        from dsbench.loaders import load_path

        return load_path(name)
    target = regs.get(name)
    if isinstance(target, (list, tuple)):
        raise DsbenchError(f"dataset {name!r} is a group of {len(target)}; pick one of its members or use `dsbench run`")
    return target()


def learner_versions(name: str) -> dict:
    """{"dsbench": version, plugin name: its version} for the rows' provenance (the cache keys on
    the code itself, ``learner_code``)."""
    from dsbench import __version__
    from dsbench.plugins import plugin_infos

    entry = registry.learners().entry(name)
    info = plugin_infos().get(entry.plugin)
    versions = {"dsbench": __version__}
    if info is not None and not info.builtin:
        versions[entry.plugin] = info.version
    return versions


def _module_of(target) -> str:
    return target.split(":", 1)[0] if isinstance(target, str) else getattr(target, "__module__", "dsbench")


def learner_code(name: str) -> dict:
    """Source hashes of what a job of this learner runs: dsbench (protocol, sim), the learner's
    package and every package that provides an evaluator."""
    evaluators = registry.evaluators()
    modules = [_module_of(registry.learners().entry(name).target)]
    modules += [_module_of(evaluators.entry(n).target) for n in evaluators.names()]
    return provenance.code_hashes(*modules)


def check_params(learner: str, params: dict) -> None:
    """Refuse unknown names and bad values here, in the driver, rather than in every worker."""
    cls = registry.learners().get(learner)
    valid = set(cls._param_names())
    bad = sorted(set(params) - valid)
    if bad:
        raise DsbenchError(f"learner {learner!r} has no parameter {', '.join(bad)} (valid: {', '.join(sorted(valid))}; "
                           f"`dsbench learners --params` lists them)")
    try:
        cls.validate_params(params)
    except DsbenchError as exc:
        raise DsbenchError(f"{exc} (fix -p/-g {learner}.NAME=VALUE or the run file; "
                           "`dsbench learners --params` lists defaults)") from None


def check_seed(seed) -> None:
    """Seeds feed numpy's and torch's generators, which take integers >= 0 only."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise DsbenchError(f"seed {seed!r} is not an integer >= 0 (pass -s 0, -s 1, ... or seeds = [0, 1] in the run file)")


def protocol_version(name: str) -> str:
    """The version rows record for a protocol name (``v2``, ``lodo``; a version such as ``lodo-v1`` is itself)."""
    if name in PROTOCOLS:
        return PROTOCOLS[name]
    if name in PROTOCOLS.values():
        return name
    raise DsbenchError(f"unknown protocol {name!r} (use {' or '.join(PROTOCOLS)}; docs/protocol.md defines them)")


def make_jobs(learners: list[str], datasets: list[str], seeds: list[int],
              params: dict[str, dict | list[dict]] | None = None, protocol: str = "v2",
              numerics: str = "native") -> list[Job]:
    """The job list; ``params[learner]`` is one set of overrides or a list of them (a grid); ``numerics`` the
    code paths the jobs' libraries take (:mod:`dsbench.numerics`), one for the whole run.

    Under protocol ``lodo`` each (learner, parameters, dataset, seed) is one job per demo of the
    dataset (its fold: that demo is held out), so folds run in parallel and are cached one by one."""
    from dsbench import numerics as numeric_paths

    params = params or {}
    version = protocol_version(protocol)
    numeric_paths.environment(numerics)  # an unknown mode, or portable on a CPU without AVX2 and FMA, stops here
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
    for seed in seeds:
        check_seed(seed)
    names = expand_datasets(datasets)
    hashes, folds = {}, {}
    for name in names:
        # bad data stops the run here, with one line, before any job starts
        demos = load_dataset(name)
        hashes[name] = provenance.demos_fingerprint(demos)
        folds[name] = [None]
        if version != PROTOCOL:
            if len(demos) < 2:
                raise DsbenchError(f"protocol lodo leaves one demo out, but dataset {short_dataset_name(name)} has "
                                   f"{len(demos)} demo; it needs at least 2 (run it with --protocol v2)")
            folds[name] = list(range(len(demos)))
    jobs = []
    for learner in learners:
        versions = learner_versions(learner)
        code = learner_code(learner)
        for one in param_sets[learner]:
            for dataset in names:
                for seed in seeds:
                    for fold in folds[dataset]:
                        jobs.append(Job(learner, dataset, int(seed), dict(one), versions, hashes[dataset], code,
                                        version, fold, numerics))
    return jobs


# -- the driver ----------------------------------------------------------------------------------
@dataclass
class RunSummary:
    total: int = 0
    cached: int = 0
    ok: int = 0
    failed: int = 0
    seconds: float = 0.0
    executor: str = "local"
    cached_failed: int = 0  # of the ``cached``: stored failed rows, not rerun without --retry-failed

    @property
    def all_failed(self) -> int:
        """Jobs of this run without an ok row: the run's exit status is 1 when there are any."""
        return self.failed + self.cached_failed

    @property
    def rate(self) -> float:
        """Jobs run (not cached) per minute."""
        ran = self.ok + self.failed
        return 60.0 * ran / self.seconds if self.seconds > 0 and ran else 0.0

    def line(self) -> str:
        text = (f"{self.total} jobs: {self.ok} ok, {self.failed} failed, {self.cached} already done; "
                f"{self.seconds:.1f} s, {self.rate:.2f} jobs/min ({self.executor} executor)")
        if self.all_failed:
            stored = f", {self.cached_failed} of them from earlier runs" if self.cached_failed else ""
            text += (f"; FAILED: {self.all_failed} of {self.total} jobs{stored} (their rows' error column says why; "
                     "--retry-failed reruns them)")
        return text


def _row(job: Job, result: dict, duration: float, store: ResultsStore) -> dict:
    ran = result.get("numerics", job.numerics)
    if result["status"] == "ok" and ran != job.numerics:  # a worker started without the job's switches
        result = {"status": "failed", "error": f"the job asked for {job.numerics} numerics, its worker ran {ran}"}
    row = {
        "key": job.key, "learner": job.learner, "params": json.dumps(job.params, sort_keys=True),
        "dataset": job.dataset, "seed": job.seed, "status": result["status"], "error": result.get("error", ""),
        "duration_s": duration, "protocol": job.protocol, "fold": -1 if job.fold is None else job.fold,
        "numerics": job.numerics,
        "versions": json.dumps(job.versions, sort_keys=True),
        "code": json.dumps(job.code, sort_keys=True), "data_hash": job.data_hash,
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
    # per-run records of the UR5e tasks (start, condition, outcome, reason, errors): why runs failed
    row["runs"] = json.dumps((result.get("details") or {}).get("runs", []))
    if result.get("model_bytes"):
        row["model"] = str(store.store_model(result["model_bytes"]).relative_to(store.root))
    return row


def run_jobs(jobs: list[Job], store: ResultsStore, *, executor, timeout: float = DEFAULT_TIMEOUT,
             retry_failed: bool = False, progress: bool = True, on_row=None) -> RunSummary:
    """Run the jobs not yet in ``store`` on ``executor`` (:func:`dsbench.executors.make_executor`);
    one row per job, written as each finishes."""
    from dsbench.progress import job_bar

    store.ensure()
    summary = RunSummary(total=len(jobs))
    todo = []
    for job in jobs:
        status = store.status(job.key)
        if status == "ok" or (status is not None and not retry_failed):
            summary.cached += 1
            summary.cached_failed += status != "ok"
        else:
            todo.append(job)
    t_start = time.perf_counter()
    summary.executor = executor.name
    attempts: dict[str, int] = {}
    pending = list(todo)
    bar = job_bar(len(todo), enabled=progress)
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
