"""Shared by the link emulator's tests and ``benchmarks/bench_emulator.py``: a run of free UDP ports."""

from __future__ import annotations

import socket


def free_udp_run(n: int) -> int:
    """A base port with ``n`` consecutive free UDP ports."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        if base + n > 65535:
            continue
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port run")
