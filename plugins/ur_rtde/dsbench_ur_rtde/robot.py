"""The real UR5e behind :class:`dsbench.robot.Robot`, through ur_rtde (RTDEReceiveInterface + RTDEControlInterface).

Units and conventions are the controller's own, which are also the interface's: poses
(x, y, z, rx, ry, rz) in m and a rotation vector in rad, twists in m/s and rad/s, base frame,
so values pass through unconverted (``getActualTCPPose`` -> ``tcp_pose``, ``speed_l`` ->
``speedL``).

Command: speedL, not servoL. The DS gives a velocity; speedL takes it as is, and its
``acceleration`` argument (m/s², tool position) bounds how fast the arm reaches each new twist,
a second limit behind the envelope's own rate limit. servoL would need the twist integrated
into a pose one period ahead and adds its lookahead filter (0.03-0.2 s) and proportional gain
(100-2000) on top, that is a lag of ~lookahead and an overshoot that depends on the gain;
``servo_l`` is there for the interface (lookahead as given, gain 300, the value ur_rtde's
examples use), the runner never uses it.

Timing: each period starts with ``initPeriod`` and ends in ``waitPeriod`` (``wait_period``),
500 Hz on an e-series. The control script's watchdog (``setWatchdog``) is kicked every period:
if this process dies or hangs, the controller stops the arm after ``1 / watchdog_hz`` s.

Stop on every exit path: ``stop()`` is speedStop (servoStop after servoL); ``disconnect()``
stops the arm, then ``stopScript`` and closes both interfaces, and also runs at interpreter
exit (atexit) if the caller never got there. SIGINT/SIGTERM are turned into exceptions by the
runner (:mod:`dsbench_ur_rtde.session`), so they take the same path.

``read_only`` connects the receive interface only (the dry run): the arm is not taken over, no
command can leave, and the period is kept by the host clock.
"""

from __future__ import annotations

import atexit
import math
import time as _time

import numpy as np

from dsbench.errors import DsbenchError
from dsbench.robot.base import Robot, SafetyStatus

INSTALL_HINT = "pip install -e plugins/ur_rtde (or pip install ur_rtde==1.6.5)"

#: UR safety modes (getSafetyMode) and what the loop must do about them
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
_STATUS = {1: SafetyStatus.NORMAL, 2: SafetyStatus.NORMAL,  # reduced mode: the controller enforces lower limits
           3: SafetyStatus.PROTECTIVE_STOP, 5: SafetyStatus.PROTECTIVE_STOP, 12: SafetyStatus.PROTECTIVE_STOP,
           13: SafetyStatus.PROTECTIVE_STOP, 6: SafetyStatus.EMERGENCY_STOP, 7: SafetyStatus.EMERGENCY_STOP}
ROBOT_MODE_RUNNING = 7  # getRobotMode(): powered, brakes released
#: s without a new controller timestamp before the state counts as lost: ur_rtde's receive thread keeps
#: serving its last sample when packages stop coming (a dead link only shows after its 2.5 s read timeout)
STATE_TIMEOUT = 0.05
SERVO_GAIN = 300.0


