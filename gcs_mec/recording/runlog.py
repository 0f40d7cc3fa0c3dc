"""The run folder: its id (one format for ``--swarm`` and ``serve``) and its ``mec.log``."""

from __future__ import annotations

import logging
from datetime import datetime, timezone
from pathlib import Path

FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def new_run_dir(log_dir: str | Path, label: str, now: datetime | None = None) -> tuple[str, Path]:
    """Create a fresh run folder ``log_dir/<UTC YYYYmmddTHHMMSS>_<label>`` and return (run id, folder).

    The folder is created exclusively: a second run started in the same second with the same
    label gets ``..._<label>-2`` (then -3, ...) instead of sharing (and reading) the first's files.
    """
    stamp = (now or datetime.now(timezone.utc)).strftime("%Y%m%dT%H%M%S")
    parent = Path(log_dir)
    parent.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        run_id = f"{stamp}_{label}" + ("" if k == 1 else f"-{k}")
        try:
            (parent / run_id).mkdir()
        except FileExistsError:
            continue
        return run_id, parent / run_id
    raise FileExistsError(f"{parent}: no free run folder for {stamp}_{label}")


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
