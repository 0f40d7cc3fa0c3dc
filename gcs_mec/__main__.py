"""``python -m gcs_mec``: the SITL swarm run (default), and the subcommands.

Subcommands live in ``gcs_mec.cli.<name>``; each module offers
``add_arguments(parser)`` and ``run(args) -> int``. Only this file prints usage errors
and exits; library code raises.
"""

from __future__ import annotations

import importlib
import sys

from gcs_mec.cli.common import EXIT_USAGE, OneLineParser, UsageError

SUBCOMMANDS = {
    "check-mission": ("check_mission", "load and validate a mission file; print a JSON summary"),
    "sweep": ("sweep", "batch Monte Carlo study (the paper's five modes)"),
    "figures": ("figures", "the paper's figures and summary.md from a sweep folder"),
    "serve": ("serve", "run the MEC alone as a MAVLink endpoint for external vehicles"),
    "run": ("swarm", "the whole SITL stack on this machine (the default)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help") :
        sys.stdout.write(
            "usage: python -m gcs_mec [run] [--swarm N ...] | <subcommand> ...\n\nsubcommands:\n"
            + "".join(f"  {k:<14} {v[1]}\n" for k, v in SUBCOMMANDS.items())
            + "\n'python -m gcs_mec <subcommand> --help' for each one's flags.\n"
        )
        return 0
    name = argv[0] if argv and argv[0] in SUBCOMMANDS else "run"
    if argv and argv[0] == name:
        argv = argv[1:]
    module_name, help_text = SUBCOMMANDS[name]
    module = importlib.import_module(f"gcs_mec.cli.{module_name}")
    prog = "python -m gcs_mec" + ("" if name == "run" else f" {name}")
    parser = OneLineParser(prog=prog, description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(module.run(args) or 0)
    except UsageError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
