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

The numpy rounds (:func:`philox4x32`) are the reference; large draws (the batch engine's)
run the same rounds compiled (``missions._draws_jit``, numba loaded on the first such call).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from missions import _draws_jit

PURPOSES: dict[str, int] = {
    "spawn": 1, "sensor": 2, "pso": 3, "walk": 4, "ul": 5, "dl": 6, "peer_ul": 7, "peer_dl": 8,
}

_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = 0x9E3779B9, 0xBB67AE85
_MASK = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_ROUNDS = 10


def _round_keys(k0: int, k1: int) -> tuple[list[int], list[int]]:
    """The key of each of the 10 rounds: (k0 + r W0, k1 + r W1) mod 2^32 (the Weyl sequence)."""
    return ([(int(k0) + r * _W0) & 0xFFFFFFFF for r in range(_ROUNDS)],
            [(int(k1) + r * _W1) & 0xFFFFFFFF for r in range(_ROUNDS)])


def philox4x32(c0, c1, c2, c3, k0: int, k1: int) -> tuple[np.ndarray, ...]:
    """Philox4x32-10 of counters (broadcast uint32 values held in uint64) under key (k0, k1)."""
    c0, c1, c2, c3 = np.broadcast_arrays(*(np.asarray(c, dtype=np.uint64) for c in (c0, c1, c2, c3)))
    for key0, key1 in zip(*_round_keys(k0, k1)):
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0 = (p1 >> _S32) ^ c1 ^ np.uint64(key0)
        c1 = p1 & _MASK
        c2 = (p0 >> _S32) ^ c3 ^ np.uint64(key1)
        c3 = p0 & _MASK
    return c0, c1, c2, c3


def _unit_blocks(c0_key, c0_block, c1, c2, c3, seed: int, count: int) -> np.ndarray:
    """Uniforms ``(w + 0.5) / 2^32`` of the blocks ``c0 = c0_key | c0_block[b]`` of every key
    (c0_key, c1, c2, c3 broadcast, uint32 values in uint64), words of block b at ``4 b ..
    4 b + 3``: shape ``broadcast + (count,)``, ``count <= 4 len(c0_block)``.

    Large draws (the batch engine's, at least ``_draws_jit.MIN_BLOCKS`` blocks) go to the
    compiled kernel of ``missions._draws_jit`` (numba, loaded then), and so do draws of any
    size inside ``_draws_jit.any_size()`` (a process that loaded numba); the numpy rounds below
    are the reference and serve all small draws (same bits, tests/missions/test_draws_jit.py).
    """
    c0_block = np.asarray(c0_block, dtype=np.uint64)
    shape = np.broadcast_shapes(*(np.shape(c) for c in (c0_key, c1, c2, c3)))
    size = int(np.prod(shape, dtype=np.int64))
    k0, k1 = seed & 0xFFFFFFFF, seed >> 32
    if _draws_jit.wanted(size * len(c0_block)):
        flat = [np.broadcast_to(np.asarray(c, dtype=np.uint64), shape).reshape(-1) for c in (c0_key, c1, c2, c3)]
        keys = [np.asarray(k, dtype=np.uint64) for k in _round_keys(k0, k1)]
        out = np.empty((size, count), dtype=np.float64)
        return _draws_jit.unit_blocks(*flat[:1], c0_block, *flat[1:], *keys, count, out).reshape(shape + (count,))
    c0 = np.asarray(c0_key, dtype=np.uint64)[..., None] | c0_block
    words = philox4x32(c0, *(np.asarray(c, dtype=np.uint64)[..., None] for c in (c1, c2, c3)), k0, k1)
    return _to_unit(np.stack(words, axis=-1).reshape(shape + (4 * len(c0_block),))[..., :count])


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
    c0_key = np.uint64(purpose_id(purpose) << 24) | (att.astype(np.uint64) << np.uint64(8))
    return _unit_blocks(c0_key, np.arange(blocks), _counter(iteration), _counter(agent), _counter(run), seed, int(count))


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
    u = _unit_blocks(np.uint64(0), c0, _counter(iteration), _counter(agent), _counter(run), seed, 4 * len(c0))
    u = u.reshape(shape + (len(c0), 4))
    return {p: u[..., a:a + nb, :].reshape(shape + (4 * nb,))[..., :c] for p, (a, nb, c) in spans.items()}


def _counter(a) -> np.ndarray:
    """A counter word: integers as uint32 (two's complement) held in uint64."""
    return np.asarray(a, dtype=np.int64).astype(np.uint64) & _MASK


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


def uniforms_at(seed: int, run, agent, iteration, purpose_ids, attempt, index) -> np.ndarray:
    """:func:`uniform_at` of many keys at once (integer arrays, broadcast; ``purpose_ids`` from
    :func:`purpose_id`): one vectorised Philox pass, the same bits as one call per key (the
    link emulator's keyed fates of a batch of datagrams)."""
    seed = int(seed)
    block, word = np.divmod(np.asarray(index, dtype=np.int64), 4)
    c0 = (np.asarray(purpose_ids, dtype=np.int64) << 24) | (np.asarray(attempt, dtype=np.int64) << 8) | block
    words = philox4x32(_counter(c0), _counter(iteration), _counter(agent), _counter(run), seed & 0xFFFFFFFF, seed >> 32)
    w = np.stack(words, axis=-1)
    return _to_unit(np.take_along_axis(w, np.broadcast_to(word, w.shape[:-1])[..., None], axis=-1)[..., 0])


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


def undrawn(rng, purposes, batch_shape) -> bool:
    """``rng`` is keyed draws of ``batch_shape`` (no purpose, attempt 0) whose ``purposes`` are
    not pre-drawn (``prefetch``): a compiled kernel may then draw those uniforms itself, from
    the agents' keys, where and when it uses them (the same numbers)."""
    return isinstance(rng, KeyedDraws) and rng.purpose is None and np.ndim(rng.attempt) == 0 and rng.attempt == 0 \
        and not (rng.cache and any(p in rng.cache for p in purposes)) and rng.batch_shape == tuple(batch_shape)


def spawn_agents(cells: np.ndarray, n_agents: int, seed: int, runs) -> np.ndarray:
    """``n_agents`` distinct cells per run drawn uniformly from ``cells`` (K, 2): (R, n, 2).

    A partial Fisher-Yates shuffle: agent i takes the cell at ``floor(u_i (K - i))`` among the
    ones not yet taken, u_i = uniforms(seed, run, i, 0, "spawn"). Agents of one run depend on
    ``n`` only through which of them exist (agent i's cell is the same in every swarm size).

    Only the swapped entries of the permutation are kept (O(R n^2) work, O(R n) memory, not
    the (R, K) permutation of a spawn box of K ~ 300,000 cells): the first n positions as a
    dense (R, n) head, and every swap into a position >= n as a (position, value) record;
    a tail position's value is its latest record, else the position itself.
    """
    cells = np.asarray(cells, dtype=np.int64)
    k = len(cells)
    if k < n_agents:
        raise ValueError(f"spawn box has {k} free cells, fewer than {n_agents} agents")
    runs = np.asarray(runs, dtype=np.int64).reshape(-1)
    u = uniforms(seed, runs[:, None], np.arange(n_agents), 0, "spawn")[..., 0]  # (R, n)
    rows = np.arange(len(runs))
    head = np.broadcast_to(np.arange(n_agents), (len(runs), n_agents)).copy()  # positions 0..n-1
    tail_pos = np.full((len(runs), n_agents), -1, dtype=np.int64)  # record i: swap i into pos >= n
    tail_val = np.zeros((len(runs), n_agents), dtype=np.int64)
    for i in range(n_agents):
        j = i + np.minimum((u[:, i] * (k - i)).astype(np.int64), k - i - 1)
        in_head = j < n_agents
        hit = tail_pos[:, :i] == j[:, None]
        last = i - 1 - np.argmax(hit[:, ::-1], axis=1) if i else 0 * rows  # the latest record of position j
        at_j = np.where(in_head, head[rows, np.minimum(j, n_agents - 1)],
                        np.where(hit.any(axis=1), tail_val[rows, np.maximum(last, 0)], j))
        at_i = head[:, i].copy()
        head[in_head, j[in_head]] = at_i[in_head]
        head[:, i] = at_j
        tail_pos[~in_head, i], tail_val[~in_head, i] = j[~in_head], at_i[~in_head]
    return cells[head]


__all__ = ["KeyedDraws", "PURPOSES", "for_purpose", "philox4x32", "spawn_agents", "undrawn", "uniform_at", "uniforms",
           "uniforms_many"]
