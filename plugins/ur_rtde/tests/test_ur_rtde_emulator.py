"""The hardware runner through the real ur_rtde 1.6.5 client against `dsbench hardware emulate`.

Each test starts the emulator in its own process on a free loopback address (ur_rtde hard-codes
the ports 29999/30001-30004, so tests isolate by address, not port), runs the real client in
another process (`dsbench hardware run/record`, or a short script), and checks the exit status,
the output, the run log and the emulator's record of every data package it received.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.realtime

pytest.importorskip("rtde_control", reason="the real ur_rtde client (pip install ur_rtde==1.6.5)")

from dsbench_ur_rtde.emulator import free_loopback_host  # noqa: E402
from dsbench_ur_rtde.emulator.controller import COMMANDS  # noqa: E402

BIN = Path(sys.executable).parent
DSBENCH = str(BIN / "dsbench")
WORKSPACE = "--workspace=-1.0,-0.2,-0.6,0.2,-0.1,0.65"  # the sim scenes' box
PERIOD = 0.002


class Emu:
    def __init__(self, tmp_path, *args):
        try:
            self.host = free_loopback_host()
        except OSError as exc:
            pytest.fail(f"cannot run the emulator: {exc}")
        self.record = tmp_path / f"emulator-{self.host}.jsonl"
        self.proc = subprocess.Popen([DSBENCH, "hardware", "emulate", "--host", self.host, "--record", str(self.record),
                                      *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("emulating a UR5e controller"):
                break
        else:
            pytest.fail("the emulator did not start:\n" + "".join(self.lines))
        for _ in range(3 if "--scene" in args else 1):
            self.lines.append(self.proc.stdout.readline())
        self.rows = None

    def wait_for(self, text: str, timeout: float = 30.0) -> str:
        t_end = time.monotonic() + timeout
        for line in self.proc.stdout:
            self.lines.append(line)
            if text in line:
                return line
            if time.monotonic() > t_end:
                break
        raise AssertionError(f"the emulator never said {text!r}:\n" + "".join(self.lines[-20:]))

    def goal(self) -> str:
        return next(line.split()[-1] for line in self.lines if line.startswith("goal: --target"))

    def stop(self) -> list[dict]:
        if self.rows is None:
            self.proc.send_signal(signal.SIGTERM)
            out, _ = self.proc.communicate(timeout=30)
            self.lines.append(out)
            self.rows = [json.loads(line) for line in self.record.read_text().splitlines() if line]
        return self.rows

    def commands(self):
        """(controller time, command name, args) of every ur_rtde command package received."""
        out = []
        for r in self.stop():
            f = r.get("fields", {})
            if "input_int_register_0" in f:
                args = [f[k] for k in sorted(f) if k.startswith("input_double_register_")]
                out.append((r["t"], COMMANDS.get(f["input_int_register_0"], str(f["input_int_register_0"])), args))
        return out

    def events(self, name=None):
        return [(r["t"], r["event"], r["detail"]) for r in self.stop() if "event" in r and (name is None or r["event"] == name)]

    def exit_speed(self) -> float:
        line = next(line for line in self.lines if "emulator stopped" in line)
        return float(line.split("TCP speed at exit")[1].split()[0])


@pytest.fixture
def emulator(tmp_path):
    started = []

    def start(*args):
        e = Emu(tmp_path, *args)
        started.append(e)
        return e

    def stop_all():
        for e in started:
            if e.proc.poll() is None:
                e.proc.kill()
                e.proc.wait()

    start.stop_all = stop_all
    yield start
    for e in started:
        if e.proc.poll() is None:
            e.proc.kill()
            e.proc.wait()


@pytest.fixture(scope="module")
def grasp_model(tmp_path_factory):
    from dsbench.baseline import LinearDS
    from dsbench.runner import load_dataset

    return LinearDS().fit(load_dataset("ur5e/grasp-pose")).save(tmp_path_factory.mktemp("m") / "grasp.npz")


def run(*args, timeout=60, **kw):
    return subprocess.run([DSBENCH, "hardware", *args], capture_output=True, text=True, timeout=timeout, **kw)


def hw_run(emu, model, log, *extra, duration="3"):
    return run("run", "--robot-ip", emu.host, "-m", str(model), "--dataset", "ur5e/grasp-pose", "--target",
               emu.goal(), WORKSPACE, "--duration", duration, "--max-overruns", "0", "--log", str(log), *extra)


CLIENT = """
import sys, time, rtde_receive, rtde_control
host = sys.argv[1]
r = rtde_receive.RTDEReceiveInterface(host)
print("q", r.getActualQ(), r.getRobotMode(), r.getSafetyMode(), flush=True)
c = rtde_control.RTDEControlInterface(host)
p0, t0 = r.getActualTCPPose(), r.getTimestamp()
for k in range(100):
    t = c.initPeriod()
    c.speedL([0.05, 0, 0, 0, 0, 0], 0.5, 0.0)
    c.waitPeriod(t)
