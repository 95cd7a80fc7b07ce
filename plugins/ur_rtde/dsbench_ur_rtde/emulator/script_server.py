"""The script interfaces (primary 30001, secondary 30002, realtime 30003): URScript programs in.

A program is complete when a line ``end`` closes a ``def NAME():`` / ``sec NAME():`` header at
column 0; it is handed to :meth:`Controller.load_script` (ur_rtde's control script runs, anything
else is recorded and not run). The robot-state streams these ports send on a real controller
are not emulated (ur_rtde never reads them).
"""

from __future__ import annotations

import socket

from dsbench_ur_rtde.emulator.tcp import TCPService

PORTS = (30001, 30002, 30003)


def complete_programs(buffer: str) -> tuple[list[str], str]:
    """Split the programs out of ``buffer``: (complete programs, the rest)."""
    programs, start, lines = [], 0, buffer.splitlines(keepends=True)
    pos, header = 0, None
    for line in lines:
        if header is None and (line.startswith("def ") or line.startswith("sec ")):
            header = pos
        pos += len(line)
        if header is not None and line.rstrip("\r\n") == "end" and line.endswith("\n"):
            programs.append(buffer[header:pos])
            header, start = None, pos
    return programs, buffer[start:] if header is None else buffer[header:]


class ScriptServer(TCPService):
    def __init__(self, ctrl, host: str, port: int):
        super().__init__(ctrl, host, port, f"script-{port}")
        self.received: list[str] = []

    def serve(self, sock: socket.socket) -> None:
        buffer = ""
        while True:
            data = sock.recv(65536)
            if not data:
                break
            buffer += data.decode("utf-8", "replace")
            programs, buffer = complete_programs(buffer)
            for text in programs:
                self.received.append(text)
                self.ctrl.load_script(text, f"port {self.port}")
            if buffer.strip() and not buffer.lstrip().startswith(("def ", "sec ")):
                self.received.append(buffer)  # a bare script line: recorded, not run
                self.ctrl.event("script_not_interpreted", f"port {self.port}: {buffer.strip()[:60]!r}")
                buffer = ""
