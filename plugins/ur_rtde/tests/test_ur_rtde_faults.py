"""Seeded fault injection: every run ends with zero workspace / speed / acceleration violations, the arm
commanded to stop (or to decelerate and hold) within one control cycle of the fault, and a clear outcome."""

import json
import math
import socket
from argparse import Namespace

import numpy as np
import pytest
from ur_rtde_fakes import GOAL, START, Faulty, check_envelope, policy, record_sim_commands, stream

from dsbench.testing import KinematicArm
from dsbench_ur_rtde.envelope import Envelope
from dsbench_ur_rtde.session import run_session
from dsbench_ur_rtde.targets import UDPTarget, packet

# the envelope counts overruns on the wall clock: a loaded machine adds some (make test runs these alone)
pytestmark = pytest.mark.realtime

ENV = Envelope(cycle_budget=0.02, max_overruns=3)
DT = 0.002
DURATION = 0.5
HOLD_COL = 38


def _rows(report):
    return report.runlog.data[: len(report.runlog)]


def _cycle(t):
    return int(round(t / DT))


def _assert_hold_from(rows, sent, k_fault, *, until=None):
    """Hold engaged at k_fault or the next cycle, and the sent twist never grows while it holds."""
    ks = np.round(rows[:, 0] / DT).astype(int)
    hold = rows[:, HOLD_COL] > 0
    i = int(np.searchsorted(ks, k_fault))
    assert hold[i] or hold[i + 1], f"no hold within one cycle of the fault at cycle {k_fault}"
    j = i if hold[i] else i + 1
    while j + 1 < len(rows) and hold[j + 1] and (until is None or ks[j + 1] < until):
        a, b = np.linalg.norm(rows[j, 31:34]), np.linalg.norm(rows[j + 1, 31:34])
        assert b <= a + 1e-12, f"twist grew during the hold at cycle {ks[j + 1]}"
        j += 1


HOLD_KINDS = ["dropout", "freeze", "spike", "nan", "outside"]


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("kind", HOLD_KINDS)
def test_target_faults_hold_the_arm(kind, seed):
    rng = np.random.default_rng([seed, HOLD_KINDS.index(kind)])
    at = float(rng.uniform(0.08, 0.16))
    length = float(rng.uniform(0.15, 0.22))
    source = Faulty(stream(GOAL), kind, at=at, length=length, size=float(rng.uniform(0.05, 0.3)))
    arm = KinematicArm(START)
    with arm:
        report = run_session(arm, policy(), source, ENV, duration=DURATION)
    rows = _rows(report)
    sent = check_envelope(report, rows, arm.calls, ENV, DT)
    assert report.status == 0 and report.outcome == "time_limit", report.line()
    assert len(sent) > 100
    if kind in ("dropout", "freeze"):
        last = math.floor(at * 100 - 1e-9) / 100  # the last sample before the fault
        k_fault = int(math.floor((last + ENV.stale_timeout) / DT)) + 1
        assert "hold" in report.events and report.first_fault[1] == "hold"
    else:
        k_fault = _cycle(math.ceil(at * 100 - 1e-9) / 100)
        names = {"spike": ("outlier", "target_outside"), "nan": ("nan_target",), "outside": ("target_outside",)}[kind]
        assert sum(report.events.get(n, 0) for n in names) >= 1, report.line()  # a spike may also leave the box
    _assert_hold_from(rows, sent, k_fault)
    if kind != "outside":
        assert report.events.get("resume", 0) >= 1, report.line()
    else:
        assert rows[-1, HOLD_COL] == 1  # the goal stays outside: held to the end
    assert "hardware run: time_limit" in report.line() and "safety events:" in report.line()


TERMINAL = {"protective_stop": "protective_stop", "raise": "error: RuntimeError", "nan_state": "safety_stop: nan_state",
            "slow": "safety_stop: overrun"}


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("kind", list(TERMINAL))
def test_robot_faults_stop_the_arm_within_one_cycle(kind, seed):
    rng = np.random.default_rng([seed, 7, list(TERMINAL).index(kind)])
    k = int(rng.integers(30, 150))
    faults = {k + i: "slow" for i in range(ENV.max_overruns)} if kind == "slow" else {k: kind}
    arm = KinematicArm(START, faults=faults)
    with arm:
        report = run_session(arm, policy(), stream(GOAL), ENV, duration=DURATION)
    rows = _rows(report)
    check_envelope(report, rows, arm.calls, ENV, DT)
    assert report.status == 1 and report.outcome.startswith(TERMINAL[kind]), report.line()
    # the cycle in which the fault shows: the last slow one; a protective stop shows after that cycle's command
    k_fault = k + ENV.max_overruns - 1 if kind == "slow" else k
    first_bad = k_fault + 1 if kind == "protective_stop" else k_fault
    late = [c for c in arm.calls if c[0] == "speed_l" and c[1] >= first_bad]
    assert not late, f"speedL sent after the fault at cycle {k_fault}: {late[:2]}"
    stops = [c for c in arm.calls if c[0] == "stop"]
    assert stops and stops[0][1] <= k_fault + 1, "the arm was not told to stop"
    assert report.first_fault is not None


