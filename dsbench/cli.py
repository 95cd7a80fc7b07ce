"""The ``dsbench`` command line. Bad input: one line on stderr, exit status 2, no traceback."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import shlex
import sys
import tempfile
from pathlib import Path

from dsbench import __version__, registry
from dsbench.errors import DsbenchError
from dsbench.progress import Ticker


# -- shared pieces -------------------------------------------------------------------------------
class Parser(argparse.ArgumentParser):
    """argparse for every dsbench command (sub-commands and plugins' commands inherit it): a comma
    list led by a negative number (``--workspace -0.8,-0.2,...``) is a value, and an error is one line."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # argparse's own pattern takes single numbers only (-1, -.5), so "-0.8,-0.2" looked like an option
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,.*)?$")

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (`{self.prog} --help` lists the options)\n")


def _bounded(kind, low: float, *, strict: bool):
    """An argparse type: a finite ``kind`` >= ``low`` (> when ``strict``), so that a bad value stops
    the command at once instead of failing in every job."""
    need = f"{'an integer' if kind is int else 'a number'} {'>' if strict else '>='} {low:g}"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not math.isfinite(value) or value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"{text!r} is not {need}")
        return value

    parse.__name__ = need  # argparse names the type in some messages
    return parse


SEED = _bounded(int, 0, strict=False)  # numpy's and torch's generators take integers >= 0
COUNT = _bounded(int, 1, strict=False)
POSITIVE = _bounded(float, 0, strict=True)


def dump_json(obj) -> str:
    """JSON text for ``--json``: NaN and ±inf become null (``dsbench.files.json_text``)."""
    from dsbench.files import json_text

    return json_text(obj)


def writable_store(path):
    """The results store at ``path``, created and proven writable before any job runs."""
    from dsbench.results import ResultsStore

    if Path(path).exists() and not Path(path).is_dir():
        raise DsbenchError(f"--results {path} is a file; pass a folder (it is created if missing)")
    store = ResultsStore(path)
    try:
        store.ensure()
        tempfile.TemporaryFile(dir=store.rows_dir).close()
    except OSError as exc:
        raise DsbenchError(f"--results {path}: cannot write results there ({exc.strerror or exc}); "
                           "pass a folder you can write to") from None
    return store


# -- commands ------------------------------------------------------------------------------------
def cmd_plugins(args) -> int:
    from dsbench.plugins import plugin_infos

    registry.registries()  # fills in what each plugin registers (commands were counted by the parser)
    infos = plugin_infos()
    if args.json:
        print(dump_json([vars(i) for i in infos.values()]))
        return 0
    for info in infos.values():
        kind = "built-in" if info.builtin else "installed"
        print(f"{info.name} {info.version} ({kind}, {info.module})")
        if info.error:
            print(f"    FAILED TO LOAD: {info.error}")
        for what, names in sorted(info.registers.items()):
            shown = ", ".join(names) if len(names) <= 8 else ", ".join(names[:8]) + f", … ({len(names)} in all)"
            print(f"    {what}: {shown}")
    return 0


def _param_table(cls) -> list[dict]:
    import inspect

    return [{"name": name, "default": None if default is inspect.Parameter.empty else default,
             "doc": cls.param_docs.get(name, "")} for name, default in cls.param_defaults().items()]


def cmd_list(args) -> int:
    reg = registry.registries()[args.kind]
    items = []
    for name in reg.names():
        entry = reg.entry(name)
        item = {"name": name, "plugin": entry.plugin}
        if isinstance(entry.target, (list, tuple)):
            item["members"] = list(entry.target)
        if getattr(args, "params", False):
            item["params"] = _param_table(reg.get(name))
        items.append(item)
    if args.json:
        print(dump_json(items))
        return 0
    for item in items:
        extra = f"  (group of {len(item['members'])})" if "members" in item else ""
        print(f"{item['name']}{extra}")
        params = item.get("params", [])
        width = max((len(f"{p['name']}={json.dumps(p['default'])}") for p in params), default=0)
        for p in params:  # defaults as JSON: what -p NAME=VALUE takes
            print(f"    {p['name'] + '=' + json.dumps(p['default']):{width}}  {p['doc']}".rstrip())
    return 0


