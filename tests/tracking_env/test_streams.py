"""Draws inside kernels are NumPy's own: the same numbers, the same stream consumed."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking_env._jit import jit
from tracking_env.streams import addresses, below, uniform


@jit
def _draw_many(functions: np.ndarray, states: np.ndarray, bounds: np.ndarray, out: np.ndarray) -> None:
    """``out[b, k]``: world b's k-th draw, ``below(bounds[k])`` or ``uniform`` (bound 0) in order."""
    for b in range(states.size):
        for k in range(bounds.size):
            n = bounds[k]
            out[b, k] = uniform(functions, states[b]) if n == 0 else below(functions, states[b], n)


def _numpy_draws(rng: np.random.Generator, bounds: np.ndarray) -> list[float]:
    return [rng.random() if n == 0 else float(rng.integers(n)) for n in bounds.tolist()]


@settings(max_examples=40, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=4),
    bounds=st.lists(
        st.one_of(
            st.just(0), st.integers(1, 7), st.integers(1, 2**32), st.sampled_from([3, 2**31 + 1, 2**32 - 1])
        ),
        min_size=1,
        max_size=30,
    ),
)
def test_kernel_draws_are_numpys_number_for_number(seeds: list[int], bounds: list[int]) -> None:
    limits = np.array(bounds, dtype=np.int64)
    ours = [np.random.default_rng(s) for s in seeds]
    theirs = [np.random.default_rng(s) for s in seeds]
    out = np.empty((len(seeds), len(bounds)))
    functions, states = addresses(ours)
    _draw_many(functions, states, limits, out)
    for b, rng in enumerate(theirs):
        assert out[b].tolist() == _numpy_draws(rng, limits)
        # The same numbers consumed: both streams continue alike.
        assert ours[b].bit_generator.state == rng.bit_generator.state


def test_a_bound_that_rejects_often_still_matches() -> None:
    # n = 2**31 + 1 rejects about half of the 32-bit draws: the retry loop must consume as NumPy's.
    bounds = np.full(500, 2**31 + 1, dtype=np.int64)
    rng, twin = np.random.default_rng(7), np.random.default_rng(7)
    out = np.empty((1, bounds.size))
    _draw_many(*addresses([rng]), bounds, out)
    assert out[0].tolist() == _numpy_draws(twin, bounds)


def test_streams_of_different_bit_generators_are_refused() -> None:
    with pytest.raises(ValueError, match="one kind of bit generator"):
        addresses([np.random.default_rng(0), np.random.Generator(np.random.MT19937(0))])
