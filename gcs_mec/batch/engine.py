"""Batch Monte Carlo engine: all agents of many runs stepped together as (R, N, ...) arrays.

Per iteration: sense -> observe -> mode round (UL, twin, gbest, DL) -> detours for the
assistance requests that got through -> onboard transition. A run stops at the first
iteration where the share of agents within ``convergence.radius_m`` of the leak (true
positions) reaches ``convergence.threshold``, or at ``max_iterations``; finished runs are
dropped from the arrays. Every random number is a counter-based draw keyed by (seed, run,
agent, iteration, purpose, attempt) (``missions.draws``, docs/study.md "Determinism"), the
same numbers the SITL vehicles and the link emulator draw, so rows do not depend on
batching or on the number of worker processes. ``per`` replaces the PER maps by a constant.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from functools import lru_cache

import numpy as np

from gcs_mec.batch import _p2p_jit
from gcs_mec.batch.modes import attempts_per_exchange, get_mode, mec_round, p2p_round
from uav_firmware_sim.brain.modes import downlink_attempts
from gcs_mec.twin import init_twin, multilaterate
from gcs_mec.twin import small_fleet as sf
from link_emulator.per_map import per_map
from missions.draws import KeyedDraws, spawn_agents
from missions.loader import spawn_cells
from uav_firmware_sim.brain import StepInputs, init_agents, observe, onboard_transition, params_from_mission
from uav_firmware_sim.brain.sensing import measure_distance_m, true_distance_m
from uav_firmware_sim.brain import _jit as brain_jit
from uav_firmware_sim.brain.state import take

log = logging.getLogger("gcs_mec.batch.engine")

ROW_FIELDS = (
    "mode", "n_agents", "tau", "run", "seed", "converged", "iterations", "moves", "ul_tx", "dl_tx",
    "ul_ok", "dl_ok", "conv_fraction", "estimate_error_m", "detours", "wall_s",
)


@lru_cache(maxsize=8)
def _planner_for(mission):
    from gcs_mec.planner import make_planner

    return make_planner(mission.grid, mission.config.planner, v_max_cells=mission.v_max_cells)


@lru_cache(maxsize=8)
def _spawn_cells(mission) -> np.ndarray:
    return spawn_cells(mission.grid, mission.config.spawn.min_m, mission.config.spawn.max_m)


@lru_cache(maxsize=8)
def _ring_cells(mission, ring_m: tuple) -> np.ndarray:
    cells = _spawn_cells(mission)
    d = np.linalg.norm(mission.grid.center_m(cells) - np.asarray(mission.config.leak.position_m), axis=-1)
    return cells[(d >= ring_m[0]) & (d <= ring_m[1])]


def spawn(mission, n_agents: int, seed: int, runs, ring_m: tuple | None = None) -> np.ndarray:
    """(R, n) distinct free cells per run, drawn uniformly in the spawn box (``ring_m``: only
    those (r_min, r_max) metres from the leak); the SITL hosts call the same
    ``missions.draws.spawn_agents``."""
    cells = _spawn_cells(mission) if ring_m is None else _ring_cells(mission, tuple(ring_m))
    return spawn_agents(cells, n_agents, seed, runs)


def per_maps(mission, per: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(UL, DL) PER maps, or constant maps of ``per`` (``sweep --per``, the SITL's ``--per``)."""
    if per is None:
        return per_map(mission, "ul"), per_map(mission, "dl")
    if not 0.0 <= float(per) <= 1.0:
        raise ValueError(f"per must be in [0, 1], got {per}")
    const = np.full(mission.grid.shape, float(per))
    return const, const