def cmd_validate(args) -> int:
    from dsbench.runner import load_dataset

    demos = load_dataset(args.dataset)
    lengths = [len(d) for d in demos]
    # one workspace size per unit group (a pose: m and rad), as the protocol measures them
    sizes = {unit: size for (unit, _), size in zip(demos.unit_groups, demos.group_workspace_sizes())}
    if args.json:
        print(dump_json({"dataset": demos.name, "valid": True, "demos": len(demos), "dim": demos.dim,
                         "samples": {"min": min(lengths), "max": max(lengths)},
                         "units": {"length": demos.units[0], "time": demos.units[1]},
                         "coord_units": list(demos.coord_units) or [demos.units[0]] * demos.dim,
                         "workspace": sizes}))
        return 0
    workspace = ", ".join(f"{size:.4g} {unit}" for unit, size in sizes.items())
    print(f"{demos.name}: {len(demos)} demos, dimension {demos.dim}, {min(lengths)}-{max(lengths)} samples, "
          f"units {demos.units[0]}/{demos.units[1]}, workspace {workspace}: valid")
    return 0


def _learner_names(given: list[str] | None, datasets=None) -> list[str]:
    """The learners given, or by default every installed one that applies to ``datasets`` (a learner class
    naming ``only_datasets`` prefixes, like the UR5e ``oracle``, is left out of defaults on other data)."""
    if given:
        return given
    names = registry.learners().names()
    if datasets is None:
        return names
    datasets = [str(d) for d in datasets]

    def applies(name):
        prefixes = tuple(getattr(registry.learners().get(name), "only_datasets", None) or ())
        return not prefixes or (bool(datasets) and all(d.startswith(prefixes) for d in datasets))

    return [n for n in names if applies(n)]


def _numerics_of_run(chosen: str | None, executor: str) -> str:
    """The run's numerics: the flag's or run file's, else DSBENCH_NUMERICS's; refused where its jobs cannot run so."""
    from dsbench import numerics

    mode = chosen or numerics.requested()
    if mode == "portable":
        why = numerics.supported()
        if why:  # the committed run files ask for portable: say how to run them on this CPU all the same
            raise DsbenchError(f"{why}; --numerics native runs the jobs with this CPU's own (their digits will "
                               f"differ from portable rows')")
        clash = numerics.conflicts()
        if clash:
            raise DsbenchError(f"portable numerics set their own {', '.join(c.split('=')[0] for c in clash)}, but "
                               f"the environment sets {', '.join(clash)}: unset them")
    if executor == "inline" and mode != numerics.current():
        raise DsbenchError(f"--executor inline runs the jobs in this process, whose numerics are "
                           f"{numerics.current()}: start it with {numerics.ENV}={mode}")
    return mode


def cmd_run(args) -> int:
    from dsbench import sweep as sweeps
    from dsbench.executors import make_executor
    from dsbench.runner import make_jobs, run_jobs

    sweep = sweeps.build(args.learner, args.dataset, args.seed, args.param, args.grid, args.config,
                         default_learners=lambda datasets: _learner_names(None, datasets), protocol=args.protocol,
                         numerics=args.numerics)
    param_sets = sweep.param_sets()
    mode = _numerics_of_run(sweep.numerics, args.executor)
    # refuses bad input, before any job
    jobs = make_jobs(sweep.learners, sweep.datasets, sweep.seeds, param_sets, protocol=sweep.protocol, numerics=mode)
    store = writable_store(args.results)
    n_sets = sum(len(v) for v in param_sets.values())
    folds = " × one fold per demo (protocol lodo)" if sweep.protocol == "lodo" else ""
    folds += ", portable numerics" if mode == "portable" else ""
    print(f"dsbench run: {len(jobs)} jobs ({', '.join(sweep.learners)}: {n_sets} parameter sets × "
          f"{len(set(j.dataset for j in jobs))} datasets × {len(sweep.seeds)} seeds{folds}) → {store.root}", file=sys.stderr)
    executor = make_executor(args.executor, workers=args.jobs, address=args.address, cpus_per_job=args.cpus_per_job,
                             memory_per_job_gb=args.memory_per_job)
    summary = run_jobs(jobs, store, executor=executor, timeout=args.timeout, retry_failed=args.retry_failed,
                       progress=not args.quiet)
    if args.json:
        print(dump_json({**dataclasses.asdict(summary), "failed_total": summary.all_failed,
                         "jobs_per_min": summary.rate, "results": str(store.root)}))
    else:
        print(summary.line())
    return 1 if summary.all_failed else 0


