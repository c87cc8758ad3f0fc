"""A fault-injecting HTTP proxy on loopback, for an S3 service's tests: in front of moto's
server it answers a stated share of requests with 503 SlowDown, 500 InternalError, 403
AccessDenied or a reset connection, delays the others a few milliseconds, and forwards them;
on demand it goes down (every request reset) and heals. Seeded; it counts what it did."""

from __future__ import annotations

import http.client
import http.server
import random
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable
from urllib.parse import urlsplit

# headers of one hop, never forwarded (RFC 9110 §7.6.1); Expect is answered here
HOP_BY_HOP = {
    "connection",
    "keep-alive",
    "proxy-authenticate",
    "proxy-authorization",
    "proxy-connection",
    "te",
    "trailer",
    "transfer-encoding",
    "upgrade",
    "expect",
}
ERRORS = {
    "slowdown": (503, "SlowDown", "Please reduce your request rate."),
    "internal": (500, "InternalError", "We encountered an internal error. Please try again."),
    "denied": (403, "AccessDenied", "Access Denied"),
}


class FlakyProxy:
    """An HTTP proxy on 127.0.0.1 in front of ``upstream`` (``http://host:port``).

    Each request draws, from a ``random.Random(seed)``, one of: a 503 with S3's ``SlowDown``
    error body (share ``slowdown``), a 500 ``InternalError`` (``internal``), a 403
    ``AccessDenied`` (``denied``), a connection reset with no answer (``reset``: an RST), else
    a delay of up to ``delay_s`` and the request forwarded as it came (one upstream connection
    per request; bodies whole, with their length). ``counts`` holds how many of each it did
    ("forwarded" for the others, "refused" while down). A fault is the proxy's answer in
    place of the upstream's: a write that fails was not made."""

    def __init__(
        self,
        upstream: str,
        seed: int = 0,
        slowdown: float = 0.0,
        internal: float = 0.0,
        reset: float = 0.0,
        denied: float = 0.0,
        delay_s: float = 0.005,
    ) -> None:
        parts = urlsplit(upstream)
        self.upstream = (parts.hostname or "127.0.0.1", parts.port or 80)
        self.delay_s = delay_s
        self.counts: Counter[str] = Counter()
        self._random = random.Random(seed)
        self._lock = threading.Lock()
        self._down = False
        self._down_from: Callable[[str, str], bool] | None = None
        self.set_faults(slowdown, internal, reset, denied)
        self._server = _Server(("127.0.0.1", 0), _Handler)
        self._server.proxy = self  # type: ignore[attr-defined]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}"

    def set_faults(
        self, slowdown: float = 0.0, internal: float = 0.0, reset: float = 0.0, denied: float = 0.0
    ) -> None:
        """The shares of the requests answered with each fault from now on."""
        if slowdown + internal + reset + denied > 1:
            raise ValueError("the shares of the faults add up to more than 1")
        with self._lock:
            self.shares = (
                ("slowdown", slowdown),
                ("internal", internal),
                ("reset", reset),
                ("denied", denied),
            )

    def go_down(self, when: Callable[[str, str], bool] | None = None) -> None:
        """Reset every request from now on, or, with ``when``, from the first request for
        which ``when(method, path)`` holds (that one included) on."""
        with self._lock:
            self._down, self._down_from = when is None, when

    def heal(self) -> None:
        """Answer again (with the faults' shares, as before)."""
        with self._lock:
            self._down, self._down_from = False, None

    def close(self) -> None:
        """Stop listening, and end every connection still open (a client's keep-alive)."""
        self._server.shutdown()
        self._server.server_close()
        self._server.end_connections()
        self._thread.join(10)

    def draw(self, method: str, path: str) -> tuple[str, float]:
        """What to do with this request: a fault's name, "refused" (down) or "forwarded",
        and the delay before forwarding."""
        with self._lock:
            if self._down_from is not None and self._down_from(method, path):
                self._down, self._down_from = True, None
            if self._down:
                self.counts["refused"] += 1
                return "refused", 0.0
            r = self._random.random()
            for name, share in self.shares:
                if r < share:
                    self.counts[name] += 1
                    return name, 0.0
                r -= share
            self.counts["forwarded"] += 1
            return "forwarded", self._random.uniform(0, self.delay_s)

    def forward(self, method: str, path: str, headers: list[tuple[str, str]], body: bytes):
        """The upstream's answer to the request: (status, reason, headers, body)."""
        connection = http.client.HTTPConnection(*self.upstream, timeout=60)
        try:
            connection.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
            for name, value in headers:
                connection.putheader(name, value)
            if body or method in ("PUT", "POST"):
                connection.putheader("Content-Length", str(len(body)))
            connection.endheaders(body or None)
            response = connection.getresponse()
            data = response.read()
            return response.status, response.reason, response.getheaders(), data
        finally:
            connection.close()


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.open: set[socket.socket] = set()
        self.open_lock = threading.Lock()

    def process_request(self, request, client_address) -> None:
        with self.open_lock:
            self.open.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request) -> None:
        with self.open_lock:
            self.open.discard(request)
        super().shutdown_request(request)

    def end_connections(self) -> None:
        with self.open_lock:
            for request in self.open:
                try:
                    request.shutdown(socket.SHUT_RDWR)  # its handler sees the end and closes it
                except OSError:
                    pass

    def handle_error(self, request: object, client_address: object) -> None:
        pass  # a client that went away mid-answer (it retries): nothing to report


