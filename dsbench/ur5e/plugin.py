"""Built-in plugin: the UR5e datasets and the ``dsbench record`` command (no heavy imports here)."""

from __future__ import annotations

from dsbench.errors import DsbenchError
from dsbench.hookspecs import hookimpl

TASKS = ("ur5e/grasp", "ur5e/docking")


@hookimpl
def register_datasets(register):
    register("ur5e/grasp", "dsbench.ur5e.datasets:grasp")
    register("ur5e/docking", "dsbench.ur5e.datasets:docking")
    register("ur5e/grasp-pose", "dsbench.ur5e.datasets:grasp_pose")
    register("ur5e/docking-pose", "dsbench.ur5e.datasets:docking_pose")
    register("ur5e/position", ["ur5e/grasp", "ur5e/docking"])
    register("ur5e/pose", ["ur5e/grasp-pose", "ur5e/docking-pose"])


@hookimpl
def register_commands(cli):
    p = cli.add_parser("record", help="record UR5e demonstrations in the PyBullet simulator (ur_rtde CSV, 500 Hz)",
                       description="Record demonstrations of a UR5e satellite task in PyBullet, one ur_rtde-style "
                                   "CSV per demo (demo_000.csv, ...). scripted: the human-like scripted "
                                   "demonstrator, bit-identical for a given --seed; teleop: you drive the TCP "
                                   "with sliders in the GUI.")
    p.add_argument("--task", required=True, help=f"one of {', '.join(TASKS)}")
    p.add_argument("--mode", default="scripted", help="scripted (default) or teleop (opens the GUI)")
    p.add_argument("--n", type=int, default=7, help="number of demonstrations (default 7)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scripted demonstrator (default 0)")
    p.add_argument("--out", default=None, help="output folder (default ur5e-recordings/<task>)")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (real-time pace)")
    p.add_argument("--tcp-offset", type=float, default=None, help="TCP offset along tool0 z in m (default 0.14)")
    p.set_defaults(func=run_record)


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
