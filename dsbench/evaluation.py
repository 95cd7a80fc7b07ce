"""Evaluation protocol v2 (see docs/protocol.md): one fitted learner scored on one demo set.

Protocol lodo (``LODO``) scores the same metrics on a demo the learner was not fitted on
(:func:`leave_one_out`), with the whole dataset as the ``context`` of tolerances and horizons.

An :class:`Evaluation` computes the shared rollouts once, lazily; every metric is an
:class:`Evaluator` plugin reading from it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Callable

import numpy as np

from dsbench import rollout
from dsbench.errors import DsbenchError

PROTOCOL = "v2"  # v2: sizes, tolerances and errors per unit group (metres and radians never mixed)
#: leave-one-demo-out on v2's metrics: fit on all demos of a dataset but one, score the one left out
LODO = "lodo-v1"
#: what ``dsbench run --protocol`` (and a run file's ``protocol``) takes → the version its rows record
PROTOCOLS = {"v2": PROTOCOL, "lodo": LODO}
EXTEND_FACTOR = 5  # `final` and `convergence` roll out 5x the longest demo's length (T_max), every start alike
N_RANDOM_STARTS = 100
RANDOM_BOX_SCALE = 1.5
CONVERGED_FRACTION = 0.01  # of the workspace size
N_TIMING_CALLS = 2000
BATCH_SIZE = 10_000


@dataclass(frozen=True)
class Evaluator:
    """A metric. ``fn(evaluation)`` returns per-demo values (``per_demo``) or one number.

    ``unit`` may use ``{L}`` and ``{T}`` for the data's length and time units.
    """

    fn: Callable[["Evaluation"], object]
    per_demo: bool
    unit: str = ""
    higher_is_better: bool = False
    description: str = ""


#: metrics computed again on each further unit group of a dataset, named ``<metric>_<unit>``
PER_GROUP = ("rmse", "dtw", "frechet", "vrmse", "final")


class Evaluation:
    """Scores on ``coords``, the coordinates of one unit group (default: the first, positions);
    convergence always asks every group to be within its own tolerance."""

    def __init__(self, learner, demos, *, seed: int = 0, fit_s: float | None = None, coords=None, context=None):
        self.learner = learner
        self.demos = demos
        #: the dataset that sets the workspace (tolerances, the random starts' box) and the horizon (T_max):
        #: ``demos`` itself, or under protocol lodo the whole dataset while ``demos`` is the held-out demo
        self.context = demos if context is None else context
        self.seed = seed
        self.fit_s = fit_s
        self.coords = demos.unit_groups[0][1] if coords is None else np.asarray(coords)
        #: JSON-ready records an evaluator keeps beside its numbers (the UR5e tasks: one per sim run,
        #: with its outcome and reason); the runner stores them in the row
        self.details: dict = {}

    def part(self, x: np.ndarray) -> np.ndarray:
        """The scored coordinates of states (..., d)."""
        return x if len(self.coords) == x.shape[-1] else x[..., self.coords]

    def on_group(self, coords) -> "Evaluation":
        """The same fitted learner and rollouts, scored on other coordinates."""
        other = Evaluation(self.learner, self.demos, seed=self.seed, fit_s=self.fit_s, coords=coords,
                           context=self.context)
        for name in ("reproductions", "extended_finals", "random_finals", "random_starts"):
            if name in self.__dict__:
                other.__dict__[name] = self.__dict__[name]
        return other

    def predict(self, x):
        return self.learner.predict(x)

    @cached_property
    def reproductions(self) -> list[np.ndarray]:
        return rollout.reproduce(self.predict, self.demos)

    @cached_property
    def tolerances(self) -> np.ndarray:
        """1% of each unit group's workspace size."""
        return CONVERGED_FRACTION * np.asarray(self.context.group_workspace_sizes())

    @property
    def tolerance(self) -> float:
        return float(self.tolerances[0])

    def converged(self, finals: np.ndarray) -> np.ndarray:
        """Which final states are within the tolerance of the goal in every unit group."""
        ok = np.ones(len(finals), dtype=bool)
        for (_, idx), tol in zip(self.demos.unit_groups, self.tolerances):
            ok &= _distance(finals[:, idx]) <= tol
        return ok

    @cached_property
    def extended_finals(self) -> np.ndarray:
        """Each demo's first state rolled out 5·T_max steps (T_max: the longest demo's length) at its own mean dt."""
        x0 = np.stack([d.x[0] for d in self.demos])
        mean_dt = np.array([d.t[-1] - d.t[0] for d in self.demos]) / np.array([len(d) - 1 for d in self.demos])
        steps = EXTEND_FACTOR * max(len(d) for d in self.context)
        return rollout.extended(self.predict, x0, mean_dt, steps)

    @cached_property
    def random_starts(self) -> np.ndarray:
        lo, hi = self.context.bounds
        centre, half = (lo + hi) / 2, (hi - lo) / 2 * RANDOM_BOX_SCALE
        rng = np.random.default_rng(self.seed)
        return centre + rng.uniform(-1, 1, size=(N_RANDOM_STARTS, self.context.dim)) * half

    @cached_property
    def random_finals(self) -> np.ndarray:
        mean_dt = np.mean([(d.t[-1] - d.t[0]) / (len(d) - 1) for d in self.context])
        steps = EXTEND_FACTOR * max(len(d) for d in self.context)
        return rollout.extended(self.predict, self.random_starts, np.full(N_RANDOM_STARTS, mean_dt), steps)

    def run(self, evaluators: dict[str, Evaluator]) -> dict[str, dict]:
        """{name: {"mean", "std", "values", "unit"}}; an evaluator that does not apply gives NaN.

        A dataset with several unit groups also gets the ``PER_GROUP`` metrics of each further
        group, named ``<metric>_<unit>`` (``dtw_rad``)."""
        length, tunit = self.demos.units
        out = self._score(evaluators, length, tunit)
        for unit, idx in self.demos.unit_groups[1:]:
            group = {n: ev for n, ev in evaluators.items() if n in PER_GROUP}
            for name, value in self.on_group(idx)._score(group, unit, tunit).items():
                out[f"{name}_{unit}"] = value
        return out

    def _score(self, evaluators: dict[str, "Evaluator"], length: str, tunit: str) -> dict[str, dict]:
        out = {}
        for name, ev in evaluators.items():
            value = ev.fn(self)
            values = np.atleast_1d(np.asarray(value, dtype=float))
            with np.errstate(all="ignore"):  # a diverged reproduction scores inf, honestly
                mean = float(np.mean(values)) if values.size else float("nan")
                std = float(np.std(values)) if values.size > 1 else 0.0
            out[name] = {
                "mean": mean,
                "std": std,
                "values": values.tolist() if ev.per_demo else [mean],
                "unit": ev.unit.format(L=length, T=tunit),
            }
        return out


