"""The MEC's evaluator: scores the converged share with ground truth (never used by the algorithm).

Swarm vehicles are scored as described in ``evaluate``; external (standard MAVLink) vehicles
that joined the run are scored by their own position telemetry (they have no ground truth
on Zenoh), so a mixed run only ends at the threshold when they are there too.
"""

from __future__ import annotations

import math

import numpy as np


def external_positions(c) -> dict[int, np.ndarray]:
    """Latest local position (m) of each guided external vehicle (joined, with a fix, not failed)."""
    fleet = getattr(c, "external", None)
    if fleet is None:
        return {}
    return {s: np.array([a.fix.east_m, a.fix.north_m], float) for s, a in sorted(fleet.agents.items())
            if a.fix is not None and a.phase != "failed"}


def _track_external(c, k: int, ext: dict, leak: np.ndarray) -> None:
    """Per external vehicle: the closest it came to the leak and the first round it was within the radius."""
    track = c.external_track
    for s, xy in ext.items():
        d = float(np.hypot(*(xy - leak)))
        t = track.setdefault(s, {"min_leak_distance_m": math.inf, "reached_radius_round": None})
        t["min_leak_distance_m"] = min(t["min_leak_distance_m"], round(d, 2))
        if d <= c.cfg.radius_m and t["reached_radius_round"] is None:
            t["reached_radius_round"] = k


def external_summary(c) -> dict[str, dict]:
    """Per external vehicle: its guidance status and final distance to the leak."""
    fleet = getattr(c, "external", None)
    if fleet is None:
        return {}
    leak = np.asarray(c.mission.config.leak.position_m, float)
    pos = external_positions(c)
    out = {}
    for s, st in fleet.statuses().items():
        d = float(np.hypot(*(pos[s] - leak))) if s in pos else math.nan
        out[str(s)] = {**st, "leak_distance_m": round(d, 2), "within_radius": bool(d <= c.cfg.radius_m),
                       **c.external_track.get(s, {})}
    return out


def evaluate(c, k: int) -> None:
    """Score the swarm (the evaluator, never used by the algorithm); record and report.

    MEC modes: round k's uploads carry p_k, the positions after transition k-1, so the
    share scored here is the batch engine's share after iteration k-1 (``scored_round``);
    agents that did not upload (located, or UL lost) are placed by ground truth. p2p
    (no uploads): ground truth at the round's end for everyone. Moves: a changed cell
    between an agent's successive reports, plus its last move before it fell silent
    (truth cell != last reported cell). Vehicles the MEC has marked lost (heartbeat time-out,
    not rejoined) are not scored: the share is over the vehicles still alive.
    """
    leak = np.asarray(c.mission.config.leak.position_m, float)
    truth = c.bus.truth_snapshot() if c.bus is not None else {}
    use_reports = c.mode.mec
    sysids, pos, score_xy = [], [], []
    lost = c.lost_sysids() if hasattr(c, "lost_sysids") else set()  # judged over the vehicles still alive
    for s in c.cfg.sysids:
        if s in lost:
            continue
        t_xy = np.array([truth[s]["x_m"], truth[s]["y_m"]], float) if s in truth else None
        rep = c.reports.get(s)
        r_cell = tuple(c.grid.cell_of(np.array([rep.x_m, rep.y_m])).tolist()) if rep is not None else None
        prev = c.last_cell.get(s)
        if r_cell is not None:
            if prev is not None and prev != r_cell:
                c.totals.moves_reported += 1
            c.last_cell[s] = r_cell
            c._silent.discard(s)
        elif t_xy is not None and prev is not None and s not in c._silent:
            c._silent.add(s)  # holding (located) or unheard: count its last move once, by truth
            if tuple(c.grid.cell_of(t_xy).tolist()) != prev:
                c.totals.moves_reported += 1
                c.last_cell[s] = tuple(c.grid.cell_of(t_xy).tolist())
        if use_reports and r_cell is not None:
            xy = c.grid.center_m(np.asarray(r_cell))
        elif t_xy is not None:
            xy = t_xy
        elif prev is not None:
            xy = c.grid.center_m(np.asarray(prev))
        else:
            continue
        score_xy.append(xy)
        if t_xy is not None:
            sysids.append(s)
            pos.append(t_xy)
    c.totals.moves = c.totals.moves_reported
    ext = external_positions(c)  # external vehicles that joined count in the share too (their own fixes)
    _track_external(c, k, ext, leak)
    sc = np.asarray(score_xy + list(ext.values()), float).reshape(-1, 2)
    cells = c.grid.cell_of(sc) if len(sc) else np.zeros((0, 2), np.int64)
    dist = np.hypot(*(c.grid.center_m(cells) - leak).T) if len(sc) else np.zeros(0)
    c.share = float((dist <= c.cfg.radius_m).sum()) / max(c.n - len(lost) + len(ext), 1)
    c.scored_round = k - 1 if use_reports else k
    pos_a = np.asarray(pos, float).reshape(-1, 2)
    tc = c.grid.cell_of(pos_a) if len(pos_a) else np.zeros((0, 2), np.int64)
    conv = (np.hypot(*(c.grid.center_m(tc) - leak).T) <= c.cfg.radius_m) if len(pos_a) else np.zeros(0, bool)
    c._update_counts()
    t = c.totals
    status = {"round": k, "share": c.share, "ul_tx": t.ul_tx, "ul_ok": t.ul_ok, "dl_tx": t.dl_tx,
              "dl_ok": t.dl_ok, "detours": t.detours, "drops": t.drops, "datagrams": t.datagrams,
              "reports": len(c.reports), "alive": len(c.registry.alive()), "lost": len(lost),
              "lag_s": round(c.lag_s, 4),
              "close_s": round(c.t_close_s - c.t_round0, 4),
              "first_report_s": round(c.t_first_report_s - c.t_round0, 4) if c.reports else None}
    c.history.append(status)
    if c.recorder is not None:
        g = c.grid.center_m(c.gbest_cell) if c.gbest_cell is not None else None
        c.recorder.log_round(k, c.clock.sim_s(), sysids, pos_a, conv, g, c.estimate_m, {
            "ul_tx": t.ul_tx, "ul_ok": t.ul_ok, "dl_tx": t.dl_tx, "dl_ok": t.dl_ok, "conv_share": c.share,
            "drops": t.drops, "detours": t.detours, "datagrams": t.datagrams})
        c.recorder.flush_packets()
    if c.on_status is not None:
        c.on_status(status)

def leak_estimate(c) -> np.ndarray:
    """Final leak estimate: multilateration on the synced twins, else the gbest cell centre."""
    if np.all(np.isfinite(c.estimate_m)):
        return c.estimate_m
    if c.gbest_cell is not None:
        return c.grid.center_m(c.gbest_cell)
    return np.array([math.nan, math.nan])