@pytest.mark.parametrize("seed", range(5))
def test_a_single_slow_cycle_is_counted_not_fatal(seed):
    k = 40 + 17 * seed
    arm = KinematicArm(START, faults={k: "slow"})
    with arm:
        report = run_session(arm, policy(), stream(GOAL), ENV, duration=0.2)
    check_envelope(report, _rows(report), arm.calls, ENV, DT)
    assert report.status == 0 and report.overruns == 1 and report.events["overrun"] == 1


BAD_PACKETS = [b"garbage", b'{"frame": 1}', json.dumps({"frame": 10**6, "t": 1e9, "pose": [0, 0, 0, 0, 0]}).encode(),
               b'{"frame": 999999, "t": 999.0, "pose": [NaN, 0, 0, 0, 0, 0]}', b"\xff\xfe" * 8, b"x" * 2000,
               json.dumps({"frame": True, "t": 1.0, "pose": [0] * 6}).encode(),
               json.dumps({"frame": 0, "t": 0.0, "pose": list(GOAL)}).encode(),  # frame going backwards
               json.dumps({"frame": 10**6, "t": 1e9, "pose": ["a"] * 6}).encode(), b"[1, 2, 3]"]


@pytest.mark.parametrize("seed", range(len(BAD_PACKETS)))
def test_malformed_udp_packets_hold_the_arm(seed):
    target = UDPTarget(0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    k_bad = 60 + 10 * seed
    frame = [0]

    def sender(k):  # the mocap bridge, in step with the arm: a pose every 5 periods (100 Hz)
        if k % 5 == 0:
            frame[0] += 1
            pose = GOAL + np.array([1e-5 * frame[0], 0, 0, 0, 0, 0])
            tx.sendto(packet(frame[0], k * DT, pose), ("127.0.0.1", target.port))
        if k == k_bad:
            tx.sendto(BAD_PACKETS[seed], ("127.0.0.1", target.port))

    arm = KinematicArm(START, on_wait=sender)
    try:
        with arm:
            report = run_session(arm, policy(), target, ENV, duration=0.3)
    finally:
        tx.close()
        target.close()
    rows = _rows(report)
    sent = check_envelope(report, rows, arm.calls, ENV, DT)
    assert report.status == 0 and report.events.get("bad_packet") == 1, report.line()
    assert sum(target.rejected.values()) == 1 and target.accepted >= 25
    _assert_hold_from(rows, sent, k_bad)
    assert report.events.get("resume") == 1
    assert report.stream["accepted"] == target.accepted


# -- the same faults on the PyBullet UR5e, with the sim's moving satellite ------------------------------
def _sim(seed):
    from dsbench_ur_rtde.commands import _sim_setup

    return _sim_setup(Namespace(gui=False, target="sim:docking", sim_start=seed % 8, seed=seed, sim_noise=0.0,
                                sim_dropout=0.0))


@pytest.mark.parametrize("kind,seed", [("dropout", 0), ("spike", 1), ("nan", 2), ("outside", 3),
                                       ("protective_stop", 4), ("raise", 5)])
def test_faults_on_the_pybullet_ur5e(kind, seed):
    robot, source = _sim(seed)
    at = 0.15
    if kind == "protective_stop":
        robot.add_step_callback(lambda t: t >= at and robot._protective_stop())
    elif kind == "raise":
        def boom(t):
            if t >= at:
                raise RuntimeError("simulated backend failure")
        robot.add_step_callback(boom)
    else:
        source = Faulty(source, kind, at=at, length=0.2, size=0.1)
    calls = record_sim_commands(robot)
    with robot:
        report = run_session(robot, policy(1.0), source, ENV, duration=0.35)
    rows = _rows(report)
    check_envelope(report, rows, calls, ENV, DT)
    k_fault = _cycle(at)
    if kind in ("protective_stop", "raise"):
        assert report.status == 1, report.line()
        assert not [c for c in calls if c[0] == "speed_l" and c[1] > k_fault + 1]
        assert [c for c in calls if c[0] == "stop" and c[1] <= k_fault + 1]
    else:
        assert report.status == 0, report.line()
        if kind == "dropout":
            k_fault = int(math.floor((math.floor(at * 100 - 1e-9) / 100 + ENV.stale_timeout) / DT)) + 1
        _assert_hold_from(rows, None, k_fault)