class _Sim:
    """Arrays of the active runs of one (mode, n_agents, tau) configuration."""

    def __init__(self, mission, mode_name: str, n_agents: int, tau: int, runs, seed: int, planner=None,
                 per: float | None = None, small_fleet: sf.SmallFleetConfig | None = None,
                 spawn_ring_m: tuple | None = None):
        self.mission = mission
        self.mode = get_mode(mode_name)
        self.n = int(n_agents)
        self.tau = int(tau)
        self.params = params_from_mission(mission)
        cfg = mission.config
        self.res = mission.grid.resolution_m
        self.leak_cell = mission.leak_cell
        self.leak_m = np.asarray(cfg.leak.position_m, dtype=float)
        self.noise = cfg.sensor.distance_noise_m
        self.radius = cfg.convergence.radius_m
        self.threshold = cfg.convergence.threshold
        self.max_it = cfg.convergence.max_iterations
        self.attempts = attempts_per_exchange(self.mode, self.n, cfg.twin.retries_dt2)
        self.dl_attempts = downlink_attempts(self.mode, self.n, cfg.twin.retries_dt2, cfg.twin.dt2_retry)
        self.per_ul, self.per_dl = per_maps(mission, per)
        self.planner = planner if planner is not None or not self.mode.obstacle_twin else _planner_for(mission)
        self.runs = np.asarray(list(runs), dtype=np.int64)
        self.rr = KeyedDraws(int(seed), self.runs[:, None], np.arange(self.n))
        # p2p: the compiled round draws the peer legs itself (modes._draws_inside), not prefetched
        link = {"ul": 1, "dl": 1} if self.mode.mec else {} if _p2p_jit.AVAILABLE else {"peer_ul": self.n, "peer_dl": self.n}
        # the compiled transition draws "pso" / "walk" itself where the rules use them (not prefetched)
        move = {} if brain_jit.AVAILABLE else {"pso": 6, "walk": 2 * self.params.rw_candidates}
        self.draw_counts = {"sensor": 1, **move, **link}
        pos = spawn(mission, self.n, seed, self.runs, spawn_ring_m)
        self.agents = init_agents(pos, self.params.detour_slots)
        self.twin = init_twin((len(self.runs),), self.n, self.tau)
        # small fleets (beyond the paper, off unless asked): the MEC guides to its estimate
        self.sf = small_fleet if small_fleet is not None and self.mode.mec and small_fleet.active(self.n) else None
        self.sf_state = sf.init_small_fleet((len(self.runs),), self.n, self.sf) if self.sf is not None else None
        z = lambda: np.zeros(len(self.runs), dtype=np.int64)  # noqa: E731
        self.ul_tx, self.dl_tx, self.ul_ok, self.dl_ok, self.moves, self.detours = z(), z(), z(), z(), z(), z()
        self.t = 0
        self._true_m = None  # true_distance_m of the agents' cells (the last convergence test)

    def step(self):
        """One iteration for every active run; returns the converged share per run."""
        a = self.agents
        rr = self.rr.at(self.t).prefetch(self.draw_counts)  # one Philox pass per iteration
        d = measure_distance_m(a.pos, self.leak_cell, self.res, self.noise, rr, self._true_m)
        a = observe(a, d, self.params)
        if self.mode.mec:
            self.twin, rnd = mec_round(self.mode, self.twin, a, self.per_ul, self.per_dl, rr, self.t, self.tau, self.attempts,
                                       self.dl_attempts)
        else:
            rnd = p2p_round(a, self.per_ul, self.per_dl, rr)
        det, dlen = None, None
        if rnd.assist_rx.any() and self.sf is None:
            a = self._detours_in_place(a, rnd)
        elif rnd.assist_rx.any():
            det = np.zeros(a.detour.shape, dtype=np.int64)
            dlen = np.zeros(a.detour_len.shape, dtype=np.int64)
            req = np.argwhere(rnd.assist_rx)  # all requests of this iteration in one batched query
            paths = self.planner.plan_many(a.pos[req[:, 0], req[:, 1]], rnd.gbest[req[:, 0], req[:, 1]])
            for (r, i), path in zip(req, paths):
                if path is not None and len(path):
                    det[r, i, : len(path)] = path
                    dlen[r, i] = len(path)
            self.detours += (dlen > 0).sum(-1)
        if self.sf is not None:
            det, dlen = self._small_fleet(a, rnd, det, dlen)
        inputs = StepInputs(
            got_gbest=rnd.got_gbest, gbest=rnd.gbest, gbest_d=rnd.gbest_d, detour=det, detour_len=dlen,
            may_request_assist=self.mode.obstacle_twin, stationary_on_failure=self.mode.retries,
        )
        a, out = onboard_transition(a, inputs, rr, self.params)
        self.agents = a
        self.ul_tx += rnd.ul_tx
        self.dl_tx += rnd.dl_tx
        self.ul_ok += rnd.ul_ok
        self.dl_ok += rnd.dl_ok
        self.moves += out.moved.sum(-1)
        self.t += 1
        self._true_m = true_distance_m(a.pos, self.leak_cell, self.res)  # also the next reading's distance
        return self.conv_share()

    def _detours_in_place(self, a, rnd):
        """Plan the detours of this iteration's assistance requests (one batched query) and
        write them into the agents' detour arrays: what ``onboard_transition`` does with
        ``StepInputs.detour`` (a new detour replaces the agent's and restarts at waypoint 0),
        without the (R, N, slots, 2) input array and its full-array merge. The engine owns
        these arrays (no other state shares them), so they are updated in place."""
        req = np.argwhere(rnd.assist_rx)
        way, lens = self.planner.plan_arrays(a.pos[req[:, 0], req[:, 1]], rnd.gbest[req[:, 0], req[:, 1]])
        has = lens > 0
        if not has.any():
            return a
        own = {k: v if v.flags.writeable else v.copy()
               for k, v in (("detour", a.detour), ("detour_len", a.detour_len), ("detour_idx", a.detour_idx))}
        r, i, k = req[has, 0], req[has, 1], lens[has]
        slots = own["detour"].shape[-2]
        way = way[has]
        if way.shape[1] != slots:  # the agents' detour slots differ from the planner's waypoint cap
            way = np.concatenate([way, np.zeros((len(way), max(slots - way.shape[1], 0), 2), way.dtype)], 1)[:, :slots]
            k = np.minimum(k, slots)
        own["detour"][r, i] = np.where(np.arange(slots)[None, :, None] < k[:, None, None], way, 0)
        own["detour_len"][r, i] = k
        own["detour_idx"][r, i] = 0
        np.add.at(self.detours, r, 1)
        return replace(a, **own)

    def _small_fleet(self, a, rnd, det, dlen):
        """Readings that reached the twin this iteration -> guidance riding on the downlink."""
        fresh = (self.twin.t_sync == self.t - self.tau) & (self.t >= self.tau)
        g = self.mission.grid
        self.sf_state = sf.record(self.sf_state, fresh, g.center_m(self.twin.pos), self.twin.d)
        following = a.detour_idx < a.detour_len
        self.sf_state, gd = sf.guide(self.sf_state, g, a.pos, a.located, rnd.got_gbest, following, self.sf,
                                     self.params.v_max_cells)
        sdet, slen, planned = sf.detour_arrays(gd, a.pos, self.planner, self.params.detour_slots)
        self.detours += planned.sum(-1)
        if det is None:
            return sdet, slen
        return np.where((slen > 0)[..., None, None], sdet, det), np.where(slen > 0, slen, dlen)

    def conv_share(self, mask=None):
        """Share of each run's agents within the convergence radius of the leak (true positions)."""
        d = self._true_m if self._true_m is not None else true_distance_m(self.agents.pos, self.leak_cell, self.res)
        return ((d if mask is None else d[mask]) <= self.radius).mean(-1)

    def estimate_error(self, mask=None):
        """Leak-estimate error (m) of the active runs, or of the runs ``mask`` selects (a run's
        estimate uses its own readings only: finishing runs need not pay for the others)."""
        g = self.mission.grid
        sel = slice(None) if mask is None else np.flatnonzero(mask)
        if self.mode.mec:
            pos, d, valid = self.twin.pos[sel], self.twin.d[sel], self.twin.t_sync[sel] >= 0
            fallback = self.twin.best_cell[sel]
        else:
            pos, d = self.agents.pos[sel], self.agents.d[sel]
            valid = np.ones(d.shape, bool)
            gd = self.agents.gbest_d[sel]
            fallback = self.agents.gbest[sel][np.arange(len(gd)), np.argmin(gd, -1)]
        est, _ = multilaterate(g.center_m(pos), np.where(valid, d, np.nan))
        if self.sf is not None:  # the small-fleet rule's estimate uses every reading, not the last ones
            sf_est = sf.leak_estimate(self.sf_state, self.sf)[0][sel]
            est = np.where(np.isnan(sf_est), est, sf_est)
        est = np.where(np.isnan(est), g.center_m(fallback), est)
        return np.linalg.norm(est - self.leak_m, axis=-1)

    def keep(self, mask):
        self.agents = take(self.agents, mask)
        self.twin = take(self.twin, mask)
        self.rr = self.rr.subset(mask)
        if self.sf_state is not None:
            self.sf_state = take(self.sf_state, mask)
        self.runs = self.runs[mask]
        self._true_m = None if self._true_m is None else self._true_m[mask]
        for k in ("ul_tx", "dl_tx", "ul_ok", "dl_ok", "moves", "detours"):
            setattr(self, k, getattr(self, k)[mask])


