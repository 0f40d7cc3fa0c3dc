"""Batch Monte Carlo engine: the paper's five modes over runs x agents."""

from .engine import run_batch, run_trace
from .modes import MODES, Mode, get_mode

__all__ = ["MODES", "Mode", "get_mode", "run_batch", "run_trace"]