class _Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive, as S3 clients expect

    def do_GET(self) -> None:
        self._proxy()

    do_PUT = do_POST = do_DELETE = do_HEAD = do_GET

    def log_message(self, format: str, *args: object) -> None:
        pass

    def _proxy(self) -> None:
        proxy: FlakyProxy = self.server.proxy  # type: ignore[attr-defined]
        body = self._body()
        what, delay = proxy.draw(self.command, self.path)
        if what in ("reset", "refused"):
            self._reset()
            return
        if what in ERRORS:
            self._error(*ERRORS[what])
            return
        time.sleep(delay)
        headers = [
            (k, v)
            for k, v in self.headers.items()
            if k.lower() not in HOP_BY_HOP and k.lower() != "content-length"  # set by forward
        ]
        try:
            status, reason, answer, data = proxy.forward(self.command, self.path, headers, body)
        except OSError:  # the upstream is gone: as a reset to the client
            self._reset()
            return
        self.send_response_only(status, reason)
        for name, value in answer:
            if name.lower() not in HOP_BY_HOP and name.lower() != "content-length":
                self.send_header(name, value)
        if self.command == "HEAD":  # the length of what a GET would answer
            length = next((v for k, v in answer if k.lower() == "content-length"), "0")
            self.send_header("Content-Length", length)
        elif status not in (204, 304):
            self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        if self.command != "HEAD" and status not in (204, 304):
            self.wfile.write(data)

    def _body(self) -> bytes:
        if "chunked" in self.headers.get("Transfer-Encoding", "").lower():
            parts = []
            while True:
                size = int(self.rfile.readline().split(b";")[0].strip(), 16)
                if size == 0:
                    while self.rfile.readline().strip():  # trailers, then the blank line
                        pass
                    return b"".join(parts)
                parts.append(self.rfile.read(size))
                self.rfile.readline()
        return self.rfile.read(int(self.headers.get("Content-Length") or 0))

    def _error(self, status: int, code: str, message: str) -> None:
        body = (
            '<?xml version="1.0" encoding="UTF-8"?>\n'
            f"<Error><Code>{code}</Code><Message>{message}</Message>"
            "<RequestId>flaky-proxy</RequestId></Error>"
        ).encode()
        self.send_response_only(status)
        self.send_header("Content-Type", "application/xml")
        self.send_header("Content-Length", "0" if self.command == "HEAD" else str(len(body)))
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _reset(self) -> None:
        """Close the connection with an RST, no answer sent (SO_LINGER with a zero time)."""
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.close_connection = True
        self.wfile.close()
        self.rfile.close()
        self.connection.close()
