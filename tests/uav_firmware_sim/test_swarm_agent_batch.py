"""AgentBatch: one vectorised brain call for many agents gives each agent what its own call gives."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from missions import builtin_mission, load_mission
from missions.draws import KeyedDraws
from uav_firmware_sim.agent_batch import AgentBatch
from uav_firmware_sim.brain import StepInputs, init_agents, observe, onboard_transition, params_from_mission
from uav_firmware_sim.brain.sensing import measure_distance_m
from uav_firmware_sim.host import spawn_points_m

N, ROUNDS, SEED, RUN = 12, 14, 7, 3


@pytest.fixture(scope="module")
def mission():
    return load_mission(builtin_mission("paper_plant"))


def _inputs(rng, st, leak_cell, k, slots, may, stat):
    """What reached one agent in round k: a gbest most rounds, now and then a detour."""
    got = bool(rng.random() < 0.7)
    gbest = np.asarray(leak_cell, np.int64) + rng.integers(-30, 31, 2) if got else st.gbest
    det = dlen = None
    if rng.random() < 0.2:
        n = int(rng.integers(1, 5))
        det = np.zeros((slots, 2), np.int64)
        det[:n] = np.asarray(st.pos) + np.cumsum(rng.integers(-1, 2, (n, 2)), axis=0)
        dlen = np.int64(n)
    return StepInputs(got_gbest=np.bool_(got), gbest=np.asarray(gbest, np.int64),
                      gbest_d=np.float64(rng.uniform(0, 50) if got else st.gbest_d),
                      detour=det, detour_len=dlen, may_request_assist=may, stationary_on_failure=stat)


def _equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name)), equal_nan=True)
               for f in fields(a))


@pytest.fixture
def kernel_calls(monkeypatch):
    """Counts of the compiled step kernel's and the compiled draws' calls."""
    from missions import _draws_jit
    from uav_firmware_sim.brain import _jit_step

    calls = {"step": 0, "draws": 0}

    def counted(name, fn):
        def call(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return call

    monkeypatch.setattr(_jit_step, "transition", counted("step", _jit_step.transition))
    monkeypatch.setattr(_draws_jit, "unit_blocks", counted("draws", _draws_jit.unit_blocks))
    return calls


@pytest.mark.parametrize("may, stat, jit", [(True, False, False), (False, True, False),  # dt1-like, rw2-like
                                            (True, False, True), (False, True, True)])
def test_batched_rounds_equal_one_call_per_agent(mission, may, stat, jit, kernel_calls):
    """``jit``: a host of many vehicles (compiled kernels for every batch size, N below
    ``_jit_step.MIN_AGENTS``) gives each agent what its own numpy call gives."""
    from uav_firmware_sim.brain import _jit, _jit_step

    if jit and not _jit.AVAILABLE:
        pytest.skip("numba not installed")
    assert N < _jit_step.MIN_AGENTS
    batch = AgentBatch(jit=jit)
    params = batch.params_for(mission)
    noise = float(mission.config.sensor.distance_noise_m)
    cells = mission.grid.cell_of(spawn_points_m(mission, N, SEED, RUN))
    own = [init_agents(c, params.detour_slots) for c in cells]  # one B = () call per agent (reference)
    batched = list(own)
    draws = [KeyedDraws(SEED, np.int64(RUN), np.int64(i)) for i in range(N)]
    rng = np.random.default_rng(0)
    moves = 0
    for k in range(ROUNDS):
        got: dict[int, object] = {}
        for i in range(N):
            d = measure_distance_m(own[i].pos, mission.leak_cell, mission.grid.resolution_m, noise, draws[i].at(k))
            own[i] = observe(own[i], d, params)
            batch.observe(params, mission, noise, draws[i], k, batched[i], lambda s, i=i: got.__setitem__(i, s))
        assert len(got) == 0 and batch.pending()  # deferred until the flush
        batch.flush()
        assert all(_equal(got[i], own[i]) for i in range(N)), k
        batched = [got[i] for i in range(N)]
        outs: dict[int, tuple] = {}
        for i in range(N):
            inp = _inputs(rng, own[i], mission.leak_cell, k, params.detour_slots, may, stat)
            own[i], out = onboard_transition(own[i], inp, draws[i].at(k), params)
            moves += int(out.moved)
            batch.step(params, draws[i], k, batched[i], inp, lambda s, o, i=i, out=out: outs.__setitem__(i, (s, o, out)))
        batch.flush()
        for i in range(N):
            s, o, ref = outs[i]
            assert _equal(s, own[i]) and _equal(o, ref), (k, i)
        batched = [outs[i][0] for i in range(N)]
    assert moves > N  # the agents really moved (PSO, walks, detours)
    assert batch.calls == 2 * ROUNDS and batch.agent_calls == 2 * ROUNDS * N
    # the batched calls took the kernels (one step kernel per round; the sensor and, in the
    # numpy reference's steps, no other draw) only when asked; the reference never did
    assert kernel_calls == ({"step": ROUNDS, "draws": ROUNDS} if jit else {"step": 0, "draws": 0})


def test_continuations_chain_and_immediate_mode_runs_at_once(mission):
    batch = AgentBatch()
    params = batch.params_for(mission)
    assert batch.params_for(mission) is params  # one object: jobs group by it
    st = init_agents(mission.grid.cell_of(spawn_points_m(mission, 1, 0))[0], params.detour_slots)
    order = []
    draws = KeyedDraws(0, np.int64(0), np.int64(0))

    def observed(s):  # a continuation that asks for the next call: it runs in the same flush
        order.append("observed")
        inp = StepInputs(got_gbest=np.bool_(False), gbest=s.gbest, gbest_d=s.gbest_d)
        batch.step(params, draws, 0, s, inp, lambda s2, out: order.append("stepped"))

    batch.observe(params, mission, 1.0, draws, 0, st, observed)
    batch.flush()
    assert order == ["observed", "stepped"] and not batch.pending()
    now = AgentBatch(immediate=True)
    seen = []
    now.observe(now.params_for(mission), mission, 1.0, draws, 0, st, seen.append)
    assert len(seen) == 1 and not now.pending()


def test_compiled_switch_holds_in_its_block_and_thread_only():
    """``brain.use_compiled`` is scoped: nothing leaks to other threads or past the block (a vehicle
    host's numpy-only calls never turn a batch-engine test in the same process off its kernels)."""
    import threading

    from uav_firmware_sim.brain import _jit, use_compiled

    assert _jit.enabled() == _jit.AVAILABLE
    other = []
    with use_compiled(False):
        assert not _jit.enabled()
        t = threading.Thread(target=lambda: other.append(_jit.enabled()))
        t.start()
        t.join()
        with use_compiled(True):
            assert _jit.enabled() == _jit.AVAILABLE
        assert not _jit.enabled()
    assert other == [_jit.AVAILABLE] and _jit.enabled() == _jit.AVAILABLE


class _Compiled(Exception):
    pass


def test_host_batches_stay_on_numpy_batch_engine_calls_stay_compiled(mission, monkeypatch):
    from uav_firmware_sim.brain import _jit, _jit_step, validation

    if not _jit.AVAILABLE:
        pytest.skip("numba not installed")

    def compiled(*args, **kwargs):
        raise _Compiled

    monkeypatch.setattr(_jit_step, "transition", compiled)
    monkeypatch.setattr(validation, "_blocked_compiled", compiled)
    params = params_from_mission(mission)
    n = 2 * _jit_step.MIN_AGENTS
    cells = mission.grid.cell_of(spawn_points_m(mission, n, SEED, RUN))
    st = observe(init_agents(cells, params.detour_slots), np.full(n, 40.0), params)
    draws = KeyedDraws(SEED, np.int64(RUN), np.arange(n, dtype=np.int64))
    inp = StepInputs(got_gbest=np.ones(n, bool), gbest=np.broadcast_to(mission.leak_cell, (n, 2)),
                     gbest_d=np.full(n, 1.0), may_request_assist=True)
    with pytest.raises(_Compiled):  # the batch engine's call shape: the compiled kernels
        onboard_transition(st, inp, draws.at(0), params)
    with pytest.raises(_Compiled):
        validation.segment_blocked(mission.grid, cells, np.roll(cells, 1, axis=0))
    for jit, expect in ((False, n), (True, 0)):  # a host's AgentBatch: numpy unless asked (jit=True)
        batch, done = AgentBatch(jit=jit), []
        for i in range(n):
            s = type(st)(**{f.name: getattr(st, f.name)[i] for f in fields(st)})
            batch.step(params, KeyedDraws(SEED, np.int64(RUN), np.int64(i)), 0, s,
                       StepInputs(got_gbest=np.bool_(True), gbest=mission.leak_cell, gbest_d=np.float64(1.0)),
                       lambda s2, out: done.append(out))
        batch.flush()  # a failed group is logged, not raised (the host loop goes on)
        assert len(done) == expect and batch.calls == (1 if expect else 0)
    assert _jit.enabled()


def test_warm_up_once_per_mission_and_a_failed_warm_up_keeps_numpy(monkeypatch):
    """The CLI warms before its links file and the host asks again: the second call is the
    first's answer (no second warm-up call). A warm-up whose brain call fails says False (the
    host stays on numpy) instead of raising."""
    from uav_firmware_sim import agent_batch

    if not agent_batch._jit.AVAILABLE:
        pytest.skip("numba not installed")
    ok_mission, bad_mission = load_mission(builtin_mission("paper_plant")), load_mission(builtin_mission("paper_plant"))
    assert agent_batch.warm_up(ok_mission) is True
    calls = []
    monkeypatch.setattr(agent_batch, "_warm_up", lambda m: calls.append(m) or True)
    assert agent_batch.warm_up(ok_mission) is True and calls == []
    monkeypatch.undo()

    def fail(self, js):
        raise RuntimeError("kernel broke")

    monkeypatch.setattr(AgentBatch, "_step_many", fail)
    assert agent_batch.warm_up(bad_mission) is False
