"""Arrays handed out again once nobody holds them: fresh arrays a step returns, without the cost of
fresh memory.

A step of B worlds returns new arrays (the posterior belief, the observation maps, ...): arrays a
caller may keep, which the env never writes again. Memory the process gets from the operating
system costs a page fault and a page of zeros per page on first touch; above 32 MB (glibc's
largest threshold) every ``np.empty`` is such memory, so at 1,024 worlds the system's time for
those faults rivals the step's own work. A :class:`Recycler` keeps the arrays it handed out and
hands one out again only when Python's reference count says that nobody else holds it (no name,
no view, no container, no tensor sharing its memory: each of those holds a reference), so the
caller sees exactly what fresh arrays would give, and a loop that drops each step's arrays by
the next-but-one step runs on a few buffers that stay mapped.
"""

from __future__ import annotations

import sys

import numpy as np

#: References the recycler itself holds to a kept array while it checks it: its list, the loop
#: variable and the argument of ``sys.getrefcount``.
_OWN_REFERENCES = 3


class Recycler:
    """Pools of arrays, one per shape and type, each array handed out again once free.

    A step asks for several kinds of array (a vector env's: the posterior beliefs, the two
    marginals, the likelihoods, the observation maps), each of one shape and type every step. Each
    kind has a pool of its own, so that asking for one kind never pushes another's free arrays
    out (one shared pool of a few arrays is emptied by the kinds in turn, and every step then gets
    fresh memory, page faults and all).

    Args:
        keep: the most arrays kept per kind (the oldest is dropped beyond it): the arrays a caller
            still holds from earlier steps, plus one free.
        kinds: the most kinds kept (the one asked for least recently is dropped beyond it).
    """

    def __init__(self, keep: int = 3, kinds: int = 16) -> None:
        self.keep = keep
        self.kinds = kinds
        self._pools: dict[tuple[tuple[int, ...], np.dtype], list[np.ndarray]] = {}

    def empty(self, shape: tuple[int, ...], dtype: np.dtype | type) -> np.ndarray:
        """An uninitialized array of ``shape`` and ``dtype`` that nobody else holds: a kept one if
        one is free, else a new one (kept from now on)."""
        key = (tuple(shape), np.dtype(dtype))
        pool = self._pools.pop(key, None)
        if pool is None:
            pool = []
            if len(self._pools) >= self.kinds:
                del self._pools[next(iter(self._pools))]
        self._pools[key] = pool  # the most recently asked kind last
        for array in pool:
            if sys.getrefcount(array) <= _OWN_REFERENCES:
                return array
        array = np.empty(key[0], dtype=key[1])
        pool.append(array)
        if len(pool) > self.keep:
            pool.pop(0)
        return array

    def kept(self) -> int:
        """Arrays kept over every kind."""
        return sum(len(pool) for pool in self._pools.values())
