"""The emulated UR e-series controller: the PyBullet UR5e stepped at 500 Hz on the wall clock.

One thread (:meth:`Controller.run`) does, every 2 ms, what the controller does in one cycle:
read what each RTDE client has sent (this cycle's inputs), the RTDE input watchdog, scheduled
faults, one ``sync()`` of the running control script
(:mod:`dsbench_ur_rtde.emulator.script`), the motion (speedl / servo / stop ramps, teach mode),
one physics step of :class:`dsbench.ur5e.sim.UR5eSim` (contact or joint limit: a protective
stop), the controller clock, then a state snapshot that the RTDE server
(:mod:`dsbench_ur_rtde.emulator.rtde_server`) publishes to every started connection.

Modes as the controller reports them (UR's numbering): robot mode 3 POWER_OFF, 5 IDLE (powered,
brakes on), 7 RUNNING; safety mode 1 NORMAL, 3 PROTECTIVE_STOP, 7 ROBOT_EMERGENCY_STOP;
runtime state 1 STOPPED, 2 PLAYING. Every data package a client sends is kept in
:attr:`Controller.received` (controller time, connection, recipe, fields) and every controller
event (script start/stop, stops, watchdog expiry, faults) in :attr:`Controller.events`.
"""

from __future__ import annotations

import json
import math
import threading
import time as _time
from dataclasses import dataclass

import numpy as np

from dsbench.robot import rotations
from dsbench.robot.base import SafetyStatus
from dsbench.ur5e import model

PERIOD = 0.002
VERSION = (5, 11, 1, 108318)  # PolyScope 5.11.1: URControl version sent on RTDE, PolyscopeVersion on the dashboard

# robot modes, safety modes, runtime states
POWER_OFF, POWER_ON, IDLE, RUNNING = 3, 4, 5, 7
NORMAL, PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP = 1, 3, 7
STOPPED, PLAYING = 1, 2
ROBOT_MODE_NAMES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
                    4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING"}
SAFETY_MODE_NAMES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                     6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT"}
JOINT_RUNNING, JOINT_IDLE, JOINT_POWER_OFF = 254, 255, 239

#: ur_rtde's command numbers (RTDE::RobotCommand::Type in ur_rtde 1.6.5, the values its control script tests)
COMMANDS = {0: "NO_CMD", 1: "MOVEJ", 2: "MOVEJ_IK", 3: "MOVEL", 4: "MOVEL_FK", 6: "FORCE_MODE", 7: "FORCE_MODE_STOP",
            8: "ZERO_FT_SENSOR", 9: "SPEEDJ", 10: "SPEEDL", 11: "SERVOJ", 12: "SERVOC", 13: "SET_STD_DIGITAL_OUT",
            14: "SET_TOOL_DIGITAL_OUT", 15: "SPEED_STOP", 16: "SERVO_STOP", 17: "SET_PAYLOAD", 18: "TEACH_MODE",
            19: "END_TEACH_MODE", 20: "FORCE_MODE_SET_DAMPING", 21: "FORCE_MODE_SET_GAIN_SCALING",
            22: "SET_SPEED_SLIDER", 23: "SET_STD_ANALOG_OUT", 24: "SERVOL", 25: "TOOL_CONTACT", 26: "GET_STEPTIME",
            27: "GET_ACTUAL_JOINT_POSITIONS_HISTORY", 28: "GET_TARGET_WAYPOINT", 29: "SET_TCP",
            30: "GET_INVERSE_KINEMATICS_ARGS", 31: "PROTECTIVE_STOP", 33: "STOPL", 34: "STOPJ", 35: "SET_WATCHDOG",
            36: "IS_POSE_WITHIN_SAFETY_LIMITS", 37: "IS_JOINTS_WITHIN_SAFETY_LIMITS", 38: "GET_JOINT_TORQUES",
            39: "POSE_TRANS", 40: "GET_TCP_OFFSET", 41: "JOG_START", 42: "JOG_STOP", 45: "MOVE_PATH", 47: "IS_STEADY",
            51: "MOVE_UNTIL_CONTACT", 52: "FREEDRIVE_MODE", 53: "END_FREEDRIVE_MODE", 255: "STOP_SCRIPT"}
