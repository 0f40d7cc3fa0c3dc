"""Counter-based random numbers both worlds share: Philox4x32-10 keyed by purpose.

Every random number of a run is a pure function of
``(seed, run, agent, iteration, purpose, attempt, index)`` (docs/study.md, "Determinism"), so
the batch engine (vectorised over runs x agents) and the networked processes (one vehicle,
one datagram at a time) draw the very same numbers without sharing a generator's state,
and no result depends on the order of draws, on batching or on which runs are still active.

Layout of one Philox4x32-10 block (Salmon et al., SC'11; the Random123 generator that
numpy's ``Philox`` implements in its 4x64 variant): key = (seed mod 2^32, seed >> 32),
counter = (c0, iteration, agent, run) with ``c0 = purpose << 24 | attempt << 8 | block``.
One block gives four 32-bit words; a draw of ``count`` uniforms uses blocks 0, 1, ... and
maps word w to ``(w + 0.5) / 2^32`` in (0, 1) (never 0, so ``log u`` is finite).
``attempt`` (0..65535) numbers the tries of one exchange (the batch draws attempt 0 and
takes the geometric number of tries from it, see ``link_emulator.delivery``); a peer leg is
uniform number ``j`` (the other agent's index) of its agent's key. ``iteration`` is the PSO iteration (round) t; spawn uses iteration 0.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

PURPOSES: dict[str, int] = {
    "spawn": 1, "sensor": 2, "pso": 3, "walk": 4, "ul": 5, "dl": 6, "peer_ul": 7, "peer_dl": 8,
}

_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = 0x9E3779B9, 0xBB67AE85
_MASK = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_ROUNDS = 10


def philox4x32(c0, c1, c2, c3, k0: int, k1: int) -> tuple[np.ndarray, ...]:
    """Philox4x32-10 of counters (broadcast uint32 values held in uint64) under key (k0, k1)."""
    c0, c1, c2, c3 = np.broadcast_arrays(*(np.asarray(c, dtype=np.uint64) for c in (c0, c1, c2, c3)))
    for r in range(_ROUNDS):
        key0 = np.uint64((k0 + r * _W0) & 0xFFFFFFFF)
        key1 = np.uint64((k1 + r * _W1) & 0xFFFFFFFF)
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0 = (p1 >> _S32) ^ c1 ^ key0
        c1 = p1 & _MASK
        c2 = (p0 >> _S32) ^ c3 ^ key1
        c3 = p0 & _MASK
    return c0, c1, c2, c3


def purpose_id(purpose: str) -> int:
    try:
        return PURPOSES[purpose]
    except KeyError:
        raise ValueError(f"unknown draw purpose {purpose!r} (one of {', '.join(PURPOSES)})") from None


def uniforms(seed: int, run, agent, iteration, purpose: str, attempt=0, count: int = 1) -> np.ndarray:
    """Uniforms in (0, 1) of shape ``broadcast(run, agent, iteration, attempt) + (count,)``."""
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed must be in [0, 2^64), got {seed}")
    att = np.asarray(attempt, dtype=np.int64)
    if att.size and (int(att.min()) < 0 or int(att.max()) > 0xFFFF):
        raise ValueError("attempt must be in 0..65535")
    blocks = -(-int(count) // 4)
    if blocks > 256:
        raise ValueError("at most 1024 uniforms per draw")
    shape = np.broadcast_shapes(np.shape(run), np.shape(agent), np.shape(iteration), att.shape)
    c0 = (np.uint64(purpose_id(purpose) << 24) | (att.astype(np.uint64) << np.uint64(8)))[..., None] \
        | np.arange(blocks, dtype=np.uint64)
    exp = lambda a: np.asarray(a, dtype=np.int64).astype(np.uint64)[..., None] & _MASK  # noqa: E731
    words = philox4x32(c0, exp(iteration), exp(agent), exp(run), seed & 0xFFFFFFFF, seed >> 32)
    w = np.stack(words, axis=-1).reshape(shape + (4 * blocks,))[..., :count]
    return _to_unit(w)


def uniforms_many(seed: int, run, agent, iteration, counts: dict[str, int]) -> dict[str, np.ndarray]:
    """``{purpose: uniforms(seed, run, agent, iteration, purpose, 0, count)}`` in one Philox
    pass (the batch engine's per-iteration draws: one call instead of one per purpose)."""
    seed = int(seed)
    c0, spans = [], {}
    for purpose, count in counts.items():
        nb = -(-int(count) // 4)
        if nb > 256:
            raise ValueError("at most 1024 uniforms per draw")
        spans[purpose] = (len(c0), nb, int(count))
        c0 += [(purpose_id(purpose) << 24) | b for b in range(nb)]
    shape = np.broadcast_shapes(np.shape(run), np.shape(agent), np.shape(iteration))
    exp = lambda a: np.asarray(a, dtype=np.int64).astype(np.uint64)[..., None] & _MASK  # noqa: E731
    words = philox4x32(np.asarray(c0, dtype=np.uint64), exp(iteration), exp(agent), exp(run),
                       seed & 0xFFFFFFFF, seed >> 32)
    u = _to_unit(np.stack(words, axis=-1)).reshape(shape + (len(c0), 4))
    return {p: u[..., a:a + nb, :].reshape(shape + (4 * nb,))[..., :c] for p, (a, nb, c) in spans.items()}


def _to_unit(w: np.ndarray) -> np.ndarray:
    return (w.astype(np.float64) + 0.5) * (1.0 / 4294967296.0)


def uniform_at(seed: int, run: int, agent: int, iteration: int, purpose: str, attempt: int = 0, index: int = 0) -> float:
    """Uniform number ``index`` of one key: ``uniforms(..., count=index + 1)[..., index]``
    without computing the blocks before it, in plain integer arithmetic (a few microseconds:
    one datagram's fate in the link emulator)."""
    block, word = divmod(int(index), 4)
    c0 = (purpose_id(purpose) << 24) | (int(attempt) << 8) | block
    seed = int(seed)
    words = _philox_scalar(c0, int(iteration) & 0xFFFFFFFF, int(agent) & 0xFFFFFFFF, int(run) & 0xFFFFFFFF,
                           seed & 0xFFFFFFFF, seed >> 32)
    return (words[word] + 0.5) * (1.0 / 4294967296.0)


def _philox_scalar(c0: int, c1: int, c2: int, c3: int, k0: int, k1: int) -> tuple[int, int, int, int]:
    """:func:`philox4x32` for one counter, on Python ints."""
    m0, m1 = int(_M0), int(_M1)
    for _ in range(_ROUNDS):
        p0 = m0 * c0
        p1 = m1 * c2
        c0, c1, c2, c3 = (p1 >> 32) ^ c1 ^ k0, p1 & 0xFFFFFFFF, (p0 >> 32) ^ c3 ^ k1, p0 & 0xFFFFFFFF
        k0 = (k0 + _W0) & 0xFFFFFFFF
        k1 = (k1 + _W1) & 0xFFFFFFFF
    return c0, c1, c2, c3


@dataclass(frozen=True)
class KeyedDraws:
    """The draws of agents at one iteration: ``run`` and ``agent`` broadcast to the batch shape
    (e.g. ``(R, 1)`` and ``(N,)`` for runs x agents, or two scalars for one vehicle).

    ``for_purpose(name)`` gives a Generator-like view whose ``random(size)`` returns, for
    ``size = batch + extra``, the first ``prod(extra)`` uniforms of each agent's purpose key.
    """

    seed: int
    run: np.ndarray
    agent: np.ndarray
    iteration: int = 0
    purpose: str | None = None
    attempt: np.ndarray | int = 0
    cache: dict | None = None  # purpose -> pre-drawn uniforms of this iteration (``prefetch``)

    @property
    def batch_shape(self) -> tuple:
        return np.broadcast_shapes(np.shape(self.run), np.shape(self.agent))

    def at(self, iteration: int) -> "KeyedDraws":
        return KeyedDraws(self.seed, self.run, self.agent, int(iteration), self.purpose, self.attempt)

    def prefetch(self, counts: dict[str, int]) -> "KeyedDraws":
        """The same draws, computed for several purposes in one pass (same values)."""
        return replace(self, cache=uniforms_many(self.seed, self.run, self.agent, self.iteration, counts))

    def for_purpose(self, purpose: str, attempt=0) -> "KeyedDraws":
        purpose_id(purpose)
        return replace(self, purpose=purpose, attempt=attempt)

    def subset(self, keep) -> "KeyedDraws":
        """Keep the runs ``keep`` (bool over the leading run axis of ``run``)."""
        return KeyedDraws(self.seed, np.asarray(self.run)[keep], self.agent, self.iteration, self.purpose, self.attempt)

    def random(self, size=None) -> np.ndarray:
        if self.purpose is None:
            raise ValueError("KeyedDraws.random needs a purpose (for_purpose)")
        b = self.batch_shape
        size = () if size is None else ((size,) if np.isscalar(size) else tuple(size))
        if size[: len(b)] != b:
            raise ValueError(f"draw shape {size} does not start with the batch shape {b}")
        extra = size[len(b):]
        k = int(np.prod(extra, dtype=np.int64))
        hit = self.cache.get(self.purpose) if self.cache is not None and np.ndim(self.attempt) == 0 and self.attempt == 0 else None
        if hit is not None and hit.shape[-1] >= k:
            return hit[..., :k].reshape(size)
        u = uniforms(self.seed, self.run, self.agent, self.iteration, self.purpose, self.attempt, max(k, 1))
        u = np.broadcast_to(u, b + u.shape[-1:]) if u.shape[:-1] != b else u
        return u[..., :k].reshape(size)

    def uniform(self, low=0.0, high=1.0, size=None):
        return low + (high - low) * self.random(size)


def for_purpose(rng, purpose: str):
    """``rng.for_purpose(purpose)`` for keyed draws; any other Generator-like is used as is."""
    fp = getattr(rng, "for_purpose", None)
    return fp(purpose) if fp is not None else rng


def spawn_agents(cells: np.ndarray, n_agents: int, seed: int, runs) -> np.ndarray:
    """``n_agents`` distinct cells per run drawn uniformly from ``cells`` (K, 2): (R, n, 2).

    A partial Fisher-Yates shuffle: agent i takes the cell at ``floor(u_i (K - i))`` among the
    ones not yet taken, u_i = uniforms(seed, run, i, 0, "spawn"). Agents of one run depend on
    ``n`` only through which of them exist (agent i's cell is the same in every swarm size).
    """
    cells = np.asarray(cells, dtype=np.int64)
    k = len(cells)
    if k < n_agents:
        raise ValueError(f"spawn box has {k} free cells, fewer than {n_agents} agents")
    runs = np.asarray(runs, dtype=np.int64).reshape(-1)
    u = uniforms(seed, runs[:, None], np.arange(n_agents), 0, "spawn")[..., 0]  # (R, n)
    order = np.broadcast_to(np.arange(k), (len(runs), k)).copy()
    rows = np.arange(len(runs))
    for i in range(n_agents):
        j = i + np.minimum((u[:, i] * (k - i)).astype(np.int64), k - i - 1)
        a, b = order[rows, i].copy(), order[rows, j].copy()
        order[rows, i], order[rows, j] = b, a
    return cells[order[:, :n_agents]]


__all__ = ["KeyedDraws", "PURPOSES", "for_purpose", "philox4x32", "spawn_agents", "uniform_at", "uniforms", "uniforms_many"]
