"""Agent digital twins on the MEC: p_hat_i^t = p_i^(t - tau_i), and the gbest selection.

Each agent's successful uploads go into a ring buffer of length H = tau_max + 1 stamped
with their iteration. At iteration t the twin of agent i synchronises the upload stamped
t - tau_i if there was one (otherwise it keeps its previous synchronised state). The
gbest is the synchronised position with the least synchronised distance, kept as the
best-so-far: it survives the agent moving away, leaving or no longer uploading.
Batch shape: any leading ``B`` before the agent axis ``N``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TwinState:
    ring_pos: np.ndarray  # (B, N, H, 2) int64
    ring_d: np.ndarray  # (B, N, H) float
    ring_t: np.ndarray  # (B, N, H) int64 stamp, -1 empty
    pos: np.ndarray  # (B, N, 2) synchronised position p_hat
    d: np.ndarray  # (B, N) synchronised distance d_hat (inf: never synchronised)
    t_sync: np.ndarray  # (B, N) stamp of the synchronised sample (-1: none)
    best_cell: np.ndarray  # (B, 2) best-so-far gbest
    best_d: np.ndarray  # (B,)
    has_best: np.ndarray  # (B,) bool


def init_twin(batch_shape: tuple, n_agents: int, tau_max: int = 0) -> TwinState:
    """Empty twins for ``n_agents`` agents; ``tau_max`` bounds the synchronisation delay."""
    b = tuple(batch_shape)
    h = int(tau_max) + 1
    return TwinState(
        ring_pos=np.zeros(b + (n_agents, h, 2), dtype=np.int64),
        ring_d=np.full(b + (n_agents, h), np.inf),
        ring_t=np.full(b + (n_agents, h), -1, dtype=np.int64),
        pos=np.zeros(b + (n_agents, 2), dtype=np.int64),
        d=np.full(b + (n_agents,), np.inf),
        t_sync=np.full(b + (n_agents,), -1, dtype=np.int64),
        best_cell=np.zeros(b + (2,), dtype=np.int64),
        best_d=np.full(b, np.inf),
        has_best=np.zeros(b, dtype=bool),
    )


def twin_update(twin: TwinState, ul_ok, pos, d, t: int, tau=0) -> TwinState:
    """Store this iteration's successful uploads and synchronise the samples of t - tau_i.

    ``ul_ok`` (B, N) bool, ``pos`` (B, N, 2), ``d`` (B, N), ``tau`` scalar or (B, N) ints.
    """
    h = twin.ring_t.shape[-1]
    ok = np.asarray(ul_ok, dtype=bool)
    slot = t % h
    ring_pos = twin.ring_pos.copy()
    ring_d = twin.ring_d.copy()
    ring_t = twin.ring_t.copy()
    ring_pos[..., slot, :] = np.where(ok[..., None], pos, ring_pos[..., slot, :])
    ring_d[..., slot] = np.where(ok, d, ring_d[..., slot])
    ring_t[..., slot] = np.where(ok, t, ring_t[..., slot])

    tau_a = np.broadcast_to(np.asarray(tau, dtype=np.int64), ok.shape)
    if np.any(tau_a >= h):
        raise ValueError(f"tau {int(tau_a.max())} exceeds the twin's history ({h - 1})")
    want = t - tau_a
    s = (want % h)[..., None]
    got_t = np.take_along_axis(ring_t, s, axis=-1)[..., 0]
    fresh = (got_t == want) & (want >= 0)
    got_d = np.take_along_axis(ring_d, s, axis=-1)[..., 0]
    got_p = np.take_along_axis(ring_pos, s[..., None], axis=-2)[..., 0, :]
    syn_pos = np.where(fresh[..., None], got_p, twin.pos)
    syn_d = np.where(fresh, got_d, twin.d)
    syn_t = np.where(fresh, want, twin.t_sync)

    cand_d = np.where(fresh, got_d, np.inf)
    k = np.argmin(cand_d, axis=-1)
    kd = np.take_along_axis(cand_d, k[..., None], axis=-1)[..., 0]
    kp = np.take_along_axis(got_p, k[..., None, None], axis=-2)[..., 0, :]
    better = kd < twin.best_d
    return TwinState(
        ring_pos=ring_pos,
        ring_d=ring_d,
        ring_t=ring_t,
        pos=syn_pos,
        d=syn_d,
        t_sync=syn_t,
        best_cell=np.where(better[..., None], kp, twin.best_cell),
        best_d=np.where(better, kd, twin.best_d),
        has_best=twin.has_best | better,
    )


def select_gbest(twin: TwinState):
    """``(gbest_cell (B, 2), gbest_d (B,), has_gbest (B,))``: the best-so-far synchronised state."""
    return twin.best_cell, twin.best_d, twin.has_best


def synced(twin: TwinState):
    """Synchronised (positions (B, N, 2), distances (B, N), valid (B, N)) for the estimate."""
    return twin.pos, twin.d, twin.t_sync >= 0


__all__ = ["TwinState", "init_twin", "select_gbest", "synced", "twin_update"]
