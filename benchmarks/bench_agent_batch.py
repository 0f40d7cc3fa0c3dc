"""CPU of a vehicle host's brain calls (``AgentBatch``) against the batch size, numpy or compiled.

    python benchmarks/bench_agent_batch.py [--agents 1,3,12,83] [--rounds 300]

m agents of the paper plant (the first m spawn cells of a 1,000-agent swarm) run rounds of
sense + ``observe`` then ``onboard_transition`` with a gbest, each agent's call deferred and all
m run as one batch (``AgentBatch.flush``), as a host runs the agents whose frames came in one
pass of its loop. A round's ticks reach a host spread over the link emulator's latency, so its
batches are small (a few to ~12 agents at n = 1,000). Prints the thread CPU time per call and
per agent of both kinds, on the numpy path (``AgentBatch()``) and on the compiled kernels of a
host of many vehicles (``AgentBatch(jit=True)`` after ``agent_batch.warm_up``), and checks that
both give the same cells.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from missions import builtin_mission, load_mission
from missions.draws import KeyedDraws
from uav_firmware_sim.agent_batch import AgentBatch, warm_up
from uav_firmware_sim.brain import StepInputs, init_agents
from uav_firmware_sim.host import spawn_points_m


def run(mission, m: int, rounds: int, jit: bool) -> tuple[float, float, list]:
    """(observe, step) thread CPU seconds per call over ``rounds`` rounds after 20 of warm-up, and the final cells."""
    batch = AgentBatch(jit=jit)
    params = batch.params_for(mission)
    cells = mission.grid.cell_of(spawn_points_m(mission, 1000, 0, 0))[:m]
    states = [init_agents(np.asarray(c, dtype=np.int64), params.detour_slots) for c in cells]
    draws = [KeyedDraws(0, np.int64(0), np.int64(i)) for i in range(m)]
    noise = float(mission.config.sensor.distance_noise_m)
    gbest = StepInputs(got_gbest=np.bool_(True), gbest=np.asarray(mission.leak_cell, dtype=np.int64),
                       gbest_d=np.float64(10.0), may_request_assist=True)

    def put(i, state, *_):
        states[i] = state

    cpu = np.zeros(2)
    for k in range(20 + rounds):
        for i in range(m):
            batch.observe(params, mission, noise, draws[i], k, states[i], lambda s, i=i: put(i, s))
        t0 = time.thread_time()
        batch.flush()
        t1 = time.thread_time()
        for i in range(m):
            batch.step(params, draws[i], k, states[i], gbest, lambda s, o, i=i: put(i, s))
        t2 = time.thread_time()
        batch.flush()
        t3 = time.thread_time()
        if k >= 20:
            cpu += (t1 - t0, t3 - t2)
    return cpu[0] / rounds, cpu[1] / rounds, [s.pos.tolist() for s in states]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="1,3,12,83", help="batch sizes, comma-separated")
    ap.add_argument("--rounds", type=int, default=300)
    a = ap.parse_args()
    mission = load_mission(builtin_mission("paper_plant"))
    compiled = warm_up(mission)
    print(f"{'agents':>6} {'path':>8} {'observe us/call':>15} {'/agent':>7} {'step us/call':>12} {'/agent':>7}")
    for m in (int(x) for x in a.agents.split(",")):
        cells = None
        for jit in (False, True) if compiled else (False,):
            obs, step, got = run(mission, m, a.rounds, jit)
            if cells is not None and got != cells:
                raise SystemExit("compiled and numpy paths differ")
            cells = got
            print(f"{m:>6} {'compiled' if jit else 'numpy':>8} {obs * 1e6:>15.1f} {obs * 1e6 / m:>7.1f} "
                  f"{step * 1e6:>12.1f} {step * 1e6 / m:>7.1f}", flush=True)


if __name__ == "__main__":
    main()
