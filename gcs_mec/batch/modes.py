"""The paper's five modes: who talks to whom each round, and how transmissions are counted.

One *round* = one PSO iteration. Counting (attempts, retries included):
- ``dt1`` / ``rw1``: every agent that has not located the leak makes one upload attempt
  (UL); the MEC makes one downlink attempt (DL) to each agent whose upload succeeded.
- ``dt2`` / ``rw2``: as mode 1, but each failed attempt is retried up to n-2 times
  (``twin.retries_dt2``), in both directions; every attempt counts. An agent whose
  exchange still failed hovers this round (``stationary_on_failure``).
- ``p2p``: no MEC. Every agent (located ones too) sends its state to each of the n-1
  others: one UL per ordered pair (the sender's leg, PER at the sender) and one DL per
  ordered pair (the receiver's leg, PER at the receiver): n(n-1) each per round. A pair
  delivers when both legs succeed.
DT modes (dt1, dt2) have the obstacle twin: a trapped agent's assistance request rides on
its next upload and the detour on the downlink (no extra transmissions). rw modes have
agent twins only (gbest selection), p2p neither: trapped agents random-walk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_mec.twin import select_gbest, twin_update
from link_emulator.delivery import per_at, single_attempt_ok, transmit


@dataclass(frozen=True)
class Mode:
    name: str
    index: int  # seed spawn_key component
    mec: bool  # agent twins on the MEC (gbest selection)
    obstacle_twin: bool  # DT detour assistance
    retries: bool  # dt2 / rw2 retry semantics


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


@dataclass(frozen=True)
class RoundResult:
    got_gbest: np.ndarray  # (R, N)
    gbest: np.ndarray  # (R, N, 2)
    gbest_d: np.ndarray  # (R, N)
    assist_rx: np.ndarray  # (R, N) request received and the reply can be delivered
    ul_tx: np.ndarray  # (R,)
    dl_tx: np.ndarray
    ul_ok: np.ndarray
    dl_ok: np.ndarray


def mec_round(mode: Mode, twin, agents, per_ul, per_dl, rng, t: int, tau, attempts: int, dl_attempts: int | None = None):
    """dt1/dt2/rw1/rw2 round over (R, N) agents. Returns ``(twin, RoundResult)``.

    ``dl_attempts`` (default ``attempts``): downlink attempts to each agent whose upload
    succeeded; 1 is the paper's dt2 rule (``twin.dt2_retry = "ul"``: only uploads retry)."""
    uploading = ~agents.located
    a = np.where(uploading, attempts, 0)
    ul_ok, ul_tries = transmit(per_at(per_ul, agents.pos), rng, a)
    twin = twin_update(twin, ul_ok, agents.pos, agents.d, t, tau)
    gbest, gd, has = select_gbest(twin)
    dl_a = np.where(ul_ok & has[..., None], attempts if dl_attempts is None else dl_attempts, 0)
    dl_ok, dl_tries = transmit(per_at(per_dl, agents.pos), rng, dl_a)
    n = agents.pos.shape[-2]
    res = RoundResult(
        got_gbest=dl_ok,
        gbest=np.broadcast_to(gbest[..., None, :], gbest.shape[:-1] + (n, 2)),
        gbest_d=np.broadcast_to(gd[..., None], gd.shape + (n,)),
        assist_rx=agents.assist_pending & ul_ok & dl_ok if mode.obstacle_twin else np.zeros_like(dl_ok),
        ul_tx=ul_tries.sum(-1),
        dl_tx=dl_tries.sum(-1),
        ul_ok=ul_ok.sum(-1),
        dl_ok=dl_ok.sum(-1),
    )
    return twin, res


def p2p_round(agents, per_ul, per_dl, rng):
    """Peer-to-peer round: gbest per agent = best of the peers heard, its own reading and memory.

    Every ordered pair (receiver j, sender i != j) makes one try per leg (one UL try at the
    sender's PER, one DL try at the receiver's PER), so the tries are exactly n(n-1) per
    direction and only the successes are random: one uniform per pair and leg, u > PER
    (:func:`link_emulator.delivery.single_attempt_ok`, the one-attempt case of ``transmit``).
    The draws per run are the sender legs (n, n) then the receiver legs (n, n), as two
    ``transmit`` calls on (R, n, n) would draw them.
    """
    pos, d = agents.pos, agents.d
    n = pos.shape[-2]
    batch = pos.shape[:-2]
    off = ~np.eye(n, dtype=bool)  # [receiver j, sender i]
    send_per = per_at(per_ul, pos)  # (R, N) sender i
    recv_per = per_at(per_dl, pos)  # (R, N) receiver j
    for p in (send_per, recv_per):
        if p.size and not (float(p.min()) >= 0.0 and float(p.max()) <= 1.0):
            raise ValueError("per must be in [0, 1]")
    u = rng.random(size=batch + (2, n, n))
    s_ok = single_attempt_ok(send_per[..., None, :], u[..., 0, :, :])
    s_ok &= off
    r_ok = single_attempt_ok(recv_per[..., :, None], u[..., 1, :, :])
    heard = r_ok
    heard &= s_ok  # (R, j, i); the diagonal is False through s_ok
    # best peer heard = first heard sender in order of increasing reading (stable: ties -> lower index)
    perm = np.argsort(d, axis=-1, kind="stable")  # (R, N) senders by reading
    rank = np.empty(perm.shape, dtype=np.int16 if n < 32767 else np.int64)
    np.put_along_axis(rank, perm, np.arange(n, dtype=rank.dtype)[None, :] if rank.ndim > 1 else np.arange(n, dtype=rank.dtype), axis=-1)
    first = np.where(heard, rank[..., None, :], n).min(axis=-1)  # (R, j) best rank heard, n = none
    any_heard = first < n
    k = np.take_along_axis(perm, np.minimum(first, n - 1).astype(np.int64), axis=-1)  # sender index
    kd = np.where(any_heard, np.take_along_axis(d, k, axis=-1), np.inf)
    kp = np.take_along_axis(pos, k[..., None], axis=-2)  # (R, N, 2)
    # own reading and own memory
    best_d, best_p = agents.gbest_d, agents.gbest
    has = agents.has_gbest
    best_d = np.where(has, best_d, np.inf)
    own_better = d < best_d
    best_d = np.where(own_better, d, best_d)
    best_p = np.where(own_better[..., None], pos, best_p)
    peer_better = kd < best_d
    best_d = np.where(peer_better, kd, best_d)
    best_p = np.where(peer_better[..., None], kp, best_p)
    pairs = np.full(batch, n * (n - 1), dtype=np.int64)
    res = RoundResult(
        got_gbest=np.ones(d.shape, dtype=bool),
        gbest=best_p,
        gbest_d=best_d,
        assist_rx=np.zeros(d.shape, dtype=bool),
        ul_tx=pairs,
        dl_tx=pairs.copy(),
        ul_ok=np.count_nonzero(s_ok.reshape(batch + (-1,)), axis=-1).astype(np.int64),
        dl_ok=np.count_nonzero(heard.reshape(batch + (-1,)), axis=-1).astype(np.int64),
    )
    return res
