"""Fault and flood settings of a ``--swarm`` run: the MEC's flood guard and the emulator's flags.

``--rate-limit-hz``/``--rate-burst`` set the per-source and per-sysid limits of the MEC
endpoint and of the link emulator (both default to a multiple of a vehicle's normal rate,
``link_emulator.ratelimit``); ``--blackout START_S:DURATION_S`` is passed to the emulator.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs_mec.mec.flood import add_rate_limit_arguments, mec_flood_guard
from link_emulator.cli.emulate import blackout_arg


@dataclass(frozen=True)
class FaultOptions:
    rate_limit_hz: float | None = None  # None: the default multiple of the normal rate; 0: off
    rate_burst: float | None = None
    blackouts: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s), sim seconds

    def _rate_hz(self, lockstep: bool) -> float | None:
        """Lockstep rounds run as fast as the CPUs allow, so no default limit there (it would
        drop exchanges the round waits for); an explicit --rate-limit-hz still applies."""
        return 0.0 if lockstep and self.rate_limit_hz is None else self.rate_limit_hz

    def mec_guard(self, speedup: float, external: bool = False, lockstep: bool = False):
        return mec_flood_guard(speedup, self._rate_hz(lockstep), self.rate_burst, external=external)

    def emulator_args(self, lockstep: bool = False) -> tuple[str, ...]:
        out: list[str] = []
        rate_hz = self._rate_hz(lockstep)
        if rate_hz is not None:
            out += ["--rate-limit-hz", repr(rate_hz)]
        if self.rate_burst is not None:
            out += ["--rate-burst", repr(self.rate_burst)]
        for start_s, duration_s in self.blackouts:
            out += ["--blackout", f"{start_s!r}:{duration_s!r}"]
        return tuple(out)


def add_fault_arguments(parser) -> None:
    add_rate_limit_arguments(parser, "the MEC and the link emulator")
    parser.add_argument("--blackout", type=blackout_arg, action="append", default=[], metavar="START_S:DURATION_S",
      help="link outage for every vehicle, in sim seconds from the emulator's start; repeatable")


def fault_options(args) -> FaultOptions:
    return FaultOptions(args.rate_limit_hz, args.rate_burst, tuple(args.blackout))


def link_fault_summary(link_stats_file) -> dict | None:
    """summary.json ``link_faults``: the emulator's outages (what each dropped) and its rate-limit
    counts, read from its final stats (None if they cannot be read)."""
    import json
    from pathlib import Path

    try:
        stats = json.loads(Path(link_stats_file).read_text())
    except (OSError, ValueError):
        return None
    return link_faults_of(stats)


def link_faults_of(stats: dict) -> dict:
    """summary.json ``link_faults`` from one of the emulator's stats records (its file, or the
    last ``link/stats`` record on Zenoh)."""
    limits = stats.get("rate_limit") or {}
    return {"outages": stats.get("faults", []),
            "fault_requests": stats.get("events", {}).get("fault_requests", 0),
            "fault_rejected": stats.get("events", {}).get("fault_rejected", 0),
            "rate_limited": {side: {k: v.get(k, 0) for k in ("rate_limited_address", "rate_limited_sysid")}
                             for side, v in limits.items()}}