def run_batch(mission, mode: str, n_agents: int, tau: int, runs, seed: int, planner=None,
              per: float | None = None, small_fleet: sf.SmallFleetConfig | None = None,
              spawn_ring_m: tuple | None = None) -> list[dict]:
    """Simulate ``runs`` (run indices) of one configuration; one result dict per run, in run order.

    ``per``: a constant packet error rate instead of the mission's PER maps; ``small_fleet``:
    the MEC's small-fleet rule (``gcs_mec.twin.small_fleet``) for sizes it covers (None: the
    paper's behaviour); ``spawn_ring_m``: start (r_min, r_max) m from the leak."""
    t0 = time.perf_counter()
    sim = _Sim(mission, mode, n_agents, tau, runs, seed, planner, per, small_fleet, spawn_ring_m)
    rows: dict[int, dict] = {}
    iters = 0

    def finish(mask, converged: bool):
        share = sim.conv_share(mask)
        err = sim.estimate_error(mask)
        for j, r in enumerate(sim.runs[mask]):
            k = np.flatnonzero(mask)[j]
            rows[int(r)] = {
                "mode": mode, "n_agents": int(n_agents), "tau": int(tau), "run": int(r), "seed": int(seed),
                "converged": bool(converged), "iterations": int(sim.t), "moves": int(sim.moves[k]),
                "ul_tx": int(sim.ul_tx[k]), "dl_tx": int(sim.dl_tx[k]), "ul_ok": int(sim.ul_ok[k]),
                "dl_ok": int(sim.dl_ok[k]), "conv_fraction": float(share[j]), "estimate_error_m": float(err[j]),
                "detours": int(sim.detours[k]),
            }

    while len(sim.runs) and sim.t < sim.max_it:
        share = sim.step()
        iters += len(sim.runs)
        done = share >= sim.threshold
        if done.any():
            finish(done, True)
            sim.keep(~done)
    if len(sim.runs):
        finish(np.ones(len(sim.runs), bool), False)
    wall = (time.perf_counter() - t0) / max(len(rows), 1)
    log.debug("%s n=%d tau=%d: %d runs, %d run-iterations, %.3f s/run", mode, n_agents, tau, len(rows), iters, wall)
    out = [rows[int(r)] for r in runs]
    for row in out:
        row["wall_s"] = round(wall, 6)
    return out


