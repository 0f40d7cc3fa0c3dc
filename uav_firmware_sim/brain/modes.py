"""The mode rules an agent follows: who it talks to, how often it retries, when it hovers,
and the peer-to-peer gbest rule. Onboard logic, so it lives here; the MEC and the batch
engine import it from here (the firmware never imports the ground station).

Modes (docs/study.md, "Modes and transmission counting"):
- ``dt1`` / ``rw1``: one upload attempt per round, one downlink attempt per delivered upload;
- ``dt2`` / ``rw2``: up to ``attempts_per_exchange`` attempts per direction, and an agent whose
  exchange still failed hovers this round (``stationary_on_failure``);
- ``p2p``: no MEC; every agent exchanges its state with every peer and takes the best heard
  (:func:`peer_gbest`).
DT modes have the obstacle twin (detour assistance); rw modes agent twins only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mode:
    name: str
    index: int  # seed key component (dt1 0, dt2 1, p2p 2, rw1 3, rw2 4)
    mec: bool  # agent twins on the MEC (gbest selection)
    obstacle_twin: bool  # DT detour assistance
    retries: bool  # dt2 / rw2 retry semantics

    @property
    def stationary_on_failure(self) -> bool:
        """dt2/rw2: hover in a round whose exchange failed."""
        return self.retries

    @property
    def holds_in_outage(self) -> bool:
        """The MEC gone (no round tick for several rounds): dt2/rw2 hold and keep retrying their
        upload every round; dt1/rw1 go on alone (local PSO with the cached gbest, then the
        random walk), as the paper's communication-failure rule says."""
        return self.retries and self.mec

    @property
    def may_request_assist(self) -> bool:
        """DT modes: a trapped agent asks the obstacle twin for a detour."""
        return self.obstacle_twin


MODES: dict[str, Mode] = {
    m.name: m
    for m in (
        Mode("dt1", 0, True, True, False),
        Mode("dt2", 1, True, True, True),
        Mode("p2p", 2, False, False, False),
        Mode("rw1", 3, True, False, False),
        Mode("rw2", 4, True, False, True),
    )
}


def get_mode(name: str) -> Mode:
    try:
        return MODES[name]
    except KeyError:
        raise ValueError(f"unknown mode {name!r} (choose from {', '.join(MODES)})") from None


def attempts_per_exchange(mode: Mode, n_agents: int, retries_cfg) -> int:
    """Attempts per direction per round: 1, or 1 + retries (n-2 by default) in dt2/rw2."""
    if not mode.retries:
        return 1
    extra = n_agents - 2 if retries_cfg == "n-2" else int(retries_cfg)
    return 1 + max(int(extra), 0)


def downlink_attempts(mode: Mode, n_agents: int, retries_cfg, dt2_retry: str = "ul_dl") -> int:
    """Downlink attempts per round to an agent whose upload succeeded: as many as the uplink's
    (``twin.dt2_retry = "ul_dl"``, ours) or one (``"ul"``, the paper: only uploads retry)."""
    return attempts_per_exchange(mode, n_agents, retries_cfg) if dt2_retry == "ul_dl" else 1


def peer_gbest(heard, pos, d, gbest, gbest_d, has_gbest):
    """The p2p gbest rule: best of the peers heard, the agent's own reading and its memory.

    ``heard`` (B, N_recv, N_send) bool (the diagonal is ignored: an agent's own reading enters
    as such), ``pos`` (B, N, 2) and ``d`` (B, N) this round's positions and readings of all
    agents, ``gbest``/``gbest_d``/``has_gbest`` (B, N[, 2]) the receivers' memory. Ties go to
    the lower sender index, then own reading beats memory only when strictly better.
    Returns ``(gbest (B, N, 2) int64, gbest_d (B, N))``.
    """
    heard = np.asarray(heard, dtype=bool)
    pos = np.asarray(pos, dtype=np.int64)
    d = np.asarray(d, dtype=float)
    n = pos.shape[-2]
    heard = heard & ~np.eye(n, dtype=bool)
    perm = np.argsort(d, axis=-1, kind="stable")  # senders by reading
    rank = np.empty(perm.shape, dtype=np.int64)
    np.put_along_axis(rank, perm, np.broadcast_to(np.arange(n, dtype=np.int64), perm.shape), axis=-1)
    first = np.where(heard, rank[..., None, :], n).min(axis=-1)  # (B, j) best rank heard, n = none
    any_heard = first < n
    k = np.take_along_axis(perm, np.minimum(first, n - 1), axis=-1)  # sender index
    kd = np.where(any_heard, np.take_along_axis(d, k, axis=-1), np.inf)
    kp = np.take_along_axis(pos, k[..., None], axis=-2)
    best_d = np.where(np.asarray(has_gbest, bool), np.asarray(gbest_d, float), np.inf)
    best_p = np.asarray(gbest, dtype=np.int64)
    own_better = d < best_d
    best_d = np.where(own_better, d, best_d)
    best_p = np.where(own_better[..., None], pos, best_p)
    peer_better = kd < best_d
    best_d = np.where(peer_better, kd, best_d)
    best_p = np.where(peer_better[..., None], kp, best_p)
    return best_p, best_d


__all__ = ["MODES", "Mode", "attempts_per_exchange", "get_mode", "peer_gbest"]
