"""Parameter grids and run files.

A run file (TOML) names what ``dsbench run`` expands into jobs::

    datasets = ["lasa/heldout"]
    seeds = [0, 1, 2]               # default when neither the file nor -s names any: DEFAULT_SEEDS
    protocol = "lodo"               # optional: v2 (default) or lodo (leave one demo out)
    numerics = "portable"           # optional: native (default) or portable (dsbench/numerics.py)

    [learners.il2s]                 # fixed overrides: one value each
    epochs = 400
    [learners.il2s.grid]            # grid axes: every combination is a parameter set
    alpha = [0.5, 1.0]

    [learners.seds]                 # a learner with its defaults

Command-line flags add to it: ``-l``, ``-d``, ``-s``, ``-p LEARNER.NAME=VALUE`` (fixed) and
``-g LEARNER.NAME=V1,V2`` (an axis; each value JSON); ``--protocol`` and ``--numerics`` override the file's.
"""

from __future__ import annotations

import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from dsbench.errors import DsbenchError

#: seeds of a run that names none: leaderboards report 3 seeds (docs/protocol.md, *Seeds and intervals*)
DEFAULT_SEEDS = (0, 1, 2)
#: protocol of a run that names none
DEFAULT_PROTOCOL = "v2"


@dataclass
class Sweep:
    learners: list[str] = field(default_factory=list)
    datasets: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    fixed: dict[str, dict] = field(default_factory=dict)
    grid: dict[str, dict[str, list]] = field(default_factory=dict)
    protocol: str = DEFAULT_PROTOCOL
    numerics: str | None = None  # None: what DSBENCH_NUMERICS asks for (native when unset)

    def param_sets(self) -> dict[str, list[dict]]:
        """Every learner's list of parameter sets: fixed overrides × the product of its axes."""
        out = {}
        for learner in self.learners:
            fixed = self.fixed.get(learner, {})
            axes = self.grid.get(learner, {})
            names = sorted(axes)
            combos = itertools.product(*(axes[n] for n in names)) if names else [()]
            out[learner] = [{**fixed, **dict(zip(names, combo))} for combo in combos]
        return out


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _split(item: str, learners: list[str], flag: str) -> tuple[str, str, str]:
    if "=" not in item:
        raise DsbenchError(f"{flag} {item!r} must look like LEARNER.NAME=VALUE")
    lhs, value = item.split("=", 1)
    if "." in lhs:
        learner, name = lhs.split(".", 1)
    elif len(learners) == 1:
        learner, name = learners[0], lhs
    else:
        raise DsbenchError(f"{flag} {item!r}: say which learner, e.g. {(learners or ['il2s'])[0]}.{lhs}={value}")
    return learner, name, value


def parse_fixed(items: list[str] | None, learners: list[str]) -> dict[str, dict]:
    """``-p il2s.epochs=200`` → {"il2s": {"epochs": 200}}; the learner may be omitted when only one runs."""
    out: dict[str, dict] = {}
    for item in items or []:
        learner, name, value = _split(item, learners, "-p")
        out.setdefault(learner, {})[name] = _value(value)
    return out


def parse_grid(items: list[str] | None, learners: list[str]) -> dict[str, dict[str, list]]:
    """``-g il2s.alpha=0.5,1,2`` → {"il2s": {"alpha": [0.5, 1, 2]}}."""
    out: dict[str, dict[str, list]] = {}
    for item in items or []:
        learner, name, value = _split(item, learners, "-g")
        parsed = _value(value) if value.startswith("[") else [_value(v) for v in value.split(",")]
        if not isinstance(parsed, list) or not parsed or "" in parsed:  # `-g X=` or `-g X=1,,2`
            raise DsbenchError(f"-g {item!r}: give one or more values, e.g. {learner}.{name}=1,2,3")
        out.setdefault(learner, {})[name] = parsed
    return out


def load_run_file(path) -> Sweep:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise DsbenchError(f"run file {path}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise DsbenchError(f"run file {path}: not valid TOML ({exc})") from None
    known = {"learners", "datasets", "seeds", "protocol", "numerics"}
    extra = sorted(set(data) - known)
    if extra:
        raise DsbenchError(f"run file {path}: unknown key {extra[0]!r} (expected {', '.join(sorted(known))})")
    sweep = Sweep()
    learners = data.get("learners", {})
    if not isinstance(learners, dict):
        raise DsbenchError(f"run file {path}: 'learners' must be a table of [learners.NAME] sections")
    for name, spec in learners.items():
        if not isinstance(spec, dict):
            raise DsbenchError(f"run file {path}: [learners.{name}] must be a table")
        sweep.learners.append(name)
        grid = spec.get("grid", {})
        if not isinstance(grid, dict) or any(not isinstance(v, list) or not v for v in grid.values()):
            raise DsbenchError(f"run file {path}: [learners.{name}.grid] values must be non-empty lists")
        sweep.grid[name] = dict(grid)
        sweep.fixed[name] = {k: v for k, v in spec.items() if k != "grid"}
    datasets = data.get("datasets", [])
    seeds = data.get("seeds", [])
    if not isinstance(datasets, list) or not all(isinstance(d, str) for d in datasets):
        raise DsbenchError(f"run file {path}: 'datasets' must be a list of names")
    if not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds):
        raise DsbenchError(f"run file {path}: 'seeds' must be a list of integers")
    sweep.datasets, sweep.seeds = list(datasets), list(seeds)
    protocol = data.get("protocol", DEFAULT_PROTOCOL)
    from dsbench.evaluation import PROTOCOLS

    if protocol not in PROTOCOLS:
        raise DsbenchError(f"run file {path}: unknown protocol {protocol!r} (use {' or '.join(PROTOCOLS)})")
    sweep.protocol = protocol
    if "numerics" in data:
        from dsbench.numerics import MODES

        if data["numerics"] not in MODES:
            raise DsbenchError(f"run file {path}: unknown numerics {data['numerics']!r} (use {' or '.join(MODES)})")
        sweep.numerics = data["numerics"]
    return sweep


def build(args_learners, args_datasets, args_seeds, args_params, args_grid, run_file=None, default_learners=(),
          protocol: str | None = None, numerics: str | None = None) -> Sweep:
    """Merge a run file and command-line flags (flags add learners, datasets and seeds, and override values;
    ``protocol`` and ``numerics``, the ``--protocol`` and ``--numerics`` flags, override the file's)."""
    sweep = load_run_file(run_file) if run_file else Sweep()
    if protocol is not None:
        sweep.protocol = protocol
    if numerics is not None:
        sweep.numerics = numerics
    for name in args_learners or []:
        if name not in sweep.learners:
            sweep.learners.append(name)
    sweep.datasets += [d for d in args_datasets or [] if d not in sweep.datasets]
    if not sweep.learners:  # a callable picks the defaults for the datasets (some learners apply to some data only)
        sweep.learners = list(default_learners(sweep.datasets) if callable(default_learners) else default_learners)
    sweep.seeds += [s for s in args_seeds or [] if s not in sweep.seeds]
    sweep.seeds = sweep.seeds or list(DEFAULT_SEEDS)
    if not sweep.datasets:
        raise DsbenchError("no dataset: pass -d NAME (e.g. -d lasa/six) or list datasets in the run file")
    for learner, values in parse_fixed(args_params, sweep.learners).items():
        sweep.fixed.setdefault(learner, {}).update(values)
    for learner, axes in parse_grid(args_grid, sweep.learners).items():
        sweep.grid.setdefault(learner, {}).update(axes)
    return sweep
