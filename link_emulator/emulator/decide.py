"""The bs edge's decisions for a batch of transmissions: fate, delay and release time.

The bs edge hands over every transmission that arrived since the last batch. Draws are
made per random stream, vectorised: one ``FateModel.draw`` (one ``delivery.transmit``) per
(vehicle, stream) and one block of latency uniforms per (vehicle, latency stream), each over
that stream's transmissions in arrival order, so the values are exactly those of one call
per datagram (a Generator's ``random(k)`` is ``k`` calls of ``random()``). The swarm
exchanges' keyed datagrams (``FateModel.keyed``: counter-based draws keyed by round and
attempt) are drawn one by one, in arrival order, with their payload. Release times keep
the order per vehicle and direction (per sender-receiver pair for peer copies) with
:func:`release_times_s`. Nothing here does I/O; one thread (the bs edge's decider) owns it.

A transmission is a tuple ``(direction, sysid, peer, info, payload, ingress_t_s)``:
direction ``up``/``down``/``peer``; ``sysid`` the vehicle (the sender for peer); ``peer`` 250
(MEC) or the receiving vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from link_emulator.delivery import single_attempt_ok
from missions.schema import Latency

from .fate import FateModel
from .latency import latency_from_u, release_times_s

# direction -> (fate stream, PER direction, latency stream)
_ONE_LEG = {"up": ("up", "ul", "lat_up"), "down": ("down", "dl", "lat_down")}


class BatchDecider:
    """Fates, delays and order-keeping release times of transmission batches."""

    SCALAR_RELEASES = 24  # an ordering stream with at most this many in a batch: float path per packet

    def __init__(self, fate: FateModel, latency: Latency, *, speedup: float = 1.0, latency_enabled: bool = True,
                 faults=None) -> None:
        self.fate, self.latency, self.faults = fate, latency, faults  # faults: faults.FaultSchedule
        self.speedup, self.latency_enabled = speedup, latency_enabled
        self._prev_release: dict[tuple, float] = {}
        up, down = latency.uplink, latency.downlink  # rows: up, down, peer (UL leg + DL leg)
        self._fixed = np.array([[up.fixed_s, 0.0], [down.fixed_s, 0.0], [up.fixed_s, down.fixed_s]])
        self._jitter = np.array([[up.jitter_s, 0.0], [down.jitter_s, 0.0], [up.jitter_s, down.jitter_s]])

    def decide(self, txs: Sequence[tuple]) -> tuple[list[bool], list[float], list[float], tuple[list, list]]:
        """``(delivered, release_t_s, per, (peer_ul_ok, peer_dl_ok))`` of ``txs``, in order.

        ``per`` of a peer copy is ``1 - (1 - PER_ul)(1 - PER_dl)``; release times of lost
        transmissions are computed but hold up nothing.
        """
        n = len(txs)
        per = [0.0] * n
        codes = [0] * n  # row of _LEG_TABLE: 0 up, 1 down, 2 peer
        fate_groups: dict[tuple, tuple[list, list]] = {}
        lat_groups: dict[tuple, list] = {}
        order_groups: dict[tuple, list] = {}
        fate = self.fate
        override = fate.per_override
        pers = None if override is not None else fate.pers(_per_pairs(txs))  # the batch's PER lookups at once
        jobs: list[tuple] = []  # keyed fates (one counter-based draw per datagram), decided after the loop
        slots: list[tuple[int, int]] = []  # (tx index, leg: 0 one-leg, 1 peer UL, 2 peer DL) of each job
        for i, (direction, sysid, peer, info, payload, _t) in enumerate(txs):
            is_keyed = fate.keyed(info.msg)  # keyed: one counter-based draw per datagram, by round and attempt
            rnd = fate.round_of(payload, info.msg) if is_keyed else None
            if direction == "peer":
                p_ul, p_dl = (override, override) if pers is None else (pers[(sysid, "ul")], pers[(peer, "dl")])
                if rnd is not None:
                    jobs += [(sysid, "peer_ul", p_ul, rnd, peer), (peer, "peer_dl", p_dl, rnd, sysid)]
                    slots += [(i, 1), (i, 2)]
                elif is_keyed:  # no round in it: the stream draws, here in arrival order (as FateModel.draw)
                    _keyed_unrounded(fate, i, sysid, peer, p_ul, p_dl, slots, jobs)
                else:
                    _append(fate_groups, (sysid, "peer_ul"), i, p_ul)
                    _append(fate_groups, (peer, "peer_dl"), i, p_dl)
                per[i] = 1.0 - (1.0 - p_ul) * (1.0 - p_dl)
                codes[i] = 2
                lat_groups.setdefault((sysid, "lat_peer", 2), []).append(i)
                order_groups.setdefault(("peer", sysid, peer), []).append(i)
                continue
            stream, per_dir, lat_stream = _ONE_LEG[direction]
            p = override if pers is None else pers[(sysid, per_dir)]
            if rnd is not None:
                jobs.append((sysid, stream, p, rnd, None))
                slots.append((i, 0))
            elif is_keyed:
                slots.append((i, 0))
                jobs.append(bool(fate.draw(sysid, stream, p)))
            else:
                _append(fate_groups, (sysid, stream), i, p)
            per[i] = p
            codes[i] = 0 if direction == "up" else 1
            lat_groups.setdefault((sysid, lat_stream, 1), []).append(i)
            order_groups.setdefault((direction, sysid), []).append(i)
        ok, legs = self._fates(n, fate_groups)
        _apply_keyed(fate, jobs, slots, ok, legs)
        if self.faults is not None:  # after every draw: an outage shifts no other datagram's draws
            self.faults.apply(txs, ok)
        delay = self._delays(n, codes, lat_groups).tolist()
        t_rel = self._release_times(txs, ok, delay, order_groups)
        return ok, t_rel, per, legs

    def _release_times(self, txs: Sequence[tuple], ok: list, delay: list, order_groups: dict) -> list[float]:
        """Order-keeping release times per ordering stream (``release_times_s``), in batch order."""
        t_rel = [0.0] * len(txs)
        reorder, prev_release = self.latency.reorder, self._prev_release
        for key, idx in order_groups.items():
            prev = prev_release.get(key, -math.inf)
            if len(idx) <= self.SCALAR_RELEASES:  # plain floats, one by one: cheaper than numpy for a few
                for i in idx:
                    t_rel[i], prev = release_times_s(txs[i][5], delay[i], prev, reorder, ok[i])
                prev_release[key] = prev
                continue
            t, prev_release[key] = release_times_s([txs[i][5] for i in idx], [delay[i] for i in idx], prev,
                                                   reorder, [ok[i] for i in idx])
            for i, t_i in zip(idx, t.tolist()):
                t_rel[i] = t_i
        return t_rel

    def _fates(self, n: int, groups: dict) -> tuple[list[bool], tuple[list, list]]:
        """The unkeyed fates: each stream's uniforms drawn in arrival order (``random(k)`` is
        ``k`` calls of ``random()``, as ``FateModel.draw`` makes them), then one
        ``delivery.single_attempt_ok`` (what ``transmit`` decides for one try) over the whole batch."""
        ok = [True] * n
        ul_ok: list[bool] = []
        dl_ok: list[bool] = []
        if not groups:
            return ok, (ul_ok, dl_ok)
        rngs = self.fate.rngs
        pers: list[float] = []
        for (vehicle, stream), (idx, p) in groups.items():
            pers.extend(p)
        u = np.concatenate([rngs[vehicle][stream].random(len(idx)) for (vehicle, stream), (idx, _) in groups.items()])
        got = single_attempt_ok(np.array(pers), u).tolist()  # = transmit_u(per, u, attempts=1)[0]; PERs come from per_at / a validated --per
        pos = 0
        for (_vehicle, stream), (idx, _) in groups.items():
            seg = got[pos:pos + len(idx)]
            pos += len(idx)
            for i, g in zip(idx, seg):
                if not g:
                    ok[i] = False
            if stream == "peer_ul":
                ul_ok.extend(seg)
            elif stream == "peer_dl":
                dl_ok.extend(seg)
        return ok, (ul_ok, dl_ok)

    def _delays(self, n: int, codes: list[int], groups: dict) -> np.ndarray:
        """Uniforms drawn per stream (in order), delays computed once for the batch. Always
        drawn, so the streams do not depend on ``latency_enabled``."""
        u = np.zeros((n, 2))
        rngs = self.fate.rngs
        if len(groups) == 1:  # one stream (a batch of one): no gathering
            (vehicle, stream, n_legs), idx = next(iter(groups.items()))
            u[idx, :n_legs] = rngs[vehicle][stream].random((len(idx), n_legs))
        else:
            rows: tuple[list, list] = ([], [])  # by leg count: the rows, and each stream's draws
            draws: tuple[list, list] = ([], [])
            for (vehicle, stream, n_legs), idx in groups.items():
                rows[n_legs - 1].extend(idx)
                draws[n_legs - 1].append(rngs[vehicle][stream].random((len(idx), n_legs)))
            for legs in (1, 2):  # one scatter per leg count, not one per stream
                if rows[legs - 1]:
                    u[rows[legs - 1], :legs] = np.concatenate(draws[legs - 1])
        if not self.latency_enabled:
            return np.zeros(n)
        d = latency_from_u(self._fixed[codes], self._jitter[codes], u, self.speedup)
        return d[:, 0] + d[:, 1]  # a one-leg row's second column is 0 (fixed 0, jitter 0)


def _per_pairs(txs: Sequence[tuple]) -> dict:
    """The ``(sysid, direction)`` PER lookups of a batch, each once (an ordered set)."""
    pairs: dict = {}
    for direction, sysid, peer, *_ in txs:
        if direction == "up":
            pairs[(sysid, "ul")] = None
        elif direction == "down":
            pairs[(sysid, "dl")] = None
        else:
            pairs[(sysid, "ul")] = None
            pairs[(peer, "dl")] = None
    return pairs


def _keyed_unrounded(fate: FateModel, i: int, sysid: int, peer: int, p_ul: float, p_dl: float, slots: list,
                     jobs: list) -> None:
    """A swarm exchange's peer copy without a readable round: both legs from the vehicles'
    streams at once, in arrival order (what ``FateModel.draw`` does for it)."""
    jobs += [bool(fate.draw(sysid, "peer_ul", p_ul)), bool(fate.draw(peer, "peer_dl", p_dl))]
    slots += [(i, 1), (i, 2)]


def _apply_keyed(fate: FateModel, jobs: list, slots: list, ok: list, legs: tuple[list, list]) -> None:
    """Decide the keyed jobs (``FateModel.keyed_fates``; a bool is a fate already drawn) and
    set ``ok``; peer legs are appended to ``legs`` after the unkeyed ones, in arrival order."""
    if not jobs:
        return
    todo = [k for k, job in enumerate(jobs) if not isinstance(job, bool)]
    fates = [job if isinstance(job, bool) else None for job in jobs]
    for k, f in zip(todo, fate.keyed_fates([jobs[k] for k in todo]) if todo else []):
        fates[k] = f
    peer_ok: dict[int, bool] = {}
    for (i, leg), f in zip(slots, fates):
        if leg == 0:
            ok[i] = f
            continue
        legs[leg - 1].append(f)
        peer_ok[i] = peer_ok.get(i, True) and f
    for i, f in peer_ok.items():
        ok[i] = f


def _append(groups: dict, key: tuple, i: int, per: float) -> None:
    entry = groups.get(key)
    if entry is None:
        groups[key] = ([i], [per])
    else:
        entry[0].append(i)
        entry[1].append(per)
