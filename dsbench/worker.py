"""One job, wherever it runs (a worker process here, a Ray task on a cluster): fit, score, report.

Executors call :func:`execute`; the driver (:mod:`dsbench.runner`) turns what it returns into a row.
"""

from __future__ import annotations

import tempfile
import time
import traceback
from pathlib import Path

from dsbench import numerics, registry
from dsbench.runner import load_dataset


def fit_and_evaluate(learner_name: str, params: dict, dataset: str, seed: int, evaluators=None, fold: int | None = None):
    """Fit one learner on one dataset and score it; returns (learner, demos, fit_s, metrics, details),
    ``details`` being the evaluators' per-run records (``Evaluation.details``).

    With a ``fold`` (protocol lodo) the learner is fitted on every demo but demo ``fold`` and scored
    on that demo alone (``demos`` is then the training set)."""
    from dsbench.evaluation import Evaluation, leave_one_out

    demos = load_dataset(dataset)
    context, scored = demos, demos
    if fold is not None:
        demos, scored = leave_one_out(context, fold)
    cls = registry.learners().get(learner_name)
    kwargs = dict(params)
    if "seed" in cls._param_names() and "seed" not in kwargs:
        kwargs["seed"] = seed
    learner = cls(**kwargs)
    t0 = time.perf_counter()
    learner.fit(demos)
    fit_s = time.perf_counter() - t0
    evs = evaluators if evaluators is not None else {n: registry.evaluators().get(n) for n in registry.evaluators()}
    evaluation = Evaluation(learner, scored, seed=seed, fit_s=fit_s, context=context)
    metrics = evaluation.run(evs)
    return learner, demos, fit_s, metrics, evaluation.details


def execute(job: dict) -> dict:
    """Run one job (a Job as a dict); never raises. The model comes back as bytes so that a
    worker on another machine needs no shared disk."""
    why = _cannot_run_portable()
    if why:  # a cluster node without AVX2 and FMA: its pinned kernels would die of an illegal instruction
        return {"status": "failed", "error": f"portable numerics on this worker's machine: {why}"}
    try:
        learner, demos, fit_s, metrics, details = fit_and_evaluate(job["learner"], job["params"], job["dataset"], job["seed"],
                                                                   fold=job.get("fold"))
        with tempfile.TemporaryDirectory() as tmp:
            path = learner.save(Path(tmp) / "model.npz")
            model = path.read_bytes()
        return {"status": "ok", "metrics": metrics, "fit_s": fit_s, "model_bytes": model, "numerics": numerics.current(),
                "params_full": learner.get_params(), "units": list(demos.units), "n_demos": len(demos),
                "details": details}
    except Exception as exc:  # the driver turns this into a failed row
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _cannot_run_portable() -> str | None:
    """Why this process, started with the pins of portable numerics, cannot run them (None: it can, or is native)."""
    return numerics.supported() if numerics.current() == "portable" else None


def warm_up() -> None:
    """Pay imports and numba compilation (tslearn's DTW) before a worker's first job is timed."""
    if _cannot_run_portable():
        return  # compiling for the pinned CPU would give code this one cannot run; execute() says why
    import numpy as np

    from dsbench import metrics

    warm = np.zeros((3, 2))
    metrics.dtw(warm, warm)
    metrics.frechet(warm, warm)
    registry.registries()
