"""The bs edge's decisions for a batch of transmissions: fate, delay and release time.

The bs edge hands over every transmission that arrived since the last batch. Draws are
made per random stream, vectorised: one ``FateModel.draw`` (one ``delivery.transmit``) per
(vehicle, stream) and one ``draw_latency_s`` per (vehicle, latency stream), each over that
stream's transmissions in arrival order, so the values are exactly those of one call per
datagram (a Generator's ``random(k)`` is ``k`` calls of ``random()``). Release times keep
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

from missions.schema import Latency

from .fate import FateModel
from .latency import latency_from_u, release_times_s

# direction -> (fate stream, PER direction, latency stream)
_ONE_LEG = {"up": ("up", "ul", "lat_up"), "down": ("down", "dl", "lat_down")}


class BatchDecider:
    """Fates, delays and order-keeping release times of transmission batches."""

    def __init__(self, fate: FateModel, latency: Latency, *, speedup: float = 1.0, latency_enabled: bool = True) -> None:
        self.fate, self.latency = fate, latency
        self.speedup, self.latency_enabled = speedup, latency_enabled
        self._prev_release: dict[tuple, float] = {}
        self._legs = {1: {"lat_up": (latency.uplink,), "lat_down": (latency.downlink,)},
                      2: {"lat_peer": (latency.uplink, latency.downlink)}}

    def decide(self, txs: Sequence[tuple]) -> tuple[list[bool], list[float], list[float], tuple[list, list]]:
        """``(delivered, release_t_s, per, (peer_ul_ok, peer_dl_ok))`` of ``txs``, in order.

        ``per`` of a peer copy is ``1 - (1 - PER_ul)(1 - PER_dl)``; release times of lost
        transmissions are computed but hold up nothing.
        """
        n = len(txs)
        per = np.empty(n)
        fate_groups: dict[tuple, tuple[list, list]] = {}
        lat_groups: dict[tuple, list] = {}
        order_groups: dict[tuple, list] = {}
        fate = self.fate
        for i, (direction, sysid, peer, _info, _payload, _t) in enumerate(txs):
            if direction == "peer":
                p_ul, p_dl = fate.per(sysid, "ul"), fate.per(peer, "dl")
                _append(fate_groups, (sysid, "peer_ul"), i, p_ul)
                _append(fate_groups, (peer, "peer_dl"), i, p_dl)
                per[i] = 1.0 - (1.0 - p_ul) * (1.0 - p_dl)
                lat_groups.setdefault((sysid, "lat_peer", 2), []).append(i)
                order_groups.setdefault(("peer", sysid, peer), []).append(i)
                continue
            stream, per_dir, lat_stream = _ONE_LEG[direction]
            p = fate.per(sysid, per_dir)
            _append(fate_groups, (sysid, stream), i, p)
            per[i] = p
            lat_groups.setdefault((sysid, lat_stream, 1), []).append(i)
            order_groups.setdefault((direction, sysid), []).append(i)
        ok, legs = self._fates(n, fate_groups)
        delay = self._delays(n, lat_groups)
        t_in = np.fromiter((tx[5] for tx in txs), dtype=float, count=n)
        t_rel = np.empty(n)
        reorder = self.latency.reorder
        for key, idx in order_groups.items():
            t, self._prev_release[key] = release_times_s(
                t_in[idx], delay[idx], self._prev_release.get(key, -math.inf), reorder, ok[idx])
            t_rel[idx] = t
        return ok.tolist(), t_rel.tolist(), per.tolist(), legs

    def _fates(self, n: int, groups: dict) -> tuple[np.ndarray, tuple[list, list]]:
        ok = np.ones(n, dtype=bool)
        ul_ok: list[bool] = []
        dl_ok: list[bool] = []
        for (vehicle, stream), (idx, pers) in groups.items():
            got = np.atleast_1d(self.fate.draw(vehicle, stream, np.array(pers)))
            ok[idx] &= got
            if stream == "peer_ul":
                ul_ok.extend(got.tolist())
            elif stream == "peer_dl":
                dl_ok.extend(got.tolist())
        return ok, (ul_ok, dl_ok)

    def _delays(self, n: int, groups: dict) -> np.ndarray:
        """Uniforms drawn per stream (in order), delays computed once for the batch. Always
        drawn, so the streams do not depend on ``latency_enabled``."""
        u = np.zeros((n, 2))
        fixed = np.zeros((n, 2))
        jitter = np.zeros((n, 2))
        rngs = self.fate.rngs
        for (vehicle, stream, n_legs), idx in groups.items():
            u[idx, :n_legs] = rngs[vehicle][stream].random((len(idx), n_legs))
            legs = self._legs[n_legs][stream]
            fixed[idx, :n_legs] = [leg.fixed_s for leg in legs]
            jitter[idx, :n_legs] = [leg.jitter_s for leg in legs]
        if not self.latency_enabled:
            return np.zeros(n)
        d = latency_from_u(fixed, jitter, u, self.speedup)
        return d[:, 0] + d[:, 1]  # a one-leg row's second column is 0 (fixed 0, jitter 0)


def _append(groups: dict, key: tuple, i: int, per: float) -> None:
    entry = groups.get(key)
    if entry is None:
        groups[key] = ([i], [per])
    else:
        entry[0].append(i)
        entry[1].append(per)
