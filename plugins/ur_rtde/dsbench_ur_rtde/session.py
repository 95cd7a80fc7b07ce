"""One guarded run of a DS policy on a Robot (the real UR5e or the PyBullet one): checks, loop, stop, log.

Order: refuse a model without a passing stability certificate is checked by the caller's
:func:`certify` once the start is known; :func:`run_session` does the rest:

1. preflight (:func:`dsbench_ur_rtde.envelope.preflight`): normal mode, TCP at rest inside the box;
2. wait up to ``target_wait`` s for a healthy target, no command sent (the watchdog is kicked);
3. the certificate (:func:`certify`) on the model's training data, or a box round the start, checked on
   a helper thread while the control period (and the watchdog's kick) goes on;
4. :class:`dsbench.control.ControlLoop` with the envelope's hooks on a :class:`GuardedRobot`, under
   SIGINT/SIGTERM handlers that turn the first signal into an exception (later ones are ignored
   until the arm is stopped);
5. on every way out: ``stop()`` (speedStop), the run log written, a one-line outcome.

Exit status: 0 the run ended normally (converged or the duration elapsed), 1 a safety stop, a
protective or emergency stop, or a backend error, 130 / 143 interrupted by SIGINT / SIGTERM.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsbench.control.loop import ControlLoop, Limits
from dsbench.control.target import FilterConfig
from dsbench.errors import DsbenchError
from dsbench.robot import rotations
from dsbench.robot.base import SafetyStatus
from dsbench_ur_rtde.envelope import Envelope, EventSink, GuardedRobot, TargetHealth, preflight
from dsbench_ur_rtde.robot import RTDEError
from dsbench_ur_rtde.runlog import RunLog
from dsbench_ur_rtde.targets import GuardedTarget

CONVERGED = (0.002, math.radians(1.0), 0.005)  # m, rad, m/s: at the goal and still
CONVERGED_FOR = 0.25  # s


class Interrupted(BaseException):
    """SIGINT or SIGTERM during a run (BaseException: no ``except Exception`` swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class exit_signals:
    """Within: the first SIGINT/SIGTERM raises Interrupted, later ones are ignored (the stop must finish)."""

    def __enter__(self):
        self.fired = None
        self.previous = {}

        def handler(signum, frame):
            if self.fired is None:
                self.fired = signum
                raise Interrupted(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.previous[sig] = signal.signal(sig, handler)
            except ValueError:  # not the main thread: the process's own handlers stay
                pass
        return self

    def __exit__(self, *exc):
        for sig, old in self.previous.items():
            signal.signal(sig, old)
        return False


@dataclass
class Report:
    outcome: str = ""
    status: int = 0
    cycles: int = 0
    seconds: float = 0.0
    sent: int = 0
    overruns: int = 0
    compute_us: tuple = (math.nan, math.nan, math.nan)  # median, p99, max
    events: dict = field(default_factory=dict)
    stream: dict = field(default_factory=dict)
    log_path: Path | None = None
    first_fault: tuple | None = None  # (robot time, name, detail) of the first event that stopped or held
    runlog: RunLog | None = field(default=None, repr=False)

    def line(self) -> str:
        events = ", ".join(f"{k}×{v}" for k, v in sorted(self.events.items())) or "none"
        med, p99, _ = self.compute_us
        parts = [f"hardware run: {self.outcome}", f"{self.cycles} cycles ({self.seconds:.2f} s), {self.sent} sent",
                 f"safety events: {events}", f"overruns {self.overruns}",
                 f"cycle compute median {med:.0f} µs, p99 {p99:.0f} µs"]
        if "rate_hz" in self.stream:
            parts.append(f"stream {self.stream['rate_hz']:.1f} Hz, latency {self.stream.get('latency_mean_s', math.nan) * 1e3:.1f} ms "
                         f"mean / {self.stream.get('latency_max_s', math.nan) * 1e3:.1f} ms max")
        if self.log_path is not None:
            parts.append(f"log {self.log_path}")
        return "; ".join(parts)


def box_demos(start_state: np.ndarray, dim: int):
    """A straight demo from the start to the goal: its box is what the certificate is checked on without data."""
    from dsbench.data import demo_set

    x0 = np.asarray(start_state, dtype=float)[:dim]
    if not np.any(np.abs(x0) > 1e-6):
        x0 = np.full(dim, 0.05)
    t = np.linspace(0.0, 1.0, 11)
    x = x0[None, :] * (1.0 - t)[:, None]
    return demo_set("start box", [(t, x)], goal=np.zeros(dim), units=("m", "s"), source="the run's start state")


def certify(learner, demos) -> str:
    """Refuse (DsbenchError) a learner whose certificate is missing or fails on ``demos``; the report line."""
    from dsbench.stability import check_certificate

    report = check_certificate(learner, demos)
    if not report.ok:
        raise DsbenchError(f"refusing to start: the model's stability certificate fails on {demos.name} "
                           f"({report.reason})")
    return f"stability certificate ok on {demos.name} ({report.n_states} states, worst dV/dt {report.worst_decrease:.3g})"


def _status(outcome: str) -> int:
    if outcome in ("stopped", "time_limit"):
        return 0
    if outcome.startswith("interrupted"):
        return 130 if "SIGINT" in outcome else 143
    return 1


def run_session(robot, policy, source, env: Envelope, *, duration: float, log_path=None, dry_run: bool = False,
                demos=None, learner=None, stop_at_goal: bool = True, target_wait: float = 2.0,
                filter: FilterConfig = FilterConfig(), say=print) -> Report:
    """Run ``policy`` on the connected ``robot`` towards ``source``'s goal inside ``env``; never leaves it moving.

    ``learner`` (with ``demos``, or a box round the start when None) is certified before the first
    command. Refusals raise DsbenchError before anything moves.
    """
    events = EventSink()
    health = TargetHealth(env)
    guarded = GuardedRobot(robot, env, events, dry_run=dry_run)
    target = GuardedTarget(source, env, health, events)
    log = RunLog(capacity=int(duration / robot.period) + 16)
    events.listeners.append(log.on_event)
    guarded.on_sent = log.on_sent
    report = Report(log_path=Path(log_path) if log_path is not None else None)
    error = None
    with exit_signals() as signals:
        try:
            pose = preflight(guarded, env)
            for _ in range(max(1, int(round(target_wait / robot.period)))):
                if target.poll(guarded.time()) is not None and health.fault(guarded.time()) is None:
                    break
                guarded.wait_period()
            else:
                raise DsbenchError(f"refusing to start: no usable target within {target_wait} s "
                                   f"({health.fault(guarded.time())})")
            goal = target.poll(guarded.time())[1]
            R = rotations.rotvec_to_matrix(pose[3:])
            start_state = policy.state(R, pose[:3], goal[:3, :3], goal[:3, 3])
            if learner is not None:
                checked = demos if demos is not None else box_demos(start_state, policy.dim)
                say(_while_keeping_period(guarded, lambda: certify(learner, checked)))
            say(f"start {np.round(pose, 4).tolist()}, goal {np.round(rotations.matrix_to_pose(goal), 4).tolist()}, "
                f"{np.linalg.norm(start_state[:3]) * 1e3:.0f} mm and {math.degrees(np.linalg.norm(start_state[3:])):.1f}° "
                f"away; {'DRY RUN: nothing is sent' if dry_run else 'commanding the arm'}")
            outcome = _loop(guarded, policy, target, env, health, events, log, duration, stop_at_goal, filter)
        except Interrupted as exc:
            outcome = f"interrupted ({exc})"
        except KeyboardInterrupt:  # SIGINT where the handler could not be installed (not the main thread)
            outcome = "interrupted (SIGINT)"
        except DsbenchError:  # a refusal: nothing was commanded
            raise
        except Exception as exc:  # the backend or the policy raised mid-run
            error = exc
        finally:
            signals.fired = signals.fired or 0  # from here on a signal cannot cut the stop short
            _safe_stop(guarded)
            if error is not None:
                outcome = _record_error(guarded, events, error)
            if report.log_path is not None and len(log):
                _write_keeping_period(guarded, lambda: log.write_csv(report.log_path))
    report.outcome = outcome
    report.runlog = log
    report.status = _status(outcome)
    report.cycles = len(log)
    report.seconds = float(log.data[len(log) - 1, 0] - log.data[0, 0]) if len(log) else 0.0
    report.sent = guarded.sent
    report.overruns = guarded.overruns
    if guarded.compute:
        c = np.asarray(guarded.compute) * 1e6
        report.compute_us = (float(np.median(c)), float(np.percentile(c, 99)), float(c.max()))
    report.events = events.counts()
    faults = [e for e in events.events if e[1] not in ("resume", "target_moved", "overrun")]
    report.first_fault = faults[0] if faults else None
    stats = getattr(source, "stats", None)
    report.stream = stats() if stats is not None else {}
    return report


def _loop(guarded, policy, target, env, health, events, log, duration, stop_at_goal, filter) -> str:
    hold = env.hooks(guarded.period, health, events)
    holding = hold[1]
    hooks = [log.begin_hook(), *hold, log.end_hook(lambda: holding.holding)]
    limits = Limits(speed=env.speed, angular_speed=env.angular_speed, acceleration=env.acceleration,
                    angular_acceleration=env.angular_acceleration)
    loop = ControlLoop(guarded, policy, target, limits=limits, filter=filter, hooks=hooks)
    since = [None]

    def converged(cycle) -> bool:
        s, v = cycle.state, cycle.tcp_speed
        at = (holding.holding is False and s[0] ** 2 + s[1] ** 2 + s[2] ** 2 < CONVERGED[0] ** 2
              and s[3] ** 2 + s[4] ** 2 + s[5] ** 2 < CONVERGED[1] ** 2
              and v[0] ** 2 + v[1] ** 2 + v[2] ** 2 < CONVERGED[2] ** 2)
        if not at:
            since[0] = None
            return False
        since[0] = cycle.t if since[0] is None else since[0]
        return cycle.t - since[0] >= CONVERGED_FOR

    guarded.cycle_start = None
    trace = loop.run(duration, stop=converged if stop_at_goal else None)
    if trace.outcome in ("protective_stop", "emergency_stop", "fault"):
        events(guarded.time(), "safety_mode", f"the robot reports {trace.outcome}")
    return trace.outcome


def _while_keeping_period(guarded, work, *, robot_errors: bool = True):
    """``work()`` on a helper thread while this one keeps the control period (and so kicks the
    controller's watchdog, which stops the program after 50 ms without a package): a certificate
    check takes longer than that. Its result, or its exception, once it is done. ``robot_errors``
    False: a failing period (the link lost) stops the kicking, and the work is still waited for."""
    out: dict = {}

    def run():
        try:
            out["value"] = work()
        except BaseException as exc:  # handed to the caller below
            out["error"] = exc

    thread = threading.Thread(target=run, name="dsbench-keep-period", daemon=True)
    thread.start()
    if getattr(getattr(guarded, "robot", None), "watchdog_hz", None) is None:
        # no watchdog to kick (the sim backend, a read-only arm): keeping the period would only step
        # a simulated clock by however many periods fit in the check's wall time (load-dependent)
        thread.join()
    try:
        while thread.is_alive():
            guarded.wait_period()
    except Exception:
        if robot_errors:
            raise
        thread.join()
    if "error" in out:
        raise out["error"]
    return out["value"]


def _write_keeping_period(guarded, write) -> None:
    """The run log, after the stop: writing a 20 s run's CSV takes ~0.3 s, in which the watchdog would
    end the program under the runner (and ur_rtde's stop in the disconnect then complains on stderr
    that no script runs); the runner's own stopScript ends it instead."""
    _while_keeping_period(guarded, write, robot_errors=False)


def _record_error(guarded, events, error: Exception, settle: float = 0.25) -> str:
    """Log a mid-run exception, after the stop, with its cause where the robot shows one. A refused
    command is often the first sign of a protective or emergency stop: the controller ends the
    control script at once, while the state stream reports the new safety mode a packet or more later
    (on a loaded machine, later still). So wait up to ``settle`` s of wall time for it; the arm has
    been told to stop already, and a running script would not have refused."""
    status = _safety_status(guarded)
    deadline = time.monotonic() + settle
    while status is SafetyStatus.NORMAL and isinstance(error, RTDEError) and time.monotonic() < deadline:
        time.sleep(0.002)
        status = _safety_status(guarded)
    if status not in (None, SafetyStatus.NORMAL):
        events(float("nan"), "safety_mode", f"the robot reports {status.value}")
    events(float("nan"), "error", f"{type(error).__name__}: {error}")
    return f"error: {type(error).__name__}: {error}"


def _safety_status(guarded):
    try:
        return guarded.safety_status()
    except Exception:  # the connection is gone too: the exception is all there is to say
        return None


def _safe_stop(guarded) -> None:
    try:
        guarded.stop()
    except Exception:  # the connection may be gone; the robot's own disconnect and watchdog remain
        pass
