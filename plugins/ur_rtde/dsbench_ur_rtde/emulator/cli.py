"""``dsbench hardware emulate``: the controller emulator in the foreground until SIGINT/SIGTERM or --duration."""

from __future__ import annotations

import signal
import socket
import threading
import time



from dsbench.errors import DsbenchError

FAULTS = ("protective_stop", "emergency_stop", "stop_script", "nan_state", "range_state", "close_rtde", "drop_rtde",
          "delay_rtde", "mark")


def parse_fault(spec: str):
    """KIND[@N][:SECONDS]: fire KIND once N speedL commands were received (default 0: at once)."""
    head, _, arg = spec.partition(":")
    kind, _, count = head.partition("@")
    if kind not in FAULTS:
        raise DsbenchError(f"--fault {spec!r}: KIND is one of {', '.join(FAULTS)}")
    try:
        n = int(count) if count else 0
        seconds = float(arg) if arg else 0.0
    except ValueError:
        raise DsbenchError(f"--fault {spec!r}: KIND[@SPEEDL_COUNT][:SECONDS]") from None
    return kind, n, seconds


def add_parser(sub) -> None:
    p = sub.add_parser("emulate", help="a UR e-series controller emulator on the PyBullet UR5e, for the real ur_rtde",
                       description="Serves RTDE (30004), the script ports (30001-30003) and the dashboard (29999) on "
                                   "--host, backed by the PyBullet UR5e, until SIGINT/SIGTERM. See "
                                   "plugins/ur_rtde/README.md, 'Controller emulator', for what is emulated.")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1; any 127.x.y.z works)")
    p.add_argument("--scene", choices=["none", "grasp", "docking"], default="none",
                   help="the sim task's scene and start (default none: the arm at home, nothing around)")
    p.add_argument("--sim-start", type=int, default=0, help="start 0-7 of the scene's task")
    p.add_argument("--seed", type=int, default=0, help="seed of the docking target's motion")
    p.add_argument("--target-clock", choices=["motion", "launch"], default="motion",
                   help="docking: when the target's motion starts (t = 0): motion (default) with the first speedL / "
                        "servoL, as the sim task's starts with the run; launch: with the emulator")
    p.add_argument("--power-off", action="store_true", help="start powered off (power on / brake release on 29999)")
    p.add_argument("--no-remote-control", action="store_true", help="the dashboard says the arm is in local control")
    p.add_argument("--stream", help="udp:PORT or udp:HOST:PORT: send the scene body's pose at 100 Hz (the UDP target "
                                    "format of `hardware run --target udp:`)")
    p.add_argument("--stream-noise", type=float, default=1e-6,
                   help="std of the streamed position, m (default 1e-6, a motion-capture system's jitter: a body at "
                        "rest streamed bit for bit the same is what `hardware run` rejects as a frozen tracker)")
    p.add_argument("--record", help="write every data package received and every controller event here (JSON lines) "
                                    "at exit")
    p.add_argument("--duration", type=float, help="seconds to run (default: until SIGINT/SIGTERM)")
    p.add_argument("--fault", action="append", default=[],
                   help=f"KIND[@N][:SECONDS], repeatable: fire once N speedL commands arrived; KIND: {', '.join(FAULTS)}")
    p.add_argument("--teach-hand", help="vx,vy,vz: in teach mode the operator's hand moves the TCP at this velocity "
                                        "(m/s) for --teach-seconds")
    p.add_argument("--teach-seconds", type=float, default=0.5,
                   help="how long the simulated hand moves the arm once teach mode is on (s, default 0.5)")
    p.add_argument("--quiet", action="store_true", help="do not print controller events")
    p.set_defaults(func=cmd_emulate)