def leave_one_out(demos, fold: int):
    """Fold ``fold`` of protocol lodo: (the dataset without demo ``fold``, to fit on; that demo alone, to score).

    Both keep the dataset's goal frame, units and name (the goal is an input of a DS policy, not
    something it learns)."""
    if len(demos) < 2:
        raise DsbenchError(f"dataset {demos.name} has {len(demos)} demo; protocol lodo (leave one demo out) "
                           "needs at least 2 (use --protocol v2)")
    if not 0 <= fold < len(demos):
        raise DsbenchError(f"fold {fold} of dataset {demos.name}: it has demos 0..{len(demos) - 1}")
    meta = {**demos.meta, "lodo_fold": fold}
    train = replace(demos, demos=tuple(d for i, d in enumerate(demos.demos) if i != fold), meta=meta)
    held = replace(demos, demos=(demos.demos[fold],), meta=meta)
    return train, held


def _distance(finals: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        dist = np.linalg.norm(finals, axis=1)
    return np.where(np.isfinite(dist), dist, np.inf)


# -- the metrics of protocol v2 -----------------------------------------------------------------
def rmse(ev: Evaluation):
    from dsbench import metrics

    return [metrics.rmse(ev.part(r), ev.part(d.x)) for r, d in zip(ev.reproductions, ev.demos)]


def dtw(ev: Evaluation):
    from dsbench import metrics

    return [metrics.dtw(ev.part(r), ev.part(d.x)) for r, d in zip(ev.reproductions, ev.demos)]


def frechet(ev: Evaluation):
    from dsbench import metrics

    return [metrics.frechet(ev.part(r), ev.part(d.x)) for r, d in zip(ev.reproductions, ev.demos)]


def sea(ev: Evaluation):
    from dsbench import metrics

    return [metrics.sea(ev.part(r), ev.part(d.x)) for r, d in zip(ev.reproductions, ev.demos)]


def vrmse(ev: Evaluation):
    out = []
    for d in ev.demos:
        err = ev.part(ev.predict(d.x) - d.xd)
        out.append(float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))))
    return out


