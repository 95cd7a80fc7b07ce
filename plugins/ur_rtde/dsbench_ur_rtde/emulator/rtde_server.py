"""The RTDE server (port 30004): negotiation, recipes, start/pause, data packages both ways, text messages.

One :class:`RTDEConnection` per client, read by the controller's own thread at the start of every
cycle (:meth:`RTDEConnection.poll`: requests answered in order, data packages become that cycle's
inputs); its data packages are sent from the controller's cycle (:meth:`RTDEConnection.publish`), every
``500 / frequency`` cycles per output recipe, through a non-blocking send buffer: a client that
stops reading loses packages (counted) instead of stalling the controller.
"""

from __future__ import annotations

import socket
import struct
import threading
from collections import deque

from dsbench_ur_rtde.emulator import protocol as p
from dsbench_ur_rtde.emulator.tcp import listen

MAX_BUFFER = 256 * 1024


def _getter(name: str, typ: str):
    """snapshot -> the value of one output field."""
    if name.startswith("output_int_register_"):
        i = int(name.rsplit("_", 1)[1])
        return lambda s: s["out_int"][i]
    if name.startswith("output_double_register_"):
        i = int(name.rsplit("_", 1)[1])
        return lambda s: s["out_double"][i]
    if name.startswith("input_"):
        default = 0.0 if typ == "DOUBLE" else 0
        return lambda s: s["inputs"].get(name, default)
    n = p.VECTOR.get(typ)
    default = [0.0 if typ.endswith("D") else 0] * n if n else (0.0 if typ == "DOUBLE" else False if typ == "BOOL" else 0)
    return lambda s: s.get(name, default)


class OutputRecipe:
    def __init__(self, rid: int, names: list[str], types: list[str], frequency: float, period: float):
        self.id = rid
        self.names = names
        self.types = types
        self.struct = p.recipe_struct(types)
        self.divisor = max(1, int(round(1.0 / (frequency * period))))
        self.getters = [(_getter(n, t), t in p.VECTOR) for n, t in zip(names, types)]

    def pack(self, snap: dict) -> bytes:
        args = []
        for get, vector in self.getters:
            v = get(snap)
            if vector:
                args.extend(v)
            else:
                args.append(v)
        return p.message(p.DATA_PACKAGE, bytes([self.id]) + self.struct.pack(*args))


class InputRecipe:
    def __init__(self, rid: int, names: list[str], types: list[str]):
        self.id = rid
        self.names = names
        self.types = types
        self.struct = p.recipe_struct(types)


