"""The paper's figures (Figs. 3-7) and summary.md, made from a sweep folder.

Only reads results (``runs.csv``, ``sweep.json``) and calls the batch engine's public
API (``run_trace`` for Fig. 3); no algorithm code lives here. ``make_all`` is imported
lazily so that reading and checking a runs table does not load matplotlib.
"""

from .runs import REQUIRED_COLUMNS, RunsTableError, as_columns, load_runs

__all__ = ["REQUIRED_COLUMNS", "RunsTableError", "load_runs", "as_columns", "FigureReport", "make_all"]


def __getattr__(name):
    if name in ("FigureReport", "make_all"):
        from . import build

        return getattr(build, name)
    raise AttributeError(name)
