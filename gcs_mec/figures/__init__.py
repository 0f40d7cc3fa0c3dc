"""The paper's figures (Figs. 3-7) and summary.md, made from a sweep folder.

Only reads results (``runs.csv``, ``sweep.json``) and calls the batch engine's public
API (``run_trace`` for Fig. 3); no algorithm code lives here.
"""

from .runs import REQUIRED_COLUMNS, RunsTableError, load_runs, as_columns
from .build import FigureReport, make_all

__all__ = ["REQUIRED_COLUMNS", "RunsTableError", "load_runs", "as_columns", "FigureReport", "make_all"]
