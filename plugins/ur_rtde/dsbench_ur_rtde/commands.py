"""``dsbench hardware run`` and ``dsbench hardware record`` (argparse only at import: the rest loads on use)."""

from __future__ import annotations

import math
import time
from pathlib import Path

from dsbench.errors import DsbenchError

SIM_TASKS = ("docking", "grasp")


def add_commands(cli) -> None:
    from dsbench.cli import SEED

    hw = cli.add_parser("hardware", help="run a DS policy on a UR5e (ur_rtde) behind a safety envelope; record demos",
                        description="The UR5e hardware runner (plugin ur_rtde). See plugins/ur_rtde/README.md, "
                                    "'Running on a UR5e', before the first run.")
    hw.set_defaults(func=lambda args: hw.print_help() or 0)
    sub = hw.add_subparsers(dest="hardware_command", metavar="ACTION", help="`dsbench hardware ACTION --help` for its options")

    p = sub.add_parser("run", help="execute a model on the arm (or --backend sim) towards a streamed target",
                       description="Command xd = f(x - x*(t)) + xd*(t) at 500 Hz through the safety envelope. "
                                   "Refuses to start on a model whose stability certificate fails, a TCP outside "
                                   "the workspace, or a robot not in normal mode. Exit 0: normal end; 1: safety "
                                   "stop or error; 2: refused / bad input; 130/143: SIGINT/SIGTERM.")
    p.add_argument("--robot-ip", help="the UR controller's address (required with --backend rtde)")
    p.add_argument("--backend", default="rtde", choices=["rtde", "sim"],
                   help="rtde: the real arm (default); sim: the PyBullet UR5e, same loop and envelope")
    p.add_argument("-m", "--model", help="model file (.npz) of a 3-D position or 6-D pose learner")
    p.add_argument("--leaderboard", help="results folder, or a leaderboard .csv/.md beside one: run the best model "
                                         "for --task (see the README)")
    p.add_argument("--task", help="with --leaderboard: ur5e/grasp, ur5e/docking (or a -pose dataset)")
    p.add_argument("--metric", help="with --leaderboard: the metric that picks the best (default task_success)")
    p.add_argument("--dataset", help="the model's training dataset, for the stability check (default: the "
                                     "leaderboard row's, else a box round the start)")
    p.add_argument("--target", help="static:x,y,z,rx,ry,rz | udp:PORT | udp:HOST:PORT | log:RUNLOG.csv | "
                                    "sim:docking | sim:grasp (sim backend; default there: sim:docking)")
    p.add_argument("--goal-offset", help="TCP goal in the streamed body's frame, x,y,z,rx,ry,rz (default: identity)")
    p.add_argument("--dry-run", action="store_true", help="compute and log commands, send none (rtde: read-only "
                                                          "connection, the arm is not taken over)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds at most (default 20)")
    p.add_argument("--keep-running", action="store_true", help="do not end the run when converged at the goal")
    p.add_argument("--workspace", help="TCP box xmin,xmax,ymin,ymax,zmin,zmax in m, base frame (required with "
                                       "--backend rtde; sim default: the scenes' box)")
    p.add_argument("--speed", type=float, default=0.25, help="TCP speed limit m/s (default 0.25)")
    p.add_argument("--angular-speed", type=float, default=0.5, help="rad/s (default 0.5)")
    p.add_argument("--acceleration", type=float, default=0.5, help="m/s^2 (default 0.5)")
    p.add_argument("--angular-acceleration", type=float, default=1.0, help="rad/s^2 (default 1.0)")
    p.add_argument("--stale-timeout", type=float, default=0.1, help="s without a target sample before holding "
                                                                    "(default 0.1)")
    p.add_argument("--tcp-offset", type=float, default=0.14,
                   help="m from the flange to the TCP along tool z, as set on the controller: the kinematic guard's "
                        "Jacobian uses it (default 0.14, the sim's gripper)")
    p.add_argument("--max-overruns", type=int, default=None,
                   help="control periods over budget in a row that stop the run (default 5 on rtde; 0: count only, "
                        "the sim default since it does not run in real time)")
    p.add_argument("--log", help="run log CSV (default hardware-runs/run-<date>.csv)")
    p.add_argument("--sim-start", type=int, default=0, help="sim: start 0-7 of the task (default 0)")
    p.add_argument("--sim-noise", type=float, default=0.0, help="sim: stream position noise std, m (default 0)")
    p.add_argument("--sim-dropout", type=float, default=0.0, help="sim: fraction of stream samples lost")
    p.add_argument("--seed", type=SEED, default=0, help="sim: seed of the target motion and the stream noise")
    p.add_argument("--gui", action="store_true", help="sim: show the PyBullet GUI")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("record", help="kinesthetic demonstrations on the arm (teach mode, 500 Hz ur_rtde files)",
                       description="Puts the arm in teach mode and records one demo per press of Enter with "
                                   "ur_rtde's file recording (timestamp, actual_q_*, actual_TCP_pose_*), as "
                                   "DIR/demo_000.csv, ... (numbering continues after existing demos). Load them "
                                   "with dsbench.ur5e.datasets.load_recordings or `dsbench validate DIR`.")
    p.add_argument("--robot-ip", required=True, help="the UR controller's address")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frequency", type=float, default=500.0, help="recording rate in Hz (default 500)")
    p.set_defaults(func=cmd_record)

    from dsbench_ur_rtde.emulator.cli import add_parser

    add_parser(sub)


