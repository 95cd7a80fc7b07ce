"""A TCP service on the emulator's host: listen, accept each client on its own thread, close."""

from __future__ import annotations

import socket
import threading


def listen(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(8)
    return sock


class TCPService:
    """Serves ``serve(sock)`` for every client of ``host:port`` (0: any free port) until ``close``."""

    def __init__(self, ctrl, host: str, port: int, name: str):
        self.ctrl = ctrl
        self.sock = listen(host, port)
        self.port = self.sock.getsockname()[1]
        self.name = name
        self.clients: list[socket.socket] = []
        threading.Thread(target=self._accept, name=f"{name}-accept", daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self.sock.accept()
            except OSError:  # closed
                return
            self.accepted(sock)

    def accepted(self, sock: socket.socket) -> None:
        """A new client: served on its own thread (override to set the connection up first)."""
        self.clients.append(sock)
        threading.Thread(target=self._serve_and_close, args=(sock,), name=self.name, daemon=True).start()

    def _serve_and_close(self, sock: socket.socket) -> None:
        try:
            self.serve(sock)
        except OSError:  # the client went away
            pass
        finally:
            sock.close()

    def serve(self, sock: socket.socket) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        self.sock.close()
        for s in self.clients:
            try:
                s.close()
            except OSError:
                pass