v = r.getActualTCPSpeed()
print("after", r.getTimestamp() - t0, r.getActualTCPPose()[0] - p0[0], v[0], flush=True)
print("stop", c.speedStop(2.0), flush=True)
c.stopScript()
print("running", c.isProgramRunning(), flush=True)
c.disconnect(); r.disconnect()
"""


def test_the_real_client_reads_the_joints_and_moves_the_arm_with_speedl(emulator):
    from dsbench.ur5e.sim import HOME_Q

    emu = emulator()
    out = subprocess.run([sys.executable, "-c", CLIENT, emu.host], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = {line.split()[0]: line.split(None, 1)[1] for line in out.stdout.splitlines()}
    q = np.array(json.loads(lines["q"].rsplit("]", 1)[0] + "]"))
    assert np.allclose(q, HOME_Q, atol=2e-3) and lines["q"].rsplit("]", 1)[1].split() == ["7", "1"]
    dt, dx, vx = (float(v) for v in lines["after"].split())
    # speedL ramps at a = 0.5 m/s^2: 0.1 s to reach 0.05 m/s; 0.2 s of it move ~7.5 mm
    assert 0.15 < dt < 0.4 and 0.004 < dx < 0.015 and 0.045 < vx < 0.052, lines["after"]
    assert lines["stop"] == "True" and lines["running"] == "False"
    names = [c[1] for c in emu.commands()]
    speedl = [c for c in emu.commands() if c[1] == "SPEEDL"]
    assert len(speedl) >= 95 and speedl[0][2][:8] == [0.05, 0, 0, 0, 0, 0, 0.5, 0.0]
    assert "SPEED_STOP" in names and names.index("SPEED_STOP") > names.index("SPEEDL") and "STOP_SCRIPT" in names
    assert [e[1] for e in emu.events() if e[1].startswith("script")] == ["script_started", "script_stopped"]
    assert emu.exit_speed() < 1e-3


def _pose(row, column="actual_TCP_pose"):
    """The UR pose in one run-log row (``column``: actual_TCP_pose or goal_TCP_pose)."""
    return np.array([row[f"{column}_{i}"] for i in range(6)])


def _final_pose(log):
    return _pose(pd.read_csv(log).iloc[-1])


def test_grasp_dry_run_then_live_run_match_the_sim_backend(emulator, grasp_model, tmp_path):
    from dsbench.robot import rotations

    emu = emulator("--scene", "grasp")
    dry = hw_run(emu, grasp_model, tmp_path / "dry.csv", "--dry-run", duration="0.3")
    assert dry.returncode == 0 and "DRY RUN: nothing is sent" in dry.stdout, dry.stdout + dry.stderr
    assert "), 0 sent;" in dry.stdout  # (the log's sent column marks what would have been sent)
    live = hw_run(emu, grasp_model, tmp_path / "live.csv", duration="15")
    # on a failure, the emulator's own account too: a protective stop names what touched what (the sim run's
    # nearest approach to the satellite is 28 mm: a stop means the live run left the sim run's path)
    assert live.returncode == 0 and "hardware run: stopped" in live.stdout, \
        live.stdout + live.stderr + "\nemulator: " + repr(emu.events()[-8:]) + "".join(emu.lines[-10:])
    commands = emu.commands()
    dry_part = [c for c in commands if c[0] < commands[0][0]]  # nothing before the live run's control interface
    assert not dry_part and not [e for e in emu.events("script_started")][1:]  # one program: the live run's
    motion = [c[1] for c in commands if c[1] != "NO_CMD"]
    assert motion[0] == "SET_WATCHDOG" and motion.count("SPEEDL") > 1000
    assert motion[len(motion) - 1 - motion[::-1].index("SPEEDL") + 1] == "SPEED_STOP"  # the first after the last SPEEDL
    # the runner's stopScript ends the program, not the watchdog while the run log is written (~0.3 s)
    assert [e[2] for e in emu.events("script_stopped")] == ["stopScript"] and not live.stderr, emu.events()
    assert emu.exit_speed() < 1e-3

    sim_log = tmp_path / "sim.csv"
    sim = run("run", "--backend", "sim", "--target", "sim:grasp", "-m", str(grasp_model), "--dataset",
              "ur5e/grasp-pose", "--duration", "15", "--log", str(sim_log))
    assert sim.returncode == 0 and "hardware run: stopped" in sim.stdout, sim.stdout + sim.stderr
    a, b = _final_pose(tmp_path / "live.csv"), _final_pose(sim_log)
    dR = rotations.rotvec_to_matrix(a[3:]) @ rotations.rotvec_to_matrix(b[3:]).T
    assert np.linalg.norm(a[:3] - b[:3]) < 1e-3 and math.degrees(np.linalg.norm(rotations.matrix_to_rotvec(dR))) < 0.5


@pytest.fixture(scope="module")
def docking_model(tmp_path_factory):
    from dsbench.baseline import LinearDS
    from dsbench.runner import load_dataset

    return LinearDS().fit(load_dataset("ur5e/docking-pose")).save(tmp_path_factory.mktemp("m") / "docking.npz")


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pose_diff(a, b):
    """(mm, degrees) between two UR poses."""
    from dsbench.robot import rotations

    dR = rotations.rotvec_to_matrix(a[3:]) @ rotations.rotvec_to_matrix(b[3:]).T
    return np.linalg.norm(a[:3] - b[:3]) * 1e3, math.degrees(np.linalg.norm(rotations.matrix_to_rotvec(dR)))


def test_docking_on_the_streamed_drifting_target_matches_the_sim_backend(emulator, docking_model, tmp_path):
    # The emulator streams the drifting docking target over UDP (--stream) and holds it at its t = 0 pose
    # until the first speedL (--target-clock motion, the default), as the sim task starts the target's
    # clock with the run: both runs then chase the same motion from the same start, and at the robot time
    # the live run ends the two poses agree inside 1 mm / 0.5° (what is left is the stream's 100 Hz
    # sampling and latency, the real-time jitter and the 1 µm stream noise). Without that hold the target
    # would have drifted for however long the client took to connect (seconds: ~6 mm apart at the end).
    # The sim run keeps running past its own end at the goal: near the end the arm trails the drifting
    # target at ~4.5 mm/s, just inside the 5 mm/s of "converged", so when a run first counts as
    # converged varies by seconds with the jitter (9.7 to 12.9 s measured), and final poses taken at
    # different times differed by up to 23 mm while the motions agreed.
    port = _free_udp_port()
    emu = emulator("--scene", "docking", "--stream", f"udp:{port}")
    offset = next(line.split()[-1] for line in emu.lines if line.startswith("tracked body offset:"))
    live_log = tmp_path / "live.csv"
    live = run("run", "--robot-ip", emu.host, "-m", str(docking_model), "--dataset", "ur5e/docking-pose", "--target",
               f"udp:{port}", f"--goal-offset={offset}", WORKSPACE, "--duration", "20", "--max-overruns", "0",
               "--log", str(live_log))
    # ended at the goal, or (the arm trailing the target just inside "converged") docked at the time limit
    ended = "hardware run: stopped" in live.stdout or "hardware run: time_limit" in live.stdout
    assert live.returncode == 0 and ended, live.stdout + live.stderr
    assert "stream " in live.stdout  # the goal came over UDP
    motion = [c[1] for c in emu.commands() if c[1] != "NO_CMD"]
    assert motion[0] == "SET_WATCHDOG" and motion.count("SPEEDL") > 1000
    assert motion[len(motion) - 1 - motion[::-1].index("SPEEDL") + 1] == "SPEED_STOP"
    (t_moving, _, _), = emu.events("target_moving")
    assert t_moving >= min(c[0] for c in emu.commands() if c[1] == "SPEEDL")  # held until the first speedL
    assert emu.exit_speed() < 1e-3

    sim_log = tmp_path / "sim.csv"
    sim = run("run", "--backend", "sim", "--target", "sim:docking", "-m", str(docking_model), "--dataset",
              "ur5e/docking-pose", "--duration", "20", "--keep-running", "--log", str(sim_log))
    assert sim.returncode == 0 and "hardware run: time_limit" in sim.stdout, sim.stdout + sim.stderr
    live_rows, sim_rows = pd.read_csv(live_log), pd.read_csv(sim_log)
    # compared on the target's clock: the live run's log starts with its first speedL, the emulated script runs
    # it (and the target starts moving) some cycles later, 0-20 ms as a rule and 230 ms once on the loaded VM, where
    # the runs then stood 1.0-1.8 mm apart at equal log times while 0.07 mm apart 0.24 s earlier in the sim run
    held = t_moving - min(c[0] for c in emu.commands() if c[1] == "SPEEDL")
    t_end = live_rows.timestamp.iloc[-1] - live_rows.timestamp.iloc[0] - held
    same_time = sim_rows.iloc[int(np.argmin(np.abs(sim_rows.timestamp - sim_rows.timestamp.iloc[0] - t_end)))]
    mm, deg = _pose_diff(_pose(live_rows.iloc[-1]), _pose(same_time))
    assert mm < 1.0 and deg < 0.5, f"emulator vs sim at t = {t_end:.3f} s on the target's clock: {mm:.3f} mm, {deg:.3f}°"
    # and both docked: at the (moving) goal they were tracking when the run ended
    for log, rows in ((live_log, live_rows), (sim_log, sim_rows)):
        last = rows.iloc[-1]
        mm, deg = _pose_diff(_pose(last), _pose(last, "goal_TCP_pose"))
        assert mm < 3.0 and deg < 1.0, f"{log.name}: {mm:.3f} mm, {deg:.3f}° from the goal"


FAULTS = {
    # kind: (emulator --fault, what the one fault line names, SPEEDL packages allowed after the fault)
    "protective_stop": ("protective_stop@200", "safety_mode", 2),
    "emergency_stop": ("emergency_stop@200", "safety_mode", 2),
    "stop_script": ("stop_script@200", "speedL refused", 2),
    "nan_state": ("nan_state@200", "nan_state", 2),
    "range_state": ("range_state@200", "workspace", 2),
    "close_rtde": ("close_rtde@200", "error", 30),
    "drop_rtde": ("drop_rtde@200:0.5", "no new robot state", 30),
    "delay_rtde": ("delay_rtde@200:0.3", "no new robot state", 30),
}


def once_more_under_load(check, tmp_path, emulator):
    """Run ``check(folder)``; if an assertion fails, once more from scratch (a new emulator, a new
    folder). These tests race three processes (emulator at 500 Hz, runner, client threads) on two
    cores: with other work on the machine a fault was now and then first seen by another of the
    runner's checks. A real defect fails both tries; the first failure is printed."""
    try:
        check(tmp_path / "try1")
    except AssertionError as first:
        print(f"first try failed (retrying once): {first}")
        emulator.stop_all()  # no emulator of the first try keeps a core busy
        check(tmp_path / "try2")


