"""numba kernels for the hottest pure functions of the brain (same results as the numpy ones).

:func:`blocked` is the exact supercover test of
:func:`uav_firmware_sim.brain.validation.segment_blocked` written as one loop per segment
(the numpy version is the reference: same floating-point operations in the same order, and
the equality on cell (integer) endpoints, the only ones the callers pass, is tested in
tests/uav_firmware_sim/test_validation_jit.py; the kernel always tests the end point). A per-segment loop
with an early exit beats the padded numpy passes on the arrays the batch engine and the
planner ask about (tens to thousands of segments per call).

numba is imported and the kernel loaded (from numba's on-disk cache, or compiled) on the
first call only, about 0.4 s: the segment test sends only calls of at least ``MIN_SEGMENTS``
segments here, so a vehicle process (a handful of segments per step) never pays it.
``AVAILABLE`` is False when numba is not installed; callers then use the numpy functions.

:func:`enabled` is what the brain's callers ask (``step.py``, ``validation.py``): numba
installed and compiled kernels wanted. :func:`use_compiled` is the switch, a context manager
on a :class:`contextvars.ContextVar`: it holds for the code inside the ``with`` block in this
thread (or asyncio task) only and is restored on exit, so a vehicle host's "numpy only" never
leaks into a batch-engine call of another test in the same pytest process, nor into an MEC
thread running beside the host. A vehicle host (``uav_firmware_sim.agent_batch.AgentBatch``)
of a few vehicles runs its batched brain calls inside ``use_compiled(False)``: a batch of agents
asks for more segments than ``MIN_SEGMENTS``, and loading numba (0.4 s from its cache, seconds to
compile, ~130 MB) would stall the host mid-run. A host of many vehicles loads the kernels at
start-up instead and runs its calls inside ``use_compiled(True, any_size=True)``: every batch
size then takes the kernels (:func:`any_size`, and ``missions._draws_jit.any_size`` for the
keyed draws), the thresholds being there only to spare small processes the numba start-up.
"""

from __future__ import annotations

import importlib.util
import math
from contextlib import contextmanager
from contextvars import ContextVar

AVAILABLE = importlib.util.find_spec("numba") is not None
MIN_SEGMENTS = 16  # smaller calls stay on numpy (no numba start-up cost in vehicle processes)
_EPS = 1e-9
_kernel = None
_WANTED: ContextVar[bool] = ContextVar("uav_firmware_sim_brain_compiled", default=True)
_ANY_SIZE: ContextVar[bool] = ContextVar("uav_firmware_sim_brain_compiled_any_size", default=False)


def enabled() -> bool:
    """The brain's callers may use the compiled kernels here (numba installed, not switched off)."""
    return AVAILABLE and _WANTED.get()


def any_size() -> bool:
    """Calls of every size may use the kernels (numba loaded already: ``use_compiled(True, any_size=True)``)."""
    return AVAILABLE and _WANTED.get() and _ANY_SIZE.get()


@contextmanager
def use_compiled(on: bool, any_size: bool = False):
    """Inside the block (this thread/task only): compiled kernels on (default) or off (numpy,
    the reference: the same results); ``any_size``: for calls below the size thresholds too
    (the brain's and the keyed draws'), for a process that has loaded the kernels. Nests; the
    previous setting comes back on exit."""
    from missions import _draws_jit

    small = bool(on) and bool(any_size)
    tokens = (_WANTED.set(bool(on)), _ANY_SIZE.set(small))
    try:
        with _draws_jit.any_size(small):
            yield
    finally:
        _ANY_SIZE.reset(tokens[1])
        _WANTED.reset(tokens[0])


def _touch(px, py, flat, stride, pad, lim_x, lim_y):
    """Any occupied cell among the (up to 4) whose closed squares contain (px, py)."""
    lox = min(max(math.ceil(px - 0.5 - _EPS), -pad), lim_x) + pad
    hix = min(max(math.floor(px + 0.5 + _EPS), -pad), lim_x) + pad
    loy = (min(max(math.ceil(py - 0.5 - _EPS), -pad), lim_y) + pad) * stride
    hiy = (min(max(math.floor(py + 0.5 + _EPS), -pad), lim_y) + pad) * stride
    return flat[int(loy + lox)] or flat[int(loy + hix)] or flat[int(hiy + lox)] or flat[int(hiy + hix)]


def _segment(ax, ay, bx, by, flat, stride, pad, lim_x, lim_y):
    """The segment (ax, ay) -> (bx, by) (floats) touches an occupied padded cell.

    Points checked: the start (t = 0), the end (t = 1) and every crossing of an x = k + 1/2
    or y = k + 1/2 line (t = (k + 1/2) / max(|d|, 1)), as the numpy exact test does."""
    dx, dy = bx - ax, by - ay
    adx, ady = abs(dx), abs(dy)
    hit = _touch(ax + 0.0 * dx, ay + 0.0 * dy, flat, stride, pad, lim_x, lim_y) or \
        _touch(ax + 1.0 * dx, ay + 1.0 * dy, flat, stride, pad, lim_x, lim_y)
    sx, sy = max(adx, 1.0), max(ady, 1.0)
    j = 0.5
    while not hit and j < adx:
        t = j / sx
        hit = _touch(ax + t * dx, ay + t * dy, flat, stride, pad, lim_x, lim_y)
        j += 1.0
    j = 0.5
    while not hit and j < ady:
        t = j / sy
        hit = _touch(ax + t * dx, ay + t * dy, flat, stride, pad, lim_x, lim_y)
        j += 1.0
    return hit


def _blocked(a, b, flat, stride, pad, lim_x, lim_y, out):
    """out[i] = segment a[i] -> b[i] ((M, 2) float64) touches an occupied padded cell."""
    for i in range(a.shape[0]):
        out[i] = _segment(a[i, 0], a[i, 1], b[i, 0], b[i, 1], flat, stride, pad, lim_x, lim_y)
    return out


def load():
    """Import numba and compile (or load from numba's cache) the scalar helpers, once; the
    module's ``_touch`` and ``_segment`` are then compiled functions other kernels may call."""
    global _kernel, _touch, _segment
    if _kernel is None:
        from numba import njit

        _touch = njit(cache=True, inline="always")(_touch)
        _segment = njit(cache=True)(_segment)
        _kernel = njit(cache=True)(_blocked)


def blocked(a, b, flat, stride, pad, lim_x, lim_y, out):
    """The compiled :func:`_blocked` (loaded on the first call)."""
    load()
    return _kernel(a, b, flat, stride, pad, lim_x, lim_y, out)


def compiled(fn):
    """``fn`` compiled by ``numba.njit(cache=True)`` on its first call (numba loaded then)."""
    box = []

    def call(*args):
        if not box:
            from numba import njit

            box.append(njit(cache=True)(fn))
        return box[0](*args)

    call.__doc__ = fn.__doc__
    return call


__all__ = ["AVAILABLE", "MIN_SEGMENTS", "any_size", "blocked", "compiled", "enabled", "load", "use_compiled"]