def final(ev: Evaluation):
    return _distance(ev.part(ev.extended_finals))


def convergence(ev: Evaluation):
    return float(np.mean(np.concatenate([ev.converged(ev.extended_finals), ev.converged(ev.random_finals)])))


def convergence_demos(ev: Evaluation):
    return float(np.mean(ev.converged(ev.extended_finals)))


def convergence_random(ev: Evaluation):
    return float(np.mean(ev.converged(ev.random_finals)))


def fit_s(ev: Evaluation):
    return float("nan") if ev.fit_s is None else ev.fit_s


def infer_us(ev: Evaluation):
    return single_state_us(ev.learner, np.concatenate([d.x for d in ev.demos]))


def throughput(ev: Evaluation):
    return batch_throughput(ev.learner, ev.random_starts)


def single_state_us(learner, states: np.ndarray, calls: int = N_TIMING_CALLS) -> float:
    """Median wall time of one predict on a (1, d) state, in microseconds, over ``calls`` calls."""
    idx = np.linspace(0, len(states) - 1, calls).astype(int)
    singles = [states[i : i + 1].copy() for i in idx]
    for s in singles[:20]:  # warm caches and lazy compilation
        learner.predict(s)
    times = np.empty(calls)
    clock = time.perf_counter_ns
    for k, s in enumerate(singles):
        t0 = clock()
        learner.predict(s)
        times[k] = clock() - t0
    return float(np.median(times) / 1e3)


def batch_throughput(learner, starts: np.ndarray, size: int = BATCH_SIZE, repeats: int = 5) -> float:
    """States per second of predict on a batch of ``size`` states (median of ``repeats``)."""
    rng = np.random.default_rng(0)
    batch = starts[rng.integers(0, len(starts), size)] * (1 + 0.01 * rng.standard_normal((size, starts.shape[1])))
    learner.predict(batch)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        learner.predict(batch)
        times.append(time.perf_counter() - t0)
    return float(size / np.median(times))


EVALUATORS = {
    "rmse": Evaluator(rmse, True, "{L}", description="root mean squared position error of the reproduction"),
    "dtw": Evaluator(dtw, True, "{L}", description="tslearn DTW between reproduction and demo"),
    "frechet": Evaluator(frechet, True, "{L}", description="discrete Fréchet distance"),
    "sea": Evaluator(sea, True, "{L}²", description="swept error area (2-D, equal arc length)"),
    "vrmse": Evaluator(vrmse, True, "{L}/{T}", description="velocity RMSE of predict at the demo points"),
    "final": Evaluator(final, True, "{L}", description="distance to the goal after 5x the longest demo's length"),
    "convergence": Evaluator(convergence, False, "fraction", True, "reproductions and random starts ending within 1% of the workspace"),
    "convergence_demos": Evaluator(convergence_demos, False, "fraction", True, "reproductions converged"),
    "convergence_random": Evaluator(convergence_random, False, "fraction", True, "100 random starts converged"),
    "fit_s": Evaluator(fit_s, False, "s", description="training wall time"),
    "infer_us": Evaluator(infer_us, False, "us", description="median single-state predict time"),
    "throughput": Evaluator(throughput, False, "states/s", True, "batch predict throughput"),
}