STOP_COMMANDS = ("SPEED_STOP", "SERVO_STOP", "STOPL", "STOPJ", "STOP_SCRIPT")
PROGRAM_STOP_DECELERATION = 4.0  # m/s^2, rad/s^2: the ramp when a program stops while the arm moves (assumed)


@dataclass
class Received:
    """One data package from a client, as the controller received it."""

    t: float  # controller time
    conn: int
    recipe: int
    fields: dict

    def command(self, offset: int = 0):
        """(ur_rtde command name, float arguments) when the package carries ur_rtde's command register."""
        key = f"input_int_register_{offset}"
        if key not in self.fields:
            return None
        cmd = int(self.fields[key])
        args = [self.fields[f"input_double_register_{offset + i}"] for i in range(48)
                if f"input_double_register_{offset + i}" in self.fields]
        return COMMANDS.get(cmd, f"CMD_{cmd}"), args


@dataclass
class Fault:
    """A fault from the controller side, fired once ``when(controller)`` is true."""

    kind: str
    when: object
    arg: float = 0.0
    fired_at: float | None = None


class SceneClock:
    """The docking target's motion on the task's clock: held at its t = 0 pose until :meth:`start`.

    The sim task (``--backend sim --target sim:docking``) starts the target's motion with the run;
    the emulator runs long before a client connects, so by default (``target_clock="motion"``) the
    target waits for the first motion command (speedL / servoL) and its t = 0 is that cycle.
    ``target_clock="launch"`` starts it with the emulator (a target moving whatever the arm does).
    """

    def __init__(self, motion):
        self.motion = motion
        self.t0 = None

    def start(self, t: float) -> bool:
        if self.t0 is not None:
            return False
        self.t0 = float(t)
        return True

    def pose(self, t: float) -> np.ndarray:
        return self.motion.pose(0.0 if self.t0 is None else max(0.0, t - self.t0))


