"""``python -m gcs_mec``: the SITL swarm run (default), and the subcommands.

Subcommands live in ``gcs_mec.cli.<name>``; each module offers
``add_arguments(parser)`` and ``run(args) -> int``. Only the CLI prints usage errors and
exits; library code raises.
"""

from __future__ import annotations

import sys

from missions.cli import dispatch, hard_exit

SUBCOMMANDS = {
    "check-mission": ("check_mission", "load and validate a mission file; print a JSON summary"),
    "sweep": ("sweep", "batch Monte Carlo study (the paper's five modes)"),
    "study": ("study", "the paper's whole study for a profile: sweeps, figures, claims (resumable)"),
    "figures": ("figures", "the paper's figures and summary.md from a sweep folder"),
    "report": ("report", "rebuild a run folder's report.png / report.pdf"),
    "serve": ("serve", "run the MEC alone as a MAVLink endpoint for external vehicles"),
    "run": ("swarm", "the whole SITL stack on this machine (the default)"),
}

USAGE = (
    "usage: python -m gcs_mec [run] [--swarm N ...] | <subcommand> ...\n\n"
    "'python -m gcs_mec <subcommand> --help' for each one's flags.\n\nsubcommands:\n"
)


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m gcs_mec", "gcs_mec.cli", SUBCOMMANDS, USAGE,
                    list(sys.argv[1:] if argv is None else argv))


def exit_now(code: int) -> None:
    """End the process with ``code``. After a ``--swarm`` run that closed everything it wrote
    (``gcs_mec.cli.swarm.closed_cleanly``): flush the logs and the standard streams, then
    ``os._exit``, skipping the interpreter's teardown of numba, Zenoh, Rerun and matplotlib
    (0.5-0.7 s, docs/performance.md). Otherwise the ordinary ``SystemExit``."""
    swarm = sys.modules.get("gcs_mec.cli.swarm")
    if swarm is None or not swarm.closed_cleanly():
        raise SystemExit(code)
    hard_exit(code)


if __name__ == "__main__":
    exit_now(main())
