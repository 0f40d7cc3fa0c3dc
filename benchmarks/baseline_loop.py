"""Speed baseline only: DT mode 1 as a plain loop over runs, iterations and agents.

Calls the same onboard and MEC functions as the batch engine, but one agent at a time
(batch shape ``()``) from Python loops: no vectorisation over agents or runs. The MEC's
twin update and gbest selection run once per iteration over the swarm, the way a
per-message MEC would after collecting the round's uploads. Not used by the package.
"""

from __future__ import annotations

import time

import numpy as np

from gcs_mec.batch.engine import spawn
from gcs_mec.batch.modes import get_mode
from gcs_mec.batch.rng import run_generator
from gcs_mec.planner import DetourPlanner
from gcs_mec.twin.agent_twins import init_twin, select_gbest, twin_update
from link_emulator.delivery import per_at, transmit
from link_emulator.per_map import per_map
from uav_firmware_sim.brain import StepInputs, init_agents, observe, onboard_transition, params_from_mission
from uav_firmware_sim.brain.sensing import measure_distance_m, true_distance_m


def _planner(mission):
    return DetourPlanner(mission.grid, mission.config.planner, v_max_cells=mission.v_max_cells)


def run_dt1_loop(mission, n_agents: int, runs: int, seed: int, tau: int = 0, planner=None) -> list[dict]:
    """``runs`` dt1 runs, agent by agent. Returns per-run dicts (iterations, moves, ul_tx, dl_tx, converged)."""
    params = params_from_mission(mission)
    cfg = mission.config
    per_ul, per_dl = per_map(mission, "ul"), per_map(mission, "dl")
    planner = _planner(mission) if planner is None else planner
    leak = mission.leak_cell
    res = mission.grid.resolution_m
    slots = params.detour_slots
    out = []
    for run in range(runs):
        t0 = time.perf_counter()
        rng = run_generator(seed, get_mode("dt1").index, n_agents, tau, run)
        agents = [init_agents(p, slots) for p in spawn(mission, n_agents, seed, [run])[0]]
        twin = init_twin((), n_agents, tau)
        ul_tx = dl_tx = moves = 0
        converged = False
        it = 0
        for it in range(1, cfg.convergence.max_iterations + 1):
            ul_ok = np.zeros(n_agents, bool)
            pos = np.zeros((n_agents, 2), np.int64)
            dist = np.zeros(n_agents)
            assist = np.zeros(n_agents, bool)
            for i in range(n_agents):
                a = agents[i]
                d = measure_distance_m(a.pos, leak, res, cfg.sensor.distance_noise_m, rng)
                a = agents[i] = observe(a, d, params)
                pos[i], dist[i] = a.pos, d
                if a.located:  # DT: an agent at the leak stops uploading
                    continue
                ok, tries = transmit(per_at(per_ul, a.pos), rng, 1)
                ul_tx += int(tries)
                ul_ok[i] = bool(ok)
                assist[i] = bool(ok) and bool(a.assist_pending)
            twin = twin_update(twin, ul_ok, pos, dist, it - 1, tau)  # engine: t = 0 first
            g_cell, g_d, has = select_gbest(twin)
            for i in range(n_agents):
                a = agents[i]
                got = False
                if ul_ok[i] and has:
                    ok, tries = transmit(per_at(per_dl, a.pos), rng, 1)
                    dl_tx += int(tries)
                    got = bool(ok)
                det, dlen = None, None
                if got and assist[i]:
                    path = planner.plan(a.pos, g_cell)
                    if path is not None and len(path):
                        det = np.zeros(a.detour.shape, np.int64)
                        det[: len(path)] = path
                        dlen = np.int64(len(path))
                inputs = StepInputs(got_gbest=np.bool_(got), gbest=g_cell, gbest_d=g_d, detour=det, detour_len=dlen,
                                    may_request_assist=True, stationary_on_failure=False)
                a, o = onboard_transition(a, inputs, rng, params)
                agents[i] = a
                moves += int(o.moved)
            near = sum(float(true_distance_m(a.pos, leak, res)) <= cfg.convergence.radius_m for a in agents)
            if near >= cfg.convergence.threshold * n_agents:
                converged = True
                break
        out.append({"run": run, "iterations": it, "moves": moves, "ul_tx": ul_tx, "dl_tx": dl_tx,
                    "converged": converged, "wall_s": time.perf_counter() - t0})
    return out