def _numerics_line(rows) -> list[str]:
    """The header's line on the rows' numerics (dsbench/numerics.py), when any ran other than native (the default)."""
    from dsbench.leaderboard import numerics_of

    modes = numerics_of(rows)
    if (modes == "native").all():
        return []
    counts = modes.value_counts()
    if len(counts) == 1:
        return [f"Numerics: {counts.index[0]} (the same code paths on every x86-64 CPU with AVX2 and FMA)."]
    return ["Numerics: " + ", ".join(f"{m} {n} jobs" for m, n in sorted(counts.items()))
            + " (rows of different numerics differ in their last digits)."]


def cmd_leaderboard(args) -> int:
    from dsbench import provenance
    from dsbench.files import atomic_write
    from dsbench.leaderboard import latest, load_rows, render
    from dsbench.runner import short_dataset_name

    df, notes = load_rows(args.results, args.dataset, args.protocol, args.numerics)
    metrics = args.metric or None
    command = "dsbench " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    shown = latest(df)  # the rows the table is made of: reruns supersede older rows
    header = [f"Made by `{command}` from {len(shown)} jobs; {provenance.now()}; protocol {df['protocol'].iloc[0]}.",
              f"Datasets: {', '.join(sorted(shown['dataset'].map(short_dataset_name).unique()))}.",
              f"Machines: {'; '.join(sorted(shown['machine'].unique()))}. Revisions: {', '.join(sorted(shown['git'].unique()))}.",
              *_numerics_line(shown), *notes]
    kwargs = {"metrics": metrics} if metrics else {}
    if args.format == "html":  # the report's tables (sortable, styled), without its pictures
        from dsbench.report.page import tables_page

        text = tables_page(df, detail_metric=args.detail, header_lines=header, **kwargs)
    else:
        text = render(df, args.format, detail_metric=args.detail, header_lines=header, **kwargs)
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(out, lambda f: f.write(text.encode()))
        print(f"wrote {out}", file=sys.stderr)
    else:
        print(text)
    return 0


def cmd_fit(args) -> int:
    from dsbench.runner import check_params, load_dataset
    from dsbench.sweep import parse_fixed

    params = parse_fixed(args.param, [args.learner]).get(args.learner, {})
    check_params(args.learner, params)
    cls = registry.learners().get(args.learner)
    demos = load_dataset(args.dataset)
    if "seed" in cls._param_names() and "seed" not in params:
        params["seed"] = args.seed
    import time

    t0 = time.perf_counter()
    with Ticker(f"fitting {args.learner} on {demos.name}", enabled=not args.quiet):
        learner = cls(**params).fit(demos)
    fit_s = time.perf_counter() - t0
    path = learner.save(args.output)
    print(f"fitted {args.learner} on {demos.name} in {fit_s:.2f} s → {path}")
    return 0


def cmd_evaluate(args) -> int:
    from dsbench.evaluation import Evaluation
    from dsbench.learner import load_model
    from dsbench.runner import expand_datasets, load_dataset

    learner = load_model(args.model)
    evs = {n: registry.evaluators().get(n) for n in (args.metric or registry.evaluators().names())}
    evs.pop("fit_s", None)
    results = {}
    for name in expand_datasets(args.dataset):
        demos = load_dataset(name)
        if demos.dim != learner.dim_:
            raise DsbenchError(f"model {args.model} has dimension {learner.dim_} but dataset {name} has {demos.dim}")
        with Ticker(f"evaluating {learner.name} on {name}", enabled=not args.quiet):
            metrics = Evaluation(learner, demos, seed=args.seed).run(evs)
        results[name] = {m: {"mean": v["mean"], "std": v["std"], "unit": v["unit"]} for m, v in metrics.items()}
    if args.json:
        print(dump_json({"model": str(args.model), "learner": learner.name, "results": results}))
    else:
        from dsbench.leaderboard import fmt

        for name, res in results.items():
            print(name)
            for m, v in res.items():
                print(f"  {m:20s} {fmt(v['mean'])} ± {fmt(v['std'])} {v['unit']}")
    return 0


def cmd_bench(args) -> int:
    from dsbench.bench import bench

    from dsbench.sweep import parse_fixed

    learners = _learner_names(args.learner, [args.dataset])
    params = parse_fixed(args.param, learners)
    from dsbench import numerics

    if numerics.PROBLEM:  # DSBENCH_NUMERICS=portable asked for and not taken: say what is timed instead
        print(f"dsbench bench: {numerics.PROBLEM}; timing native numerics", file=sys.stderr)
    report = bench(learners, args.dataset, params, calls=args.calls, sim=args.sim)
    if args.json:
        print(dump_json(report))
    else:
        if report["numerics"] != "native":
            print(f"{report['numerics']} numerics (dsbench/numerics.py)")
        for r in report["learners"]:
            print(f"{r['learner']:12s} fit {r['fit_s']:.2f} s   single-state predict median {r['infer_us']:.1f} us   "
                  f"batch {r['throughput']:.3g} states/s")
        if "sim" in report:
            sim = report["sim"]
            print(f"sim          {sim['steps_per_s']:.0f} steps/s at 500 Hz = {sim['real_time_factor']:.1f}x real time (headless PyBullet UR5e)")
    return 0