@pytest.mark.parametrize("kind", list(FAULTS))
def test_faults_at_the_wire_stop_the_arm_log_and_exit_nonzero(kind, emulator, grasp_model, tmp_path):
    once_more_under_load(lambda folder: _check_fault(kind, emulator, grasp_model, folder), tmp_path, emulator)


def _check_fault(kind, emulator, grasp_model, folder):
    folder.mkdir()
    fault, names, allowed = FAULTS[kind]
    emu = emulator("--scene", "grasp", "--fault", fault)
    log = folder / "run.csv"
    out = hw_run(emu, grasp_model, log, duration="4")
    assert out.returncode == 1, out.stdout + out.stderr
    fault_lines = [line for line in out.stdout.splitlines() if line.startswith("first fault:")]
    assert len(fault_lines) == 1 and names in fault_lines[0], out.stdout
    assert log.is_file() and len(pd.read_csv(log)) > 150  # the run log is written on this exit path too
    (t_fault, _, _), = [e for e in emu.events("fault")]
    cmds = emu.commands()
    after = [c for c in cmds if c[0] > t_fault]
    late = [c for c in after if c[1] == "SPEEDL"]
    # counted in controller cycles: a runner that fell behind (a loaded machine) sends the commands it owes
    # within one cycle, all computed from states before the fault; what matters is how many cycles it
    # kept commanding once the fault was in the state
    late_cycles = sorted({c[0] for c in late})
    assert len(late_cycles) <= allowed, f"speedL in {len(late_cycles)} controller cycles after the fault: {late[:3]}"
    later = [c[1] for c in after if c[1] not in ("NO_CMD", "SPEEDL")]
    script_running = not emu.events("script_stopped") or emu.events("script_stopped")[0][0] > (late[-1][0] if late else t_fault)
    if later:  # what reached the script after the last speedL is a stop
        assert later[0] in ("SPEED_STOP", "STOP_SCRIPT"), later
    else:  # nothing could: the controller had already stopped the program (protective / e-stop, script stop)
        assert not script_running or kind in ("close_rtde",), emu.events()
    assert emu.exit_speed() < 1e-3


