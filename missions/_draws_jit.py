"""Compiled Philox4x32-10 uniforms: the numba twin of :func:`missions.draws.philox4x32` + ``_to_unit``.

:func:`unit_blocks` writes, for every key m (one broadcast element: counters c1, c2, c3 and the
per-key part of c0) and every block b (``c0 = c0_key[m] | c0_block[b]``), the four words of
the block mapped to ``(w + 0.5) / 2^32``: the same integer rounds and the same two float
operations as the numpy path in :mod:`missions.draws` (the reference;
tests/missions/test_draws_jit.py checks bit equality), in one pass without the uint64
temporaries of the vectorised rounds, the ``stack`` of the four words or a second array for
the conversion.

numba is imported and the kernel loaded (from numba's on-disk cache, or compiled) on the
first call only: :mod:`missions.draws` sends only calls of at least ``MIN_BLOCKS`` blocks here,
so a vehicle process (a few uniforms per step) never loads numba. ``AVAILABLE`` is False when
numba is not installed; the caller then stays on numpy. A process that has loaded numba anyway
(a vehicle host of many vehicles, ``uav_firmware_sim.agent_batch``) sends draws of any size
here inside :func:`any_size` (this thread or task only): the same bits, without the numpy
rounds' per-call overhead of tens of microseconds.
"""

from __future__ import annotations

import importlib.util
from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np

AVAILABLE = importlib.util.find_spec("numba") is not None
MIN_BLOCKS = 512  # smaller draws stay on numpy (no numba start-up cost for a vehicle's few numbers)
_kernel = None
_ANY_SIZE: ContextVar[bool] = ContextVar("missions_draws_compiled_any_size", default=False)


def wanted(blocks: int) -> bool:
    """A draw of ``blocks`` Philox blocks goes to the kernel: numba installed and the draw
    large (``MIN_BLOCKS``), or any size inside :func:`any_size`."""
    return AVAILABLE and (blocks >= MIN_BLOCKS or _ANY_SIZE.get())


@contextmanager
def any_size(on: bool = True):
    """Inside the block (this thread/task only): draws of every size use the kernel (numba
    already loaded by the caller); restored on exit."""
    token = _ANY_SIZE.set(bool(on))
    try:
        yield
    finally:
        _ANY_SIZE.reset(token)


def _block(x0, x1, x2, x3, keys0, keys1):
    """The ten Philox4x32-10 rounds of one counter (uint64 holding uint32 values)."""
    m0, m1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
    mask, s32 = np.uint64(0xFFFFFFFF), np.uint64(32)
    for r in range(10):  # a literal trip count: unrolled
        p0 = m0 * x0
        p1 = m1 * x2
        x0 = (p1 >> s32) ^ x1 ^ keys0[r]
        x1 = p1 & mask
        x2 = (p0 >> s32) ^ x3 ^ keys1[r]
        x3 = p0 & mask
    return x0, x1, x2, x3


def _unit_blocks(c0_key, c0_block, c1, c2, c3, keys0, keys1, count, out):
    """``out[m, 4 b + w]`` = word w of Philox4x32-10((c0_key[m] | c0_block[b], c1[m], c2[m],
    c3[m]), key schedule (keys0[r], keys1[r])) as ``(w + 0.5) / 2^32``, for ``4 b + w < count``."""
    scale = 1.0 / 4294967296.0
    full = count // 4  # blocks whose four words are all kept
    for m in range(out.shape[0]):
        key, y1, y2, y3 = c0_key[m], c1[m], c2[m], c3[m]
        row = out[m]
        for b in range(c0_block.shape[0]):
            x0, x1, x2, x3 = _block(key | c0_block[b], y1, y2, y3, keys0, keys1)
            col = 4 * b
            if b < full:
                row[col] = (np.float64(x0) + 0.5) * scale
                row[col + 1] = (np.float64(x1) + 0.5) * scale
                row[col + 2] = (np.float64(x2) + 0.5) * scale
                row[col + 3] = (np.float64(x3) + 0.5) * scale
            else:  # the last, partly kept block
                if col < count:
                    row[col] = (np.float64(x0) + 0.5) * scale
                if col + 1 < count:
                    row[col + 1] = (np.float64(x1) + 0.5) * scale
                if col + 2 < count:
                    row[col + 2] = (np.float64(x2) + 0.5) * scale
    return out


def _key_uniforms(c0_key, c1, c2, c3, keys0, keys1, count, out):
    """``out[:count]`` = the first ``count`` uniforms of one key (blocks 0, 1, ...): one row of
    :func:`_unit_blocks` with ``c0_block = 0, 1, ...``, for kernels that draw inside their loops
    (``gcs_mec.batch._p2p_jit``) instead of reading a pre-drawn array."""
    scale = 1.0 / 4294967296.0
    for b in range((count + 3) // 4):
        x0, x1, x2, x3 = _block(c0_key | np.uint64(b), c1, c2, c3, keys0, keys1)
        col = 4 * b
        out[col] = (np.float64(x0) + 0.5) * scale
        if col + 1 < count:
            out[col + 1] = (np.float64(x1) + 0.5) * scale
        if col + 2 < count:
            out[col + 2] = (np.float64(x2) + 0.5) * scale
        if col + 3 < count:
            out[col + 3] = (np.float64(x3) + 0.5) * scale


def load():
    """Import numba and compile (or load from numba's cache) the kernels, once; the module's
    ``_block``, ``_unit_blocks`` and ``_key_uniforms`` are then compiled functions other
    kernels may call."""
    global _kernel, _block, _unit_blocks, _key_uniforms
    if _kernel is None:
        from numba import njit

        _block = njit(cache=True, inline="always")(_block)
        _unit_blocks = njit(cache=True)(_unit_blocks)
        _key_uniforms = njit(cache=True)(_key_uniforms)
        _kernel = _unit_blocks


def unit_blocks(c0_key, c0_block, c1, c2, c3, keys0, keys1, count: int, out):
    """The compiled :func:`_unit_blocks` (numba loaded on the first call). Arrays are uint64
    holding uint32 values: ``c0_key``, ``c1``, ``c2``, ``c3`` of shape (M,), ``c0_block`` (B,),
    the round keys ``keys0``, ``keys1`` (10,); ``out`` float64 (M, count), ``count <= 4 B``."""
    load()
    return _kernel(c0_key, c0_block, c1, c2, c3, keys0, keys1, count, out)
