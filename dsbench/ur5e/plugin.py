"""Built-in plugin: the UR5e datasets, task metrics and the ``dsbench record`` / ``dsbench sim`` commands.

No heavy imports here: evaluators are lazy ``module:attr`` strings.
"""

from __future__ import annotations

from dsbench.errors import DsbenchError
from dsbench.hookspecs import hookimpl

TASKS = ("ur5e/grasp", "ur5e/docking")


@hookimpl
def register_learners(register):
    # a reference that knows the scene, for the UR5e sets only; never run on an arm (dsbench.ur5e.oracle)
    register("oracle", "dsbench.ur5e.oracle:Oracle")


@hookimpl
def register_datasets(register):
    register("ur5e/grasp", "dsbench.ur5e.datasets:grasp")
    register("ur5e/docking", "dsbench.ur5e.datasets:docking")
    register("ur5e/grasp-pose", "dsbench.ur5e.datasets:grasp_pose")
    register("ur5e/docking-pose", "dsbench.ur5e.datasets:docking_pose")
    register("ur5e/position", ["ur5e/grasp", "ur5e/docking"])
    register("ur5e/pose", ["ur5e/grasp-pose", "ur5e/docking-pose"])


TASK_METRICS = ("task_success", "task_time", "task_pos_err", "task_rot_err", "task_path", "task_peak_speed",
                "task_peak_acc", "task_joint_viol", "task_speed_viol")


@hookimpl
def register_evaluators(register):
    for name in TASK_METRICS:
        register(name, f"dsbench.ur5e.task_metrics:{name}")