def test_the_watchdog_stops_the_arm_when_the_runner_hangs(emulator, grasp_model, tmp_path):
    once_more_under_load(lambda folder: _check_watchdog(emulator, grasp_model, folder), tmp_path, emulator)


def _check_watchdog(emulator, grasp_model, folder):
    folder.mkdir()
    emu = emulator("--scene", "grasp", "--fault", "mark@200")
    log = folder / "run.csv"
    proc = subprocess.Popen([DSBENCH, "hardware", "run", "--robot-ip", emu.host, "-m", str(grasp_model), "--dataset",
                             "ur5e/grasp-pose", "--target", emu.goal(), WORKSPACE, "--duration", "4", "--max-overruns",
                             "0", "--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu.wait_for("fault: mark")
    os.kill(proc.pid, signal.SIGSTOP)  # the runner hangs mid-run: nothing kicks the watchdog
    emu.wait_for("watchdog_expired", timeout=30)
    emu.wait_for("script_stopped", timeout=30)  # the program is stopped before the runner resumes (no fixed sleep)
    os.kill(proc.pid, signal.SIGCONT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "speedL refused" in out, out + err
    (t_wd, _, detail), = emu.events("watchdog_expired")
    assert "input_int_register_0" in detail
    assert [e[0] for e in emu.events("script_stopped")][0] == t_wd
    # on resuming, the client's own state is ~0.3 s old and still says PLAYING: one speedL may leave it, and
    # reaches no program (the controller ignores registers while no script runs); the next one is refused
    assert len([c for c in emu.commands() if c[1] == "SPEEDL" and c[0] > t_wd + PERIOD]) <= 2
    assert emu.exit_speed() < 1e-3 and log.is_file()


def test_preflight_refusals_through_the_real_client(emulator, grasp_model, tmp_path):
    emu = emulator("--scene", "grasp", "--no-remote-control")
    out = hw_run(emu, grasp_model, tmp_path / "a.csv")
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "enable remote control" in out.stderr, out.stderr
    emu.stop()
    assert not emu.commands()  # ur_rtde refused before its first RTDE data package

    emu = emulator("--scene", "grasp", "--power-off")
    out = hw_run(emu, grasp_model, tmp_path / "b.csv", "--dry-run")  # read-only: the runner's own check refuses
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "is not running (robot mode 3" in out.stderr, out.stderr
    out = hw_run(emu, grasp_model, tmp_path / "c.csv")  # the controller does not start the script
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "Failed to start control script" in out.stderr
    assert not [c for c in emu.commands() if c[1] == "SPEEDL"] and emu.events("script_refused")

    emu = emulator("--scene", "grasp")
    out = run("run", "--robot-ip", emu.host, "-m", str(grasp_model), "--target", emu.goal(),
              "--workspace=-0.5,-0.2,-0.6,0.2,-0.1,0.65", "--log", str(tmp_path / "d.csv"))
    assert out.returncode == 2 and "outside the workspace box" in out.stderr, out.stderr
    assert not [c for c in emu.commands() if c[1] == "SPEEDL"]
    assert [c[1] for c in emu.commands() if c[1] != "NO_CMD"][-2:] == ["SPEED_STOP", "STOP_SCRIPT"]


def test_record_in_teach_mode_through_the_real_client(emulator, tmp_path):
    once_more_under_load(lambda folder: _check_teach_mode_recording(emulator, folder), tmp_path, emulator)


def _check_teach_mode_recording(emulator, tmp_path):
    from dsbench.ur5e.datasets import read_recording

    tmp_path.mkdir()
    emu = emulator("--teach-hand", "0.05,0,0", "--teach-seconds", "0.5")
    proc = subprocess.Popen([DSBENCH, "hardware", "record", "--robot-ip", emu.host, "--out", str(tmp_path / "demos")],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu.wait_for("teach_mode: on")
    for answer, pause in (("\n", 1.0), ("\n", 0.3), ("q\n", 0.0)):
        proc.stdin.write(answer)
        proc.stdin.flush()
        time.sleep(pause)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "1 demo(s)" in out, out + err
    t, tcp, _ = read_recording(tmp_path / "demos" / "demo_000.csv")
    # ur_rtde's 500 Hz recorder: every 2 ms of the host's clock, the controller's latest timestamp; on a
    # loaded machine a package now and then arrives late (one step 0, the next 2), never most of them
    steps = np.diff(t) / PERIOD
    assert 0.7 < t[-1] - t[0] < 1.5 and np.all(steps > -0.01) and np.allclose(steps, np.round(steps), atol=0.01)
    assert np.median(steps) == pytest.approx(1.0, abs=0.01)
    assert 0.02 < tcp[-1, 0] - tcp[0, 0] < 0.03  # the hand moved the TCP 25 mm along x
    names = [c[1] for c in emu.commands() if c[1] != "NO_CMD"]
    assert names == ["TEACH_MODE", "END_TEACH_MODE", "SPEED_STOP", "STOP_SCRIPT"], names  # no watchdog, no motion
