"""The run folder's ``mec.log``: attach a file handler to the root logger for one run."""

from __future__ import annotations

import logging
from pathlib import Path

FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def attach_run_log(run_dir: Path) -> logging.Handler:
    """Log INFO and above to ``run_dir/mec.log``; console handlers left at NOTSET keep WARNING.

    The caller removes it with :func:`detach_run_log` on every exit path.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(run_dir / "mec.log")
    fh.setFormatter(logging.Formatter(FORMAT))
    fh.setLevel(logging.INFO)
    root = logging.getLogger()
    root.addHandler(fh)
    if root.level > logging.INFO or root.level == logging.NOTSET:
        root.setLevel(logging.INFO)
        for h in root.handlers:
            if h is not fh and isinstance(h, logging.StreamHandler) and h.level == logging.NOTSET:
                h.setLevel(logging.WARNING)
    return fh


def detach_run_log(fh: logging.Handler) -> None:
    logging.getLogger().removeHandler(fh)
    fh.close()
