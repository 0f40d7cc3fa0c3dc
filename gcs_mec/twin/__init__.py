"""MEC-hosted digital twins: agent twins (delayed synchronised states, gbest) and the leak estimate."""

from .agent_twins import TwinState, init_twin, select_gbest, twin_update
from .estimate import multilaterate

__all__ = ["TwinState", "init_twin", "multilaterate", "select_gbest", "twin_update"]