def cmd_figures(args) -> int:
    from dsbench.figures import FIGURES
    from dsbench.figures.render import make_figures

    names = args.only or list(FIGURES)
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        raise DsbenchError(f"unknown figure {unknown[0]!r} (choose from {', '.join(FIGURES)})")
    # the rows read and the jobs run are of this process's numerics (FigureContext), so a portable gallery needs
    # the pins in place before Python started
    from dsbench import numerics

    if numerics.PROBLEM:  # DSBENCH_NUMERICS=portable asked for and not taken
        raise DsbenchError(numerics.PROBLEM)
    # the missing jobs of all of them run first, -j at a time; each path shows as soon as its figure is made
    make_figures(names, out=args.out, results=args.results, train=not args.no_train, workers=args.jobs,
                 progress=not args.quiet, ur5e_results=args.ur5e_results, robot_learner=args.robot_learner,
                 dpi=args.dpi, on_written=lambda paths: print(*paths, sep="\n", flush=True))
    return 0


def cmd_report(args) -> int:
    from dsbench.report import build_report

    # the command as it can be rerun (sys.argv is another program's when main() is called in-process)
    words = ["dsbench", "report", "--results", str(args.results), "-o", str(args.output)]
    words += [w for d in args.dataset or [] for w in ("-d", d)] + (["--protocol", args.protocol] if args.protocol else [])
    words += ["--numerics", args.numerics] if args.numerics else []
    words += ["--no-sim"] * args.no_sim + ["--no-fields"] * args.no_fields
    command = " ".join(shlex.quote(w) for w in words)
    info = build_report(args.results, args.output, command=command, datasets=args.dataset, protocol=args.protocol,
                        numerics=args.numerics, workers=args.jobs, progress=not args.quiet, fields=not args.no_fields,
                        sim=not args.no_sim, log=None if args.quiet else lambda line: print(line, file=sys.stderr))
    print(info.line())
    return 0


def cmd_plot(args) -> int:
    from dsbench.report import plot_model

    info = plot_model(args.model, args.dataset, args.output, start=args.start, grid=args.grid, dpi=args.dpi)
    if args.json:
        print(dump_json(info))
    else:
        extra = ", level sets" if info["level_sets"] else ""
        roll = (f"; the rollout from --start ends {info['rollout']['end_distance']:.3g} from the goal"
                if "rollout" in info else "")
        print(f"drew {info['learner']} on {info['dataset'] or 'its field'} (field{extra}, "
              f"{info['reproductions']} reproductions){roll} → {info['output']}")
    return 0


