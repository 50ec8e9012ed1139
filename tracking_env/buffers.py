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
    """A pool of arrays of one shape and type, each handed out again once free.

    Args:
        keep: the most arrays kept for reuse (the oldest is dropped beyond it).
    """

    def __init__(self, keep: int = 3) -> None:
        self.keep = keep
        self._pool: list[np.ndarray] = []

    def empty(self, shape: tuple[int, ...], dtype: np.dtype | type) -> np.ndarray:
        """An uninitialized array of ``shape`` and ``dtype`` that nobody else holds: a kept one if
        one is free, else a new one (kept from now on)."""
        dtype = np.dtype(dtype)
        for array in self._pool:
            if sys.getrefcount(array) <= _OWN_REFERENCES and array.shape == shape and array.dtype == dtype:
                return array
        array = np.empty(shape, dtype=dtype)
        self._pool.append(array)
        if len(self._pool) > self.keep:
            self._pool.pop(0)
        return array
