"""Kernels over a batch of worlds, run in chunks of worlds on a few threads.

A batched kernel loops over worlds ``lo .. hi - 1`` (its last two arguments) with the same
compiled per-world code whatever the range, and releases the GIL (``nogil``). :func:`over_worlds`
splits the batch into one contiguous chunk per thread and runs them at once, so world b's result
is the same bit for bit whatever B and the thread count. Small batches run on the calling thread:
a dispatch costs tens of microseconds, and numba's own ``prange`` regions cost far more than
that on a loaded machine, where every region waits for all its threads to be scheduled.

The thread count is numba's (``NUMBA_NUM_THREADS``, by default the number of cores).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numba

#: Batches smaller than this many worlds per thread run on the calling thread.
MIN_WORLDS_PER_THREAD = 4

_pool: ThreadPoolExecutor | None = None


def _forget_pool() -> None:
    """In a forked child the pool's threads are gone: start a new pool on first use."""
    global _pool
    _pool = None


os.register_at_fork(after_in_child=_forget_pool)


def n_threads() -> int:
    """Threads a batched kernel may use: numba's configured thread count (>= 1)."""
    return _THREADS


_THREADS = max(1, int(numba.config.NUMBA_NUM_THREADS))


def over_worlds(kernel: Callable[..., Any], size: int, *args: Any) -> None:
    """Run ``kernel(*args, lo, hi)`` over the worlds ``0 .. size - 1`` in contiguous chunks,
    one per thread (see the module docstring)."""
    _run(kernel, size, args, with_chunk=False)


def over_chunks(kernel: Callable[..., Any], size: int, *args: Any) -> None:
    """:func:`over_worlds` for a kernel that also takes the chunk's index (``0 .. n_threads() -
    1``, one thread per chunk at a time): ``kernel(*args, chunk, lo, hi)``, so that it can work
    in scratch of its own (the ``chunk``-th of :func:`n_threads` buffers)."""
    _run(kernel, size, args, with_chunk=True)


def _run(kernel: Callable[..., Any], size: int, args: tuple[Any, ...], with_chunk: bool) -> None:
    """Run ``kernel`` over contiguous chunks of ``0 .. size - 1``, the first on this thread."""
    if _THREADS == 1 or size < 2 * MIN_WORLDS_PER_THREAD:
        if with_chunk:
            kernel(*args, 0, 0, size)
        else:
            kernel(*args, 0, size)
        return
    threads = min(_THREADS, size // MIN_WORLDS_PER_THREAD)
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=_THREADS - 1, thread_name_prefix="tracking-worlds")
    bounds = [size * k // threads for k in range(threads + 1)]
    futures = [
        _pool.submit(kernel, *args, *((k,) if with_chunk else ()), bounds[k], bounds[k + 1])
        for k in range(1, threads)
    ]
    kernel(*args, *((0,) if with_chunk else ()), bounds[0], bounds[1])
    for future in futures:
        future.result()
