"""Onboard swarm logic (the vehicle side of Algorithm 1), pure vectorised numpy.

Every function accepts any leading batch shape: ``()`` one agent, ``(N,)`` a swarm,
``(R, N)`` runs x agents. Randomness comes from an explicit ``numpy.random.Generator``.
``use_compiled(False)`` (a context manager, this thread only) keeps every call inside it on the
numpy reference path instead of the numba kernels (same results; ``_jit.py``).
"""

from .state import AgentState, BrainParams, StepInputs, StepOutputs, init_agents, params_from_mission
from ._jit import use_compiled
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
    "use_compiled",
]
