"""AgentBatch: one vectorised brain call for the agents of a vehicle host that need it at once.

The swarm brain (``uav_firmware_sim.brain``) is vectorised over any batch shape, and its draws
are keyed by (seed, run, agent, iteration) (``missions.draws.KeyedDraws``), so running
``observe`` or ``onboard_transition`` on a stack of m agents gives each agent exactly what its
own call with batch shape ``()`` gives (the batch engine relies on the same property; checked
in ``tests/uav_firmware_sim/test_swarm_agent_batch.py``). The round ticks and gbest replies of
a round reach a host's agents in a burst, so the host defers these calls (:meth:`observe`,
:meth:`step` register a job with its continuation) and runs them per group in :meth:`flush`,
which the host calls after each pass of its loop (sockets drained, vehicles ticked). An agent
with a job in flight settles it (:meth:`flush`) before it handles anything else, so every
agent sees its own events in the order they came. Without a host (``immediate``) every job
runs at once.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from typing import Any, Callable

import numpy as np

from missions.draws import KeyedDraws

from .brain import AgentState, StepInputs, init_agents, observe, onboard_transition, params_from_mission, use_compiled
from .brain import _jit, _jit_step
from .brain.sensing import measure_distance_m

log = logging.getLogger(__name__)


@dataclass
class _Job:
    kind: str  # "observe" | "step"
    key: tuple  # jobs with equal keys share one call: (seed, run, iteration, id(params), ...)
    agent: int  # index in the run (keys the draws)
    state: AgentState
    args: tuple  # observe: (); step: (got, gbest (2,), gbest_d, detour (K, 2) | None, detour_len)
    done: Callable[..., None]  # observe: done(state); step: done(state, outputs)


def _names(cls) -> tuple[str, ...]:
    """The field names of a brain dataclass (cached: ``dataclasses.fields`` costs microseconds)."""
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(cls))
    return names


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def stack_states(states) -> Any:
    """One dataclass of (m, ...) arrays from m equal dataclasses of per-agent fields (each
    field's values of one shape and dtype: ``np.array`` of them is ``np.stack`` of them)."""
    cls = type(states[0])
    rows = [s.__dict__ for s in states]  # the fields (dataclasses without slots): no getattr per value
    return cls(**{n: np.array([r[n] for r in rows]) for n in _names(cls)})


def unstack(batch, m: int) -> list:
    """The m per-agent dataclasses of a stacked one: agent i's is ``brain.state.take(batch, i)``
    (row i of every array field, the other fields as they are), built in one pass."""
    cls = type(batch)
    names = _names(cls)
    cols = []
    for n in names:
        x = getattr(batch, n)
        cols.append(list(x) if isinstance(x, np.ndarray) else [x] * m)
    out = []
    for row in zip(*cols):
        # the frozen dataclass's __init__ (one object.__setattr__ per field) without its cost:
        # the brain's dataclasses have no __post_init__ or slots, so the objects are the same
        one = object.__new__(cls)
        one.__dict__.update(zip(names, row))
        out.append(one)
    return out


class AgentBatch:
    """Collects the brain calls of a host's agents and runs them in groups (module docstring)."""

    def __init__(self, immediate: bool = False, jit: bool = False) -> None:
        """``jit``: run every batched call, of any size, with the brain's compiled kernels
        (``brain.use_compiled(True, any_size=True)``; the same results). Off by default:
        loading numba (0.5-0.9 s from its cache, ~130 MB) would stall a vehicle host mid-run, so a
        host that wants it (many vehicles) calls :func:`warm_up` at start-up first."""
        self.immediate = bool(immediate)
        self.jit = bool(jit) and _jit.AVAILABLE
        self._jobs: list[_Job] = []
        self._flushing = False
        self._params: dict[int, tuple] = {}  # id(mission) -> (mission, BrainParams): one object per mission
        self.calls = 0  # vectorised brain calls made
        self.agent_calls = 0  # agents served by them

    def pending(self) -> bool:
        return bool(self._jobs)

    def params_for(self, mission):
        """The mission's BrainParams, one object for all agents (jobs group by its identity)."""
        hit = self._params.get(id(mission))
        if hit is None or hit[0] is not mission:
            hit = self._params[id(mission)] = (mission, params_from_mission(mission))
        return hit[1]

    def observe(self, params, mission, noise_m: float, draws: KeyedDraws, k: int, state: AgentState,
                done: Callable[[AgentState], None]) -> None:
        """Sense at ``state.pos`` with round k's keyed draws, then ``observe``; ``done(state)``."""
        key = (int(draws.seed), int(draws.run), int(k), id(params), id(mission), float(noise_m))
        self._add(_Job("observe", key, int(draws.agent), state, (params, mission, noise_m), done))

    def step(self, params, draws: KeyedDraws, k: int, state: AgentState, inputs: StepInputs,
             done: Callable[[AgentState, Any], None]) -> None:
        """``onboard_transition`` with round k's keyed draws; ``done(state, outputs)``."""
        may, stat = bool(inputs.may_request_assist), bool(inputs.stationary_on_failure)
        key = (int(draws.seed), int(draws.run), int(k), id(params), may, stat)
        args = (params, bool(inputs.got_gbest), np.asarray(inputs.gbest, dtype=np.int64), float(inputs.gbest_d),
                inputs.detour, 0 if inputs.detour_len is None else int(inputs.detour_len))
        self._add(_Job("step", key, int(draws.agent), state, args, done))

    def _add(self, job: _Job) -> None:
        self._jobs.append(job)
        if self.immediate:
            self.flush()

    def flush(self) -> None:
        """Run every pending job (and those their continuations add), one call per group."""
        if self._flushing:  # a continuation settling: its own jobs run in this flush's next pass
            return
        self._flushing = True
        try:
            while self._jobs:
                jobs, self._jobs = self._jobs, []
                groups: dict[tuple, list[_Job]] = {}
                for j in jobs:
                    groups.setdefault((j.kind,) + j.key, []).append(j)
                for js in groups.values():
                    self._run_group(js)
        finally:
            self._flushing = False

    def _run_group(self, js: list[_Job]) -> None:
        try:
            with use_compiled(self.jit, any_size=self.jit):
                results = self._observe_many(js) if js[0].kind == "observe" else self._step_many(js)
        except Exception:  # never let a brain failure stop the host loop
            log.exception("brain %s call for %d agent(s) failed", js[0].kind, len(js))
            return
        self.calls += 1
        self.agent_calls += len(js)
        for j, res in zip(js, results):
            try:
                j.done(*res)
            except Exception:
                log.exception("agent %d: %s continuation failed", j.agent, j.kind)

    @staticmethod
    def _draws(js: list[_Job]) -> KeyedDraws:
        seed, run, k = js[0].key[:3]
        return KeyedDraws(seed, np.int64(run), np.array([j.agent for j in js], dtype=np.int64)).at(k)

    def _observe_many(self, js: list[_Job]) -> list[tuple]:
        params, mission, noise_m = js[0].args
        st = stack_states([j.state for j in js])
        d = measure_distance_m(st.pos, mission.leak_cell, mission.grid.resolution_m, noise_m, self._draws(js))
        st = observe(st, d, params)
        return [(one,) for one in unstack(st, len(js))]

    def _step_many(self, js: list[_Job]) -> list[tuple]:
        params = js[0].args[0]
        m, slots = len(js), params.detour_slots
        st = stack_states([j.state for j in js])
        det = dlen = None
        if any(j.args[5] > 0 for j in js):
            det = np.zeros((m, slots, 2), dtype=np.int64)
            dlen = np.zeros(m, dtype=np.int64)
            for i, j in enumerate(js):
                if j.args[5] > 0:
                    det[i], dlen[i] = j.args[4], j.args[5]
        _, may, stat = js[0].key[3:]
        inputs = StepInputs(got_gbest=np.array([j.args[1] for j in js]), gbest=np.stack([j.args[2] for j in js]),
                            gbest_d=np.array([j.args[3] for j in js]), detour=det, detour_len=dlen,
                            may_request_assist=may, stationary_on_failure=stat)
        st, out = onboard_transition(st, inputs, self._draws(js), params)
        return list(zip(unstack(st, m), unstack(out, m)))


_WARM: dict[int, tuple] = {}  # id(mission) -> (mission, warm_up's answer): once per mission and process


def warm_up(mission) -> bool:
    """Load the brain's compiled kernels (numba, from its on-disk cache or compiled) and run one
    observe and one step of a throw-away agent of ``mission`` through an ``AgentBatch(jit=True)``,
    so every kernel signature a host's calls use is ready before its rounds start, and map the
    pages of the map's Trap memo (``_jit_step.commit_memo``). Once per mission and process (the
    CLI warms before its links file, the host asks again); pure functions: no state is kept but
    the kernels' caches of pure results. False when numba is not installed or the warm-up call
    failed (logged): the host then stays on the numpy path, which gives the same results."""
    hit = _WARM.get(id(mission))
    if hit is None or hit[0] is not mission:
        hit = _WARM[id(mission)] = (mission, _jit.AVAILABLE and _warm_up(mission))
    return hit[1]


def _warm_up(mission) -> bool:
    batch = AgentBatch(immediate=True, jit=True)
    params = batch.params_for(mission)
    cell = np.asarray(mission.spawn_cells[0], dtype=np.int64)
    draws = KeyedDraws(0, np.int64(0), np.int64(0))
    seen: list = []
    batch.observe(params, mission, float(mission.config.sensor.distance_noise_m), draws, 0,
                  init_agents(cell, params.detour_slots), seen.append)
    if seen:
        inputs = StepInputs(got_gbest=np.bool_(True), gbest=cell, gbest_d=np.float64(1.0),
                            detour=np.zeros((params.detour_slots, 2), dtype=np.int64), detour_len=np.int64(1))
        batch.step(params, draws, 0, seen[0], inputs, lambda state, out: seen.append(out))
    if len(seen) != 2:  # AgentBatch logged the failure
        log.warning("the compiled brain failed its warm-up call: this host stays on numpy")
        return False
    _jit_step.commit_memo(params)  # the Trap memo's pages mapped now, not one fault at a time mid-run
    return True
