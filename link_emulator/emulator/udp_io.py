"""UDP sockets served by one selector thread per edge."""

from __future__ import annotations

import logging
import selectors
import socket
import threading
from collections.abc import Callable

log = logging.getLogger(__name__)

Handler = Callable[[bytes, tuple], None]
MAX_DATAGRAM = 65535


class UdpBindError(OSError):
    """A UDP port could not be bound; carries the address."""

    def __init__(self, host: str, port: int, reason: str) -> None:
        super().__init__(f"cannot bind UDP {host}:{port}: {reason}")
        self.host, self.port = host, port


def bind_udp(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise UdpBindError(host, port, exc.strerror or str(exc)) from None
    sock.setblocking(False)
    return sock


class UdpReactor:
    """Reads every registered socket on one thread and hands datagrams to their handler."""

    MAX_PASS_BATCH = 256  # on_pass at least every this many datagrams (a steady stream is never held)

    def __init__(self, name: str = "udp") -> None:
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._socks: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.handler_errors = 0
        # on_pass: called once the sockets are found empty after reading datagrams (a burst's end):
        # with it set, the reactor reads on (zero time-out polls) while datagrams keep coming
        self.on_pass: Callable[[], None] | None = None

    def add(self, sock: socket.socket, handler: Handler) -> None:
        self._socks.append(sock)
        self._sel.register(sock, selectors.EVENT_READ, handler)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for s in self._socks:
            s.close()
        self._sel.close()
        self._wake_r.close()
        self._wake_w.close()

    def _run(self) -> None:
        from .latency import name_os_thread

        name_os_thread()
        timeout_s = 0.5
        batch = 0  # datagrams read since the last on_pass
        while not self._stop.is_set():
            read = self._pass(self._sel.select(timeout=timeout_s))
            batch += read
            if self.on_pass is None:
                continue
            if read and batch < self.MAX_PASS_BATCH:  # a burst (one datagram per vehicle) still coming: read on
                timeout_s = 0.0
                continue
            timeout_s = 0.5
            if batch:
                batch = 0
                try:
                    self.on_pass()
                except Exception:
                    self.handler_errors += 1
                    log.exception("UDP pass handler failed")

    def _pass(self, events) -> int:
        """Drain every ready socket into its handler; returns the datagrams read."""
        n = 0
        for key, _ in events:
            if key.data is None:
                continue
            sock, handler = key.fileobj, key.data
            while True:  # drain the socket
                try:
                    data, addr = sock.recvfrom(MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:  # e.g. ICMP port unreachable surfaced on Linux
                    log.debug("recvfrom on %s: %s", sock.getsockname(), exc)
                    break
                n += 1
                try:
                    handler(data, addr)
                except Exception:
                    self.handler_errors += 1
                    log.exception("UDP handler failed")
        return n


def resolve_udp(host: str, port: int) -> tuple:
    """The first IPv4 UDP address of the MEC at ``host:port``; ValueError (one line) if it does not resolve."""
    try:
        return socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
    except socket.gaierror as exc:
        raise ValueError(f"cannot resolve MEC host {host!r}: {exc.strerror}") from None


