"""The dashboard server (port 29999): one text command per line, one reply line each (PolyScope 5 wording)."""

from __future__ import annotations

import socket

from dsbench_ur_rtde.emulator import controller as c
from dsbench_ur_rtde.emulator.tcp import TCPService

GREETING = "Connected: Universal Robots Dashboard Server"
UNLOCK_DELAY = 5.0  # s after a protective stop before it may be unlocked (the controller's rule)
SERIAL = "20235500001"


def reply(ctrl, line: str) -> str | None:
    """The reply to one command; None closes the connection after replying 'Disconnected'."""
    cmd = line.strip()
    low = cmd.lower()
    with ctrl.lock:
        ctrl.event("dashboard", cmd)
        if cmd == "PolyscopeVersion":
            return "URSoftware {}.{}.{}.{} (Nov 03 2021)".format(*ctrl.version)
        if low == "get serial number":
            return SERIAL
        if low == "get robot model":
            return "UR5"
        if low == "is in remote control":
            return "true" if getattr(ctrl, "remote_control", True) else "false"
        if low == "robotmode":
            return f"Robotmode: {c.ROBOT_MODE_NAMES.get(ctrl.robot_mode, 'UNKNOWN')}"
        if low == "safetymode":
            return f"Safetymode: {c.SAFETY_MODE_NAMES.get(ctrl.safety_mode, 'UNKNOWN')}"
        if low == "safetystatus":
            return f"Safetystatus: {c.SAFETY_MODE_NAMES.get(ctrl.safety_mode, 'UNKNOWN')}"
        if low == "programstate":
            return ("PLAYING rtde_control" if ctrl.runtime_state == c.PLAYING else "STOPPED rtde_control")
        if low == "running":
            return f"Program running: {'true' if ctrl.runtime_state == c.PLAYING else 'false'}"
        if low == "get loaded program":
            return "No program loaded"
        if low == "power on":
            if ctrl.safety_mode == c.ROBOT_EMERGENCY_STOP:
                return "Failed to execute: power on (emergency stop)"
            if ctrl.robot_mode == c.POWER_OFF:
                ctrl.robot_mode = c.IDLE
            return "Powering on"
        if low == "power off":
            ctrl.end_program("power off")
            ctrl.robot_mode = c.POWER_OFF
            return "Powering off"
        if low == "brake release":
            if ctrl.robot_mode == c.IDLE and ctrl.safety_mode == c.NORMAL:
                ctrl.robot_mode = c.RUNNING
            return "Brake releasing"
        if low == "stop":
            if ctrl.runtime_state != c.PLAYING:
                return "Failed to execute: stop"
            ctrl.end_program("dashboard stop")
            return "Stopped"
        if low == "play":
            return "Failed to execute: play"  # no .urp program is loaded on the emulator
        if low == "pause":
            return "Failed to execute: pause"
        if low == "unlock protective stop":
            if ctrl.safety_mode != c.PROTECTIVE_STOP:
                return "Protective stop releasing"
            since = [t for t, name, _ in ctrl.events if name == "protective_stop"]
            if since and ctrl.timestamp - since[-1] < UNLOCK_DELAY:
                return ("Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective "
                        "stop before unlocking")
            ctrl.unlock_protective_stop()
            return "Protective stop releasing"
        if low == "close popup":
            ctrl.popups = 0
            return "closing popup"
        if low == "close safety popup":
            return "closing safety popup"
        if low == "quit":
            return None
        return f"could not understand: '{cmd}'"


class DashboardServer(TCPService):
    def __init__(self, ctrl, host: str, port: int = 29999):
        super().__init__(ctrl, host, port, "dashboard")

    def serve(self, sock: socket.socket) -> None:
        f = sock.makefile("rwb", buffering=0)
        f.write((GREETING + "\n").encode())
        for raw in f:
            answer = reply(self.ctrl, raw.decode("utf-8", "replace"))
            f.write(((answer if answer is not None else "Disconnected") + "\n").encode())
            if answer is None:
                break