# -- parser --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="dsbench", description="Benchmark learned, provably stable dynamical-system policies.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", help="`dsbench COMMAND --help` for its options")
    json_help = "print JSON on stdout instead of text"

    p = sub.add_parser("plugins", help="list plugins, versions and what each registers")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_plugins)
    for kind in ("learners", "datasets", "evaluators", "runners"):
        p = sub.add_parser(kind, help=f"list registered {kind}")
        p.add_argument("--json", action="store_true", help=json_help)
        if kind == "learners":
            p.add_argument("--params", action="store_true",
                           help="also each learner's hyperparameters, with defaults (JSON, as -p takes them) and what each does")
        p.set_defaults(func=cmd_list, kind=kind)

    p = sub.add_parser("validate", help="check a dataset (name or CSV/NPZ path) and summarise it")
    p.add_argument("dataset", help="registered dataset (lasa/GShape), or a CSV/NPZ file or a folder of them")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", help="fit and score learners × datasets × seeds into the results store",
                       description="Exit status 0 when every job has an ok row, 1 when any failed (the last line "
                                   "says how many), 2 on bad input (nothing runs).")
    p.add_argument("-l", "--learner", action="append", help="learner name (repeatable; default: every installed learner)")
    p.add_argument("-d", "--dataset", action="append", help="dataset, group (lasa/six) or CSV/NPZ path (repeatable)")
    p.add_argument("-s", "--seed", action="append", type=SEED,
                   help="seed, an integer >= 0 (repeatable; default 0, 1, 2 unless the run file names seeds)")
    p.add_argument("-p", "--param", action="append", help="hyperparameter override LEARNER.NAME=VALUE (JSON value)")
    p.add_argument("-g", "--grid", action="append", help="grid axis LEARNER.NAME=V1,V2,... (every combination runs)")
    p.add_argument("-c", "--config", help="TOML run file naming learners, grids, datasets and seeds")
    p.add_argument("--results", default="results", help="results folder (default: results)")
    p.add_argument("-j", "--jobs", type=COUNT, default=None, help="jobs in parallel (local default 1; ray: cluster CPUs)")
    p.add_argument("--executor", default="local", choices=["local", "ray", "inline"],
                   help="where jobs run: worker processes (default), Ray tasks, or inline in this process (debugging)")
    p.add_argument("--address", help="Ray cluster address (ray executor; default: start a local Ray)")
    p.add_argument("--cpus-per-job", type=POSITIVE, default=1.0, help="CPUs each Ray task declares (default 1)")
    p.add_argument("--memory-per-job", type=POSITIVE, default=None, help="GiB of memory each Ray task declares")
    p.add_argument("--timeout", type=POSITIVE, default=1800.0, help="seconds per job before it is killed (default 1800)")
    p.add_argument("--protocol", choices=["v2", "lodo"], default=None,
                   help="v2 (default): fit on every demo and score each; lodo: leave one demo out, one job per demo "
                        "fitted on the others and scored on it (docs/protocol.md); overrides the run file's")
    p.add_argument("--numerics", choices=["native", "portable"], default=None,
                   help="native: the numeric libraries take this CPU's fastest code paths; portable: the same paths "
                        "on every x86-64 CPU with AVX2 and FMA, so rows agree across machines to the bit (slower "
                        "fits; dsbench/numerics.py); overrides the run file's (default: $DSBENCH_NUMERICS or native)")
    p.add_argument("--retry-failed", action="store_true", help="rerun jobs whose stored row failed")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout instead of its line")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress (bar on a terminal, a line every 30 s otherwise)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("leaderboard", help="tables from the results store")
    p.add_argument("--results", default="results", help="results folder to read (default: results)")
    p.add_argument("-d", "--dataset", action="append", help="only these datasets or groups")
    p.add_argument("--protocol", choices=["v2", "lodo"], default=None,
                   help="only rows of this protocol (needed when a store holds both: they never share a table)")
    p.add_argument("--numerics", choices=["native", "portable"], default=None,
                   help="only rows of these numerics (default: both; of a job run both ways the newest row counts)")
    p.add_argument("--format", default="md", choices=["md", "csv", "html"], help="table format (default md)")
    p.add_argument("-m", "--metric", action="append",
                   help="metrics to show (repeatable; default: the UR5e task metrics on task runs, else protocol metrics)")
    p.add_argument("--detail", default=None,
                   help="metric of the per-dataset table (default: task_success on UR5e task runs, else dtw)")
    p.add_argument("-o", "--output", help="write to this file instead of stdout")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("fit", help="fit one learner on one dataset and save the model file")
    p.add_argument("-l", "--learner", required=True, help="learner name (`dsbench learners` lists them)")
    p.add_argument("-d", "--dataset", required=True, help="registered dataset or a CSV/NPZ file or folder")
    p.add_argument("-p", "--param", action="append", help="hyperparameter override NAME=VALUE (JSON value; repeatable)")
    p.add_argument("-s", "--seed", type=SEED, default=0, help="seed of a learner that takes one, an integer >= 0 (default 0)")
    p.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line while fitting")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("evaluate", help="score a saved model on datasets with protocol v1")
    p.add_argument("-m", "--model", required=True, help="model file (.npz) written by `dsbench fit` or a run")
    p.add_argument("-d", "--dataset", action="append", required=True, help="dataset, group or CSV/NPZ path (repeatable)")
    p.add_argument("--metric", action="append", help="metric to compute (repeatable; default: every evaluator)")
    p.add_argument("-s", "--seed", type=SEED, default=0, help="seed of the random starts of `convergence` (default 0)")
    p.add_argument("--json", action="store_true",
                   help="print JSON on stdout; a value that is not a finite number (NaN, inf) is null")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line while evaluating")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("bench", help="fit time, single-state predict latency and batch throughput")
    p.add_argument("-l", "--learner", action="append", help="learner name (repeatable; default: every installed learner)")
    p.add_argument("-d", "--dataset", default="lasa/GShape", help="dataset to fit on (default lasa/GShape)")
    p.add_argument("-p", "--param", action="append", help="hyperparameter override LEARNER.NAME=VALUE (JSON value)")
    p.add_argument("--calls", type=COUNT, default=2000, help="single-state predict calls timed (≥ 1000)")
    p.add_argument("--sim", action="store_true", help="also time the headless PyBullet UR5e (steps per second)")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("figures", help="the IL2S paper's figures and Table 1 from results and saved models",
                       description="The IL2S paper's figures and Table 1. Their jobs and rows are of this process's "
                                   "numerics: start it with DSBENCH_NUMERICS=portable for portable ones (those of the "
                                   "committed tables).")
    p.add_argument("--only", nargs="+", metavar="NAME", help="figures to make (default: all)")
    p.add_argument("--out", default="figures", help="output folder (default: figures)")
    p.add_argument("--results", default="results/lasa", help="results store to read and extend (default: results/lasa)")
    p.add_argument("--ur5e-results", default="results/ur5e", help="results store of the UR5e figures (default: results/ur5e)")
    p.add_argument("--robot-learner", default="il2s", help="learner of the UR5e figures (default: il2s)")
    p.add_argument("--dpi", type=POSITIVE, help="PNG resolution (default 150; the README gallery uses 60)")
    p.add_argument("--no-train", action="store_true", help="fail instead of training what is missing")
    p.add_argument("-j", "--jobs", type=COUNT, default=1, help="jobs in parallel when training what is missing")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_figures)

    p = sub.add_parser("report", help="one offline HTML page of the results: tables, fields, UR5e runs",
                       description="Writes OUT/index.html (style and script inline, pictures in OUT/img/, one JSON file "
                                   "per job in OUT/jobs/); a rebuild into the same folder redraws only what changed.")
    p.add_argument("--results", default="results", help="results folder to read (default: results)")
    p.add_argument("-o", "--output", default="report", help="report folder to write (default: report)")
    p.add_argument("-d", "--dataset", action="append", help="only these datasets or groups")
    p.add_argument("--protocol", choices=["v2", "lodo"], default=None,
                   help="only rows of this protocol (needed when a store holds both)")
    p.add_argument("--numerics", choices=["native", "portable"], default=None,
                   help="only rows of these numerics (default: both; of a job run both ways the newest row counts)")
    p.add_argument("-j", "--jobs", type=COUNT, default=min(os.cpu_count() or 1, 4),
                   help="processes drawing pictures (default: the CPU count, at most 4)")
    p.add_argument("--no-sim", action="store_true",
                   help="skip the UR5e TCP paths (each sim run is re-run from its model file, about 5 s a run)")
    p.add_argument("--no-fields", action="store_true", help="skip the field pictures (tables only)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("plot", help="draw one model file: field, streamlines, level sets, demos, reproductions")
    p.add_argument("-m", "--model", required=True, help="model file (.npz) written by `dsbench fit` or a run")
    p.add_argument("-d", "--dataset", help="dataset whose demos and reproductions to draw (default: the one its "
                                          "results row names, for a model in a results store)")
    p.add_argument("-o", "--output", help="picture to write, .png, .svg or .pdf (default: MODEL's name .png, here)")
    p.add_argument("--start", help="draw one rollout from this state, a comma list (e.g. --start -150,20)")
    p.add_argument("--grid", type=COUNT, default=60, help="field samples per axis (default 60)")
    p.add_argument("--dpi", type=POSITIVE, default=150, help="PNG resolution (default 150)")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_plot)

    from dsbench.plugins import get_plugin_manager, plugin_infos

    pm = get_plugin_manager()
    infos = plugin_infos()
    for impl in pm.hook.register_commands.get_hookimpls():  # per plugin, so `dsbench plugins` can list them
        before = set(sub.choices)
        impl.function(cli=sub)
        if impl.plugin_name in infos:
            infos[impl.plugin_name].registers.setdefault("commands", []).extend(sorted(set(sub.choices) - before))
    return parser


def main(argv=None) -> int:
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help, --version, a usage error: its status, also when called in-process
            return exc.code if isinstance(exc.code, int) else 0
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except DsbenchError as exc:
        print(f"dsbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dsbench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`dsbench plugins --json | head`): stop quietly, with the status of
        # a process ended by SIGPIPE, and send what is still buffered nowhere
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 141


if __name__ == "__main__":
    sys.exit(main())
