"""The run report: ``report.png`` and ``report.pdf`` in a run folder (``--swarm`` and ``serve``).

``build_report(run_dir)`` reads the folder's own files (``gcs_mec.report.data``) and draws
the figure (``gcs_mec.report.figure``); ``python -m gcs_mec report RUN_DIR`` rebuilds it.
``write_report(run_dir)`` is the end-of-run hook: it logs a failure instead of raising, so a
report problem never costs a run its summary.
"""

from __future__ import annotations

import logging
from pathlib import Path

from .data import ReportError, RunData, load_run

log = logging.getLogger(__name__)

__all__ = ["ReportError", "RunData", "build_report", "load_run", "write_report"]


def build_report(run_dir: str | Path) -> list[Path]:
    """Draw ``run_dir``'s report; returns the files written. :class:`ReportError` if there is no data."""
    from .figure import draw, save

    data = load_run(run_dir)
    return save(draw(data), Path(run_dir))


def write_report(run_dir: str | Path) -> list[Path]:
    """:func:`build_report`, logging (not raising) any failure; returns the files written."""
    try:
        return build_report(run_dir)
    except Exception as exc:  # noqa: BLE001 - the run's own records matter more than its picture
        log.warning("no run report for %s: %s", run_dir, exc)
        return []