class Controller:
    """The emulated controller; ``scene`` None (home pose), "grasp" or "docking" (the sim tasks' scenes)."""

    def __init__(self, *, scene: str | None = None, sim_start: int = 0, seed: int = 0, powered: bool = True,
                 tcp_speed_limit: float = 1.5, version=VERSION, realtime: bool = True, q0=None,
                 target_clock: str = "motion"):
        from dsbench.ur5e.sim import UR5eSim

        self.period = PERIOD
        self.version = tuple(version)
        self.realtime = realtime
        self.tcp_speed_limit = float(tcp_speed_limit)
        self.sim = UR5eSim()
        self.sim.connect()
        self.scene = None
        self.goal0 = None
        self.body_pose = None  # t -> 4x4 of the tracked body (the satellite)
        self.goal_offset = None  # 4x4 TCP goal in the tracked body's frame
        if target_clock not in ("motion", "launch"):
            raise ValueError(f"target_clock {target_clock!r}: motion or launch")
        self.target_clock = target_clock
        self.scene_clock = None  # the docking target's motion clock (SceneClock)
        if scene is not None:
            self._scene(scene, sim_start, seed)
        if q0 is not None:
            self.sim.reset_joints(q0)
        self.lock = threading.RLock()
        self.cycle_done = threading.Condition(self.lock)
        self.cycle = 0
        self.timestamp = 10.0  # s since the (emulated) controller booted
        self.robot_mode = RUNNING if powered else POWER_OFF
        self.safety_mode = NORMAL
        self.runtime_state = STOPPED
        self.inputs: dict[str, object] = {}
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.digital_out = 0
        self.script = None
        self.teach = False
        self.hand = None  # callable(t) -> TCP twist the operator's hand imposes in teach mode
        self.mode = "idle"  # idle | speed | servo | stop
        self.twist = np.zeros(6)  # commanded TCP twist (after the ramp)
        self.target = np.zeros(6)
        self.acc = 0.5
        self.servo_pose = None
        self.lookahead = 0.1
        self.watchdog = None  # [variable, min frequency, action, last update (controller time)]
        self.received: list[Received] = []
        self.events: list[tuple[float, str, str]] = []
        self.faults: list[Fault] = []
        self.state_fault = None  # "nan" | "range": what the published state says instead of the truth
        self.publishers = []  # callables(snapshot) run after every cycle (the RTDE connections)
        self.late_cycles = 0
        self.popups = 0
        self._stop = threading.Event()
        self._thread = None
        self.snapshot = self._snapshot()

    # -- set-up ---------------------------------------------------------------------------
    def _scene(self, name: str, sim_start: int, seed: int) -> None:
        from dsbench.ur5e import scenes, tasks

        robot = self.sim
        rng = np.random.default_rng([seed, sim_start + 1])
        if name == "docking":
            self.scene_clock = SceneClock(scenes.TargetMotion.random(scenes.DockingScene.TARGET_POSE, rng))
            if self.target_clock == "launch":
                self.scene_clock.start(0.0)
            self.scene = scenes.DockingScene(robot, self.scene_clock)
            self.body_pose = self.scene.target_pose
            self.goal_offset = scenes.docked(scenes.TARGET, scenes.CHASER) @ scenes.handle_grasp(scenes.CHASER)
        elif name == "grasp":
            self.scene = scenes.GraspScene(robot)
            self.body_pose = lambda t: scenes.GraspScene.SATELLITE_POSE
            self.goal_offset = scenes.handle_grasp(scenes.TARGET)
        else:
            raise ValueError(f"unknown scene {name!r}: grasp or docking")
        self.goal0 = self.body_pose(0.0) @ self.goal_offset
        robot.reset_joints(tasks.start_joints(self.goal0, tasks.starts(f"ur5e/{name}")[sim_start], robot.tcp_offset))

    # -- the loop -------------------------------------------------------------------------
    def start(self) -> "Controller":
        self._thread = threading.Thread(target=self.run, name="emulated-controller", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.sim.disconnect()

    def run(self) -> None:
        t0 = _time.perf_counter()
        k = 0
        while not self._stop.is_set():
            k += 1
            due = t0 + k * self.period
            if self.realtime:
                delay = due - _time.perf_counter()
                if delay > 0:
                    _time.sleep(delay)
                elif delay < -0.05:  # far behind (a loaded machine): count it, do not burst to catch up
                    self.late_cycles += 1
                    t0 = _time.perf_counter() - k * self.period
            self.step()

    def step(self) -> None:
        with self.lock:
            for conn in self.rtde_connections():  # this cycle's inputs: what each client has sent so far
                conn.poll()
            self._watchdog_check()
            self._faults_check()
            if self.script is not None and self.runtime_state == PLAYING:
                self.script.step()
            self._move()
            self.sim.wait_period()
            if self.sim.safety_status() is not SafetyStatus.NORMAL and self.safety_mode == NORMAL:
                self.protective_stop(f"{self.sim.stop_reason} (sim)")  # what touched what, or which joint
            self.timestamp += self.period
            self.cycle += 1
            self.snapshot = snap = self._snapshot()
            self.cycle_done.notify_all()
            publishers = list(self.publishers)
        for publish in publishers:
            publish(snap)

    # -- motion -----------------------------------------------------------------------------
    def _move(self) -> None:
        if self.robot_mode != RUNNING or self.safety_mode != NORMAL:
            self.twist[:] = 0.0
            self.mode = "idle"
        elif self.teach:
            self.twist[:] = self.hand(self.timestamp) if self.hand is not None else 0.0
        elif self.mode == "servo":
            err = np.concatenate([self.servo_pose[:3, 3] - self.sim.tcp_transform()[:3, 3],
                                  rotations.matrix_to_rotvec(self.servo_pose[:3, :3] @ self.sim.tcp_transform()[:3, :3].T)])
            self.twist[:] = err / max(self.lookahead, self.period)
        else:
            target = self.target if self.mode == "speed" else np.zeros(6)
            step = self.acc * self.period
            for part in (slice(0, 3), slice(3, 6)):
                delta = target[part] - self.twist[part]
                n = float(np.linalg.norm(delta))
                self.twist[part] += delta if n <= step else delta * (step / n)
            if self.mode == "stop" and not np.any(self.twist):
                self.mode = "idle"
        lin = float(np.linalg.norm(self.twist[:3]))
        if lin > self.tcp_speed_limit:  # the safety system's TCP speed limit
            self.twist *= self.tcp_speed_limit / lin
        self.sim.speed_l(self.twist.copy(), 1e6)  # the ramp is ours: the sim applies the twist as it is

    def _first_motion(self) -> None:
        if self.scene_clock is not None:  # the sim task's t = 0 is the run's first command
            if self.scene_clock.start(self.sim.time()):
                self.event("target_moving", f"the docking target's motion starts (t = 0) at sim time {self.sim.time():.3f} s")

    def speedl(self, xd, acceleration: float) -> None:
        self._first_motion()
        self.mode, self.target, self.acc = "speed", np.array(xd, dtype=float), float(acceleration)

    def servol(self, pose, lookahead: float) -> None:
        self._first_motion()
        self.mode = "servo"
        self.servo_pose = rotations.pose_to_matrix(np.asarray(pose, dtype=float))
        self.lookahead = float(lookahead)

    def stop_motion(self, deceleration: float) -> None:
        """stopl(a): decelerate the TCP to rest at ``deceleration``; done when ``moving()`` is false."""
        if self.mode == "servo":
            self.mode = "idle"
            self.twist[:] = 0.0
            return
        self.mode, self.acc = "stop", max(float(deceleration), 1e-6)

    def moving(self) -> bool:
        return self.mode in ("speed", "stop", "servo") and bool(np.any(self.twist))

    # -- program ----------------------------------------------------------------------------
    def load_script(self, text: str, source: str) -> None:
        from dsbench_ur_rtde.emulator.script import ControlScript, parse_control_script

        with self.lock:
            if self.script is not None and self.runtime_state == PLAYING:
                self.end_program("replaced by a new program")
            if self.robot_mode != RUNNING or self.safety_mode != NORMAL:
                self.event("script_refused", f"{source}: robot mode {ROBOT_MODE_NAMES.get(self.robot_mode)}, "
                                             f"safety mode {SAFETY_MODE_NAMES.get(self.safety_mode)}")
                return
            offset = parse_control_script(text)
            if offset is None:
                self.event("script_not_interpreted", f"{source}: {text.strip().splitlines()[0][:60]!r} is not "
                                                     "ur_rtde's control script")
                return
            self.script = ControlScript(self, offset)
            self.runtime_state = PLAYING
            self.event("script_started", f"ur_rtde control script from {source}, register offset {offset}")

    def end_program(self, why: str) -> None:
        with self.lock:
            if self.runtime_state == PLAYING:
                self.event("script_stopped", why)
            self.runtime_state = STOPPED
            self.teach = False
            self.watchdog = None
            if self.mode in ("speed", "servo") or np.any(self.twist):
                self.mode, self.acc = "stop", PROGRAM_STOP_DECELERATION

    def set_watchdog(self, variable: str, min_frequency: float, action: str = "stop") -> None:
        self.watchdog = [variable, float(min_frequency), action, self.timestamp]
        self.event("watchdog_set", f"{variable} at {min_frequency} Hz, {action}")

    def _watchdog_check(self) -> None:
        wd = self.watchdog
        if wd is None or wd[1] <= 0:
            return
        if self.timestamp - wd[3] > 1.0 / wd[1]:
            self.event("watchdog_expired", f"{wd[0]} not updated for {self.timestamp - wd[3]:.3f} s (> 1/{wd[1]} Hz)")
            self.watchdog = None
            if wd[2] == "stop":
                self.end_program("RTDE input watchdog")

    # -- safety -----------------------------------------------------------------------------
    def protective_stop(self, why: str) -> None:
        with self.lock:
            if self.safety_mode != NORMAL:
                return
            self.safety_mode = PROTECTIVE_STOP
            self.twist[:] = 0.0
            self.mode = "idle"
            self.event("protective_stop", why)
            self.end_program("protective stop")

    def emergency_stop(self, why: str = "emergency stop pressed") -> None:
        with self.lock:
            self.safety_mode = ROBOT_EMERGENCY_STOP
            self.twist[:] = 0.0
            self.mode = "idle"
            self.event("emergency_stop", why)
            self.end_program("emergency stop")
            self.robot_mode = POWER_OFF

    def release_emergency_stop(self) -> None:
        with self.lock:
            if self.safety_mode == ROBOT_EMERGENCY_STOP:
                self.safety_mode = NORMAL
                self.event("emergency_stop_released", "")

    def unlock_protective_stop(self) -> bool:
        with self.lock:
            if self.safety_mode != PROTECTIVE_STOP:
                return False
            self.sim.unlock_protective_stop()
            self.safety_mode = NORMAL
            self.event("protective_stop_unlocked", "")
            return True

    # -- faults from the controller side ------------------------------------------------------
    def inject(self, kind: str, *, when=None, arg: float = 0.0) -> Fault:
        """Fire ``kind`` when ``when(controller)`` (default: now): protective_stop, emergency_stop,
        stop_script, nan_state, range_state, close_rtde, drop_rtde (arg s), delay_rtde (arg s), mark (nothing)."""
        fault = Fault(kind, when or (lambda c: True), arg)
        with self.lock:
            self.faults.append(fault)
        return fault

    def _faults_check(self) -> None:
        for fault in self.faults:
            if fault.fired_at is None and fault.when(self):
                fault.fired_at = self.timestamp
                self.event("fault", f"{fault.kind} {fault.arg}")
                self._fire(fault)

    def _fire(self, fault: Fault) -> None:
        kind = fault.kind
        if kind == "mark":  # nothing happens: a point in time the record and the console show
            pass
        elif kind == "protective_stop":
            self.protective_stop("injected")
        elif kind == "emergency_stop":
            self.emergency_stop("injected")
        elif kind == "stop_script":
            self.end_program("stopped on the controller (injected)")
        elif kind in ("nan_state", "range_state"):
            self.state_fault = kind
        elif kind in ("close_rtde", "drop_rtde", "delay_rtde"):
            for handler in list(self.rtde_connections()):
                handler.fault(kind, fault.arg)
        else:
            raise ValueError(f"unknown fault {kind!r}")

    def rtde_connections(self):
        return [getattr(p, "__self__", None) for p in self.publishers if getattr(p, "__self__", None) is not None]

    def speedl_count(self) -> int:
        return sum(1 for r in self.received if r.fields.get("input_int_register_0") == 10)

    # -- what clients send and see ------------------------------------------------------------
    def receive(self, conn: int, recipe: int, fields: dict) -> None:
        """A data package from a client: its fields become the controller's inputs."""
        with self.lock:
            self.received.append(Received(self.timestamp, conn, recipe, fields))
            self.inputs.update(fields)
            wd = self.watchdog
            if wd is not None and wd[0] in fields:
                wd[3] = self.timestamp
            if "standard_digital_output_mask" in fields:
                mask = int(fields["standard_digital_output_mask"])
                self.digital_out = (self.digital_out & ~mask) | (int(fields.get("standard_digital_output", 0)) & mask)

    def event(self, name: str, detail: str) -> None:
        self.events.append((self.timestamp, name, detail))

    def in_int(self, i: int) -> int:
        return int(self.inputs.get(f"input_int_register_{i}", 0))

    def in_double(self, i: int) -> float:
        return float(self.inputs.get(f"input_double_register_{i}", 0.0))

    def _snapshot(self) -> dict:
        sim = self.sim
        q, qd = sim.joint_positions(), sim.joint_velocities()
        pose, speed = sim.tcp_pose(), sim.tcp_speed()
        if self.state_fault == "nan_state":
            pose = pose.copy()
            pose[1] = math.nan
        elif self.state_fault == "range_state":
            q = q.copy()
            q[0] = 9.0  # beyond the joint's +-2 pi travel
            pose = pose.copy()
            pose[2] += 2.0  # 2 m above where the arm can reach
        powered = self.robot_mode in (POWER_ON, IDLE, RUNNING)
        joint_mode = JOINT_RUNNING if self.robot_mode == RUNNING else JOINT_IDLE if powered else JOINT_POWER_OFF
        bits = {NORMAL: 1 << 0, PROTECTIVE_STOP: (1 << 2) | (1 << 10),
                ROBOT_EMERGENCY_STOP: (1 << 6) | (1 << 7) | (1 << 10)}.get(self.safety_mode, 1 << 9)
        return {"timestamp": self.timestamp, "actual_q": q, "actual_qd": qd, "target_q": q, "target_qd": qd,
                "actual_TCP_pose": pose, "actual_TCP_speed": speed, "target_TCP_pose": pose,
                "target_TCP_speed": self.twist.copy(), "robot_mode": self.robot_mode, "safety_mode": self.safety_mode,
                "safety_status": self.safety_mode, "runtime_state": self.runtime_state,
                "robot_status_bits": (1 if powered else 0) | (2 if self.runtime_state == PLAYING else 0),
                "safety_status_bits": bits, "joint_mode": [joint_mode] * 6, "speed_scaling": 1.0,
                "target_speed_fraction": 1.0, "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0 if powered else 0.0,
                "actual_robot_current": 0.8 if powered else 0.0, "joint_temperatures": [32.0] * 6,
                "actual_execution_time": 0.4, "actual_digital_output_bits": self.digital_out,
                "out_int": list(self.out_int), "out_double": list(self.out_double), "inputs": dict(self.inputs),
                "payload": 1.0, "actual_tool_accelerometer": [0.0, 0.0, -9.81], "tcp_offset_z": sim.tcp_offset,
                "elbow_position": model.forward_kinematics(np.concatenate([q[:3], np.zeros(3)]))[:3, 3]
                if np.all(np.isfinite(q)) else [0.0, 0.0, 0.0]}

    # -- the record -------------------------------------------------------------------------
    def commands(self, offset: int = 0) -> list[tuple[float, int, str, list]]:
        """Every ur_rtde command package received: (controller time, connection, name, float args)."""
        with self.lock:
            out = []
            for r in self.received:
                c = r.command(offset)
                if c is not None:
                    out.append((r.t, r.conn, c[0], c[1]))
            return out

    def write_record(self, path) -> None:
        """The received packages and the events as JSON lines (``{"t", "conn", "recipe", "fields"}`` / ``{"t", "event"}``)."""
        with self.lock:
            lines = [json.dumps({"t": round(r.t, 4), "conn": r.conn, "recipe": r.recipe, "fields": r.fields})
                     for r in self.received]
            lines += [json.dumps({"t": round(t, 4), "event": name, "detail": detail}) for t, name, detail in self.events]
        with open(path, "w") as f:
            f.write("\n".join(lines) + "\n")
