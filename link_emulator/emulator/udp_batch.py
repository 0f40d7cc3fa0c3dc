"""Batched UDP reads and sends with the GIL held: ``recvmmsg`` / ``sendmmsg`` through ``ctypes.PyDLL`` (Linux, 64-bit).

``socket.recvmsg`` releases the GIL around every system call. A reader thread draining a
socket while other threads run Python code (the decider, the release threads) then waits
to get the GIL back after every datagram, up to a switch interval each (the convoy effect):
the reader falls behind, the kernel queue grows and overflows. ``recvmmsg`` with
``MSG_DONTWAIT`` never waits, reads up to :data:`BATCH` datagrams (each with its kernel
receive stamp, ``SO_TIMESTAMPNS``) in one call, and is called here without releasing the
GIL: one system call per batch and no GIL round trip per datagram.
"""

from __future__ import annotations

import ctypes
import errno
import logging
import socket
import struct
import sys
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

BATCH = 64
BUF = 65536  # a datagram's largest size (longer ones are cut: counted, see ``truncated``)
CTRL = 64  # one cmsghdr (16 bytes) + struct timespec (16 bytes), aligned
HDR = 64  # sizeof(struct mmsghdr) on LP64 Linux
MSG_DONTWAIT, MSG_TRUNC = 0x40, 0x20
# struct mmsghdr: msg_name, msg_namelen, msg_iov, msg_iovlen, msg_control, msg_controllen, msg_flags, msg_len
_MMSGHDR = struct.Struct("QIxxxxQQQQixxxxI")  # 60 of the 64 bytes (HDR)
_TIMESPEC = struct.Struct("qq")
_IOV_LEN = struct.Struct("Q")  # iov_len, at 8 in struct iovec


def available() -> bool:
    """``recvmmsg`` and ``sendmmsg`` usable here (Linux on a 64-bit ABI with the struct layout above)."""
    if not sys.platform.startswith("linux") or ctypes.sizeof(ctypes.c_void_p) != 8:
        return False
    try:
        ctypes.PyDLL(None).recvmmsg, ctypes.PyDLL(None).sendmmsg
    except (OSError, AttributeError):
        return False
    return True


class BatchReader:
    """Reads a non-blocking IPv4 UDP socket in batches of up to :data:`BATCH` datagrams.

    One instance per reader thread (the buffers are reused by every call). ``drain(sock,
    handler)`` calls ``handler(data, addr, t_rx)`` per datagram, ``t_rx`` the kernel's
    receive time (``time.time()`` seconds; the read time if the kernel gave none).
    """

    def __init__(self) -> None:
        self._fn = ctypes.PyDLL(None, use_errno=True).recvmmsg
        self._hdrs = ctypes.create_string_buffer(HDR * BATCH)
        self._names = ctypes.create_string_buffer(16 * BATCH)
        self._ctrl = ctypes.create_string_buffer(CTRL * BATCH)
        self._bufs = ctypes.create_string_buffer(BUF * BATCH)
        self._iovs = ctypes.create_string_buffer(16 * BATCH)
        self._raw = memoryview(self._hdrs).cast("B")
        self._addrs: dict[bytes, tuple] = {}
        self.truncated = 0
        self.errors = 0  # handler exceptions (logged)
        base_iov, base_name = ctypes.addressof(self._iovs), ctypes.addressof(self._names)
        base_ctrl, base_buf = ctypes.addressof(self._ctrl), ctypes.addressof(self._bufs)
        for i in range(BATCH):
            struct.pack_into("QQ", self._iovs, 16 * i, base_buf + BUF * i, BUF)
            _MMSGHDR.pack_into(self._hdrs, HDR * i, base_name + 16 * i, 16, base_iov + 16 * i, 1,
                               base_ctrl + CTRL * i, CTRL, 0, 0)
        self._template = bytes(self._raw)  # the headers as set up: the kernel's writes are undone by one copy

    def _addr(self, raw: bytes) -> tuple:
        addr = self._addrs.get(raw)
        if addr is None:
            addr = (socket.inet_ntoa(raw[4:8]), struct.unpack_from("!H", raw, 2)[0])
            if len(self._addrs) < 4096:
                self._addrs[raw] = addr
        return addr

    def drain(self, sock: socket.socket, handler: Callable[[bytes, tuple, float], None], limit: int = 1 << 30) -> int:
        """Read ``sock`` until it is empty or ``limit`` datagrams are read; returns how many.
        Handler errors are logged and counted (``errors``)."""
        fd, fn, raw, names, ctrl, bufs = sock.fileno(), self._fn, self._raw, self._names, self._ctrl, self._bufs
        header, stamp, now, template, addrs = _MMSGHDR.unpack_from, _TIMESPEC.unpack_from, time.time, self._template, self._addrs
        total = 0
        while True:
            n = fn(fd, self._hdrs, min(BATCH, limit - total), MSG_DONTWAIT, None)
            if n <= 0:
                err = ctypes.get_errno() if n < 0 else 0
                if n < 0 and err not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                    log.debug("recvmmsg on %s: %s", sock.getsockname(), errno.errorcode.get(err, err))
                return total
            for i in range(n):
                # one unpack per header: msg_controllen, msg_flags and msg_len are the kernel's
                _, _, _, _, _, ctrl_len, flags, length = header(raw, HDR * i)
                data = bufs[BUF * i:BUF * i + length]
                raw_name = names[16 * i:16 * i + 8]
                addr = addrs.get(raw_name) or self._addr(raw_name)
                if ctrl_len >= 32:
                    sec, nsec = stamp(ctrl, CTRL * i + 16)  # after the 16-byte cmsghdr
                    t_rx = sec + nsec * 1e-9
                else:
                    t_rx = now()
                if flags & MSG_TRUNC:
                    self.truncated += 1
                try:
                    handler(data, addr, t_rx)
                except Exception:
                    self.errors += 1
                    log.exception("UDP handler failed")
            raw[:HDR * n] = template[:HDR * n]  # msg_namelen / msg_controllen back for the next call
            total += n
            if n < BATCH or total >= limit:
                return total


