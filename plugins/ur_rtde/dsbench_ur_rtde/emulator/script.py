"""The control-script side of ur_rtde's register protocol, executed natively (no URScript interpreter).

ur_rtde uploads ``def rtde_control(): ... end`` to port 30003. Its main loop, once per
controller cycle (``sync()``), reads the command from ``input_int_register_0`` (+ the offset the
client injected: 0, or 24 with upper-range registers) and:

* realtime commands (speedL 10, speedJ 9, servoJ 11, servoL 24, getSteptime 26, ...): processed
  every cycle the register holds them, then ``output_int_register_0 = 1`` (ready);
* ``0`` (ur_rtde's clear command, and what kickWatchdog writes): ``output_int_register_0 = 1``;
* any other command: processed once, then ``output_int_register_0 = 2`` (done) until the client
  clears the register; a command that blocks in URScript (speedStop's ``stopl(a)``) keeps the
  script busy until the arm is at rest, so the client's call returns only then;
* ``255`` (stopScript): the script ends, the runtime state becomes STOPPED.

:class:`ControlScript` does exactly that for the commands below, with the arguments from the
float registers at the indices the script reads them. A command it does not emulate stops the
program with an error event (a real controller would run it): the client's call returns False.
"""

from __future__ import annotations

import re

from dsbench_ur_rtde.emulator import controller as c

REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
EMULATED = {0, 10, 15, 16, 18, 19, 24, 26, 31, 33, 34, 35, 255}

_OFFSET = re.compile(r"global reg_offset_int = # int register offset\n(\d+)")


def parse_control_script(text: str) -> int | None:
    """The int register offset ur_rtde injected when ``text`` is its control script, else None."""
    if "def rtde_control():" not in text or "def rtde_cmd():" not in text:
        return None
    m = _OFFSET.search(text)
    return int(m.group(1)) if m else 0


class ControlScript:
    def __init__(self, ctrl, offset: int):
        self.ctrl = ctrl
        self.off = offset
        self.executing = False
        self.busy = None  # callable() -> True when the blocking command is done
        # reset_async_progress() then signal_ready(), as the script's main loop starts
        self.out_int(2, 65536)
        self.out_int(0, 1)

    def out_int(self, i: int, v: int) -> None:
        self.ctrl.out_int[i + self.off] = int(v)

    def out_double(self, i: int, v: float) -> None:
        self.ctrl.out_double[i + self.off] = float(v)

    def reg(self, i: int) -> float:
        return self.ctrl.in_double(i + self.off)

    def step(self) -> None:
        """One sync() of the script's main loop."""
        if self.busy is not None:
            if not self.busy():
                return
            self.busy = None
            self.out_int(0, 2)  # signal_done_with_cmd
            return
        cmd = self.ctrl.in_int(self.off)
        if cmd in REALTIME:
            self.process(cmd)
            if self.ctrl.runtime_state == c.PLAYING:
                self.out_int(0, 1)
        elif cmd == 0:
            self.executing = False
            self.out_int(0, 1)
        elif not self.executing:
            self.executing = True
            self.process(cmd)

    def _done(self) -> None:
        self.out_int(0, 2)

    def process(self, cmd: int) -> None:
        ctrl = self.ctrl
        if cmd == 10:  # speedL: xd in 0-5, acceleration 6, time 7
            ctrl.speedl([self.reg(i) for i in range(6)], self.reg(6))
        elif cmd == 24:  # servoL: pose 0-5, speed 6, acceleration 7, time 8, lookahead 9, gain 10
            ctrl.servol([self.reg(i) for i in range(6)], self.reg(9))
        elif cmd == 26:  # getStepTime
            self.out_double(0, ctrl.period)
        elif cmd in (15, 16, 33, 34):  # speedStop / servoStop / stopL / stopJ: deceleration in 0
            ctrl.stop_motion(self.reg(0))
            if cmd in (33, 34) and ctrl.in_int(1 + self.off) == 1:  # async stop
                self._done()
            else:
                self.busy = lambda: not ctrl.moving()
        elif cmd == 18:
            ctrl.teach = True
            ctrl.mode = "idle"
            ctrl.event("teach_mode", "on")
            self._done()
        elif cmd == 19:
            ctrl.teach = False
            ctrl.twist[:] = 0.0
            ctrl.event("teach_mode", "off")
            self._done()
        elif cmd == 31:  # triggerProtectiveStop
            ctrl.protective_stop("protective_stop() from the control script")
        elif cmd == 35:  # setWatchdog: min frequency in 0; rtde_set_watchdog(register, f, "stop")
            ctrl.set_watchdog(f"input_int_register_{self.off}", self.reg(0), "stop")
            self._done()
        elif cmd == 255:
            ctrl.event("stop_script", "Received stop script!")
            ctrl.end_program("stopScript")
        else:
            name = c.COMMANDS.get(cmd, f"command {cmd}")
            ctrl.event("not_emulated", f"ur_rtde command {cmd} ({name}) is not emulated: the program stops")
            ctrl.end_program(f"{name} not emulated")

