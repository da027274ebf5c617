"""A real HTTP receiver for webhook tests: ``http.server`` on a free loopback port, in a thread.

It records every request it gets (method, path, headers, exact body bytes)
and answers from a script: a list of status codes used in order (then 200),
with an optional delay, a ``body`` for every answer and a ``Location`` (``location``,
a path on the receiver) for 3xx answers.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field
from email.message import Message
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass
class Received:
    method: str
    path: str
    headers: Message
    body: bytes
    at: float


@dataclass
class Receiver:
    answers: list[int] = field(default_factory=list)
    delay: float = 0.0
    body: bytes = b"ok"
    location: str = "/elsewhere"
    received: list[Received] = field(default_factory=list)
    server: ThreadingHTTPServer | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def port(self) -> int:
        assert self.server is not None
        return self.server.server_address[1]

    def url(self, path: str = "/hook") -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def start(self) -> Receiver:
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def _handle(self) -> None:
                body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
                with receiver.lock:
                    receiver.received.append(Received(self.command, self.path, self.headers, body, time.time()))
                    status = receiver.answers.pop(0) if receiver.answers else 200
                if receiver.delay:
                    time.sleep(receiver.delay)
                try:
                    self.send_response(status)
                    if 300 <= status < 400:
                        self.send_header("Location", receiver.url(receiver.location))
                    self.send_header("Content-Length", str(len(receiver.body)))
                    self.end_headers()
                    self.wfile.write(receiver.body)
                except OSError:  # the sender gave up on a slow answer
                    pass

            do_POST = do_GET = do_PUT = _handle

            def log_message(self, *args) -> None:  # keep test output clean
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()

    def posts(self, path: str = "/hook") -> list[Received]:
        with self.lock:
            return [r for r in self.received if r.method == "POST" and r.path == path]


class Listener:
    """A bare TCP socket listening on a free loopback port, that never accepts on its own.

    The kernel completes every connection made to it into the listen backlog,
    answered or not, so :meth:`connections` counts every try that reached it,
    even one that sent nothing or hung up at once: the evidence a refused
    webhook really went nowhere.
    """

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port: int = self.sock.getsockname()[1]

    def connections(self, wait: float = 0.2) -> int:
        """Accept (and close) whatever reached the socket, waiting ``wait`` seconds for the first."""
        count = 0
        self.sock.settimeout(wait)
        while True:
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                return count
            conn.close()
            count += 1
            self.sock.settimeout(0.05)

    def close(self) -> None:
        self.sock.close()
