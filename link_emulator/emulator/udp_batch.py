"""Batched UDP reads with the GIL held: ``recvmmsg`` through ``ctypes.PyDLL`` (Linux, 64-bit).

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
_MSG_NAMELEN, _MSG_CONTROLLEN, _MSG_FLAGS, _MSG_LEN = 8, 40, 48, 56  # offsets in struct mmsghdr


def available() -> bool:
    """``recvmmsg`` usable here (Linux on a 64-bit ABI with the struct layout above)."""
    if not sys.platform.startswith("linux") or ctypes.sizeof(ctypes.c_void_p) != 8:
        return False
    try:
        ctypes.PyDLL(None).recvmmsg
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
            # msg_name, msg_namelen, msg_iov, msg_iovlen, msg_control, msg_controllen, msg_flags
            struct.pack_into("QIxxxxQQQQi", self._hdrs, HDR * i, base_name + 16 * i, 16, base_iov + 16 * i, 1,
                             base_ctrl + CTRL * i, CTRL, 0)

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
        unpack, pack_into, now = struct.unpack_from, struct.pack_into, time.time
        total = 0
        while True:
            n = fn(fd, self._hdrs, min(BATCH, limit - total), MSG_DONTWAIT, None)
            if n <= 0:
                err = ctypes.get_errno() if n < 0 else 0
                if n < 0 and err not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                    log.debug("recvmmsg on %s: %s", sock.getsockname(), errno.errorcode.get(err, err))
                return total
            for i in range(n):
                off = HDR * i
                length, = unpack("I", raw, off + _MSG_LEN)
                data = bufs[BUF * i:BUF * i + length]
                addr = self._addr(names[16 * i:16 * i + 8])
                if unpack("Q", raw, off + _MSG_CONTROLLEN)[0] >= 32:
                    sec, nsec = unpack("qq", ctrl, CTRL * i + 16)  # after the 16-byte cmsghdr
                    t_rx = sec + nsec * 1e-9
                else:
                    t_rx = now()
                if unpack("i", raw, off + _MSG_FLAGS)[0] & MSG_TRUNC:
                    self.truncated += 1
                pack_into("I", raw, off + _MSG_NAMELEN, 16)  # the kernel wrote these: reset for the next call
                pack_into("Q", raw, off + _MSG_CONTROLLEN, CTRL)
                try:
                    handler(data, addr, t_rx)
                except Exception:
                    self.errors += 1
                    log.exception("UDP handler failed")
            total += n
            if n < BATCH or total >= limit:
                return total
