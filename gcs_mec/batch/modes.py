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

from gcs_mec.batch import _mec_jit, _p2p_jit
from gcs_mec.twin import select_gbest, twin_update
from link_emulator.delivery import per_at, single_attempt_ok, transmit
from missions.draws import for_purpose, undrawn
from uav_firmware_sim.brain.modes import MODES, Mode, attempts_per_exchange, get_mode, peer_gbest

__all__ = ["MODES", "Mode", "RoundResult", "attempts_per_exchange", "get_mode", "mec_round", "p2p_round"]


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


def mec_round(mode: Mode, twin, agents, per_ul, per_dl, rng, t: int, tau, attempts: int, dl_attempts: int | None = None,
              _jit_ok: bool = True):
    """dt1/dt2/rw1/rw2 round over (R, N) agents. Returns ``(twin, RoundResult)``.

    ``dl_attempts`` (default ``attempts``): downlink attempts to each agent whose upload
    succeeded; 1 is the paper's dt2 rule (``twin.dt2_retry = "ul"``: only uploads retry).
    Rounds of at least ``_mec_jit.MIN_AGENTS`` agents (scalar ``tau``) run the compiled single
    pass of :mod:`gcs_mec.batch._mec_jit` (same results); this code (``_jit_ok=False``) is
    the reference."""
    if _jit_ok and _mec_jit.AVAILABLE and agents.d.ndim == 2 and agents.d.size >= _mec_jit.MIN_AGENTS \
            and np.ndim(tau) == 0:
        return _mec_round_compiled(mode, twin, agents, per_ul, per_dl, rng, t, tau, attempts, dl_attempts)
    uploading = ~agents.located
    a = np.where(uploading, attempts, 0)
    ul_ok, ul_tries = transmit(per_at(per_ul, agents.pos), for_purpose(rng, "ul"), a)
    twin = twin_update(twin, ul_ok, agents.pos, agents.d, t, tau)
    gbest, gd, has = select_gbest(twin)
    dl_a = np.where(ul_ok & has[..., None], attempts if dl_attempts is None else dl_attempts, 0)
    dl_ok, dl_tries = transmit(per_at(per_dl, agents.pos), for_purpose(rng, "dl"), dl_a)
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


def _mec_round_compiled(mode, twin, agents, per_ul, per_dl, rng, t, tau, attempts, dl_attempts):
    h = twin.ring_t.shape[-1]
    if int(tau) >= h:
        raise ValueError(f"tau {int(tau)} exceeds the twin's history ({h - 1})")
    u_ul = for_purpose(rng, "ul").random(agents.d.shape)  # the reference's draws, in its order
    u_dl = for_purpose(rng, "dl").random(agents.d.shape)
    dl_att = attempts if dl_attempts is None else dl_attempts
    twin, got, assist_rx, counts = _mec_jit.mec_exchange(twin, agents, per_ul, u_ul, per_dl, u_dl, t, int(tau), int(attempts),
                                                         int(dl_att), mode.obstacle_twin)
    gbest, gd, _ = select_gbest(twin)
    n = agents.d.shape[-1]
    return twin, RoundResult(
        got_gbest=got,
        gbest=np.broadcast_to(gbest[..., None, :], gbest.shape[:-1] + (n, 2)),
        gbest_d=np.broadcast_to(gd[..., None], gd.shape + (n,)),
        assist_rx=assist_rx, ul_tx=counts[:, 0], dl_tx=counts[:, 1], ul_ok=counts[:, 2], dl_ok=counts[:, 3],
    )


def p2p_round(agents, per_ul, per_dl, rng, _jit_ok: bool = True):
    """Peer-to-peer round: gbest per agent = best of the peers heard, its own reading and memory.

    Every ordered pair (receiver j, sender i != j) makes one try per leg (one UL try at the
    sender's PER, one DL try at the receiver's PER), so the tries are exactly n(n-1) per
    direction and only the successes are random: one uniform per pair and leg, u > PER
    (:func:`link_emulator.delivery.single_attempt_ok`, the one-attempt case of ``transmit``).
    Keyed draws (missions.draws): the sender leg of pair (j, i) is uniform j of sender i's
    "peer_ul" key, the receiver leg uniform i of receiver j's "peer_dl" key (a plain Generator
    draws the sender legs (n, n) then the receiver legs (n, n)).

    Rounds of at least ``_p2p_jit.MIN_PAIRS`` pairs run the compiled single pass of
    :mod:`gcs_mec.batch._p2p_jit` (same results); this code (``_jit_ok=False``) is the reference.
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
    pairs = np.full(batch, n * (n - 1), dtype=np.int64)
    jit = _jit_ok and _p2p_jit.AVAILABLE and int(np.prod(batch, dtype=np.int64)) * n * n >= _p2p_jit.MIN_PAIRS
    if jit and _draws_inside(rng, batch + (n,)):
        best_p, best_d, ul_ok, dl_ok = _p2p_jit.p2p_exchange_keyed(rng, send_per, recv_per, pos, d, agents.gbest,
                                                                   agents.gbest_d, agents.has_gbest)
        return _p2p_result(best_p, best_d, pairs, ul_ok, dl_ok)
    u_sender = for_purpose(rng, "peer_ul").random(size=batch + (n, n))  # [i, j] of sender i
    u_recv = for_purpose(rng, "peer_dl").random(size=batch + (n, n))  # [j, i] of receiver j
    if jit:
        best_p, best_d, ul_ok, dl_ok = _p2p_jit.p2p_exchange(send_per, recv_per, u_sender, u_recv, pos, d, agents.gbest,
                                                             agents.gbest_d, agents.has_gbest)
        return _p2p_result(best_p, best_d, pairs, ul_ok, dl_ok)
    u_send = np.swapaxes(u_sender, -1, -2)  # [j, i] of sender i
    s_ok = single_attempt_ok(send_per[..., None, :], u_send)
    s_ok &= off
    r_ok = single_attempt_ok(recv_per[..., :, None], u_recv)
    heard = r_ok
    heard &= s_ok  # (R, j, i); the diagonal is False through s_ok
    best_p, best_d = peer_gbest(heard, pos, d, agents.gbest, agents.gbest_d, agents.has_gbest)
    return _p2p_result(best_p, best_d, pairs, np.count_nonzero(s_ok.reshape(batch + (-1,)), axis=-1).astype(np.int64),
                       np.count_nonzero(heard.reshape(batch + (-1,)), axis=-1).astype(np.int64))


def _draws_inside(rng, batch_shape) -> bool:
    """Keyed draws whose peer uniforms are not pre-drawn: the compiled round draws them itself
    (the batch engine leaves "peer_ul" / "peer_dl" out of its prefetch for that)."""
    return undrawn(rng, ("peer_ul", "peer_dl"), batch_shape)


def _p2p_result(best_p, best_d, pairs, ul_ok, dl_ok) -> RoundResult:
    return RoundResult(
        got_gbest=np.ones(best_d.shape, dtype=bool),
        gbest=best_p,
        gbest_d=best_d,
        assist_rx=np.zeros(best_d.shape, dtype=bool),
        ul_tx=pairs,
        dl_tx=pairs.copy(),
        ul_ok=ul_ok,
        dl_ok=dl_ok,
    )
