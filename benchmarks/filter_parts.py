"""The belief filter's parts, each timed inside compiled code on one world's data in cache.

Run: ``python benchmarks/filter_parts.py [calls] [rounds]``. For the fig9 grid (8 x 49 x 49
states) in float64 and float32, a compiled loop calls each of the filter's kernels ``calls`` times
(default 200) on the belief of a fig9 world after 60 random steps: the load into padded planes,
a whole cell move, the fractional move (which also sums the marginal), the normalization with
the floor, and the whole prediction (the load and the step's 2.4 cell moves); then the env's
batched predict and update at B = 64 from Python. Each figure is the median over ``rounds``
(default 7) of the time per call in microseconds; the loop's own overhead and Python's are
left out, so the parts are what the filter's instructions cost. Prints one figure per line;
nothing is asserted. Run it with ``NUMBA_NUM_THREADS=1`` (the batched figure uses the threads).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import tracking_env
from benchmarks._timing import row
from tracking_env import filter_kernels as fk
from tracking_env.belief import predict_update_batch

#: Worlds of the batched figure, and random steps taken before the beliefs are timed.
WORLDS = 64
WARMUP_STEPS = 60


@numba.njit
def _load_loop(calls: int, belief: np.ndarray, planes: np.ndarray, shares: np.ndarray, motion: tuple) -> None:
    gates, _, base, spread, share, _, _, _, plane, lo, cells, offsets = motion
    for _ in range(calls):
        fk._load(
            belief,
            *fk._views(planes[0], int(lo), int(plane), cells),
            shares[0][int(lo) : int(lo) + cells],
            gates,
            base,
            spread,
            share,
            plane,
            lo,
            cells,
            offsets,
        )


@numba.njit
def _whole_move_loop(calls: int, planes: np.ndarray, shares: np.ndarray, motion: tuple) -> None:
    gates, forward, base, spread, share, ahead, back, _, plane, lo, cells, offsets = motion
    model = (gates, forward, base, spread, share, ahead, back, plane, lo, cells, offsets)
    none = np.empty(0)
    for _ in range(calls):
        targets = fk._views(planes[1], int(lo), int(plane), cells)
        fk._move(
            planes[0], *targets, shares[0], shares[1][int(lo) : int(lo) + cells], none, *model, None, 1.0
        )


@numba.njit
def _fractional_move_loop(
    calls: int,
    planes: np.ndarray,
    out: np.ndarray,
    shares: np.ndarray,
    marginal: np.ndarray,
    motion: tuple,
    fraction: float,
) -> None:
    gates, forward, base, spread, share, ahead, back, _, plane, lo, cells, offsets = motion
    model = (gates, forward, base, spread, share, ahead, back, plane, lo, cells, offsets)
    for _ in range(calls):
        targets = fk._views(out, 0, cells, cells)
        next_shares = shares[1][int(lo) : int(lo) + cells]
        fk._move(planes[0], *targets, shares[0], next_shares, marginal, *model, 1.0 - fraction, fraction)


@numba.njit
def _normalize_loop(
    calls: int, out: np.ndarray, likelihood: np.ndarray, free: np.ndarray, marginal: np.ndarray
) -> None:
    for _ in range(calls):
        fk.normalize(out, likelihood, 1.0, 1e-12, free, marginal)


@numba.njit
def _predict_loop(
    calls: int,
    belief: np.ndarray,
    likelihood: np.ndarray,
    out: np.ndarray,
    marginal: np.ndarray,
    n_sub: int,
    fraction: float,
    motion: tuple,
    planes: np.ndarray,
    shares: np.ndarray,
) -> None:
    for _ in range(calls):
        fk.predict_into(belief, likelihood, out, marginal, n_sub, fraction, motion, planes, shares)


def _median_us(run: Callable[[int], None], calls: int, rounds: int) -> float:
    """Median over ``rounds`` of the time per call (µs) of ``run(calls)``, after one warm call."""
    run(1)
    seconds = []
    for _ in range(rounds):
        start = time.perf_counter()
        run(calls)
        seconds.append((time.perf_counter() - start) / calls)
    return 1e6 * float(np.median(seconds))


def measure(precision: str, calls: int, rounds: int) -> dict[str, float]:
    """The parts' times (µs per call) for a fig9 belief of ``precision``."""
    venv = tracking_env.vector_env(num_envs=WORLDS, scenario="fig9", belief={"precision": precision})
    rng = np.random.default_rng(0)
    observations, _ = venv.reset(seed=1)
    for _ in range(WARMUP_STEPS):
        masks = observations["action_mask"]
        observations, *_ = venv.step(np.argmax(rng.random(masks.shape) * masks, axis=-1))
    belief_filter = venv.world.belief
    beliefs = np.ascontiguousarray(venv.batch.belief)
    likelihoods = (0.5 + 0.5 * rng.random((WORLDS, *belief_filter.shape[1:]))).astype(belief_filter.dtype)
    motion = belief_filter._motion
    planes, shares = belief_filter._planes[0], belief_filter._shares[0]
    cells = int(motion[10])
    belief = beliefs[0].ravel().copy()
    likelihood = likelihoods[0].ravel().copy()
    out = np.empty_like(belief)
    marginal = np.empty(cells)
    fraction = belief_filter._fraction
    _load_loop(1, belief, planes, shares, motion)
    figures = {
        "load into padded planes": _median_us(
            lambda n: _load_loop(n, belief, planes, shares, motion), calls, rounds
        ),
        "a whole cell move": _median_us(lambda n: _whole_move_loop(n, planes, shares, motion), calls, rounds),
        "the fractional move, with the marginal": _median_us(
            lambda n: _fractional_move_loop(n, planes, out, shares, marginal, motion, fraction), calls, rounds
        ),
        "normalize and floor": _median_us(
            lambda n: _normalize_loop(n, out, likelihood, belief_filter._free_weights, marginal),
            calls,
            rounds,
        ),
        "prediction (load and the step's moves)": _median_us(
            lambda n: _predict_loop(
                n,
                belief,
                likelihood,
                out,
                marginal,
                belief_filter._substeps,
                fraction,
                motion,
                planes,
                shares,
            ),
            calls,
            rounds,
        ),
    }

    def batched_steps(n: int) -> None:
        for _ in range(n):
            predict_update_batch(belief_filter, beliefs, likelihoods)  # each result freed at once

    batched = _median_us(batched_steps, 3, rounds)
    figures[f"predict_update_batch, B = {WORLDS}, per world"] = batched / WORLDS
    return figures


def main(argv: list[str]) -> None:
    calls = int(argv[0]) if argv else 200
    rounds = int(argv[1]) if len(argv) > 1 else 7
    print(
        f"belief filter parts, fig9 (8 x 49 x 49 states), one world in cache, {numba.config.NUMBA_NUM_THREADS} thread(s)"
    )
    for precision in ("float64", "float32"):
        for name, micros in measure(precision, calls, rounds).items():
            print(row(f"{precision}: {name}", micros, "µs"))


if __name__ == "__main__":
    main(sys.argv[1:])