def run_trace(mission, mode: str, n_agents: int, seed: int, run: int = 0, tau: int = 0, until_threshold: bool = True,
              per: float | None = None, small_fleet: sf.SmallFleetConfig | None = None,
              spawn_ring_m: tuple | None = None) -> dict:
    """Per-iteration arrays of one run: positions (T+1, N, 2) cells (row 0 = spawn), gbest (T+1, 2)
    (the MEC's best-so-far, or the best agent's gbest in p2p), converged share (T+1,)."""
    sim = _Sim(mission, mode, n_agents, tau, [run], seed, per=per, small_fleet=small_fleet, spawn_ring_m=spawn_ring_m)
    pos, gb, share = [sim.agents.pos[0].copy()], [sim.agents.pos[0][0].copy()], [float(sim.conv_share()[0])]
    while sim.t < sim.max_it:
        s = float(sim.step()[0])
        pos.append(sim.agents.pos[0].copy())
        if sim.mode.mec:
            gb.append(sim.twin.best_cell[0].copy())
        else:
            gb.append(sim.agents.gbest[0, int(np.argmin(sim.agents.gbest_d[0]))].copy())
        share.append(s)
        if until_threshold and s >= sim.threshold:
            break
    gb[0] = gb[1] if len(gb) > 1 else gb[0]
    return {
        "positions": np.array(pos), "gbest": np.array(gb), "converged_share": np.array(share),
        "leak_cell": np.asarray(mission.leak_cell), "mode": mode, "n_agents": int(n_agents), "seed": int(seed),
        "run": int(run), "tau": int(tau),
    }


__all__ = ["ROW_FIELDS", "per_maps", "run_batch", "run_trace", "spawn"]
