"""The ``dsbench`` command line. Bad input: one line on stderr, exit status 2, no traceback."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from dsbench import registry
from dsbench.errors import DsbenchError


# -- commands ------------------------------------------------------------------------------------
def cmd_plugins(args) -> int:
    from dsbench.plugins import plugin_infos

    registry.registries()  # fills in what each plugin registers (commands were counted by the parser)
    infos = plugin_infos()
    if args.json:
        print(json.dumps([vars(i) for i in infos.values()], indent=2))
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


def cmd_list(args) -> int:
    reg = registry.registries()[args.kind]
    for name in reg.names():
        target = reg.entry(name).target
        extra = f"  (group of {len(target)})" if isinstance(target, (list, tuple)) else ""
        print(f"{name}{extra}")
    return 0


def cmd_validate(args) -> int:
    from dsbench.runner import load_dataset

    demos = load_dataset(args.dataset)
    lengths = [len(d) for d in demos]
    print(f"{demos.name}: {len(demos)} demos, dimension {demos.dim}, {min(lengths)}-{max(lengths)} samples, "
          f"units {demos.units[0]}/{demos.units[1]}, workspace {demos.workspace_size:.4g} {demos.units[0]}: valid")
    return 0


def _learner_names(given: list[str] | None) -> list[str]:
    return given if given else registry.learners().names()


def cmd_run(args) -> int:
    from dsbench import sweep as sweeps
    from dsbench.executors import make_executor
    from dsbench.results import ResultsStore
    from dsbench.runner import make_jobs, run_jobs

    sweep = sweeps.build(args.learner, args.dataset, args.seed, args.param, args.grid, args.config,
                         default_learners=registry.learners().names())
    param_sets = sweep.param_sets()
    jobs = make_jobs(sweep.learners, sweep.datasets, sweep.seeds, param_sets)
    store = ResultsStore(args.results)
    n_sets = sum(len(v) for v in param_sets.values())
    print(f"dsbench run: {len(jobs)} jobs ({', '.join(sweep.learners)}: {n_sets} parameter sets × "
          f"{len(set(j.dataset for j in jobs))} datasets × {len(sweep.seeds)} seeds) → {store.root}", file=sys.stderr)
    executor = make_executor(args.executor, workers=args.jobs, address=args.address, cpus_per_job=args.cpus_per_job,
                             memory_per_job_gb=args.memory_per_job)
    summary = run_jobs(jobs, store, executor=executor, timeout=args.timeout, retry_failed=args.retry_failed,
                       progress=not args.quiet)
    print(summary.line())
    return 0


def cmd_leaderboard(args) -> int:
    from dsbench import provenance
    from dsbench.learner import atomic_write
    from dsbench.leaderboard import render
    from dsbench.results import ResultsStore

    df = ResultsStore(args.results).load()
    if args.dataset:
        from dsbench.runner import expand_datasets

        wanted = set(expand_datasets(args.dataset))
        df = df[df["dataset"].isin(wanted)]
        if df.empty:
            raise DsbenchError(f"no results for {', '.join(args.dataset)} in {args.results}")
    metrics = args.metric or None
    command = "dsbench " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    header = [f"Made by `{command}` from {df['key'].nunique()} jobs; {provenance.now()}; protocol {df['protocol'].iloc[0]}.",
              f"Datasets: {', '.join(sorted(df['dataset'].unique()))}.",
              f"Machines: {'; '.join(sorted(df['machine'].unique()))}. Revisions: {', '.join(sorted(df['git'].unique()))}."]
    kwargs = {"metrics": metrics} if metrics else {}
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
        results[name] = {m: {"mean": v["mean"], "std": v["std"], "unit": v["unit"]}
                         for m, v in Evaluation(learner, demos, seed=args.seed).run(evs).items()}
    if args.json:
        print(json.dumps({"model": str(args.model), "learner": learner.name, "results": results}, indent=2))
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

    learners = _learner_names(args.learner)
    params = parse_fixed(args.param, learners)
    report = bench(learners, args.dataset, params, calls=args.calls, sim=args.sim)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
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
    for path in make_figures(names, out=args.out, results=args.results, train=not args.no_train,
                             workers=args.jobs, progress=not args.quiet, ur5e_results=args.ur5e_results,
                             robot_learner=args.robot_learner, dpi=args.dpi):
        print(path)
    return 0


# -- parser --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dsbench", description="Benchmark learned, provably stable dynamical-system policies.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("plugins", help="list plugins, versions and what each registers")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_plugins)
    for kind in ("learners", "datasets", "evaluators", "runners"):
        p = sub.add_parser(kind, help=f"list registered {kind}")
        p.set_defaults(func=cmd_list, kind=kind)

    p = sub.add_parser("validate", help="check a dataset (name or CSV/NPZ path) and summarise it")
    p.add_argument("dataset")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", help="fit and score learners × datasets × seeds into the results store")
    p.add_argument("-l", "--learner", action="append", help="learner name (repeatable; default: every installed learner)")
    p.add_argument("-d", "--dataset", action="append", help="dataset, group (lasa/six) or CSV/NPZ path (repeatable)")
    p.add_argument("-s", "--seed", action="append", type=int, help="seed (repeatable; default 0)")
    p.add_argument("-p", "--param", action="append", help="hyperparameter override LEARNER.NAME=VALUE (JSON value)")
    p.add_argument("-g", "--grid", action="append", help="grid axis LEARNER.NAME=V1,V2,... (every combination runs)")
    p.add_argument("-c", "--config", help="TOML run file naming learners, grids, datasets and seeds")
    p.add_argument("--results", default="results", help="results folder (default: results)")
    p.add_argument("-j", "--jobs", type=int, default=None, help="jobs in parallel (local default 1; ray: cluster CPUs)")
    p.add_argument("--executor", default="local", choices=["local", "ray", "inline"],
                   help="where jobs run: worker processes (default), Ray tasks, or inline in this process (debugging)")
    p.add_argument("--address", help="Ray cluster address (ray executor; default: start a local Ray)")
    p.add_argument("--cpus-per-job", type=float, default=1.0, help="CPUs each Ray task declares (default 1)")
    p.add_argument("--memory-per-job", type=float, default=None, help="GiB of memory each Ray task declares")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per job before it is killed (default 1800)")
    p.add_argument("--retry-failed", action="store_true", help="rerun jobs whose stored row failed")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("leaderboard", help="tables from the results store")
    p.add_argument("--results", default="results")
    p.add_argument("-d", "--dataset", action="append", help="only these datasets or groups")
    p.add_argument("--format", default="md", choices=["md", "csv", "html"])
    p.add_argument("-m", "--metric", action="append", help="metrics to show (repeatable)")
    p.add_argument("--detail", default="dtw", help="metric of the per-dataset table (default dtw)")
    p.add_argument("-o", "--output", help="write to this file instead of stdout")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("fit", help="fit one learner on one dataset and save the model file")
    p.add_argument("-l", "--learner", required=True)
    p.add_argument("-d", "--dataset", required=True)
    p.add_argument("-p", "--param", action="append")
    p.add_argument("-s", "--seed", type=int, default=0)
    p.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("evaluate", help="score a saved model on datasets with protocol v1")
    p.add_argument("-m", "--model", required=True)
    p.add_argument("-d", "--dataset", action="append", required=True)
    p.add_argument("--metric", action="append")
    p.add_argument("-s", "--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("bench", help="fit time, single-state predict latency and batch throughput")
    p.add_argument("-l", "--learner", action="append")
    p.add_argument("-d", "--dataset", default="lasa/GShape")
    p.add_argument("-p", "--param", action="append")
    p.add_argument("--calls", type=int, default=2000, help="single-state predict calls timed (≥ 1000)")
    p.add_argument("--sim", action="store_true", help="also time the headless PyBullet UR5e (steps per second)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("figures", help="the IL2S paper's figures and Table 1 from results and saved models")
    p.add_argument("--only", nargs="+", metavar="NAME", help="figures to make (default: all)")
    p.add_argument("--out", default="figures", help="output folder (default: figures)")
    p.add_argument("--results", default="results/lasa", help="results store to read and extend (default: results/lasa)")
    p.add_argument("--ur5e-results", default="results/ur5e", help="results store of the UR5e figures (default: results/ur5e)")
    p.add_argument("--robot-learner", default="il2s", help="learner of the UR5e figures (default: il2s)")
    p.add_argument("--dpi", type=float, help="PNG resolution (default 150; the README gallery uses 60)")
    p.add_argument("--no-train", action="store_true", help="fail instead of training what is missing")
    p.add_argument("-j", "--jobs", type=int, default=1, help="jobs in parallel when training what is missing")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=cmd_figures)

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
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        return int(args.func(args) or 0)
    except DsbenchError as exc:
        print(f"dsbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dsbench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
