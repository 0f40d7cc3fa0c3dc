"""Batch Monte Carlo engine: the paper's five modes over runs x agents."""

from .engine import ROW_FIELDS, run_batch, run_trace
from .modes import MODES, Mode, get_mode
from .parallel import chunk_tasks, run_parallel

__all__ = ["MODES", "ROW_FIELDS", "Mode", "chunk_tasks", "get_mode", "run_batch", "run_parallel", "run_trace"]