def import_rtde():
    """The ur_rtde modules (rtde_control, rtde_receive), or a DsbenchError naming the install command."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise DsbenchError(f"the UR5e backend needs ur_rtde, which does not import ({exc}); install it with "
                           f"`{INSTALL_HINT}`") from None
    return rtde_control, rtde_receive


def _import_io():
    try:
        import rtde_io
    except ImportError as exc:
        raise DsbenchError(f"the gripper output needs ur_rtde's rtde_io ({exc}); install `{INSTALL_HINT}`") from None
    return rtde_io


class RTDEError(RuntimeError):
    """The controller refused a command (ur_rtde returned False): the script is no longer running."""


class RTDERobot(Robot):
    """A UR e-series arm at ``host``. ``modules`` = (rtde_control, rtde_receive) replaces the import (tests)."""

    def __init__(self, host: str, *, frequency: float = 500.0, read_only: bool = False, watchdog_hz: float = 20.0,
                 gripper_output: int | None = None, modules=None, state_timeout: float = STATE_TIMEOUT,
                 clock=_time.monotonic):
        if not frequency > 0 or not (watchdog_hz is None or watchdog_hz > 0):
            raise DsbenchError(f"frequency and watchdog_hz must be positive, got {frequency}, {watchdog_hz}")
        self.host = str(host)
        self.frequency = float(frequency)
        self.period = 1.0 / self.frequency
        self.read_only = bool(read_only)
        self.watchdog_hz = None if watchdog_hz is None else float(watchdog_hz)  # None: no RTDE watchdog
        self.gripper_output = gripper_output
        self._modules = modules
        self._rx = None
        self._cx = None
        self._io = None
        self._t_start = None
        self._next_tick = 0.0
        self._servo = False
        self.state_timeout = float(state_timeout)
        self._clock = clock
        self._last_stamp = None
        self._stamp_seen = 0.0

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._rx is not None

    def connect(self) -> None:
        if self._rx is not None:
            return
        control, receive = self._modules or import_rtde()
        try:
            self._rx = receive.RTDEReceiveInterface(self.host, self.frequency)
            if not self.read_only:
                self._cx = control.RTDEControlInterface(self.host, self.frequency)
                if self.watchdog_hz is not None:
                    self._cx.setWatchdog(self.watchdog_hz)
                self._t_start = self._cx.initPeriod()
        except RuntimeError as exc:
            self.disconnect()
            raise DsbenchError(f"cannot connect to the UR controller at {self.host} ({exc}); check the network "
                               "set-up (plugins/ur_rtde/README.md) and that the arm is in remote control") from None
        self._next_tick = _time.perf_counter() + self.period
        atexit.register(self.disconnect)

    def disconnect(self) -> None:
        """Stop the arm, stop the control script and close both interfaces; idempotent, never raises."""
        cx, rx, self._cx, self._rx, self._io = self._cx, self._rx, None, None, None
        if cx is not None:
            for call in (lambda: self._stop_on(cx, 2.0), cx.stopScript, cx.disconnect):
                try:
                    call()
                except Exception:  # the connection may be gone: the other calls still run
                    pass
        if rx is not None:
            try:
                rx.disconnect()
            except Exception:
                pass
        atexit.unregister(self.disconnect)

    def _need_control(self, what: str):
        if self._cx is None:
            raise DsbenchError(f"{what}: the robot is connected read-only (dry run) or not at all")
        return self._cx

    # -- state -----------------------------------------------------------------------------
    def time(self) -> float:
        return float(self._rx.getTimestamp())

    def tcp_pose(self) -> np.ndarray:
        return np.array(self._rx.getActualTCPPose(), dtype=float)

    def tcp_speed(self) -> np.ndarray:
        return np.array(self._rx.getActualTCPSpeed(), dtype=float)

    def joint_positions(self) -> np.ndarray:
        return np.array(self._rx.getActualQ(), dtype=float)

    def joint_velocities(self) -> np.ndarray:
        return np.array(self._rx.getActualQd(), dtype=float)

    def safety_mode(self) -> int:
        return int(self._rx.getSafetyMode())

    def robot_mode(self) -> int:
        return int(self._rx.getRobotMode())

    def safety_status(self) -> SafetyStatus:
        if self._rx.isEmergencyStopped():
            return SafetyStatus.EMERGENCY_STOP
        if self._rx.isProtectiveStopped():
            return SafetyStatus.PROTECTIVE_STOP
        return _STATUS.get(self.safety_mode(), SafetyStatus.FAULT)

    def check_ready(self) -> None:
        """Refuse to start unless the arm is powered, running and in NORMAL safety mode."""
        mode, safety = self.robot_mode(), self.safety_mode()
        if mode != ROBOT_MODE_RUNNING:
            raise DsbenchError(f"the arm at {self.host} is not running (robot mode {mode}, need 7 RUNNING): power it "
                               "on and release the brakes on the teach pendant")
        if safety != 1:
            raise DsbenchError(f"the arm at {self.host} is in safety mode {safety} "
                               f"{SAFETY_MODES.get(safety, 'UNKNOWN')}, not NORMAL: clear it on the teach pendant")
        if not self.read_only and not self._cx.isProgramRunning():
            raise DsbenchError(f"the ur_rtde control script is not running on {self.host}: is the arm in remote "
                               "control mode?")

    # -- commands --------------------------------------------------------------------------
    def speed_l(self, xd, acceleration: float = 0.5) -> None:
        xd = np.asarray(xd, dtype=float).reshape(6)
        if not np.all(np.isfinite(xd)) or not (acceleration > 0 and math.isfinite(acceleration)):
            raise ValueError(f"speed_l needs a finite twist and a positive acceleration, got {xd}, {acceleration}")
        cx = self._need_control("speed_l")
        self._servo = False
        if not cx.speedL(xd.tolist(), float(acceleration), 0.0):
            raise RTDEError(f"speedL refused by the controller at {self.host}{self._why_refused()}")

    def servo_l(self, pose, *, lookahead_time: float = 0.1) -> None:
        pose = np.asarray(pose, dtype=float).reshape(6)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"servo_l needs a finite pose, got {pose}")
        cx = self._need_control("servo_l")
        self._servo = True
        lookahead = min(max(float(lookahead_time), 0.03), 0.2)  # the controller's accepted range
        if not cx.servoL(pose.tolist(), 0.0, 0.0, self.period, lookahead, SERVO_GAIN):
            raise RTDEError(f"servoL refused by the controller at {self.host}{self._why_refused()}")

    def _why_refused(self) -> str:
        """Why the controller refuses commands, when its state says so: the control script stops on a
        protective or emergency stop, and a refused speedL is often the first sign of one."""
        try:
            safety = self.safety_mode()
        except Exception:  # the state is gone too: the refusal is all there is to say
            return ""
        return "" if safety == 1 else f" (safety_mode {safety}: {SAFETY_MODES.get(safety, 'UNKNOWN')})"

    def _stop_on(self, cx, acceleration: float) -> None:
        if self._servo:
            cx.servoStop(float(acceleration))
        else:
            cx.speedStop(float(acceleration))

    def stop(self, acceleration: float = 2.0) -> None:
        if self._cx is not None:
            self._stop_on(self._cx, acceleration)

    def unlock_protective_stop(self) -> None:
        raise DsbenchError("a protective stop on the real arm is cleared by a person at the teach pendant, "
                           "after looking at what caused it")

    def _gripper(self, closed: bool) -> None:
        if self.gripper_output is None:
            raise DsbenchError("no gripper output configured: give gripper_output (the standard digital output "
                               "that closes the gripper)")
        if self._io is None:
            self._io = _import_io().RTDEIOInterface(self.host)
        self._io.setStandardDigitalOut(int(self.gripper_output), bool(closed))

    def gripper_open(self) -> None:
        self._gripper(False)

    def gripper_close(self) -> None:
        self._gripper(True)

    def wait_period(self) -> None:
        if self._cx is None:  # read-only: keep the rate with the host clock
            delay = self._next_tick - _time.perf_counter()
            if delay > 0:
                _time.sleep(delay)
            self._next_tick = max(self._next_tick + self.period, _time.perf_counter())
            self.check_state_fresh()
            return
        self._cx.kickWatchdog()
        self._cx.waitPeriod(self._t_start)
        self._t_start = self._cx.initPeriod()
        self.check_state_fresh()

    def check_state_fresh(self) -> None:
        """Raise RTDEError when the controller's timestamp has not advanced for ``state_timeout`` s (host clock)."""
        stamp, now = float(self._rx.getTimestamp()), self._clock()
        if stamp != self._last_stamp:
            self._last_stamp, self._stamp_seen = stamp, now
        elif now - self._stamp_seen > self.state_timeout:
            raise RTDEError(f"no new robot state from {self.host} for {(now - self._stamp_seen) * 1e3:.0f} ms "
                            f"(controller timestamp stuck at {stamp:.3f} s): the RTDE link is lost or delayed")

    # -- recording -------------------------------------------------------------------------
    def start_file_recording(self, path, variables=("timestamp", "actual_q", "actual_TCP_pose")) -> None:
        """ur_rtde's own 500 Hz recording (its C++ thread: no cost to the control loop)."""
        if not self._rx.startFileRecording(str(path), list(variables)):
            raise RTDEError(f"startFileRecording({path}) failed")

    def stop_file_recording(self) -> None:
        self._rx.stopFileRecording()

    def teach_mode(self, on: bool) -> None:
        cx = self._need_control("teach mode")
        ok = cx.teachMode() if on else cx.endTeachMode()
        if not ok:
            raise RTDEError(f"{'teachMode' if on else 'endTeachMode'} refused by the controller at {self.host}")
