"""``python -m gcs_mec report RUN_DIR``: (re)build a run folder's report.png and report.pdf.

Works for a ``--swarm`` run and a ``serve`` run: reads ``run.rrd`` and ``summary.json``
(``rounds.jsonl`` when the run was recorded without Rerun). Exit 0, 2 when the folder holds
nothing to draw (one line on stderr).
"""

from __future__ import annotations

import sys

from missions.cli import UsageError, setup_logging


def add_arguments(parser) -> None:
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folder(s), e.g. logs/<run>")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def run(args) -> int:
    setup_logging(args.verbose)
    from gcs_mec.report import ReportError, build_report

    for run_dir in args.run_dirs:
        try:
            files = build_report(run_dir)
        except ReportError as exc:
            raise UsageError(str(exc)) from None
        sys.stdout.write(" ".join(str(f) for f in files) + "\n")
    return 0
