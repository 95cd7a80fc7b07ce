"""``dsbench bench``: speed figures printed, never asserted in tests (shared machines are noisy)."""

from __future__ import annotations

import time

import numpy as np

from dsbench import provenance, registry
from dsbench.evaluation import batch_throughput, single_state_us
from dsbench.executors.warm import warm_up_learner
from dsbench.runner import check_params, load_dataset


def sim_speed(seconds: float = 2.0) -> dict:
    """Steps per second of the headless PyBullet UR5e at 500 Hz (500 is real time)."""
    from dsbench.ur5e.sim import sim_steps_per_second

    steps = sim_steps_per_second(seconds)
    return {"steps_per_s": steps, "real_time_factor": steps / 500.0, "rate_hz": 500}


def bench(learners: list[str], dataset: str, params: dict[str, dict] | None = None, *, calls: int = 2000,
          sim: bool = False) -> dict:
    params = params or {}
    calls = max(1000, int(calls))
    demos = load_dataset(dataset)
    x, _ = demos.stacked()
    rows = []
    for name in learners:
        cls = registry.learners().get(name)
        kw = dict(params.get(name, {}))
        check_params(name, kw)
        warm_up_learner(name)  # its one-off costs per process, paid before the fit is timed, as in every executor
        t0 = time.perf_counter()
        learner = cls(**kw).fit(demos)
        fit_s = time.perf_counter() - t0
        lo, hi = demos.bounds
        starts = lo + np.random.default_rng(0).uniform(0, 1, (256, demos.dim)) * (hi - lo)
        rows.append({"learner": name, "params": kw, "fit_s": fit_s,
                     "infer_us": single_state_us(learner, x, calls), "infer_calls": calls,
                     "throughput": batch_throughput(learner, starts)})
    from dsbench import numerics

    report = {"dataset": dataset, "machine": provenance.machine(), "git": provenance.git_revision(),
              "numerics": numerics.current(), "date": provenance.now(), "learners": rows}
    if sim:
        report["sim"] = sim_speed()
    return report
