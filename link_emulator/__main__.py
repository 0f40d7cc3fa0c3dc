"""``python -m link_emulator``: the Zenoh link emulator (default) and ``per-map``.

Subcommands live in ``link_emulator.cli.<name>`` with ``add_arguments(parser)`` and
``run(args) -> int``.
"""

from __future__ import annotations

import sys

from missions.cli import dispatch

SUBCOMMANDS = {
    "per-map": ("per_map", "write a mission's PER map as per.npy and per.png"),
    "run": ("emulate", "run the Zenoh link emulator between vehicles and the MEC (the default)"),
}

USAGE = "usage: python -m link_emulator [run] --mission FILE ... | per-map --mission FILE --out DIR\n\n"


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m link_emulator", "link_emulator.cli", SUBCOMMANDS, USAGE,
                    list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    raise SystemExit(main())
