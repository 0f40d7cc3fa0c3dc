"""UDP sockets served by one selector thread per edge."""

from __future__ import annotations

import ctypes
import errno
import logging
import os
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable

from . import udp_batch

log = logging.getLogger(__name__)

Handler = Callable[[bytes, tuple], None]  # (data, addr); a stamped reactor adds the kernel's receive time
MAX_DATAGRAM = 65535
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux
_ANC_SIZE = 64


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


def enable_kernel_stamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp every datagram ``sock`` receives (``SO_TIMESTAMPNS``, wall
    clock); False where the option does not exist."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return True
    except OSError:
        return False


class UdpReactor:
    """Reads every registered socket on one thread and hands datagrams to their handler.

    ``stamped``: handlers get a third argument, the kernel's receive time of the datagram
    (``time.time()`` seconds; ``SO_TIMESTAMPNS``), so a datagram that waited in the socket's
    queue while this thread was busy (or waiting for the GIL) is dated when it arrived, not
    when it was read: the modelled latency then covers the wait instead of adding to it.
    Where the kernel gives no stamp, the read time stands in.
    """

    MAX_PASS_BATCH = 256  # on_pass at least every this many datagrams (a steady stream is never held)

    def __init__(self, name: str = "udp", stamped: bool = False) -> None:
        self.stamped = stamped
        self._batch = udp_batch.BatchReader() if stamped and udp_batch.available() else None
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
        self.pass_batch = self.MAX_PASS_BATCH  # 1: on_pass after every pass that read something

    def add(self, sock: socket.socket, handler: Handler) -> None:
        if self.stamped and not enable_kernel_stamps(sock):
            self.stamped = False  # every handler gets the same arguments: all stamped or none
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
            if read and batch < self.pass_batch:  # a burst (one datagram per vehicle) still coming: read on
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
        if self.stamped:
            return self._pass_stamped(events)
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


    def _pass_stamped(self, events) -> int:
        """:meth:`_pass` with the kernel's receive time: ``recvmmsg`` batches where available
        (``udp_batch``: one call per 64 datagrams, the GIL held), else ``recvmsg`` one by one."""
        if self._batch is not None:
            n = 0
            for key, _ in events:
                if key.data is not None:
                    n += self._batch.drain(key.fileobj, key.data)
            self.handler_errors = self._batch.errors
            return n
        n, unpack, now = 0, struct.unpack_from, time.time
        for key, _ in events:
            if key.data is None:
                continue
            sock, handler = key.fileobj, key.data
            while True:
                try:
                    data, anc, _, addr = sock.recvmsg(MAX_DATAGRAM, _ANC_SIZE)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:
                    log.debug("recvmsg on %s: %s", sock.getsockname(), exc)
                    break
                n += 1
                if anc:  # the only ancillary item asked for: (SOL_SOCKET, SO_TIMESTAMPNS, timespec)
                    sec, nsec = unpack("qq", anc[0][2])
                    t_rx = sec + nsec * 1e-9
                else:
                    t_rx = now()
                try:
                    handler(data, addr, t_rx)
                except Exception:
                    self.handler_errors += 1
                    log.exception("UDP handler failed")
        return n


class HeldSender:
    """``sock.sendto(data, addr)`` for non-blocking IPv4 UDP sockets, with the GIL held.

    Python's ``socket.sendto`` releases the GIL around the system call. On a release thread
    that sends a batch while another thread runs Python code (the decider, a reader), every
    send then waits to get the GIL back, up to a switch interval or two each (the convoy
    effect): 10 sends took up to 9-10 ms at p99 instead of 0.1 ms next to one busy thread. A send
    on a non-blocking UDP socket never waits, so it is called here through ``ctypes.PyDLL``
    (libc's ``sendto`` without releasing the GIL). Same errors as ``socket.sendto``
    (``OSError`` with the errno; ``BlockingIOError`` when the socket buffer is full).
    Falls back to ``sock.sendto`` where libc or the address form is not available.
    """

    def __init__(self) -> None:
        self._addrs: dict[tuple, bytes] = {}
        try:
            # no argtypes: ints and bytes convert natively (argtypes checking cost 0.5 us a call);
            # the default int result holds the byte count or -1
            self._fn = ctypes.PyDLL(None, use_errno=True).sendto
        except (OSError, AttributeError):  # no libc sendto (not a POSIX libc): the socket's own
            self._fn = None

    def _sockaddr(self, addr: tuple) -> bytes:
        """struct sockaddr_in of ``addr`` (family in host order, port and address in network
        order); b"" when ``addr`` is not a numeric IPv4 address (then the socket's own sendto)."""
        try:
            sa = udp_batch.sockaddr_in(addr)
        except ValueError:
            sa = b""
        if len(self._addrs) < 4096:  # bounded: addresses come from the network
            self._addrs[addr] = sa
        return sa

    def sendto(self, sock: socket.socket, data: bytes, addr: tuple) -> None:
        """Send ``data`` to ``addr`` on ``sock`` (an IPv4 socket of :func:`bind_udp`)."""
        sa = self._addrs.get(addr) or self._sockaddr(addr)
        if not sa or self._fn is None:
            sock.sendto(data, addr)
        elif self._fn(sock.fileno(), data, len(data), 0, sa, 16) < 0:
            err = ctypes.get_errno()
            raise (BlockingIOError if err in (errno.EAGAIN, errno.EWOULDBLOCK) else OSError)(err, os.strerror(err))


def resolve_udp(host: str, port: int) -> tuple:
    """The first IPv4 UDP address of the MEC at ``host:port``; ValueError (one line) if it does not resolve."""
    try:
        return socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
    except socket.gaierror as exc:
        raise ValueError(f"cannot resolve MEC host {host!r}: {exc.strerror}") from None