def _positive(args, *names) -> None:
    for name in names:
        v = getattr(args, name)
        if not (v > 0 and math.isfinite(v)):
            raise DsbenchError(f"--{name.replace('_', '-')} must be a positive number, got {v}")


def _load_learner(args):
    from dsbench.learner import load_model

    if bool(args.model) == bool(args.leaderboard):
        raise DsbenchError("give either -m MODEL or --leaderboard FILE --task TASK")
    dataset = args.dataset
    if args.leaderboard:
        if not args.task:
            raise DsbenchError("--leaderboard needs --task (ur5e/grasp, ur5e/docking, ...)")
        from dsbench_ur_rtde.selection import pick_best

        choice = pick_best(args.leaderboard, args.task, args.metric)
        print(choice.line())
        path, dataset = choice.model_path, dataset or choice.dataset
    else:
        path = Path(args.model)
    learner = load_model(path)
    from dsbench_ur_rtde.selection import refuse_reference

    refuse_reference(learner, path)  # the oracle never runs on an arm
    if learner.dim_ not in (3, 6):
        raise DsbenchError(f"model {path} has dimension {learner.dim_}; the arm needs a 3-D position or 6-D pose model")
    demos = None
    if dataset:
        from dsbench.runner import load_dataset

        demos = load_dataset(dataset)
        if demos.dim != learner.dim_:
            raise DsbenchError(f"model {path} has dimension {learner.dim_} but its dataset {dataset} has {demos.dim}")
    return learner, demos


def _envelope(args, box):
    from dsbench_ur_rtde.envelope import Envelope

    overruns = args.max_overruns if args.max_overruns is not None else (5 if args.backend == "rtde" else 0)
    return Envelope(workspace=box, speed=args.speed, angular_speed=args.angular_speed, acceleration=args.acceleration,
                    angular_acceleration=args.angular_acceleration, stale_timeout=args.stale_timeout,
                    max_overruns=overruns, tcp_offset=args.tcp_offset)


def _source(spec: str):
    from dsbench_ur_rtde import targets

    kind, _, rest = spec.partition(":")
    if kind == "static":
        return targets.StaticTarget(targets.parse_pose(rest, "--target static:"))
    if kind == "udp":
        host, _, port = rest.rpartition(":")
        try:
            port = int(port)
        except ValueError:
            raise DsbenchError(f"--target {spec!r}: udp:PORT or udp:HOST:PORT") from None
        return targets.UDPTarget(port, host or targets.LOOPBACK)
    if kind == "log":
        return targets.ReplayTarget(rest)
    raise DsbenchError(f"--target {spec!r}: use static:POSE, udp:PORT, log:FILE (or sim:docking / sim:grasp with "
                       "--backend sim)")


