"""Timing helpers shared by the benchmark scripts."""

from __future__ import annotations

import time
from collections.abc import Callable


def per_call_us(fn: Callable[[], object], repeat: int = 5, number: int = 1000) -> float:
    """Best-of-``repeat`` mean time of one call (µs), after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best * 1e6


def row(label: str, value: float, unit: str) -> str:
    return f"{label:<58} {value:>10.1f} {unit}"
