"""A TCP forwarder on 127.0.0.1 that the test can take down (dropping every connection) and bring back up."""

from __future__ import annotations

import contextlib
import socket
import threading


class TcpProxy:
    def __init__(self, target: tuple[str, int], name: str = "tcp-proxy") -> None:
        self.target = target
        self._srv = socket.create_server(("127.0.0.1", 0))
        self.port = self._srv.getsockname()[1]
        self._up = threading.Event()
        self._closed = False
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True, name=name).start()

    def up(self) -> None:
        self._up.set()

    def down(self) -> None:
        """Refuse new connections and cut the established ones, like a network failure would."""
        self._up.clear()
        with self._lock:
            socks, self._socks = self._socks, []
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def close(self) -> None:
        self._closed = True
        self.down()
        self._srv.close()

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._srv.accept()
            except OSError:
                return
            if not self._up.is_set():
                client.close()
                continue
            try:
                server = socket.create_connection(self.target, timeout=5)
                server.settimeout(None)  # the timeout is for connecting; an idle link stays up
            except OSError:
                client.close()
                continue
            with self._lock:
                self._socks += [client, server]
            self._forward(client, server)

    def _forward(self, client: socket.socket, server: socket.socket) -> None:
        """Both directions as they are (a subclass may watch the client's bytes)."""
        for a, b in ((client, server), (server, client)):
            threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            TcpProxy.close_pair(src, dst)

    @staticmethod
    def close_pair(*socks: socket.socket) -> None:
        """One side ended: end both, so the other side's reader ends too."""
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
