"""``python -m link_emulator``: the Zenoh link emulator (default), ``per-map`` and ``router``.

Subcommands live in ``link_emulator.cli.<name>`` with ``add_arguments(parser)`` and
``run(args) -> int``.
"""

from __future__ import annotations

import sys

from missions.cli import dispatch, exit_now

SUBCOMMANDS = {
    "per-map": ("per_map", "write a mission's PER map as per.npy and per.png"),
    "run": ("emulate", "run the Zenoh link emulator between vehicles and the MEC (the default)"),
    "router": ("router", "a Zenoh router for runs split over several hosts (no zenohd needed)"),
}

USAGE = ("usage: python -m link_emulator [run] --mission FILE ... | per-map --mission FILE --out DIR"
         " | router --listen EP\n\n")


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m link_emulator", "link_emulator.cli", SUBCOMMANDS, USAGE,
                    list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    exit_now(main())  # os._exit once `run` closed its files (link_emulator.cli.emulate): no numba / Zenoh teardown
