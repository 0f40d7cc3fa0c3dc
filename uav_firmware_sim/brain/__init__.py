"""Onboard swarm logic (the vehicle side of Algorithm 1), pure vectorised numpy.

Every function accepts any leading batch shape: ``()`` one agent, ``(N,)`` a swarm,
``(R, N)`` runs x agents. Randomness comes from an explicit ``numpy.random.Generator``.
"""

from .state import AgentState, BrainParams, StepInputs, StepOutputs, init_agents, params_from_mission
from .step import observe, onboard_transition

__all__ = [
    "AgentState",
    "BrainParams",
    "StepInputs",
    "StepOutputs",
    "init_agents",
    "observe",
    "onboard_transition",
    "params_from_mission",
]