@hookimpl
def register_commands(cli):
    from dsbench.cli import SEED

    p = cli.add_parser("record", help="record UR5e demonstrations in the PyBullet simulator (ur_rtde CSV, 500 Hz)",
                       description="Record demonstrations of a UR5e satellite task in PyBullet, one ur_rtde-style "
                                   "CSV per demo (demo_000.csv, ...). scripted: the human-like scripted "
                                   "demonstrator, bit-identical for a given --seed; teleop: you drive the TCP "
                                   "with sliders in the GUI.")
    p.add_argument("--task", required=True, help=f"one of {', '.join(TASKS)}")
    p.add_argument("--mode", default="scripted", help="scripted (default) or teleop (opens the GUI)")
    p.add_argument("--n", type=int, default=7, help="number of demonstrations (default 7)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the scripted demonstrator (default 0)")
    p.add_argument("--out", default=None, help="output folder (default ur5e-recordings/<task>)")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (real-time pace)")
    p.add_argument("--tcp-offset", type=float, default=None, help="TCP offset along tool0 z in m (default 0.14)")
    p.set_defaults(func=run_record)

    p = cli.add_parser("sim", help="run a fitted model on a UR5e task in the PyBullet simulator and score it",
                       description="Execute a model file (from `dsbench fit -d ur5e/grasp-pose` for pose, or a 3-D "
                                   "position model) on a UR5e task at 500 Hz: xd = f(x - x*(t)) + xd*(t) on the "
                                   "streamed goal, TCP speed and acceleration clipped. Without --start it runs the "
                                   "eight documented starts. Exit status 0 when every run succeeds, 1 otherwise.")
    p.add_argument("-m", "--model", required=True, help="model file (.npz) of a learner fitted on 3-D or 6-D UR5e data")
    p.add_argument("--task", required=True, help=f"one of {', '.join(TASKS)}")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (real-time pace)")
    p.add_argument("--start", default=None,
                   help="start index 0-7, or a goal-frame state x,y,z[,rx,ry,rz] (m, rad); default: all eight")
    p.add_argument("--perturb-at", type=float, default=None, help="grasp: displace the satellite at this time (s)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="stream noise: position std (m); orientation std is 0.6°/mm times this (default 0)")
    p.add_argument("--dropout", type=float, default=0.0, help="fraction of stream samples lost (default 0)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the target motion and the stream noise (default 0)")
    p.add_argument("--time-limit", type=float, default=None, help="seconds of simulated time per run (default 15)")
    p.add_argument("--record", default=None,
                   help="write each run's 500 Hz recording to this CSV (several starts: NAME-start<i>.csv)")
    p.add_argument("--json", action="store_true",
                   help="print the runs' results as JSON on stdout (NaN as null; the per-run lines go to stderr)")
    p.set_defaults(func=run_sim)


def run_record(args) -> int:
    if args.task not in TASKS:
        raise DsbenchError(f"unknown task {args.task!r} for `dsbench record`; choose one of {', '.join(TASKS)}")
    if args.mode not in ("scripted", "teleop"):
        raise DsbenchError(f"unknown --mode {args.mode!r}; choose scripted or teleop")
    if args.n < 1:
        raise DsbenchError(f"--n must be at least 1, got {args.n}")
    if args.tcp_offset is not None and not 0.0 <= args.tcp_offset <= 0.5:
        raise DsbenchError(f"--tcp-offset must be between 0 and 0.5 m, got {args.tcp_offset}")
    from dsbench.ur5e import model, recording

    out = args.out or f"ur5e-recordings/{args.task.split('/')[1]}"
    offset = model.DEFAULT_TCP_OFFSET if args.tcp_offset is None else args.tcp_offset
    recording.record(args.task, n=args.n, seed=args.seed, out=out, mode=args.mode, gui=args.gui or args.mode == "teleop",
                     tcp_offset=offset)
    return 0


def _parse_start(text: str):
    try:
        if "," not in text:
            index = int(text)
            if not 0 <= index < 8:
                raise DsbenchError(f"--start index must be 0 to 7, got {index}")
            return index
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise DsbenchError(f"--start {text!r} must be an index 0-7 or numbers x,y,z[,rx,ry,rz]") from None
    if len(values) not in (3, 6):
        raise DsbenchError(f"--start needs 3 or 6 numbers (x,y,z[,rx,ry,rz]), got {len(values)}")
    return values


def run_sim(args) -> int:
    import math
    import sys
    from pathlib import Path

    if args.task not in TASKS:
        raise DsbenchError(f"unknown task {args.task!r} for `dsbench sim`; choose one of {', '.join(TASKS)}")
    if args.perturb_at is not None and args.task != "ur5e/grasp":
        raise DsbenchError("--perturb-at applies to ur5e/grasp only (the docking target moves by itself)")
    if args.perturb_at is not None and not args.perturb_at >= 0:
        raise DsbenchError(f"--perturb-at must be a time >= 0 s, got {args.perturb_at}")
    if not args.noise >= 0 or not math.isfinite(args.noise):
        raise DsbenchError(f"--noise must be a standard deviation >= 0 (m), got {args.noise}")
    if not 0 <= args.dropout < 1:
        raise DsbenchError(f"--dropout must be in [0, 1), got {args.dropout}")
    if args.time_limit is not None and not args.time_limit > 0:
        raise DsbenchError(f"--time-limit must be positive, got {args.time_limit}")
    start = None if args.start is None else _parse_start(args.start)

    from dsbench.learner import load_model
    from dsbench.pose import PosePolicy
    from dsbench.ur5e import tasks

    learner = load_model(args.model)
    if learner.dim_ not in (3, 6):
        raise DsbenchError(f"model {args.model} has dimension {learner.dim_}; `dsbench sim` needs a 3-D position "
                           "or 6-D pose model (fit it on ur5e/grasp, ur5e/grasp-pose, ...)")
    policy = PosePolicy(learner)
    condition = tasks.Condition("given", perturb_at=args.perturb_at, noise=args.noise, dropout=args.dropout)
    chosen = list(range(8)) if start is None else [start]
    limit = tasks.TIME_LIMIT if args.time_limit is None else args.time_limit
    log = (lambda line: print(line, file=sys.stderr)) if args.json else print  # stdout holds only the JSON
    results = []
    for s in chosen:
        record = None
        if args.record:
            out = Path(args.record)
            record = out if len(chosen) == 1 else out.with_name(f"{out.stem}-start{s}{out.suffix or '.csv'}")
        try:
            results.append(tasks.run(args.task, policy, s, condition=condition, seed=args.seed, gui=args.gui,
                                     time_limit=limit, record=record, log=log))
        except ValueError as exc:  # inverse kinematics: the start is out of reach
            raise DsbenchError(f"start {s}: not reachable by the UR5e ({exc})") from None
    ok = sum(r.success for r in results)
    if args.json:
        from dsbench.cli import dump_json

        print(dump_json({"task": args.task, "learner": learner.name, "succeeded": int(ok), "runs": len(results),
                         "results": [r.as_dict() for r in results]}))
    else:
        print(f"{args.task}: {ok}/{len(results)} runs succeeded with {learner.name} "
              f"({'one DS over the pose' if policy.shared else 'position DS + fixed orientation law'})")
    return 0 if ok == len(results) else 1
