"""A UR e-series controller emulator backed by the PyBullet UR5e, for the real ur_rtde client.

``Emulator(host)`` serves on ``host`` what ur_rtde 1.6.5 connects to: RTDE (30004), the script
interfaces (30001-30003) and the dashboard server (29999), in front of one
:class:`~dsbench_ur_rtde.emulator.controller.Controller`. ur_rtde hard-codes those ports, so
several emulators run side by side on different loopback addresses (127.x.y.z), which is how the
tests isolate themselves; ``ports`` overrides them for other clients.

Modules: ``protocol`` (RTDE wire format and variable table), ``rtde_server``, ``script_server``
(program upload), ``script`` (ur_rtde's control-script register protocol), ``dashboard``,
``controller`` (the simulated controller and its record).
"""

from __future__ import annotations

import random

from dsbench_ur_rtde.emulator.controller import Controller
from dsbench_ur_rtde.emulator.dashboard import DashboardServer
from dsbench_ur_rtde.emulator.rtde_server import RTDEServer
from dsbench_ur_rtde.emulator.script_server import ScriptServer

STANDARD_PORTS = {"rtde": 30004, "dashboard": 29999, "primary": 30001, "secondary": 30002, "realtime": 30003}


class Emulator:
    def __init__(self, host: str = "127.0.0.1", *, ports: dict | None = None, controller: Controller | None = None,
                 **controller_args):
        self.host = host
        self.ports = {**STANDARD_PORTS, **(ports or {})}
        self.ctrl = controller or Controller(**controller_args)
        self.servers = []
        try:
            self.rtde = RTDEServer(self.ctrl, host, self.ports["rtde"])
            self.servers.append(self.rtde)
            self.dashboard = DashboardServer(self.ctrl, host, self.ports["dashboard"])
            self.servers.append(self.dashboard)
            self.scripts = [ScriptServer(self.ctrl, host, self.ports[k]) for k in ("primary", "secondary", "realtime")]
            self.servers += self.scripts
        except OSError:
            self.close(stop_controller=controller is None)
            raise
        self.ctrl.start()

    def close(self, stop_controller: bool = True) -> None:
        for s in self.servers:
            s.close()
        self.servers = []
        if stop_controller:
            self.ctrl.stop()

    def __enter__(self) -> "Emulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def free_loopback_host(tries: int = 20) -> str:
    """A 127.x.y.z address on which the standard ports are free (ur_rtde cannot be given other ports)."""
    import socket

    for _ in range(tries):
        host = f"127.{random.randint(1, 254)}.{random.randint(0, 254)}.{random.randint(2, 254)}"
        socks = []
        try:
            for port in STANDARD_PORTS.values():
                s = socket.socket()
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                socks.append(s)
                s.bind((host, port))
            return host
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError("no loopback address with the UR ports 29999, 30001-30004 free")


__all__ = ["Emulator", "Controller", "free_loopback_host", "STANDARD_PORTS"]
