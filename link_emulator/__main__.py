"""``python -m link_emulator``: the Zenoh link emulator (default) and ``per-map``.

Subcommands live in ``link_emulator.cli.<name>`` with ``add_arguments(parser)`` and
``run(args) -> int``.
"""

from __future__ import annotations

import importlib
import sys

from gcs_mec.cli.common import EXIT_USAGE, OneLineParser, UsageError

SUBCOMMANDS = {
    "per-map": ("per_map", "write a mission's PER map as per.npy and per.png"),
    "run": ("emulate", "run the Zenoh link emulator between vehicles and the MEC (the default)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        sys.stdout.write(
            "usage: python -m link_emulator [run] --mission FILE ... | per-map --mission FILE --out DIR\n\n"
            + "".join(f"  {k:<10} {v[1]}\n" for k, v in SUBCOMMANDS.items())
        )
        return 0
    name = argv[0] if argv and argv[0] in SUBCOMMANDS else "run"
    if argv and argv[0] == name:
        argv = argv[1:]
    module_name, help_text = SUBCOMMANDS[name]
    module = importlib.import_module(f"link_emulator.cli.{module_name}")
    prog = "python -m link_emulator" + ("" if name == "run" else f" {name}")
    parser = OneLineParser(prog=prog, description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(module.run(args) or 0)
    except UsageError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
