"""Kinesthetic demonstrations on the real arm: teach mode, ur_rtde file recording, one demo per Enter.

Each demo is written by ur_rtde's own recorder (``startFileRecording`` with ``timestamp``,
``actual_q`` and ``actual_TCP_pose``: the columns ``timestamp, actual_q_0..5,
actual_TCP_pose_0..5`` that :func:`dsbench.ur5e.datasets.load_recordings` reads) at the receive
interface's rate, into a hidden partial file that becomes ``demo_NNN.csv`` once it has been
read back and validated. A demo interrupted half-way is deleted, never left looking whole.

Teach mode is ended, the control script stopped and both interfaces closed on every exit path:
the last demo, Ctrl-C, SIGTERM (as an exception, see :class:`dsbench_ur_rtde.session.exit_signals`),
end of input, or an error.
"""

from __future__ import annotations

from pathlib import Path

from dsbench.errors import DsbenchError
from dsbench_ur_rtde.robot import RTDERobot
from dsbench_ur_rtde.session import Interrupted, exit_signals

VARIABLES = ("timestamp", "actual_q", "actual_TCP_pose")


def next_index(out: Path) -> int:
    taken = [int(p.stem.split("_")[1]) for p in out.glob("demo_*.csv") if p.stem.split("_")[1].isdigit()]
    return max(taken) + 1 if taken else 0


def record_demos(robot_ip: str, out, *, frequency: float = 500.0, modules=None, ask=input, say=print) -> list[Path]:
    """Record demos until the operator types q (or input ends); returns the files written."""
    from dsbench.ur5e.datasets import read_recording

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # no RTDE watchdog: nothing kicks it while the operator guides the arm, and the controller would stop the
    # script (and teach mode) 1/20 s after connecting; teach mode commands no motion to stop
    robot = RTDERobot(robot_ip, frequency=frequency, modules=modules, watchdog_hz=None)
    written: list[Path] = []
    partial = None
    with exit_signals() as signals:
        robot.connect()
        try:
            robot.check_ready()
            robot.teach_mode(True)
            say("teach mode on: guide the arm by hand. Each demo must end at the goal, the same goal every time.")
            while True:
                index = next_index(out)
                if ask(f"Enter: start demo {index:03d} (q + Enter: finish) ").strip().lower() == "q":
                    break
                partial = out / f".demo_{index:03d}.csv.partial"
                robot.start_file_recording(partial, VARIABLES)
                ask("recording... Enter: stop ")
                robot.stop_file_recording()
                final = out / f"demo_{index:03d}.csv"
                try:
                    t, _, _ = read_recording(partial)
                except DsbenchError as exc:
                    partial.unlink(missing_ok=True)
                    partial = None
                    say(f"demo {index:03d} discarded: {exc}")
                    continue
                partial.replace(final)
                partial = None
                written.append(final)
                say(f"{final}: {len(t)} samples, {t[-1] - t[0]:.2f} s")
        except (EOFError, KeyboardInterrupt, Interrupted) as exc:
            say(f"recording ended ({exc if isinstance(exc, Interrupted) else type(exc).__name__})")
        finally:
            signals.fired = signals.fired or 0
            if partial is not None:
                try:
                    robot.stop_file_recording()
                except Exception:
                    pass
                partial.unlink(missing_ok=True)
                say(f"the unfinished demo ({partial.name}) was deleted")
            try:
                robot.teach_mode(False)
            finally:
                robot.disconnect()
    say(f"{len(written)} demo(s) in {out}")
    return written
