"""A misbehaving HTTP server for the SDK's fault tests: a real socket on 127.0.0.1 (a free port) whose every
connection is answered by a scripted function, so a test can send any bytes at any pace (a truncated body,
a trickle, a stall, a reset). It runs in threads, is bounded in time (each connection is closed when the
server stops, the server stops when the ``with`` block ends) and needs nothing but the standard library."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any


class Conn:
    """One accepted connection: ``read_request()`` reads a request (head and Content-Length body), ``send``
    writes bytes; every operation gives up when the server stops."""

    def __init__(self, sock: socket.socket, stop: threading.Event) -> None:
        self.sock, self.stop = sock, stop
        self._buf = b""
        sock.settimeout(0.05)

    def read_request(self) -> bytes | None:
        """The next request's head (body read and dropped); None when the client closed or the server stops."""
        while b"\r\n\r\n" not in self._buf:
            if not self._recv():
                return None
        head, _, self._buf = self._buf.partition(b"\r\n\r\n")
        length = 0
        for line in head.split(b"\r\n")[1:]:
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value)
        while len(self._buf) < length:
            if not self._recv():
                return None
        self._buf = self._buf[length:]
        return head

    def _recv(self) -> bool:
        while not self.stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return False
            if not data:
                return False
            self._buf += data
            return True
        return False

    def send(self, data: bytes) -> bool:
        try:
            self.sock.sendall(data)
            return True
        except OSError:
            return False

    def sleep(self, seconds: float) -> bool:
        """Wait (False at once when the server stops)."""
        return not self.stop.wait(seconds)

    def reset(self) -> None:
        """Close with RST instead of FIN."""
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.sock.close()


def response(status: int, body: bytes | str | Any = b"", headers: dict[str, str] | None = None, *,
             reason: str = "X", length: int | None = None) -> bytes:
    """The bytes of an HTTP/1.1 answer; ``body`` not bytes/str is sent as JSON; ``length`` overrides the
    Content-Length (a lie)."""
    if not isinstance(body, (bytes, str)):
        body = json.dumps(body)
        headers = {"Content-Type": "application/json", **(headers or {})}
    data = body.encode() if isinstance(body, str) else body
    head = [f"HTTP/1.1 {status} {reason}", f"Content-Length: {len(data) if length is None else length}"]
    head += [f"{k}: {v}" for k, v in (headers or {}).items()]
    return ("\r\n".join(head) + "\r\n\r\n").encode() + data


def error_body(code: str, message: str = "it failed") -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "request_id": "rid-" + code}}


Handler = Callable[[Conn], None]


class RawServer:
    def __init__(self, handler: Handler) -> None:
        self.handler = handler
        self.stop = threading.Event()
        self.listener = socket.socket()
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(256)
        self.listener.settimeout(0.05)
        self.url = f"http://127.0.0.1:{self.listener.getsockname()[1]}"
        self.connections = 0
        self.requests: list[bytes] = []
        self._socks: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._accepter = threading.Thread(target=self._accept, daemon=True)

    def _accept(self) -> None:
        while not self.stop.is_set():
            try:
                sock, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self.connections += 1
                self._socks.append(sock)
            t = threading.Thread(target=self._serve, args=(sock,), daemon=True)
            self._threads.append(t)
            t.start()

    def _serve(self, sock: socket.socket) -> None:
        try:
            self.handler(Conn(sock, self.stop))
        except OSError:
            pass
        finally:
            try:
                sock.close()
            except OSError:
                pass

    def start(self) -> RawServer:
        self._accepter.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.listener.close()
        self._accepter.join(2)
        for t in self._threads:
            t.join(2)
        for s in self._socks:
            try:
                s.close()
            except OSError:
                pass


@contextmanager
def raw_server(handler: Handler) -> Iterator[RawServer]:
    server = RawServer(handler).start()
    try:
        yield server
    finally:
        server.close()


def answer_each(reply: bytes | Callable[[Conn, bytes], None], server_ref: list | None = None) -> Handler:
    """A handler answering every request on the connection with ``reply`` (bytes, or a function of the
    connection and the request head), keeping the connection open for the next one."""

    def handle(conn: Conn) -> None:
        while (head := conn.read_request()) is not None:
            if server_ref is not None:
                server_ref.append(head)
            if callable(reply):
                reply(conn, head)
            elif not conn.send(reply):
                return
    return handle


def elapsed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """(seconds, the exception raised or the value returned) of ``fn()``."""
    t = time.monotonic()
    try:
        out = fn()
    except BaseException as exc:  # noqa: BLE001 - the tests look at what was raised
        out = exc
    return time.monotonic() - t, out