def _stream(ctrl, spec: str, stop: threading.Event, noise: float = 0.0, seed: int = 0) -> None:
    import numpy as np

    from dsbench.robot import rotations
    from dsbench_ur_rtde.targets import packet

    host, _, port = spec[4:].rpartition(":")
    addr = (host or "127.0.0.1", int(port))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frame = 0
    rng = np.random.default_rng([seed, 7])
    while not stop.wait(0.01):
        # no ctrl.lock: the body's pose is a function of the sim clock, and a thread waiting for the lock
        # lost it to the controller cycle after cycle on a loaded machine (a stale stream, the runner held)
        pose = rotations.matrix_to_pose(ctrl.body_pose(ctrl.sim.time()))
        if noise > 0:
            pose[:3] += rng.normal(0.0, noise, 3)
        frame += 1
        try:
            sock.sendto(packet(frame, time.time(), pose), addr)
        except OSError:
            pass


def cmd_emulate(args) -> int:
    import numpy as np

    from dsbench.robot import rotations
    from dsbench_ur_rtde.emulator import Emulator
    from dsbench_ur_rtde.emulator.controller import Controller

    faults = [parse_fault(s) for s in args.fault]
    if args.stream_noise < 0:
        raise DsbenchError("--stream-noise must be >= 0")
    if args.stream and (args.scene == "none" or not args.stream.startswith("udp:")):
        raise DsbenchError("--stream udp:PORT needs --scene grasp or docking")
    ctrl = Controller(scene=None if args.scene == "none" else args.scene, sim_start=args.sim_start, seed=args.seed,
                      powered=not args.power_off, target_clock=args.target_clock)
    ctrl.remote_control = not args.no_remote_control
    if args.teach_hand:
        v = np.array([float(s) for s in args.teach_hand.split(",")] + [0.0, 0.0, 0.0])
        t_on = []

        def hand(t):
            if not t_on:
                t_on.append(t)
            return v if t - t_on[0] < args.teach_seconds else np.zeros(6)

        ctrl.hand = hand
    for kind, n, seconds in faults:
        ctrl.inject(kind, when=lambda c, n=n: c.speedl_count() >= n, arg=seconds)
    try:
        emu = Emulator(args.host, controller=ctrl)
    except OSError as exc:
        ctrl.stop()
        raise DsbenchError(f"cannot serve on {args.host} ({exc}): are the UR ports 29999, 30001-30004 taken? "
                           "Use another --host 127.x.y.z") from None
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"emulating a UR5e controller (URControl {'.'.join(map(str, ctrl.version))}) on {args.host}: RTDE 30004, "
          "dashboard 29999, scripts 30001-30003", flush=True)
    pose = rotations.matrix_to_pose(ctrl.sim.tcp_transform())
    print(f"TCP at {np.round(pose, 4).tolist()}", flush=True)
    if ctrl.goal0 is not None:
        goal = rotations.matrix_to_pose(ctrl.goal0)
        print(f"goal: --target static:{','.join(f'{v:.6f}' for v in goal)}", flush=True)
        print(f"tracked body offset: --goal-offset {','.join(f'{v:.6f}' for v in rotations.matrix_to_pose(ctrl.goal_offset))}",
              flush=True)
    if args.stream:
        threading.Thread(target=_stream, args=(ctrl, args.stream, stop, args.stream_noise, args.seed), daemon=True).start()
    t_end = time.monotonic() + args.duration if args.duration else None
    shown = 0
    try:
        while not stop.wait(0.02):
            if not args.quiet:
                with ctrl.lock:
                    new = ctrl.events[shown:]
                    shown += len(new)
                    n_speedl = ctrl.speedl_count()
                for t, name, detail in new:
                    print(f"[{t:.3f}] {name}: {detail} (speedL so far: {n_speedl})", flush=True)
            if t_end is not None and time.monotonic() > t_end:
                break
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        emu.close(stop_controller=False)
        if args.record:
            ctrl.write_record(args.record)
        moving = float(np.linalg.norm(ctrl.sim.tcp_speed()[:3]))
        ctrl.stop()
        print(f"emulator stopped: {len(ctrl.received)} data packages received, {ctrl.late_cycles} late cycles, TCP "
              f"speed at exit {moving:.4f} m/s", flush=True)
    return 0