def _sim_setup(args):
    """The PyBullet UR5e, connected, with the scene and arm start for a sim:TASK target (or home)."""
    import numpy as np

    from dsbench.control.target import GoalStream
    from dsbench.ur5e import scenes, tasks
    from dsbench.ur5e.sim import UR5eSim

    robot = UR5eSim(gui=args.gui)
    robot.connect()
    spec = args.target or "sim:docking"
    if not spec.startswith("sim:"):
        return robot, _source(spec)
    name = spec[4:]
    if name not in SIM_TASKS:
        raise DsbenchError(f"--target {spec!r}: the sim targets are sim:docking and sim:grasp")
    if not 0 <= args.sim_start < 8:
        raise DsbenchError(f"--sim-start must be 0-7, got {args.sim_start}")
    task = f"ur5e/{name}"
    rng = np.random.default_rng([args.seed, args.sim_start + 1])
    if name == "docking":
        scene = scenes.DockingScene(robot, scenes.TargetMotion.random(scenes.DockingScene.TARGET_POSE, rng))
        body, offset = scene.target_pose, scenes.docked(scenes.TARGET, scenes.CHASER) @ scenes.handle_grasp(scenes.CHASER)
    else:
        scene = scenes.GraspScene(robot)
        body, offset = (lambda t: scenes.GraspScene.SATELLITE_POSE), scenes.handle_grasp(scenes.TARGET)
    noise = args.sim_noise
    stream = scenes.PoseStream(body, noise_pos=noise, noise_rot=noise * tasks.NOISE_ROT_PER_POS,
                               dropout=args.sim_dropout, seed=int(rng.integers(2**31)))
    goal0 = body(0.0) @ offset
    robot.reset_joints(tasks.start_joints(goal0, tasks.starts(task)[args.sim_start], robot.tcp_offset))
    return robot, GoalStream(stream, offset)


def cmd_run(args) -> int:
    from dsbench.pose import PosePolicy
    from dsbench_ur_rtde.envelope import SIM_WORKSPACE, Box
    from dsbench_ur_rtde import session, targets

    _positive(args, "duration", "speed", "angular_speed", "acceleration", "angular_acceleration", "stale_timeout")
    if args.backend == "rtde":
        if not args.robot_ip:
            raise DsbenchError("--robot-ip is required with --backend rtde (or try --backend sim)")
        if not args.workspace:
            raise DsbenchError("--workspace xmin,xmax,ymin,ymax,zmin,zmax is required on the real arm: measure your "
                               "cell's free box (README, safety checklist)")
        if not args.target:
            raise DsbenchError("--target is required on the real arm (static:POSE or udp:PORT)")
        if args.target.startswith("sim:"):
            raise DsbenchError("sim: targets need --backend sim")
    box = Box.parse(args.workspace) if args.workspace else Box(*SIM_WORKSPACE)
    env = _envelope(args, box)
    learner, demos = _load_learner(args)
    policy = PosePolicy(learner)
    log = Path(args.log) if args.log else Path("hardware-runs") / f"run-{time.strftime('%Y%m%d-%H%M%S')}.csv"
    if args.backend == "sim":
        robot, source = _sim_setup(args)
    else:
        from dsbench_ur_rtde.robot import RTDERobot

        source = _source(args.target)
        robot = RTDERobot(args.robot_ip, read_only=args.dry_run)
    if args.goal_offset:
        source = targets.Offset(source, targets.parse_pose(args.goal_offset, "--goal-offset"))
    try:
        with robot:
            report = session.run_session(robot, policy, source, env, duration=args.duration, log_path=log,
                                         dry_run=args.dry_run, demos=demos, learner=learner,
                                         stop_at_goal=not args.keep_running)
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
    print(report.line())
    if report.first_fault is not None and report.status:
        t, name, detail = report.first_fault
        print(f"first fault: {name}: {detail}")
    return report.status


def cmd_record(args) -> int:
    from dsbench_ur_rtde.record import record_demos

    _positive(args, "frequency")
    record_demos(args.robot_ip, args.out, frequency=args.frequency)
    return 0