class RTDEConnection:
    def __init__(self, server: "RTDEServer", sock: socket.socket, conn_id: int):
        self.server = server
        self.ctrl = server.ctrl
        self.sock = sock
        self.id = conn_id
        self.protocol = 1
        self.outputs: list[OutputRecipe] = []
        self.inputs: dict[int, InputRecipe] = {}
        self.next_output_id = 1  # output and input recipes are numbered apart, each from 1
        self.next_input_id = 1
        self.started = False
        self.closed = False
        self.out = bytearray()
        self.out_lock = threading.Lock()
        self.dropped = 0
        self.sent = 0
        self.drop_until = None
        self.hold_until = None
        self.held: deque = deque()
        self.inbuf = bytearray()  # bytes received, not yet handled

    # -- writing --------------------------------------------------------------------------
    def _write(self, data: bytes, *, droppable: bool = False) -> None:
        with self.out_lock:
            if self.closed:
                return
            if droppable and len(self.out) > MAX_BUFFER:
                self.dropped += 1
                return
            self.out += data
            try:
                while self.out:
                    n = self.sock.send(self.out, socket.MSG_DONTWAIT)
                    del self.out[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self.closed = True

    def publish(self, snap: dict) -> None:
        """After a controller cycle: the data packages due now (and the faults on this stream)."""
        if not self.started or self.closed:
            return
        now = snap["timestamp"]
        if self.drop_until is not None:
            if now < self.drop_until:
                return
            self.drop_until = None
        cycle = self.ctrl.cycle
        packages = [r.pack(snap) for r in self.outputs if cycle % r.divisor == 0]
        if self.hold_until is not None:
            self.held.extend(packages)
            if now < self.hold_until:
                return
            self.hold_until = None
            packages = list(self.held)
            self.held.clear()
        for data in packages:
            self._write(data, droppable=True)
            self.sent += 1

    def fault(self, kind: str, seconds: float) -> None:
        now = self.ctrl.timestamp
        if kind == "close_rtde":
            self.close()
        elif kind == "drop_rtde":
            self.drop_until = now + seconds
        elif kind == "delay_rtde":
            self.hold_until = now + seconds

    def text(self, text: str, level: int = p.INFO) -> None:
        self._write(p.text_message(text, level=level))

    def close(self) -> None:
        with self.out_lock:
            self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()

    # -- reading --------------------------------------------------------------------------
    def poll(self) -> None:
        """Handle every complete message the client has sent so far; called by the controller at the
        start of each cycle, as a real controller samples its RTDE inputs once a cycle. Never blocks.

        The controller's own thread reads, not a thread per connection: on a 2-core machine that also
        runs ur_rtde's spinning waitPeriod, a reader thread lost the controller's lock to it cycle after
        cycle while it caught up (a released lock is not handed to its waiter), and without the lock was
        still now and then not run for 50 ms while the controller kept its 500 Hz; the client's packages
        (~1 kB) waited in the socket and the input watchdog expired on a client that had kept it fed."""
        if self.closed:  # closed by a fault or a failed write: drop it from the controller's cycle
            self.server.closed(self)
            return
        alive = True
        try:
            while True:
                try:
                    chunk = self.sock.recv(65536, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # reset by the client
                    alive = False
                    break
                if not chunk:
                    alive = False
                    break
                self.inbuf += chunk
            while len(self.inbuf) >= p.HEADER.size:
                size, kind = p.HEADER.unpack_from(self.inbuf)
                if size < p.HEADER.size:
                    raise ValueError(f"message size {size} < {p.HEADER.size}")
                if len(self.inbuf) < size:
                    break
                payload = bytes(self.inbuf[p.HEADER.size:size])
                del self.inbuf[:size]
                self.handle(kind, payload)
        except Exception as exc:  # a malformed stream ends this connection, never the controller's loop
            self.ctrl.event("rtde_read_error", f"connection {self.id}: {exc!r}")
            alive = False
        if not alive:
            self.server.closed(self)

    def handle(self, kind: int, payload: bytes) -> None:
        ctrl = self.ctrl
        self.server.log.append((ctrl.timestamp, self.id, p.MESSAGE_NAMES.get(kind, str(kind))))
        if kind == p.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            ok = version in (1, 2)
            if ok:
                self.protocol = version
            self._write(p.message(kind, bytes([1 if ok else 0])))
        elif kind == p.GET_URCONTROL_VERSION:
            self._write(p.message(kind, struct.pack(">IIII", *ctrl.version)))
        elif kind == p.SETUP_OUTPUTS:
            if self.protocol >= 2:
                (frequency,) = struct.unpack(">d", payload[:8])
                names = p.names_of(payload[8:])
            else:
                frequency, names = 125.0, p.names_of(payload)
            types = [p.OUTPUTS.get(n, "NOT_FOUND") for n in names]
            ok = names and "NOT_FOUND" not in types and 0 < frequency <= 1.0 / ctrl.period + 1e-9
            rid = 0
            if ok and not self.started:
                rid = self.next_output_id
                self.next_output_id += 1
                self.outputs.append(OutputRecipe(rid, names, types, frequency, ctrl.period))
            self._write(p.message(kind, bytes([rid]) + ",".join(types).encode()))
        elif kind == p.SETUP_INPUTS:
            names = p.names_of(payload)
            taken = self.server.inputs_in_use(self)
            types = ["IN_USE" if n in taken else p.INPUTS.get(n, "NOT_FOUND") for n in names]
            rid = 0
            if names and all(t in p.FORMATS for t in types):
                rid = self.next_input_id
                self.next_input_id += 1
                self.inputs[rid] = InputRecipe(rid, names, types)
            self._write(p.message(kind, bytes([rid]) + ",".join(types).encode()))
        elif kind == p.START:
            ok = bool(self.outputs) or bool(self.inputs)
            self._write(p.message(kind, bytes([1 if ok else 0])))
            self.started = ok
        elif kind == p.PAUSE:
            self.started = False
            self._write(p.message(kind, bytes([1])))
        elif kind == p.DATA_PACKAGE:
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None or len(payload) - 1 != recipe.struct.size:
                self.text(f"data package for unknown recipe {payload[:1].hex()} or of the wrong size", p.ERROR)
                ctrl.event("bad_package", f"connection {self.id}: recipe {payload[:1].hex()}, {len(payload)} bytes")
                return
            values = p.flatten(recipe.types, recipe.struct.unpack(payload[1:]))
            ctrl.receive(self.id, recipe.id, dict(zip(recipe.names, values)))
        elif kind == p.TEXT_MESSAGE:
            ctrl.event("client_text", payload.decode("utf-8", "replace"))
        else:
            self.text(f"unknown RTDE message type {kind}", p.ERROR)


class RTDEServer:
    def __init__(self, ctrl, host: str, port: int = 30004):
        self.ctrl = ctrl
        self.sock = listen(host, port)
        self.port = self.sock.getsockname()[1]
        self.connections: list[RTDEConnection] = []
        self.log: list[tuple[float, int, str]] = []  # (controller time, connection, request) of every non-data message
        self.lock = threading.Lock()
        self.count = 0
        threading.Thread(target=self._accept, name="rtde-accept", daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self.sock.accept()
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self.lock:
                self.count += 1
                conn = RTDEConnection(self, sock, self.count)
                self.connections.append(conn)
            with self.ctrl.lock:
                self.ctrl.publishers.append(conn.publish)
            self.ctrl.event("rtde_connected", f"connection {conn.id}")  # from now on the controller polls it

    def inputs_in_use(self, conn: RTDEConnection) -> set[str]:
        with self.lock:
            return {n for other in self.connections if other is not conn for r in other.inputs.values()
                    for n in r.names}

    def closed(self, conn: RTDEConnection) -> None:
        with self.ctrl.lock:
            if conn.publish in self.ctrl.publishers:
                self.ctrl.publishers.remove(conn.publish)
        with self.lock:
            if conn not in self.connections:
                return
            self.connections.remove(conn)
        conn.close()
        self.ctrl.event("rtde_disconnected", f"connection {conn.id}")

    def close(self) -> None:
        self.sock.close()
        for conn in list(self.connections):
            conn.close()
