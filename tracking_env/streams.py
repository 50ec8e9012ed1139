"""Draws from NumPy random generators inside numba kernels, number for number what NumPy draws.

Every world has its own :class:`numpy.random.Generator` per subsystem (the episode's seeded
streams). A kernel over B worlds cannot take B generator objects, so it takes what NumPy's
documented ``BitGenerator.ctypes`` interface exposes: the address of each generator's state and
the addresses of its bit generator's ``next_double`` and ``next_uint32`` functions (one pair for
every generator of one kind). :func:`uniform` and :func:`below` call those functions through the
addresses, so a kernel consumes a world's stream exactly as ``rng.random()`` and
``rng.integers(n)`` would, in the same order: the streams, and every episode, stay those of the
Python code they replace.

``rng.random()`` is one ``next_double``. ``rng.integers(n)`` (int64, 1 <= n <= 2**32) is NumPy's
``random_bounded_uint64_fill`` with ``use_masked=False``: nothing drawn for n = 1, one
``next_uint32`` for n = 2**32, otherwise Lemire's multiply-and-reject on ``next_uint32``
(``buffered_bounded_lemire_uint32`` in NumPy's ``distributions.c``), which ``tests/tracking_env/
test_streams.py`` checks against NumPy over many bounds and states.

The addresses are read when a step starts and are valid while the generators live: the caller
keeps them (an episode's :class:`~tracking_env.world.Streams`).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from tracking_env._jit import jit


@intrinsic
def _next_double(typingctx, function, state):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """``next_double(state)`` of the C function at address ``function`` (both intp)."""
    signature = types.float64(types.intp, types.intp)

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        pointer = ir.IntType(8).as_pointer()
        callee = builder.inttoptr(args[0], ir.FunctionType(ir.DoubleType(), [pointer]).as_pointer())
        return builder.call(callee, [builder.inttoptr(args[1], pointer)])

    return signature, codegen


@intrinsic
def _next_uint32(typingctx, function, state):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """``next_uint32(state)`` of the C function at address ``function`` (both intp), as uint64."""
    signature = types.uint64(types.intp, types.intp)

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        pointer = ir.IntType(8).as_pointer()
        callee = builder.inttoptr(args[0], ir.FunctionType(ir.IntType(32), [pointer]).as_pointer())
        value = builder.call(callee, [builder.inttoptr(args[1], pointer)])
        return builder.zext(value, ir.IntType(64))

    return signature, codegen


#: Index of each function's address in the (2,) ``functions`` array of :func:`addresses`.
DOUBLE, UINT32 = 0, 1


def addresses(generators: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
    """``(functions, states)``: (2,) intp the addresses of ``next_double`` and ``next_uint32`` of
    the generators' bit generator, and (B,) intp the address of each generator's state.

    Raises:
        ValueError: the generators' bit generators are not all of one kind (their functions
            differ).
    """
    states = np.empty(len(generators), dtype=np.intp)
    functions = np.zeros(2, dtype=np.intp)
    for b, generator in enumerate(generators):
        interface = generator.bit_generator.ctypes
        pair = (
            ctypes.cast(interface.next_double, ctypes.c_void_p).value,
            ctypes.cast(interface.next_uint32, ctypes.c_void_p).value,
        )
        if b == 0:
            functions[:] = pair
        elif tuple(functions.tolist()) != pair:
            raise ValueError("the streams of one batch must share one kind of bit generator")
        states[b] = interface.state_address
    return functions, states


@jit
def uniform(functions: np.ndarray, state: int) -> float:
    """``rng.random()``: a float64 in [0, 1) from the stream whose state is at ``state``."""
    return _next_double(functions[DOUBLE], state)


@jit
def below(functions: np.ndarray, state: int, n: int) -> int:
    """``rng.integers(n)`` for 1 <= n <= 2**32: an int64 in [0, n) from the stream at ``state``."""
    if n == 1:
        return 0
    function = functions[UINT32]
    if n == 4294967296:
        return np.int64(_next_uint32(function, state))
    bound = np.uint64(n)
    low = np.uint64(0xFFFFFFFF)
    m = _next_uint32(function, state) * bound
    leftover = m & low
    if leftover < bound:
        threshold = (low - (bound - np.uint64(1))) % bound
        while leftover < threshold:
            m = _next_uint32(function, state) * bound
            leftover = m & low
    return np.int64(m >> np.uint64(32))
