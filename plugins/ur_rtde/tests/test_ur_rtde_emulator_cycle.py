"""The emulated controller reads its RTDE clients in its own cycle (no real-time, no ur_rtde client).

The controller is stepped by hand (``step()``, its thread never started), and a raw socket speaks
the RTDE protocol to it: whatever the client has sent before a cycle is that cycle's input, and the
input watchdog counts controller cycles without the register, nothing else. With a reader thread
per connection the packages were applied whenever that thread got the controller's lock; on a
loaded 2-core machine it did not for 50 ms while the controller kept its clock, and the watchdog
expired on a client that had kept it fed (the real client's tests in test_ur_rtde_emulator.py
failed three tries in a row). Holding the lock in the tests stands for that controller thread.
"""

from __future__ import annotations

import socket
import struct
import time

import pytest

from dsbench_ur_rtde.emulator import protocol as p
from dsbench_ur_rtde.emulator.controller import Controller
from dsbench_ur_rtde.emulator.rtde_server import RTDEServer


class Client:
    """An RTDE client on a raw socket; every request is answered by the next controller cycle."""

    def __init__(self, ctrl, server):
        self.ctrl = ctrl
        self.sock = socket.create_connection((server.sock.getsockname()[0], server.port), timeout=5)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as ur_rtde: no Nagle delay
        deadline = time.monotonic() + 5
        while not ctrl.rtde_connections():  # the accept thread registers the connection
            assert time.monotonic() < deadline, "the server never accepted the client"
            time.sleep(0.001)
        self.buf = b""

    def send(self, kind: int, payload: bytes = b"") -> None:
        self.sock.sendall(p.message(kind, payload))

    def reply(self, kind: int) -> bytes:
        """Step the controller once, then the reply of type ``kind`` (data packages skipped)."""
        self.ctrl.step()
        while True:
            while len(self.buf) < 3 or len(self.buf) < p.HEADER.unpack_from(self.buf)[0]:
                self.buf += self.sock.recv(65536)
            size, got = p.HEADER.unpack_from(self.buf)
            payload, self.buf = self.buf[3:size], self.buf[size:]
            if got == kind:
                return payload

    def setup_inputs(self, names: list[str]) -> int:
        self.send(p.SETUP_INPUTS, ",".join(names).encode())
        return self.reply(p.SETUP_INPUTS)[0]

    def data(self, recipe: int, fmt: str, *values) -> None:
        self.send(p.DATA_PACKAGE, bytes([recipe]) + struct.pack(">" + fmt, *values))


@pytest.fixture
def stepped():
    ctrl = Controller(realtime=False)  # not started: each test steps it
    server = RTDEServer(ctrl, "127.0.0.1", 0)  # any free port: this client is not ur_rtde
    client = Client(ctrl, server)
    client.send(p.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    assert client.reply(p.REQUEST_PROTOCOL_VERSION) == b"\x01"
    yield ctrl, client
    client.sock.close()
    server.close()
    ctrl.stop()


def test_a_package_sent_before_a_cycle_is_that_cycles_input(stepped):
    ctrl, client = stepped
    recipe = client.setup_inputs(["input_int_register_0", "input_double_register_0"])
    client.send(p.START)
    assert client.reply(p.START) == b"\x01"
    with ctrl.lock:  # as the controller thread does while it catches up: no other thread gets the lock
        for k in range(1, 50):
            client.data(recipe, "id", k, 0.5 * k)
            time.sleep(0.0005)  # on the wire before the cycle: loopback delivers it within microseconds
            before = ctrl.timestamp
            ctrl.step()
            assert ctrl.in_int(0) == k and ctrl.in_double(0) == 0.5 * k
            assert ctrl.received[-1].t == before and len(ctrl.received) == k  # stamped with the cycle that read it


def test_the_watchdog_counts_cycles_without_the_register_only(stepped):
    ctrl, client = stepped
    recipe = client.setup_inputs(["input_int_register_0"])
    client.send(p.START)
    client.reply(p.START)
    ctrl.set_watchdog("input_int_register_0", 20.0)  # 50 ms: 25 cycles
    with ctrl.lock:
        for _ in range(200):  # fed every 10th cycle (20 ms): never expires, however slowly the cycles come
            for _ in range(10):
                ctrl.step()
            client.data(recipe, "i", 0)
            time.sleep(0.0005)
    assert not [e for e in ctrl.events if e[1] == "watchdog_expired"]
    for _ in range(30):  # then nothing: expired after 25 cycles of controller time
        ctrl.step()
    (t, _, detail), = [e for e in ctrl.events if e[1] == "watchdog_expired"]
    assert "0.05" in detail and ctrl.runtime_state == 1  # the program stopped


def test_a_malformed_stream_ends_that_connection_not_the_controller(stepped):
    ctrl, client = stepped
    client.sock.sendall(struct.pack(">HB", 1, ord("U")))  # a message shorter than its own header
    time.sleep(0.001)
    ctrl.step()
    assert [e[1] for e in ctrl.events if e[1].startswith("rtde_")][-2:] == ["rtde_read_error", "rtde_disconnected"]
    assert not ctrl.rtde_connections()
    t = ctrl.timestamp
    ctrl.step()
    assert ctrl.timestamp > t  # the controller goes on