def sockaddr_in(addr: tuple) -> bytes:
    """struct sockaddr_in of a numeric IPv4 ``(host, port)`` (family in host order, port and
    address in network order); ValueError when ``addr`` is not one."""
    try:
        return struct.pack("=H", socket.AF_INET) + struct.pack("!H4s8x", addr[1], socket.inet_aton(addr[0]))
    except (OSError, TypeError, struct.error, IndexError):
        raise ValueError(f"not a numeric IPv4 address: {addr!r}") from None


class BatchSender:
    """Sends many datagrams on one non-blocking IPv4 UDP socket in one ``sendmmsg`` call,
    each to its own address, with the GIL held (as :class:`BatchReader` reads).

    Each datagram is copied into a slot of :data:`SLOT` bytes (longer ones go out by
    ``sock.sendto``), so one call costs one system call and no per-datagram ``ctypes``
    conversion: 3.7 us per datagram in batches of 8 on loopback, against 4.4 us for one
    ``sendto`` each (the kernel's loopback path is most of either).
    """

    SLOT = 2048

    def __init__(self) -> None:
        self._fn = ctypes.PyDLL(None, use_errno=True).sendmmsg
        self._hdrs = ctypes.create_string_buffer(HDR * BATCH)
        self._iovs = ctypes.create_string_buffer(16 * BATCH)
        self._names = ctypes.create_string_buffer(16 * BATCH)
        self._bufs = ctypes.create_string_buffer(self.SLOT * BATCH)
        self._buf_mv, self._name_mv = memoryview(self._bufs).cast("B"), memoryview(self._names).cast("B")
        self._addrs: dict[tuple, bytes] = {}
        base_iov, base_name, base_buf = (ctypes.addressof(b) for b in (self._iovs, self._names, self._bufs))
        for i in range(BATCH):
            struct.pack_into("QQ", self._iovs, 16 * i, base_buf + self.SLOT * i, 0)
            _MMSGHDR.pack_into(self._hdrs, HDR * i, base_name + 16 * i, 16, base_iov + 16 * i, 1, 0, 0, 0, 0)

    def _sockaddr(self, addr: tuple) -> bytes:
        sa = self._addrs.get(addr)
        if sa is None:
            sa = sockaddr_in(addr)
            if len(self._addrs) < 4096:  # bounded: addresses come from the network
                self._addrs[addr] = sa
        return sa

    def send(self, sock: socket.socket, items) -> tuple[int, int]:
        """Send ``items`` (``(data, addr)`` pairs, in order) on ``sock``; returns ``(sent,
        failed)``. A datagram the kernel refuses (a full buffer, an unreachable port) is
        counted in ``failed`` and the rest still go."""
        fd, sent, failed = sock.fileno(), 0, 0
        pending: list = []
        for data, addr in items:
            if len(data) > self.SLOT:  # on its own, after what is pending (the order holds)
                if pending:
                    s, f = self._flush(fd, pending)
                    sent, failed, pending = sent + s, failed + f, []
                try:
                    sock.sendto(data, addr)
                    sent += 1
                except OSError:
                    failed += 1
                continue
            pending.append((data, self._sockaddr(addr)))
            if len(pending) == BATCH:
                s, f = self._flush(fd, pending)
                sent, failed, pending = sent + s, failed + f, []
        if pending:
            s, f = self._flush(fd, pending)
            sent, failed = sent + s, failed + f
        return sent, failed

    def _flush(self, fd: int, pending: list) -> tuple[int, int]:
        buf, names, iov_len = self._buf_mv, self._name_mv, _IOV_LEN.pack_into
        for i, (data, sa) in enumerate(pending):
            off = self.SLOT * i
            buf[off:off + len(data)] = data
            iov_len(self._iovs, 16 * i + 8, len(data))
            names[16 * i:16 * i + 16] = sa
        sent = failed = start = 0
        n = len(pending)
        while start < n:
            got = self._fn(fd, ctypes.byref(self._hdrs, HDR * start), n - start, 0)
            if got < 0:  # the first of the rest failed: skip it, send on
                failed += 1
                start += 1
                continue
            sent += got
            start += got
        return sent, failed
